//! An evaluation episode as an animated GIF (every browser plays it): the
//! fixed third-person camera's frame at each step, with the goal (blue)
//! and the reward server's estimate of the object (green; red when it was
//! not detected, at its last estimate) drawn in as a ring and a heading.

use std::path::Path;

use nalgebra::{Point3, Quaternion, UnitQuaternion, Vector3};
use protocol::pb::common as cpb;

/// Hundredths of a second each frame is shown.
const FRAME_DELAY_CS: u16 = 20;
const BLUE: [u8; 3] = [60, 120, 240];
const GREEN: [u8; 3] = [40, 220, 60];
const RED: [u8; 3] = [230, 50, 40];

/// The frames of one episode, drawn on as they come.
#[derive(Debug, Default)]
pub struct EpisodeVideo {
    size: Option<(u16, u16)>,
    frames: Vec<Vec<u8>>,
}

impl EpisodeVideo {
    /// No frames yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Frames so far.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether it has no frame.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Adds `frame` (RGB) with `goal` and the object's `estimate` (x, y,
    /// yaw in the playpen) drawn in; `detected` false draws the estimate
    /// red. A frame of another size than the first, or without its pixels,
    /// is left out.
    pub fn push(
        &mut self,
        frame: &cpb::RgbdImage,
        goal: [f64; 3],
        estimate: [f64; 3],
        detected: bool,
    ) {
        let (Ok(w), Ok(h)) = (u16::try_from(frame.width), u16::try_from(frame.height)) else {
            return;
        };
        if frame.rgb.len() != usize::from(w) * usize::from(h) * 3
            || self.size.is_some_and(|s| s != (w, h))
        {
            return;
        }
        self.size = Some((w, h));
        let mut rgb = frame.rgb.clone();
        let camera = Camera::of(frame);
        let mut canvas = Canvas {
            rgb: &mut rgb,
            width: usize::from(w),
            height: usize::from(h),
        };
        if let Some(c) = &camera {
            draw_pose(&mut canvas, c, goal, BLUE);
            draw_pose(&mut canvas, c, estimate, if detected { GREEN } else { RED });
        }
        self.frames.push(rgb);
    }

    /// Writes the video to `path` (looping); an empty video writes
    /// nothing.
    pub fn write(&self, path: &Path) -> anyhow::Result<()> {
        let Some((w, h)) = self.size else {
            return Ok(());
        };
        let write = || -> Result<(), gif::EncodingError> {
            let file = std::io::BufWriter::new(std::fs::File::create(path)?);
            let mut encoder = gif::Encoder::new(file, w, h, &[])?;
            encoder.set_repeat(gif::Repeat::Infinite)?;
            for rgb in &self.frames {
                let mut frame = gif::Frame::from_rgb_speed(w, h, rgb, 10);
                frame.delay = FRAME_DELAY_CS;
                encoder.write_frame(&frame)?;
            }
            Ok(())
        };
        write().map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))
    }
}

/// A pinhole camera placed in the playpen.
struct Camera {
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    rotation: UnitQuaternion<f64>,
    position: Vector3<f64>,
}

impl Camera {
    fn of(frame: &cpb::RgbdImage) -> Option<Self> {
        let k = frame.intrinsics?;
        let e = frame.extrinsics?;
        (k.fx > 0.0 && k.fy > 0.0).then(|| Self {
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
            rotation: UnitQuaternion::from_quaternion(Quaternion::new(e.qw, e.qx, e.qy, e.qz)),
            position: Vector3::new(e.x, e.y, e.z),
        })
    }

    /// The pixel that sees the playpen point `p` (`None` behind the
    /// camera).
    fn pixel(&self, p: Point3<f64>) -> Option<(f64, f64)> {
        let c = self
            .rotation
            .inverse_transform_vector(&(p.coords - self.position));
        (c.z > 1e-6).then(|| {
            (
                self.fx * c.x / c.z + self.cx - 0.5,
                self.fy * c.y / c.z + self.cy - 0.5,
            )
        })
    }
}

struct Canvas<'a> {
    rgb: &'a mut [u8],
    width: usize,
    height: usize,
}

impl Canvas<'_> {
    fn dot(&mut self, x: f64, y: f64, colour: [u8; 3]) {
        let (x, y) = (x.round(), y.round());
        if x < 0.0 || y < 0.0 || x >= self.width as f64 || y >= self.height as f64 {
            return;
        }
        let i = (y as usize * self.width + x as usize) * 3;
        self.rgb[i..i + 3].copy_from_slice(&colour);
    }

    fn line(&mut self, a: (f64, f64), b: (f64, f64), colour: [u8; 3]) {
        let n = (b.0 - a.0)
            .abs()
            .max((b.1 - a.1).abs())
            .ceil()
            .clamp(1.0, 4096.0) as usize;
        for i in 0..=n {
            let s = i as f64 / n as f64;
            let (x, y) = (a.0 + s * (b.0 - a.0), a.1 + s * (b.1 - a.1));
            // Two pixels wide, to be seen at a small size.
            self.dot(x, y, colour);
            self.dot(x + 1.0, y, colour);
        }
    }
}

/// A pose on the floor: a ring of 0.25 m and a heading 0.5 m long.
fn draw_pose(canvas: &mut Canvas<'_>, camera: &Camera, pose: [f64; 3], colour: [u8; 3]) {
    let [x, y, yaw] = pose;
    let floor = |px: f64, py: f64| camera.pixel(Point3::new(px, py, 0.0));
    let ring: Vec<Option<(f64, f64)>> = (0..=24)
        .map(|i| {
            let a = f64::from(i) / 24.0 * std::f64::consts::TAU;
            floor(x + 0.25 * a.cos(), y + 0.25 * a.sin())
        })
        .collect();
    for pair in ring.windows(2) {
        if let [Some(a), Some(b)] = pair {
            canvas.line(*a, *b, colour);
        }
    }
    if let (Some(a), Some(b)) = (floor(x, y), floor(x + 0.5 * yaw.cos(), y + 0.5 * yaw.sin())) {
        canvas.line(a, b, colour);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A camera 3 m above the point (2, 1), looking straight down (its x
    /// along the playpen's x, its y along the playpen's -y).
    fn overhead(width: u32) -> cpb::RgbdImage {
        let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let q = down.into_inner();
        let f = f64::from(width);
        cpb::RgbdImage {
            camera: "third_person".into(),
            width,
            height: width,
            rgb: vec![0; (width * width * 3) as usize],
            intrinsics: Some(cpb::Intrinsics {
                fx: f,
                fy: f,
                cx: f / 2.0,
                cy: f / 2.0,
            }),
            extrinsics: Some(cpb::Pose3 {
                x: 2.0,
                y: 1.0,
                z: 3.0,
                qw: q.w,
                qx: q.i,
                qy: q.j,
                qz: q.k,
            }),
            ..Default::default()
        }
    }

    #[test]
    fn a_point_below_the_camera_lands_in_the_middle_and_the_goal_is_drawn_there() {
        // 65 pixels: the middle pixel's centre is the principal point.
        let frame = overhead(65);
        let camera = Camera::of(&frame).unwrap();
        let (u, v) = camera.pixel(Point3::new(2.0, 1.0, 0.0)).unwrap();
        assert!(
            (u - 32.0).abs() < 1e-9 && (v - 32.0).abs() < 1e-9,
            "{u} {v}"
        );
        // 0.3 m along the playpen's x is 0.3 / 3 of the focal length to
        // the right; along its y, up the image.
        let (u, v) = camera.pixel(Point3::new(2.3, 1.3, 0.0)).unwrap();
        assert!(
            (u - 38.5).abs() < 1e-9 && (v - 25.5).abs() < 1e-9,
            "{u} {v}"
        );
        let mut video = EpisodeVideo::new();
        video.push(&frame, [2.0, 1.0, 0.0], [2.5, 1.0, 0.0], true);
        let rgb = &video.frames[0];
        let at = |x: usize, y: usize| &rgb[(y * 65 + x) * 3..(y * 65 + x) * 3 + 3];
        // The goal's heading runs right from the middle (its ring is 5.4 px
        // around it); the estimate's starts 0.5 m (10.8 px) right of it.
        assert_eq!(at(34, 32), BLUE);
        assert_eq!(at(45, 32), GREEN);
        assert_eq!(at(10, 10), [0, 0, 0]);
    }

    #[test]
    fn a_video_is_written_as_a_looping_gif_and_a_frame_of_another_size_is_left_out() {
        let mut video = EpisodeVideo::new();
        for _ in 0..3 {
            video.push(&overhead(32), [2.0, 1.0, 0.0], [2.0, 1.0, 0.0], false);
        }
        video.push(&overhead(16), [2.0, 1.0, 0.0], [2.0, 1.0, 0.0], false);
        assert_eq!(video.len(), 3);
        let dir = std::env::temp_dir().join(format!("video-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("e.gif");
        video.write(&path).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[..6], b"GIF89a");
        let mut decoder = gif::DecodeOptions::new()
            .read_info(bytes.as_slice())
            .unwrap();
        let mut frames = 0;
        while decoder.read_next_frame().unwrap().is_some() {
            frames += 1;
        }
        assert_eq!(frames, 3);
        // A folder in the file's place: the error names the path.
        let taken = dir.join("taken.gif");
        std::fs::create_dir_all(&taken).unwrap();
        let e = video.write(&taken).unwrap_err().to_string();
        assert!(e.contains(&taken.display().to_string()), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
