//! `robot-bridge camera`: the fixed third-person camera on real hardware
//! as a `CameraService` of its own, from a recording (the recorded
//! frames of [`protocol::recorded`], replayed at their rate, round and
//! round), and `camera record`, which records any `CameraService` (the
//! playpen's, a laptop's) into that format. A live RealSense is not
//! captured here; record it with its own tools into the same format.

use std::net::SocketAddr;
use std::path::Path;
use std::time::{Duration, Instant};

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
        let mut frame = self.frames[k].clone();
        frame.sim_time_s = t;
        if px == 0 {
            return Ok(frame);
        }
        if !(16..=1024).contains(&px) {
            return Err(Status::invalid_argument(format!(
                "image_px = {px}: must be 0 (as recorded) or within 16..=1024"
            )));
        }
        resized(&frame, px).map_err(Status::failed_precondition)
    }
}

#[tonic::async_trait]
impl CameraService for Replay {
    async fn get_image(
        &self,
        request: Request<pb::ImageRequest>,
    ) -> Result<Response<RgbdImage>, Status> {
        let req = request.into_inner();
        if !(req.camera.is_empty()
            || req.camera == "third_person"
            || req.camera == self.info.camera)
        {
            return Err(Status::not_found(format!(
                "unknown camera {}; this recording is of {}",
                protocol::quote(&req.camera),
                self.info.camera
            )));
        }
        Ok(Response::new(self.now(req.image_px)?))
    }
}

/// Serves `replay` on `listen` until SIGINT/SIGTERM, printing
/// `robot-bridge camera: listening on ADDR`.
pub fn serve(replay: Replay, listen: SocketAddr, token: Option<String>) -> anyhow::Result<()> {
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
                CameraServiceServer::new(replay).max_encoding_message_size(ROBOT_MAX_MESSAGE_BYTES),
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
