//! `recording-still RECORDING.rrd [--camera third_person] [--sample N]
//! --out FILE.png`: one step of a run recording drawn from the
//! recording's own data, read back with the rerun crate: the camera's
//! frame with the reward server's boxes (green accepted, red refused),
//! twice the size. For a look without the viewer (a report, a headless
//! machine). `recording-still RECORDING.rrd --list` prints what the
//! recording holds instead: each entity's rows, components and timelines,
//! as JSON.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::Context;
use clap::Parser;
use rerun::components::{HalfSize2D, ImageBuffer, ImageFormat, Position2D, Text};
use rerun::external::re_log_encoding::DecoderApp;

#[derive(Debug, Parser)]
#[command(
    name = "recording-still",
    version,
    after_help = "Examples:\n  recording-still runs/R/eval-recording-spot-1.rrd --sample 12 --out still.png\n  recording-still runs/R/recording-spot-1.rrd --list"
)]
struct Args {
    /// The recording (RUN/recording-<robot>.rrd or eval-recording-<robot>.rrd).
    recording: PathBuf,
    /// Which camera's frame.
    #[arg(long, default_value = "third_person")]
    camera: String,
    /// The step, on the `sample` timeline (default: the middle recorded one).
    #[arg(long)]
    sample: Option<i64>,
    /// The PNG to write.
    #[arg(long, required_unless_present = "list")]
    out: Option<PathBuf>,
    /// Print each entity's rows, components and timelines (JSON) instead.
    #[arg(long, conflicts_with_all = ["out", "sample"])]
    list: bool,
}

/// One recorded frame: its RGB pixels and size.
struct Frame {
    rgb: Vec<u8>,
    width: u32,
    height: u32,
}

/// One detection box: centre, half size, whether it was accepted.
type Detection = ([f32; 2], [f32; 2], bool);

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    if args.list {
        let contents = actor::recording::read_contents(&args.recording)?;
        println!("{}", serde_json::to_string_pretty(&contents)?);
        return Ok(());
    }
    let out = args.out.clone().context("--out FILE.png")?;
    let image = actor::recording::entity(&["cameras", &args.camera, "rgb"]).to_string();
    let boxes = actor::recording::entity(&["cameras", &args.camera, "rgb", "detections"]);
    let boxes = boxes.to_string();
    let file = std::fs::File::open(&args.recording)
        .with_context(|| format!("opening {}", args.recording.display()))?;
    let mut frames: BTreeMap<i64, Frame> = BTreeMap::new();
    let mut detections: BTreeMap<i64, Vec<Detection>> = BTreeMap::new();
    for msg in DecoderApp::decode_lazy(std::io::BufReader::new(file)) {
        let rerun::log::LogMsg::ArrowMsg(_, arrow) = msg? else {
            continue;
        };
        let chunk = rerun::log::Chunk::from_arrow_msg(&arrow)?;
        let path = chunk.entity_path().to_string();
        let Some(samples) = chunk.timelines().get(&"sample".into()) else {
            continue;
        };
        let samples = samples.times_raw().to_vec();
        if path == image {
            let buffers = chunk.iter_component::<ImageBuffer>("Image:buffer".into());
            let formats = chunk.iter_component::<ImageFormat>("Image:format".into());
            for ((s, b), f) in samples.iter().zip(buffers).zip(formats) {
                if let (Some(b), Some(f)) = (b.as_slice().first(), f.as_slice().first()) {
                    frames.insert(
                        *s,
                        Frame {
                            rgb: b.0.0.to_vec(),
                            width: f.0.width,
                            height: f.0.height,
                        },
                    );
                }
            }
        } else if path == boxes {
            let centres = chunk.iter_component::<Position2D>("Boxes2D:centers".into());
            let halves = chunk.iter_component::<HalfSize2D>("Boxes2D:half_sizes".into());
            let labels = chunk.iter_component::<Text>("Boxes2D:labels".into());
            for (((s, c), h), l) in samples.iter().zip(centres).zip(halves).zip(labels) {
                let row = c
                    .as_slice()
                    .iter()
                    .zip(h.as_slice())
                    .zip(l.as_slice())
                    .map(|((c, h), l)| (c.0.0, h.0.0, l.as_str().starts_with("accepted")))
                    .collect();
                detections.insert(*s, row);
            }
        }
    }
    let sample = match args.sample {
        Some(s) => s,
        None => *frames
            .keys()
            .nth(frames.len() / 2)
            .with_context(|| format!("{}: no frame of {image}", args.recording.display()))?,
    };
    let frame = frames.get(&sample).with_context(|| {
        format!(
            "{}: no {image} at sample {sample}",
            args.recording.display()
        )
    })?;
    let still = draw(
        frame,
        detections.get(&sample).map_or(&[][..], Vec::as_slice),
    );
    write_png(&out, &still, frame.width * 2, frame.height * 2)?;
    println!(
        "recording-still: sample {sample} of {} -> {}",
        args.recording.display(),
        out.display()
    );
    Ok(())
}

/// The frame at twice its size with the boxes' outlines.
fn draw(frame: &Frame, boxes: &[Detection]) -> Vec<u8> {
    let (w, h) = (frame.width as usize, frame.height as usize);
    let (w2, h2) = (2 * w, 2 * h);
    let mut out = vec![0u8; w2 * h2 * 3];
    for y in 0..h2 {
        for x in 0..w2 {
            let i = ((y / 2) * w + x / 2) * 3;
            let o = (y * w2 + x) * 3;
            if let Some(px) = frame.rgb.get(i..i + 3) {
                out[o..o + 3].copy_from_slice(px);
            }
        }
    }
    for (c, half, accepted) in boxes {
        let colour = if *accepted {
            [40, 220, 60]
        } else {
            [230, 50, 40]
        };
        let x0 = (2.0 * (c[0] - half[0])).max(0.0) as usize;
        let x1 = ((2.0 * (c[0] + half[0])) as usize).min(w2 - 1);
        let y0 = (2.0 * (c[1] - half[1])).max(0.0) as usize;
        let y1 = ((2.0 * (c[1] + half[1])) as usize).min(h2 - 1);
        let mut set = |x: usize, y: usize| {
            let o = (y * w2 + x) * 3;
            out[o..o + 3].copy_from_slice(&colour);
        };
        for x in x0..=x1 {
            set(x, y0);
            set(x, y1);
        }
        for y in y0..=y1 {
            set(x0, y);
            set(x1, y);
        }
    }
    out
}

fn write_png(path: &std::path::Path, rgb: &[u8], w: u32, h: u32) -> anyhow::Result<()> {
    let file = std::io::BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?,
    );
    let mut encoder = png::Encoder::new(file, w, h);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    encoder.write_header()?.write_image_data(rgb)?;
    Ok(())
}
