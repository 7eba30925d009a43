//! Recorded camera frames on disk: the fixed third-person camera's
//! recordings (replayed by `robot-bridge camera --recorded`) and the
//! photographed goals of `[task] goal_photos`. A folder holds
//! `camera.json` (the camera's name, size, pinhole model and pose in the
//! playpen, shared by its frames) and, per frame `NAME`, `NAME-color.png`
//! (8-bit RGB) and `NAME-depth.png` (16-bit grey, millimetres, 0 where
//! nothing was seen). Every error names the file and what is wrong.

use std::path::{Path, PathBuf};

use crate::camera::{Intrinsics, pose3_from_wire, pose3_to_wire};
use crate::pb::common as pb;

/// The camera description's file.
pub const CAMERA_FILE: &str = "camera.json";
/// Depth units per metre in the depth PNGs.
pub const DEPTH_PER_M: f64 = 1000.0;

/// What is wrong with a recording.
#[derive(Debug, thiserror::Error)]
pub enum RecordedError {
    /// A file could not be read or written.
    #[error("{}: {source}", .path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A file holds something else than it should.
    #[error("{}: {what}", .path.display())]
    Bad {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        what: String,
    },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> RecordedError + '_ {
    move |source| RecordedError::Io {
        path: path.to_owned(),
        source,
    }
}

fn bad(path: &Path, what: impl Into<String>) -> RecordedError {
    RecordedError::Bad {
        path: path.to_owned(),
        what: what.into(),
    }
}

/// `camera.json`: what every frame of a folder shares.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraInfo {
    /// The camera's name (`third_person`).
    pub camera: String,
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// fx, fy, cx, cy, pixels.
    pub intrinsics: [f64; 4],
    /// The camera in the playpen: x, y, z, qw, qx, qy, qz.
    pub extrinsics: [f64; 7],
}

impl CameraInfo {
    /// The description of `image`'s camera.
    pub fn of(image: &pb::RgbdImage) -> Self {
        let k = image.intrinsics.unwrap_or_default();
        let e = image.extrinsics.unwrap_or_default();
        Self {
            camera: image.camera.clone(),
            width: image.width,
            height: image.height,
            intrinsics: [k.fx, k.fy, k.cx, k.cy],
            extrinsics: [e.x, e.y, e.z, e.qw, e.qx, e.qy, e.qz],
        }
    }

    /// Reads `dir/camera.json`, checked.
    pub fn read(dir: &Path) -> Result<Self, RecordedError> {
        let path = dir.join(CAMERA_FILE);
        let text = std::fs::read_to_string(&path).map_err(io(&path))?;
        let info: Self = serde_json::from_str(&text).map_err(|e| bad(&path, e.to_string()))?;
        let [fx, fy, cx, cy] = info.intrinsics;
        Intrinsics { fx, fy, cx, cy }
            .validate()
            .map_err(|e| bad(&path, e.to_string()))?;
        if info.width == 0 || info.height == 0 || info.width > 8192 || info.height > 8192 {
            return Err(bad(
                &path,
                format!(
                    "a {}x{} camera: each side within 1..=8192",
                    info.width, info.height
                ),
            ));
        }
        let [x, y, z, qw, qx, qy, qz] = info.extrinsics;
        pose3_from_wire(&pb::Pose3 {
            x,
            y,
            z,
            qw,
            qx,
            qy,
            qz,
        })
        .map_err(|e| bad(&path, e.to_string()))?;
        Ok(info)
    }
}

/// Writes `image` as frame `name` of `dir`, and `camera.json` if the folder
/// has none; a folder of another camera or size is refused.
pub fn write_frame(dir: &Path, name: &str, image: &pb::RgbdImage) -> Result<(), RecordedError> {
    // The frame is checked before anything is written.
    let n = (image.width as usize)
        .checked_mul(image.height as usize)
        .filter(|n| *n > 0 && image.width <= 8192 && image.height <= 8192);
    let depth = crate::camera::depth_from_bytes(&image.depth_m);
    if n.is_none_or(|n| image.rgb.len() != 3 * n || depth.len() != n) {
        return Err(bad(
            &dir.join(name),
            format!(
                "a frame of {}x{} with {} RGB bytes and {} depths",
                image.width,
                image.height,
                image.rgb.len(),
                depth.len()
            ),
        ));
    }
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let info = CameraInfo::of(image);
    let camera = dir.join(CAMERA_FILE);
    if camera.is_file() {
        let have = CameraInfo::read(dir)?;
        if (have.camera.as_str(), have.width, have.height)
            != (info.camera.as_str(), info.width, info.height)
        {
            return Err(bad(
                &camera,
                format!(
                    "holds {} at {}x{}, not {} at {}x{}",
                    have.camera, have.width, have.height, info.camera, info.width, info.height
                ),
            ));
        }
    } else {
        let text = serde_json::to_string_pretty(&info).map_err(|e| bad(&camera, e.to_string()))?;
        std::fs::write(&camera, text).map_err(io(&camera))?;
    }
    let mm: Vec<u8> = depth
        .iter()
        .flat_map(|d| {
            ((f64::from(*d) * DEPTH_PER_M).round().clamp(0.0, 65535.0) as u16).to_be_bytes()
        })
        .collect();
    write_png(
        &dir.join(format!("{name}-color.png")),
        image.width,
        image.height,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        &image.rgb,
    )?;
    write_png(
        &dir.join(format!("{name}-depth.png")),
        image.width,
        image.height,
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
        &mm,
    )
}

fn write_png(
    path: &Path,
    w: u32,
    h: u32,
    colour: png::ColorType,
    depth: png::BitDepth,
    data: &[u8],
) -> Result<(), RecordedError> {
    let file = std::fs::File::create(path).map_err(io(path))?;
    let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), w, h);
    encoder.set_color(colour);
    encoder.set_depth(depth);
    encoder
        .write_header()
        .and_then(|mut w| w.write_image_data(data))
        .map_err(|e| bad(path, e.to_string()))
}

fn read_png(
    path: &Path,
    info: &CameraInfo,
    colour: png::ColorType,
    depth: png::BitDepth,
) -> Result<Vec<u8>, RecordedError> {
    let file = std::fs::File::open(path).map_err(io(path))?;
    let mut reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .map_err(|e| bad(path, e.to_string()))?;
    let mut data = vec![0; reader.output_buffer_size()];
    let frame = reader
        .next_frame(&mut data)
        .map_err(|e| bad(path, e.to_string()))?;
    if (frame.width, frame.height) != (info.width, info.height)
        || frame.color_type != colour
        || frame.bit_depth != depth
    {
        return Err(bad(
            path,
            format!(
                "a {}x{} {:?} {:?} image; {CAMERA_FILE} says {}x{}, and {colour:?} {depth:?} is needed",
                frame.width,
                frame.height,
                frame.color_type,
                frame.bit_depth,
                info.width,
                info.height
            ),
        ));
    }
    data.truncate(frame.buffer_size());
    Ok(data)
}

/// Frame `name` of `dir` (whose camera is `info`), at `time_s`.
pub fn read_frame(
    dir: &Path,
    info: &CameraInfo,
    name: &str,
    time_s: f64,
) -> Result<pb::RgbdImage, RecordedError> {
    let rgb = read_png(
        &dir.join(format!("{name}-color.png")),
        info,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
    )?;
    let mm = read_png(
        &dir.join(format!("{name}-depth.png")),
        info,
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
    )?;
    let depth: Vec<f32> = mm
        .chunks_exact(2)
        .map(|b| (f64::from(u16::from_be_bytes([b[0], b[1]])) / DEPTH_PER_M) as f32)
        .collect();
    let [fx, fy, cx, cy] = info.intrinsics;
    let [x, y, z, qw, qx, qy, qz] = info.extrinsics;
    Ok(pb::RgbdImage {
        camera: info.camera.clone(),
        width: info.width,
        height: info.height,
        rgb,
        depth_m: crate::camera::depth_to_bytes(&depth),
        intrinsics: Some(Intrinsics { fx, fy, cx, cy }.to_wire()),
        extrinsics: Some(pose3_to_wire(
            &pose3_from_wire(&pb::Pose3 {
                x,
                y,
                z,
                qw,
                qx,
                qy,
                qz,
            })
            .map_err(|e| bad(&dir.join(CAMERA_FILE), e.to_string()))?,
        )),
        sim_time_s: time_s,
    })
}

/// The names of the frames in `dir` (both PNGs present), sorted.
pub fn frame_names(dir: &Path) -> Result<Vec<String>, RecordedError> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .map_err(io(dir))?
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            e.file_name()
                .to_str()?
                .strip_suffix("-color.png")
                .map(str::to_owned)
        })
        .filter(|n| dir.join(format!("{n}-depth.png")).is_file())
        .collect();
    names.sort();
    Ok(names)
}

/// `image` at `px` by `px` pixels: colour averaged over the pixels under
/// each, depth taken at each one's centre (no depth invented between an
/// object and what lies behind it), the pinhole model scaled. A square
/// image is needed.
pub fn resized(image: &pb::RgbdImage, px: u32) -> Result<pb::RgbdImage, String> {
    if image.width != image.height {
        return Err(format!(
            "{}: a {}x{} frame is not square",
            image.camera, image.width, image.height
        ));
    }
    let side = image.width;
    if px == side {
        return Ok(image.clone());
    }
    let depth = crate::camera::depth_from_bytes(&image.depth_m);
    if image.rgb.len() != (3 * side * side) as usize || depth.len() != (side * side) as usize {
        return Err(format!(
            "{}: the frame's bytes do not fill {side}x{side}",
            image.camera
        ));
    }
    let s = f64::from(px) / f64::from(side);
    let k = image.intrinsics.unwrap_or_default();
    Ok(pb::RgbdImage {
        width: px,
        height: px,
        rgb: resize_rgb(&image.rgb, side, px),
        depth_m: crate::camera::depth_to_bytes(&resize_depth(&depth, side, px)),
        intrinsics: Some(pb::Intrinsics {
            fx: k.fx * s,
            fy: k.fy * s,
            cx: k.cx * s,
            cy: k.cy * s,
        }),
        ..image.clone()
    })
}

/// Each output pixel the mean of the input pixels under it.
pub fn resize_rgb(rgb: &[u8], from: u32, to: u32) -> Vec<u8> {
    let (from, to) = (from as usize, to as usize);
    let mut out = Vec::with_capacity(to * to * 3);
    for v in 0..to {
        let (r0, r1) = (v * from / to, ((v + 1) * from / to).max(v * from / to + 1));
        for u in 0..to {
            let (c0, c1) = (u * from / to, ((u + 1) * from / to).max(u * from / to + 1));
            let mut sum = [0u32; 3];
            for r in r0..r1 {
                for c in c0..c1 {
                    for (k, s) in sum.iter_mut().enumerate() {
                        *s += u32::from(rgb[(r * from + c) * 3 + k]);
                    }
                }
            }
            let n = ((r1 - r0) * (c1 - c0)) as u32;
            out.extend(sum.map(|s| ((s + n / 2) / n) as u8));
        }
    }
    out
}

/// Each output pixel the input pixel at its centre.
pub fn resize_depth(depth: &[f32], from: u32, to: u32) -> Vec<f32> {
    let (from, to) = (from as usize, to as usize);
    let at = |k: usize| ((2 * k + 1) * from / (2 * to)).min(from - 1);
    (0..to)
        .flat_map(|v| (0..to).map(move |u| depth[at(v) * from + at(u)]))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn halving_averages_colour_and_keeps_depth_of_a_pixel_under_each() {
        // 4x4: the left half black, the right half white; depth = column.
        let rgb: Vec<u8> = (0..16)
            .flat_map(|k| if k % 4 < 2 { [0; 3] } else { [255; 3] })
            .collect();
        let depth: Vec<f32> = (0..16).map(|k| (k % 4) as f32).collect();
        assert_eq!(
            resize_rgb(&rgb, 4, 2),
            vec![0, 0, 0, 255, 255, 255, 0, 0, 0, 255, 255, 255]
        );
        let d = resize_depth(&depth, 4, 2);
        assert_eq!(
            d,
            vec![1.0, 3.0, 1.0, 3.0],
            "a depth that is there, never a blend"
        );
    }

    #[test]
    fn a_frame_written_reads_back_to_the_millimetre_and_a_bad_file_is_named() {
        let dir = std::env::temp_dir().join(format!("recorded-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let depth: Vec<f32> = (0..16).map(|k| 0.5 + k as f32 * 0.25).collect();
        let image = crate::camera::encode_rgbd(
            "third_person",
            4,
            &(0..48).map(|k| k as u8 * 5).collect::<Vec<_>>(),
            &depth,
            Intrinsics {
                fx: 3.0,
                fy: 3.0,
                cx: 2.0,
                cy: 2.0,
            },
            &nalgebra::Isometry3::translation(1.0, 2.0, 3.0),
            0.0,
        );
        write_frame(&dir, "000000", &image).unwrap();
        let info = CameraInfo::read(&dir).unwrap();
        let back = read_frame(&dir, &info, "000000", 0.0).unwrap();
        assert_eq!(back.rgb, image.rgb);
        let d = crate::camera::depth_from_bytes(&back.depth_m);
        assert!(
            d.iter().zip(&depth).all(|(a, b)| (a - b).abs() < 1e-3),
            "{d:?}"
        );
        assert_eq!(back.extrinsics, image.extrinsics);
        assert_eq!(frame_names(&dir).unwrap(), ["000000"]);
        std::fs::write(dir.join("000000-depth.png"), b"not a png").unwrap();
        let err = read_frame(&dir, &info, "000000", 0.0)
            .unwrap_err()
            .to_string();
        assert!(err.contains("000000-depth.png"), "{err}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
