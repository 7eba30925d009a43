//! `robot-bridge camera`: the fixed third-person camera on real hardware
//! as a `CameraService` of its own: a live Intel RealSense (colour and
//! depth aligned to it, through librealsense's Python wheel running
//! `deploy/realsense-capture.py`; "no camera attached" is an error before
//! anything listens), or a recording (the recorded frames of
//! [`protocol::recorded`], replayed at their rate, round and round); and
//! `camera record`, which records any `CameraService` (the playpen's, a
//! laptop's, the RealSense's) into that format.

use std::io::{BufRead, Read};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use nalgebra::Isometry3;

use protocol::auth::{ClientAccess, TokenCheck};
use protocol::channel::ROBOT_MAX_MESSAGE_BYTES;
use protocol::pb::common::RgbdImage;
use protocol::pb::robot as pb;
use protocol::pb::robot::camera_service_server::{CameraService, CameraServiceServer};
use protocol::recorded::{CameraInfo, frame_names, read_frame, resized, write_frame};
use tonic::{Request, Response, Status};

/// The recorded frames, loaded, and their pace.
#[derive(Debug)]
pub struct Replay {
    info: CameraInfo,
    frames: Vec<RgbdImage>,
    fps: f64,
    started: Instant,
}

impl Replay {
    /// Loads every frame of `dir` (a bad file is an error naming it).
    pub fn load(dir: &Path, fps: f64) -> anyhow::Result<Self> {
        if !(fps.is_finite() && fps > 0.0 && fps <= 1000.0) {
            anyhow::bail!("--fps {fps}: must be within (0, 1000]");
        }
        let info = CameraInfo::read(dir)?;
        let names = frame_names(dir)?;
        if names.is_empty() {
            anyhow::bail!(
                "{}: no recorded frames (NAME-color.png with NAME-depth.png)",
                dir.display()
            );
        }
        let frames = names
            .iter()
            .map(|n| read_frame(dir, &info, n, 0.0))
            .collect::<Result<_, _>>()?;
        Ok(Self {
            info,
            frames,
            fps,
            started: Instant::now(),
        })
    }

    /// The frame of now, at `px` (0: as recorded).
    fn now(&self, px: u32) -> Result<RgbdImage, Status> {
        let t = self.started.elapsed().as_secs_f64();
        let k = (t * self.fps) as usize % self.frames.len();
        let mut frame = at_size(&self.frames[k], px, "recorded")?;
        frame.sim_time_s = t;
        Ok(frame)
    }
}

/// `frame` at `px` pixels a side (0: as `taken`, i.e. recorded or
/// captured); a side outside 16..=1024 is refused naming it.
fn at_size(frame: &RgbdImage, px: u32, taken: &str) -> Result<RgbdImage, Status> {
    if px == 0 {
        return Ok(frame.clone());
    }
    if !(16..=1024).contains(&px) {
        return Err(Status::invalid_argument(format!(
            "image_px = {px}: must be 0 (as {taken}) or within 16..=1024"
        )));
    }
    resized(frame, px).map_err(Status::failed_precondition)
}

/// How to run a live RealSense.
#[derive(Debug, Clone)]
pub struct LiveOptions {
    /// The Python with pyrealsense2 (the project's cache venv's).
    pub python: PathBuf,
    /// `deploy/realsense-capture.py`.
    pub script: PathBuf,
    /// Colour and depth width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Frames a second.
    pub fps: u32,
    /// Which camera (none: the only one).
    pub serial: Option<String>,
    /// The camera in the playpen (its calibration).
    pub pose: Isometry3<f64>,
}

/// The capture helper's description of its stream.
#[derive(Debug, Clone, serde::Deserialize)]
struct StreamInfo {
    serial: String,
    width: u32,
    height: u32,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    depth_scale: f64,
}

/// A live RealSense: the newest frame, centre-cropped to a square.
#[derive(Debug)]
pub struct Live {
    latest: Arc<Mutex<Result<Option<RgbdImage>, String>>>,
    child: Mutex<Child>,
    started: Instant,
}

fn last_lines(text: &str) -> String {
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    lines[lines.len().saturating_sub(3)..].join("; ")
}

impl Live {
    /// Starts the capture helper and waits for its stream (20 s at most);
    /// a missing camera or wheel is an error in the helper's words.
    pub fn start(opts: &LiveOptions) -> anyhow::Result<Self> {
        let mut command = Command::new(&opts.python);
        command
            .arg(&opts.script)
            .args([opts.width, opts.height, opts.fps].map(|v| v.to_string()))
            .args(opts.serial.iter())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        let mut child = command.spawn().map_err(|e| {
            anyhow::anyhow!(
                "the RealSense: cannot run {} {}: {e} (run deploy/setup)",
                opts.python.display(),
                opts.script.display()
            )
        })?;
        let stderr = Arc::new(Mutex::new(String::new()));
        let stderr_done = child.stderr.take().map(|mut err| {
            let stderr = stderr.clone();
            std::thread::spawn(move || {
                let mut buf = [0u8; 4096];
                while let Ok(n) = err.read(&mut buf) {
                    if n == 0 {
                        break;
                    }
                    let mut s = stderr.lock().unwrap_or_else(PoisonError::into_inner);
                    s.push_str(&String::from_utf8_lossy(&buf[..n]));
                }
            })
        });
        let stdout = child
            .stdout
            .take()
            .ok_or_else(|| anyhow::anyhow!("the RealSense: no stdout from the capture helper"))?;
        let mut out = std::io::BufReader::new(stdout);
        let (tx, rx) = std::sync::mpsc::channel();
        let reader = std::thread::spawn(move || {
            let mut line = String::new();
            let got = out.read_line(&mut line).map(|_| line);
            let _ = tx.send(got);
            out
        });
        let header = match rx.recv_timeout(Duration::from_secs(20)) {
            Ok(Ok(line)) if !line.is_empty() => Ok(line),
            Ok(_) => Err("the capture helper ended"),
            Err(_) => Err("no stream within 20 s"),
        };
        let info = header.and_then(|line| {
            serde_json::from_str::<StreamInfo>(&line)
                .map_err(|_| "an unreadable stream description")
        });
        let info = match info {
            Ok(info) => info,
            Err(what) => {
                let _ = child.kill();
                let status = child.wait().map(|s| s.to_string()).unwrap_or_default();
                if let Some(t) = stderr_done {
                    let _ = t.join();
                }
                let said = last_lines(&stderr.lock().unwrap_or_else(PoisonError::into_inner));
                anyhow::bail!("the RealSense: {what} ({status}): {said}");
            }
        };
        let out = reader
            .join()
            .map_err(|_| anyhow::anyhow!("the RealSense: the reader failed"))?;
        tracing::info!(
            "RealSense {}: {}x{} at {} fps",
            info.serial,
            info.width,
            info.height,
            opts.fps
        );
        let latest = Arc::new(Mutex::new(Ok(None)));
        {
            let latest = latest.clone();
            let pose = opts.pose;
            std::thread::spawn(move || {
                let why = read_frames(out, &info, &pose, &latest);
                let said = last_lines(&stderr.lock().unwrap_or_else(PoisonError::into_inner));
                *latest.lock().unwrap_or_else(PoisonError::into_inner) =
                    Err(format!("the RealSense stream ended: {why} {said}"));
            });
        }
        Ok(Self {
            latest,
            child: Mutex::new(child),
            started: Instant::now(),
        })
    }

    /// The newest frame at `px` (0: the full centre square).
    fn now(&self, px: u32) -> Result<RgbdImage, Status> {
        let frame = match &*self.latest.lock().unwrap_or_else(PoisonError::into_inner) {
            Err(why) => return Err(Status::unavailable(why.clone())),
            Ok(None) => return Err(Status::unavailable("the RealSense: no frame yet")),
            Ok(Some(f)) => f.clone(),
        };
        let mut frame = at_size(&frame, px, "captured")?;
        frame.sim_time_s = self.started.elapsed().as_secs_f64();
        Ok(frame)
    }
}

impl Drop for Live {
    fn drop(&mut self) {
        let mut child = self.child.lock().unwrap_or_else(PoisonError::into_inner);
        let _ = child.kill();
        let _ = child.wait();
    }
}

/// Reads the helper's frames into `latest` until the stream ends; why.
fn read_frames(
    mut out: impl BufRead,
    info: &StreamInfo,
    pose: &Isometry3<f64>,
    latest: &Mutex<Result<Option<RgbdImage>, String>>,
) -> String {
    let (w, h) = (info.width as usize, info.height as usize);
    if w == 0 || h == 0 || w > 8192 || h > 8192 {
        return format!("a {w}x{h} stream");
    }
    let side = w.min(h);
    let (x0, y0) = ((w - side) / 2, (h - side) / 2);
    let intrinsics = protocol::camera::Intrinsics {
        fx: info.fx,
        fy: info.fy,
        cx: info.cx - x0 as f64,
        cy: info.cy - y0 as f64,
    };
    let mut rgb = vec![0u8; w * h * 3];
    let mut depth = vec![0u8; w * h * 2];
    loop {
        let mut line = String::new();
        match out.read_line(&mut line) {
            Ok(0) => return "the capture helper closed its output".to_owned(),
            Err(e) => return e.to_string(),
            Ok(_) => {}
        }
        if let Err(e) = out
            .read_exact(&mut rgb)
            .and_then(|()| out.read_exact(&mut depth))
        {
            return format!("a short frame ({e})");
        }
        let mut square_rgb = Vec::with_capacity(side * side * 3);
        let mut square_depth = Vec::with_capacity(side * side);
        for row in y0..y0 + side {
            let at = row * w + x0;
            square_rgb.extend_from_slice(&rgb[at * 3..(at + side) * 3]);
            square_depth.extend(
                depth[at * 2..(at + side) * 2].chunks_exact(2).map(|b| {
                    (f64::from(u16::from_le_bytes([b[0], b[1]])) * info.depth_scale) as f32
                }),
            );
        }
        let frame = protocol::camera::encode_rgbd(
            "third_person",
            side as u32,
            &square_rgb,
            &square_depth,
            intrinsics,
            pose,
            0.0,
        );
        *latest.lock().unwrap_or_else(PoisonError::into_inner) = Ok(Some(frame));
    }
}

/// Where the fixed camera's frames come from.
#[derive(Debug)]
pub enum Source {
    /// A recording, replayed.
    Recorded(Replay),
    /// A live RealSense.
    Live(Live),
}

#[tonic::async_trait]
impl CameraService for Source {
    async fn get_image(
        &self,
        request: Request<pb::ImageRequest>,
    ) -> Result<Response<RgbdImage>, Status> {
        let req = request.into_inner();
        let name = match self {
            Self::Recorded(r) => r.info.camera.as_str(),
            Self::Live(_) => "third_person",
        };
        if !(req.camera.is_empty() || req.camera == "third_person" || req.camera == name) {
            return Err(Status::not_found(format!(
                "unknown camera {}; this is {name}",
                protocol::quote(&req.camera)
            )));
        }
        Ok(Response::new(match self {
            Self::Recorded(r) => r.now(req.image_px)?,
            Self::Live(l) => l.now(req.image_px)?,
        }))
    }
}

/// Serves `source` on `listen` until SIGINT/SIGTERM, printing
/// `robot-bridge camera: listening on ADDR`.
pub fn serve(source: Source, listen: SocketAddr, token: Option<String>) -> anyhow::Result<()> {
    protocol::channel::refuse_open_listen(listen, token.is_some())?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    runtime.block_on(async {
        use tonic::service::interceptor::InterceptedService;
        let listener = tokio::net::TcpListener::bind(listen)
            .await
            .map_err(|e| anyhow::anyhow!("cannot listen on {listen}: {e}"))?;
        println!(
            "robot-bridge camera: listening on {}",
            listener.local_addr()?
        );
        use std::io::Write;
        std::io::stdout().flush()?;
        protocol::channel::server()
            .add_service(InterceptedService::new(
                CameraServiceServer::new(source).max_encoding_message_size(ROBOT_MAX_MESSAGE_BYTES),
                TokenCheck::new(token),
            ))
            .serve_with_incoming_shutdown(
                protocol::incoming::guarded(listener),
                shm_schemas::signal::terminated(),
            )
            .await?;
        anyhow::Ok(())
    })
}

/// Records `frames` frames of `camera` from the `CameraService` at
/// `from`, one every `every`, into `out` (`000000`, `000001`, ...).
pub fn record(
    from: &str,
    access: &ClientAccess,
    camera: &str,
    image_px: u32,
    frames: u32,
    every: Duration,
    out: &Path,
) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let mut pen = protocol::robot::Playpen::connect_with(from, access)
            .await
            .map_err(|e| anyhow::anyhow!("the camera service at {from}: {e}"))?;
        for k in 0..frames {
            let started = Instant::now();
            let image = pen
                .cameras()
                .get_image(pb::ImageRequest {
                    camera: camera.to_owned(),
                    image_px,
                })
                .await
                .map_err(|s| anyhow::anyhow!("the camera service at {from}: {}", s.message()))?
                .into_inner();
            write_frame(out, &format!("{k:06}"), &image)?;
            if shm_schemas::signal::termination_requested() {
                break;
            }
            tokio::time::sleep(every.saturating_sub(started.elapsed())).await;
        }
        println!(
            "recorded {frames} frames of {camera} into {}",
            out.display()
        );
        anyhow::Ok(())
    })
}
