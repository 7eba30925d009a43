//! A run's episodes as one rerun recording (`RUN/recording-<robot>.rrd`),
//! opened in the rerun viewer as it is (`rerun RUN/recording-spot-1.rrd`).
//!
//! Per recorded step, on the timelines `sample` (the actor's step count)
//! and `sim_time` (the playpen's clock; the wall clock on a real robot):
//! - `cameras/<camera>/rgb` and `cameras/<camera>/depth`: the frames the
//!   reward server was given; `cameras/<camera>/rgb/detections` its
//!   accepted (green) and refused (red, labelled with the reason) boxes,
//!   `cameras/<camera>/rgb/masks` their masks;
//! - `map/...`: the pen and the collision map (static), the robots' poses,
//!   the object's estimate, its goal and (in the playpen) its true pose,
//!   in the playpen frame (metres; the viewer draws y down);
//! - `reward/total`, `reward/terms/<term>`, `action/{executed,prior,policy}/<i>`,
//!   `controller` (which controller acted), `safety/clipped`;
//! - `log`: each episode's start and end, lost detections, safety clips.
//!
//! Training records one episode in `every`; evaluation records them all.
//! A recording that cannot be written is a warning, never a stop: the
//! recording is for people, practice goes on.

use std::path::{Path, PathBuf};
use std::time::Instant;

use protocol::pb::common as cpb;
use protocol::pb::reward as rpb;
use rerun::RecordingStream;
use rerun::datatypes::{ChannelDatatype, ImageFormat};

use crate::episode::links::{Looked, refusals};
use crate::planning::CollisionMap;

/// One step, as the recording holds it.
#[derive(Debug, Clone, Copy)]
pub struct StepFrame<'a> {
    /// The episode.
    pub episode: u64,
    /// The step within it.
    pub step: u32,
    /// What the reward server was given and said.
    pub looked: Option<&'a Looked>,
    /// The episode's goal (x, y, yaw).
    pub goal: [f64; 3],
    /// The true poses (the playpen only): the object, then each robot.
    pub truth: Option<&'a runfiles::record::Truth>,
    /// This robot and its body pose.
    pub robot: (&'a str, [f64; 3]),
    /// The executed action.
    pub action: &'a [f32],
    /// The prior's action.
    pub prior: &'a [f32],
    /// The policy's action.
    pub policy: &'a [f32],
    /// Which controller acted.
    pub controller: &'a str,
    /// The safety layer clipped the base command.
    pub clipped: bool,
}

/// The open recording of one robot's run.
pub struct Recorder {
    stream: RecordingStream,
    path: PathBuf,
    every: u64,
    sample: i64,
    started: Instant,
    warned: bool,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder")
            .field("path", &self.path)
            .field("every", &self.every)
            .field("sample", &self.sample)
            .finish_non_exhaustive()
    }
}

const GREEN: [u8; 4] = [40, 200, 60, 255];
const RED: [u8; 4] = [230, 50, 40, 255];
const BLUE: [u8; 4] = [60, 120, 240, 255];
const GREY: [u8; 4] = [150, 150, 150, 255];
const ORANGE: [u8; 4] = [250, 150, 30, 255];
/// Class ids of `masks`: 1 the accepted detection, 2 a refused one.
const ACCEPTED_CLASS: u8 = 1;
const REFUSED_CLASS: u8 = 2;

impl Recorder {
    /// Creates `path` (a rerun `.rrd`) for `robot` of run `run_id`,
    /// recording one episode in `every` (1: all of them).
    pub fn create(path: &Path, run_id: &str, robot: &str, every: u64) -> anyhow::Result<Self> {
        anyhow::ensure!(
            every > 0,
            "recording every {every} episodes: must be positive"
        );
        let stream = rerun::RecordingStreamBuilder::new("autopractice")
            .recording_id(format!("{run_id}-{robot}"))
            .save(path)
            .map_err(|e| anyhow::anyhow!("recording {}: {e}", path.display()))?;
        let rec = Self {
            stream,
            path: path.to_owned(),
            every,
            sample: 0,
            started: Instant::now(),
            warned: false,
        };
        rec.stream.log_static(
            "cameras",
            &rerun::AnnotationContext::new([
                (
                    ACCEPTED_CLASS as u16,
                    "accepted",
                    rerun::Rgba32::from(GREEN),
                ),
                (REFUSED_CLASS as u16, "refused", rerun::Rgba32::from(RED)),
            ]),
        )?;
        Ok(rec)
    }

    /// Whether `episode` is recorded.
    pub fn records(&self, episode: u64) -> bool {
        episode.is_multiple_of(self.every)
    }

    /// The pen and the collision map, once.
    pub fn map(&mut self, map: &CollisionMap) {
        let (w, h) = (map.size_m.x, map.size_m.y);
        let pen = rerun::LineStrips2D::new([[[0.0, 0.0], [w, 0.0], [w, h], [0.0, h], [0.0, 0.0]]])
            .with_colors([GREY]);
        let obstacles: Vec<Vec<[f32; 2]>> = map
            .obstacles()
            .iter()
            .map(|o| {
                let he = o.shape.half_extents;
                let mut c: Vec<[f32; 2]> = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
                    .iter()
                    .map(|&(sx, sy)| {
                        let p = o.obstacle_in_world * nalgebra::Point2::new(sx * he.x, sy * he.y);
                        [p.x, p.y]
                    })
                    .collect();
                c.push(c[0]);
                c
            })
            .collect();
        let result = self.stream.log_static("map/pen", &pen).and_then(|()| {
            self.stream.log_static(
                "map/collision",
                &rerun::LineStrips2D::new(obstacles).with_colors([ORANGE]),
            )
        });
        self.check(result);
    }

    /// A step not recorded: the sample count goes on.
    pub fn skip(&mut self) {
        self.sample += 1;
    }

    /// Logs one step.
    pub fn step(&mut self, s: &StepFrame<'_>) {
        self.sample += 1;
        let result = self.step_inner(s);
        self.check(result);
    }

    fn step_inner(&mut self, s: &StepFrame<'_>) -> Result<(), rerun::RecordingStreamError> {
        let sim = s
            .looked
            .and_then(|l| l.frames.first())
            .map(|f| f.sim_time_s)
            .filter(|t| *t > 0.0)
            .unwrap_or_else(|| self.started.elapsed().as_secs_f64());
        let rec = &self.stream;
        rec.set_time_sequence("sample", self.sample);
        rec.set_duration_secs("sim_time", sim);
        if s.step == 0 {
            rec.log(
                "log",
                &rerun::TextLog::new(format!("episode {} starts", s.episode)),
            )?;
            rec.log("map/object/goal", &pose_arrow(s.goal, BLUE, "goal"))?;
        }
        if let Some(l) = s.looked {
            log_looked(rec, l)?;
            if let Some(state) = &l.reply.state {
                rec.log(
                    "map/object/estimate",
                    &pose_arrow([state.x, state.y, state.yaw], GREEN, "estimate"),
                )?;
            } else {
                rec.log("map/object/estimate", &rerun::Clear::flat())?;
                let why = refusals(&l.reply);
                rec.log(
                    "log",
                    &rerun::TextLog::new(format!(
                        "episode {} step {}: object not detected ({})",
                        s.episode,
                        s.step,
                        if why.is_empty() {
                            "nothing detected".to_owned()
                        } else {
                            why.join("; ")
                        }
                    ))
                    .with_level(rerun::TextLogLevel::WARN),
                )?;
            }
            if let Some(r) = l.reply.reward {
                rec.log("reward/total", &rerun::Scalars::single(r))?;
            }
            for t in &l.reply.terms {
                rec.log(
                    entity(&["reward", "terms", &t.name]),
                    &rerun::Scalars::single(t.value),
                )?;
            }
        }
        let (name, body) = s.robot;
        rec.log(
            entity(&["map", "robots", name]),
            &pose_arrow(body, ORANGE, name),
        )?;
        if let Some(t) = s.truth {
            rec.log("map/object/truth", &pose_arrow(t.object, GREY, "true"))?;
            for (other, pose) in t.robots.iter().filter(|(n, _)| n != name) {
                rec.log(
                    entity(&["map", "robots", other]),
                    &pose_arrow(*pose, GREY, other),
                )?;
            }
        }
        for (kind, values) in [
            ("executed", s.action),
            ("prior", s.prior),
            ("policy", s.policy),
        ] {
            for (i, v) in values.iter().enumerate() {
                rec.log(
                    format!("action/{kind}/{i}"),
                    &rerun::Scalars::single(f64::from(*v)),
                )?;
            }
        }
        rec.log("controller", &rerun::TextLog::new(s.controller))?;
        rec.log(
            "safety/clipped",
            &rerun::Scalars::single(f64::from(u8::from(s.clipped))),
        )?;
        if s.clipped {
            rec.log(
                "log",
                &rerun::TextLog::new(format!(
                    "episode {} step {}: the safety layer clipped the base command",
                    s.episode, s.step
                ))
                .with_level(rerun::TextLogLevel::INFO),
            )?;
        }
        Ok(())
    }

    /// Logs an episode's end.
    pub fn end(&mut self, episode: u64, how: &str, success: bool) {
        let text = format!("episode {episode} ends: {how} (success: {success})");
        let result = self.stream.log("log", &rerun::TextLog::new(text));
        self.check(result);
    }

    /// Writes out what is buffered (the file is whole after this).
    pub fn flush(&mut self) {
        let result = self.stream.flush_blocking();
        if let Err(e) = result {
            tracing::warn!("recording {}: {e}", self.path.display());
        }
    }

    fn check(&mut self, result: Result<(), rerun::RecordingStreamError>) {
        if let Err(e) = result
            && !self.warned
        {
            self.warned = true;
            tracing::warn!(
                "recording {}: {e} (further errors are not reported)",
                self.path.display()
            );
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        self.flush();
    }
}

/// What a recording holds, by entity path.
pub type Contents = std::collections::BTreeMap<String, Entity>;

/// One entity of a recording.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct Entity {
    /// Rows logged (a static row counts too).
    pub rows: usize,
    /// Its components (`Archetype:field`).
    pub components: std::collections::BTreeSet<String>,
    /// The timelines it was logged on (none: static only).
    pub timelines: std::collections::BTreeSet<String>,
}

/// Reads a recording back with the rerun crate's own decoder: every
/// entity with its rows, components and timelines.
pub fn read_contents(path: &Path) -> anyhow::Result<Contents> {
    use rerun::external::re_log_encoding::DecoderApp;
    let file = std::fs::File::open(path)
        .map_err(|e| anyhow::anyhow!("recording {}: {e}", path.display()))?;
    let mut contents = Contents::new();
    for msg in DecoderApp::decode_lazy(std::io::BufReader::new(file)) {
        let msg = msg.map_err(|e| anyhow::anyhow!("recording {}: {e}", path.display()))?;
        let rerun::log::LogMsg::ArrowMsg(_, arrow) = msg else {
            continue;
        };
        let chunk = rerun::log::Chunk::from_arrow_msg(&arrow)
            .map_err(|e| anyhow::anyhow!("recording {}: {e}", path.display()))?;
        let e = contents.entry(chunk.entity_path().to_string()).or_default();
        e.rows += chunk.num_rows();
        e.components
            .extend(chunk.components_identifiers().map(|c| c.to_string()));
        e.timelines
            .extend(chunk.timelines().keys().map(|t| t.to_string()));
    }
    Ok(contents)
}

/// A pose as an arrow 0.4 m long from its position, labelled.
fn pose_arrow(pose: [f64; 3], colour: [u8; 4], label: &str) -> rerun::Arrows2D {
    let [x, y, yaw] = pose;
    rerun::Arrows2D::from_vectors([[0.4 * yaw.cos() as f32, 0.4 * yaw.sin() as f32]])
        .with_origins([[x as f32, y as f32]])
        .with_colors([colour])
        .with_labels([label.to_owned()])
}

/// The entity path of `parts`, each taken as it is (a `/` or a `^` in a
/// name is escaped, not a separator).
pub fn entity(parts: &[&str]) -> rerun::EntityPath {
    rerun::EntityPath::new(
        parts
            .iter()
            .map(|p| rerun::EntityPathPart::new(*p))
            .collect(),
    )
}

/// The frames, their detections and masks.
fn log_looked(rec: &RecordingStream, l: &Looked) -> Result<(), rerun::RecordingStreamError> {
    for f in &l.frames {
        let cam = f.camera.as_str();
        log_frame(rec, cam, f)?;
        let of_this = |d: &&rpb::Detection| d.camera == f.camera;
        let accepted: Vec<&rpb::Detection> = l.reply.accepted.iter().filter(of_this).collect();
        let refused: Vec<&rpb::Detection> = l.reply.rejected.iter().filter(of_this).collect();
        let all: Vec<(&rpb::Detection, bool)> = accepted
            .iter()
            .map(|d| (*d, true))
            .chain(refused.iter().map(|d| (*d, false)))
            .filter(|(d, _)| d.r#box.is_some())
            .collect();
        let boxes = |d: &rpb::Detection| d.r#box.unwrap_or_default();
        rec.log(
            entity(&["cameras", cam, "rgb", "detections"]),
            &rerun::Boxes2D::from_mins_and_sizes(
                all.iter().map(|(d, _)| {
                    let b = boxes(d);
                    [b.x0 as f32, b.y0 as f32]
                }),
                all.iter().map(|(d, _)| {
                    let b = boxes(d);
                    [
                        b.x1.saturating_sub(b.x0) as f32,
                        b.y1.saturating_sub(b.y0) as f32,
                    ]
                }),
            )
            .with_colors(all.iter().map(|(_, ok)| if *ok { GREEN } else { RED }))
            .with_labels(all.iter().map(|(d, ok)| {
                if *ok {
                    format!("accepted {:.2}", d.score)
                } else {
                    format!("refused {:.2}: {}", d.score, d.rejected_because)
                }
            })),
        )?;
        if let Some(masks) = mask_image(f, &all) {
            rec.log(entity(&["cameras", cam, "rgb", "masks"]), &masks)?;
        }
    }
    Ok(())
}

/// The colour and depth of one frame.
fn log_frame(
    rec: &RecordingStream,
    cam: &str,
    f: &cpb::RgbdImage,
) -> Result<(), rerun::RecordingStreamError> {
    let (w, h) = (f.width, f.height);
    if f.rgb.len() == (w * h * 3) as usize {
        rec.log(
            entity(&["cameras", cam, "rgb"]),
            &rerun::Image::from_rgb24(f.rgb.clone(), [w, h]),
        )?;
    }
    if f.depth_m.len() == (w * h * 4) as usize {
        rec.log(
            entity(&["cameras", cam, "depth"]),
            &rerun::DepthImage::new(
                f.depth_m.clone(),
                ImageFormat::depth([w, h], ChannelDatatype::F32),
            )
            .with_meter(1.0),
        )?;
    }
    Ok(())
}

/// The detections' masks as one class image of the frame (1 accepted, 2
/// refused); `None` when no detection came with a mask.
fn mask_image(
    f: &cpb::RgbdImage,
    detections: &[(&rpb::Detection, bool)],
) -> Option<rerun::SegmentationImage> {
    let (w, h) = (f.width as usize, f.height as usize);
    let mut classes = vec![0u8; w * h];
    let mut any = false;
    // Refused first, so the accepted mask is drawn over them.
    let mut order: Vec<&(&rpb::Detection, bool)> = detections.iter().collect();
    order.sort_by_key(|(_, ok)| *ok);
    for (d, ok) in order {
        let b = d.r#box.unwrap_or_default();
        let (x0, y0, x1, y1) = (b.x0 as usize, b.y0 as usize, b.x1 as usize, b.y1 as usize);
        let bw = x1.saturating_sub(x0);
        if d.mask.is_empty() || d.mask.len() != bw * y1.saturating_sub(y0) || x1 > w || y1 > h {
            continue;
        }
        any = true;
        let class = if *ok { ACCEPTED_CLASS } else { REFUSED_CLASS };
        for (i, m) in d.mask.iter().enumerate() {
            if *m != 0 {
                classes[(y0 + i / bw) * w + x0 + i % bw] = class;
            }
        }
    }
    any.then(|| {
        rerun::SegmentationImage::new(
            classes,
            ImageFormat::segmentation([w as u32, h as u32], ChannelDatatype::U8),
        )
    })
}
