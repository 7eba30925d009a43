//! The gRPC `RewardService`: frames in, object state, reward and success
//! out, with every detection's fate and each stage's latency.
//!
//! Status mapping: bad input (no frames, an empty image, a depth or RGB
//! size that disagrees with width x height, NaN intrinsics or extrinsics,
//! another task than this server's, a prompt the backend does not know)
//! is INVALID_ARGUMENT naming the field; a backend that fails or misses
//! its deadline is UNAVAILABLE naming the backend; a wrong or missing
//! bearer token is UNAUTHENTICATED. No reply ever carries a reward that
//! was not computed from an accepted detection.

use std::sync::Arc;
use std::time::Instant;

use nalgebra::{Isometry2, Isometry3, Point2, Vector2};
use protocol::camera::{ImageDecodeError, check_rgb};
use protocol::pb::reward as pb;
use protocol::pb::reward::reward_service_server::RewardService;
use tonic::{Request, Response, Status};

use crate::backend::{BackendError, Image, Segmenter};
use crate::config::{RewardConfig, RewardTask};
use crate::estimate::{Estimate, EstimateError, RgbdFrame, estimate_with};
use crate::geometry::Intrinsics;
use crate::rewards::{
    TargetRect, Term, chair_terms, direction_nearest, dustpan_terms, sum_of, sweep_terms, yaw_error,
};

/// The task's name on the wire.
pub fn task_name(task: RewardTask) -> &'static str {
    match task {
        RewardTask::Chair => "chair",
        RewardTask::Dustpan => "dustpan",
        RewardTask::Sweep => "sweep",
    }
}

/// A frame decoded and checked.
#[derive(Debug, Clone)]
pub struct DecodedFrame {
    /// Camera name.
    pub camera: String,
    /// The image for the backend.
    pub image: Image,
    /// Depth, metres.
    pub depth_m: Vec<f32>,
    /// Intrinsics.
    pub intrinsics: Intrinsics,
    /// Camera in the playpen.
    pub camera_in_world: Isometry3<f64>,
}

impl DecodedFrame {
    fn view(&self) -> RgbdFrame<'_> {
        RgbdFrame {
            camera: &self.camera,
            width: self.image.width,
            height: self.image.height,
            rgb: &self.image.rgb,
            depth_m: &self.depth_m,
            intrinsics: self.intrinsics,
            camera_in_world: self.camera_in_world,
        }
    }
}

/// Checks and decodes `frames[index]` (taking its buffers); depth is
/// required unless `rgb_only`.
pub fn decode_frame(
    f: pb::RgbdImage,
    index: usize,
    rgb_only: bool,
) -> Result<DecodedFrame, Status> {
    let bad = |e: ImageDecodeError| Status::invalid_argument(format!("frames[{index}].{e}"));
    if rgb_only {
        check_rgb(&f).map_err(bad)?;
        return Ok(DecodedFrame {
            camera: f.camera,
            image: Image {
                width: f.width as usize,
                height: f.height as usize,
                rgb: Arc::from(f.rgb),
            },
            depth_m: Vec::new(),
            intrinsics: Intrinsics {
                fx: 1.0,
                fy: 1.0,
                cx: 0.0,
                cy: 0.0,
            },
            camera_in_world: Isometry3::identity(),
        });
    }
    let frame = protocol::camera::RgbdFrame::decode(f).map_err(bad)?;
    Ok(DecodedFrame {
        camera: frame.camera,
        image: Image {
            width: frame.width as usize,
            height: frame.height as usize,
            rgb: Arc::from(frame.rgb),
        },
        depth_m: frame.depth_m,
        intrinsics: frame.intrinsics,
        camera_in_world: frame.camera_in_world,
    })
}

fn backend_status(e: BackendError) -> Status {
    match e {
        BackendError::Unavailable { .. } => Status::unavailable(e.to_string()),
        BackendError::UnknownPrompt { .. } | BackendError::InvalidInput { .. } => {
            Status::invalid_argument(e.to_string())
        }
    }
}

fn estimate_status(e: EstimateError) -> Status {
    Status::invalid_argument(e.to_string())
}

/// A detection on the wire; its mask only `with_mask`.
fn detection_out(
    camera: &str,
    bbox: (usize, usize, usize, usize),
    score: f64,
    reason: &str,
    position: Option<(f64, f64)>,
    mask: Option<&[u8]>,
) -> pb::Detection {
    pb::Detection {
        camera: camera.to_owned(),
        r#box: Some(pb::Box {
            x0: bbox.0 as u32,
            y0: bbox.1 as u32,
            x1: bbox.2 as u32,
            y1: bbox.3 as u32,
        }),
        score,
        rejected_because: reason.to_owned(),
        x: position.map(|p| p.0),
        y: position.map(|p| p.1),
        mask: mask.map(<[u8]>::to_vec).unwrap_or_default(),
    }
}

/// The accepted and the refused detections on the wire, with their masks
/// when `masks`.
fn detections_out(est: &Estimate, masks: bool) -> (Vec<pb::Detection>, Vec<pb::Detection>) {
    let accepted = est
        .accepted
        .iter()
        .map(|a| {
            let c = a.state.centroid;
            let mask = masks.then_some(a.mask.as_slice());
            detection_out(&a.camera, a.bbox, a.score, "", Some((c.x, c.y)), mask)
        })
        .collect();
    let rejected = est
        .rejected
        .iter()
        .map(|r| {
            let why = r.reason.as_str();
            let mask = masks.then_some(r.mask.as_slice());
            detection_out(&r.camera, r.bbox, r.score, why, r.position_m, mask)
        })
        .collect();
    (accepted, rejected)
}

fn terms_out(terms: &[Term]) -> Vec<pb::RewardTerm> {
    terms
        .iter()
        .map(|&(name, value)| pb::RewardTerm {
            name: name.to_owned(),
            value,
        })
        .collect()
}

/// Frames one request may carry (a run sends the fixed camera's and the
/// robot's five body cameras').
pub const MAX_FRAMES: usize = 16;

/// The reward server.
#[derive(Debug, Clone)]
pub struct RewardServer {
    config: Arc<RewardConfig>,
    backend: Arc<dyn Segmenter>,
}

impl RewardServer {
    /// A server for `config` segmenting with `backend`.
    pub fn new(config: RewardConfig, backend: Arc<dyn Segmenter>) -> Self {
        Self {
            config: Arc::new(config),
            backend,
        }
    }

    fn check_task(&self, task: &str) -> Result<(), Status> {
        let ours = task_name(self.config.task);
        if task != ours {
            return Err(Status::invalid_argument(format!(
                "task = {}: this server serves {ours:?}",
                protocol::quote(task)
            )));
        }
        Ok(())
    }

    fn decode_all(&self, frames: Vec<pb::RgbdImage>) -> Result<Vec<DecodedFrame>, Status> {
        if frames.is_empty() {
            return Err(Status::invalid_argument("frames: no frame given"));
        }
        if frames.len() > MAX_FRAMES {
            return Err(Status::invalid_argument(format!(
                "frames: {} frames, at most {MAX_FRAMES}",
                frames.len()
            )));
        }
        frames
            .into_iter()
            .enumerate()
            .map(|(i, f)| decode_frame(f, i, false))
            .collect()
    }

    /// Segments every frame and estimates the object's state; returns the
    /// estimate and the segment stage's milliseconds.
    async fn run_estimate(&self, frames: &[DecodedFrame]) -> Result<(Estimate, f64, f64), Status> {
        let t = Instant::now();
        let mut detections = Vec::with_capacity(frames.len());
        for f in frames {
            detections.push(
                self.backend
                    .segment(f.image.clone(), &self.config.prompt, self.config.threshold)
                    .await
                    .map_err(backend_status)?,
            );
        }
        let segment_ms = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        let views: Vec<RgbdFrame<'_>> = frames.iter().map(DecodedFrame::view).collect();
        let est = estimate_with(&self.config, &views, &detections).map_err(estimate_status)?;
        Ok((est, segment_ms, t.elapsed().as_secs_f64() * 1e3))
    }

    fn target(&self) -> Result<TargetRect, Status> {
        let t = self
            .config
            .target
            .ok_or_else(|| Status::failed_precondition("[reward] target is not configured"))?;
        Ok(TargetRect {
            rect_in_world: Isometry2::new(Vector2::new(t[0], t[1]), t[2]),
            half_extents_m: Vector2::new(t[3], t[4]),
        })
    }
}

fn state_in(s: &pb::ObjectState, field: &str) -> Result<(), Status> {
    use protocol::pose::{MAX_POSITION_M, MAX_YAW_RAD, check_component};
    for (name, v, limit) in [
        ("x", s.x, MAX_POSITION_M),
        ("y", s.y, MAX_POSITION_M),
        ("yaw", s.yaw, MAX_YAW_RAD),
        ("part_height_m", s.part_height_m, MAX_POSITION_M),
    ] {
        check_component(&format!("{field}.{name}"), v, limit)
            .map_err(|e| Status::invalid_argument(e.to_string()))?;
    }
    Ok(())
}

#[tonic::async_trait]
impl RewardService for RewardServer {
    async fn evaluate(
        &self,
        request: Request<pb::EvaluateRequest>,
    ) -> Result<Response<pb::EvaluateReply>, Status> {
        let start = Instant::now();
        let mut req = request.into_inner();
        self.check_task(&req.task)?;
        if let Some(p) = &req.previous {
            state_in(p, "previous")?;
        }
        if let Some(g) = &req.goal {
            state_in(g, "goal")?;
        }
        let goal = match (self.config.task, req.goal) {
            (RewardTask::Chair, None) => {
                return Err(Status::invalid_argument(
                    "goal: the chair task needs the goal pose",
                ));
            }
            (_, g) => g,
        };
        let frames = self.decode_all(std::mem::take(&mut req.frames))?;
        let decode_ms = start.elapsed().as_secs_f64() * 1e3;
        let (est, segment_ms, geometry_ms) = self.run_estimate(&frames).await?;
        let t = Instant::now();
        let (accepted, rejected) = detections_out(&est, req.masks);
        let mut reply = pb::EvaluateReply {
            accepted,
            rejected,
            ..Default::default()
        };
        if let Some(a) = &est.accepted {
            let mut s = a.state;
            // A chair whose backrest was not seen has an axis, not a
            // direction: of its two directions take the one nearer the
            // previous estimate's, so the yaw (and the reward) does not
            // flip by pi from one step to the next.
            if self.config.task == RewardTask::Chair && !s.directed {
                s.yaw_rad = direction_nearest(s.yaw_rad, req.previous.map(|p| p.yaw));
            }
            let state = pb::ObjectState {
                x: s.centroid.x,
                y: s.centroid.y,
                yaw: s.yaw_rad,
                part_height_m: s.height_m,
            };
            let (reward, success) = match self.config.task {
                RewardTask::Chair => {
                    let g = goal.unwrap_or_default();
                    let x = (s.centroid - Point2::new(g.x, g.y)).norm();
                    let w = yaw_error(s.yaw_rad, g.yaw, 1);
                    let terms = chair_terms(x, w);
                    let r = sum_of(&terms);
                    reply.terms = terms_out(&terms);
                    (r, r > 1.0)
                }
                RewardTask::Dustpan => {
                    let threshold = self.config.handle_height_threshold_m;
                    let terms = dustpan_terms(req.last_step, Some(s.height_m), threshold);
                    reply.terms = terms_out(&terms);
                    (sum_of(&terms), req.last_step && s.height_m >= threshold)
                }
                RewardTask::Sweep => {
                    let target = self.target()?;
                    let d = target.distance(&s.centroid);
                    let d_prev = req
                        .previous
                        .map(|p| target.distance(&Point2::new(p.x, p.y)))
                        .unwrap_or(d);
                    reply.distance_m = Some(d);
                    let terms = sweep_terms(d_prev, d);
                    reply.terms = terms_out(&terms);
                    (sum_of(&terms), d == 0.0)
                }
            };
            reply.state = Some(state);
            reply.reward = Some(reward);
            reply.success = success;
        }
        let reward_ms = t.elapsed().as_secs_f64() * 1e3;
        reply.latency = [
            ("decode", decode_ms),
            ("segment", segment_ms),
            ("geometry", geometry_ms),
            ("reward", reward_ms),
            ("total", start.elapsed().as_secs_f64() * 1e3),
        ]
        .into_iter()
        .map(|(stage, ms)| pb::StageLatency {
            stage: stage.to_owned(),
            ms,
        })
        .collect();
        Ok(Response::new(reply))
    }

    async fn segment(
        &self,
        request: Request<pb::SegmentRequest>,
    ) -> Result<Response<pb::SegmentReply>, Status> {
        let req = request.into_inner();
        if req.prompt.trim().is_empty() {
            return Err(Status::invalid_argument("prompt: empty"));
        }
        let frame = req
            .frame
            .ok_or_else(|| Status::invalid_argument("frame: missing"))?;
        let frame = decode_frame(frame, 0, true)?;
        let detections = self
            .backend
            .segment(frame.image, &req.prompt, self.config.threshold)
            .await
            .map_err(backend_status)?;
        Ok(Response::new(pb::SegmentReply {
            detections: detections
                .into_iter()
                .map(|d| pb::Mask {
                    r#box: Some(pb::Box {
                        x0: d.bbox.0 as u32,
                        y0: d.bbox.1 as u32,
                        x1: d.bbox.2 as u32,
                        y1: d.bbox.3 as u32,
                    }),
                    score: d.score,
                    mask: d.mask.iter().map(|m| u8::from(*m)).collect(),
                })
                .collect(),
            backend: self.backend.name(),
        }))
    }

    async fn goal_from_image(
        &self,
        request: Request<pb::GoalRequest>,
    ) -> Result<Response<pb::GoalReply>, Status> {
        let mut req = request.into_inner();
        self.check_task(&req.task)?;
        let frames = self.decode_all(std::mem::take(&mut req.frames))?;
        let (est, _, _) = self.run_estimate(&frames).await?;
        let (accepted, rejected) = detections_out(&est, false);
        let Some(a) = est.accepted else {
            return Err(Status::not_found(format!(
                "no {:?} detection accepted in the goal image ({} refused: {})",
                self.config.prompt,
                rejected.len(),
                rejected
                    .iter()
                    .map(|r| r.rejected_because.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            )));
        };
        Ok(Response::new(pb::GoalReply {
            goal: Some(pb::ObjectState {
                x: a.state.centroid.x,
                y: a.state.centroid.y,
                yaw: a.state.yaw_rad,
                part_height_m: a.state.height_m,
            }),
            accepted,
            rejected,
        }))
    }
}

pub use protocol::auth::TokenCheck;
