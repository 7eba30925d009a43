//! `ManipulationApiService`: `PickObjectInImage` and `PickObject` as the
//! robot's grasp planner does them. The pixel of the named image sensor
//! (one of the body cameras' sources) is looked up in that camera's view
//! now, a point is taken from its frame (`vision`, `odom`); what is
//! there is grasped by the playpen's hand if the arm reaches it. The
//! command runs at once; its feedback tells `MANIP_STATE_GRASP_SUCCEEDED`
//! or `_FAILED`. Under the fault knob `refuse_grasps` every grasp fails.
//! A grasp needs the lease in force and the motors on.

use std::sync::{Arc, PoisonError};

use spot_api::bosdyn::api;
use tonic::{Request, Response, Status};

use super::Robot;
use super::image::IMAGE_PX;
use crate::world::GraspOutcome;

/// The service.
#[derive(Debug)]
pub struct Manipulation(pub Arc<Robot>);

impl Manipulation {
    /// Grasps at a point of the robot's frame tree; the outcome and why.
    fn pick_at(&self, pick: &api::PickObject) -> (api::ManipulationFeedbackState, String) {
        use api::ManipulationFeedbackState as S;
        if self.0.behaviour.refuse_grasps {
            return (S::ManipStateGraspFailed, "refused (fault knob)".to_owned());
        }
        if !matches!(pick.frame_name.as_str(), "vision" | "odom") {
            return (
                S::ManipStateGraspFailedToRaycastIntoMap,
                format!(
                    "frame_name {:?}: the emulator takes vision or odom",
                    pick.frame_name
                ),
            );
        }
        let p = pick.object_rt_frame.unwrap_or_default();
        let at = self.0.playpen_tform_vision * nalgebra::Point3::new(p.x, p.y, p.z);
        tracing::info!(
            "{}: grasp at a point of {}: ({:.2}, {:.2}, {:.2}) in the playpen",
            self.0.place.name,
            pick.frame_name,
            at.x,
            at.y,
            at.z
        );
        self.grasp(crate::world::GraspHint::Point([at.x, at.y, at.z]))
    }

    fn grasp(&self, hint: crate::world::GraspHint) -> (api::ManipulationFeedbackState, String) {
        use api::ManipulationFeedbackState as S;
        let place = &self.0.place;
        match place.sim.world().grasp(place.index, hint) {
            Ok(GraspOutcome::Grasped(_)) => (S::ManipStateGraspSucceeded, String::new()),
            Ok(GraspOutcome::Failed(why)) => (S::ManipStateGraspFailed, why),
            Err(e) => (S::ManipStateGraspFailed, e.to_string()),
        }
    }

    /// Grasps what `pick` shows; the outcome and why.
    fn pick(&self, pick: &api::PickObjectInImage) -> (api::ManipulationFeedbackState, String) {
        use api::ManipulationFeedbackState as S;
        if self.0.behaviour.refuse_grasps {
            return (S::ManipStateGraspFailed, "refused (fault knob)".to_owned());
        }
        let source = pick
            .frame_name_image_sensor
            .strip_suffix("_sensor")
            .unwrap_or(&pick.frame_name_image_sensor);
        let Some((mount, _)) = super::image::source(source) else {
            return (
                S::ManipStateGraspFailedToRaycastIntoMap,
                format!("unknown image sensor {:?}", pick.frame_name_image_sensor),
            );
        };
        let xy = pick.pixel_xy.unwrap_or_default();
        tracing::info!(
            "{}: grasp by pixel ({:.1}, {:.1}) of {}",
            self.0.place.name,
            xy.x,
            xy.y,
            pick.frame_name_image_sensor
        );
        if !(xy.x >= 0.0 && xy.y >= 0.0 && xy.x < f64::from(IMAGE_PX) && xy.y < f64::from(IMAGE_PX))
        {
            return (
                S::ManipStateGraspFailedToRaycastIntoMap,
                format!(
                    "pixel ({}, {}) lies outside the {IMAGE_PX}-pixel image",
                    xy.x, xy.y
                ),
            );
        }
        let place = &self.0.place;
        let frame = {
            let world = place.sim.world();
            let camera = crate::render::Camera::body(
                mount,
                mount.name(),
                IMAGE_PX,
                world.robot_pose(place.index),
            );
            crate::server::RenderJob::new(&world, vec![camera], &[])
        }
        .run()
        .remove(0);
        let Some(hint) = crate::server::resolve_pixel(&frame, xy.x as u32, xy.y as u32) else {
            return (
                S::ManipStateGraspFailedToRaycastIntoMap,
                format!("pixel ({}, {}) sees nothing", xy.x, xy.y),
            );
        };
        self.grasp(hint)
    }
}

#[tonic::async_trait]
impl api::manipulation_api_service_server::ManipulationApiService for Manipulation {
    async fn manipulation_api(
        &self,
        request: Request<api::ManipulationApiRequest>,
    ) -> Result<Response<api::ManipulationApiResponse>, Status> {
        let received = self.0.now_ns();
        let r = request.into_inner();
        let (lease, motors_on) = self.0.lease_and_motors(r.lease.as_ref());
        let mut header = self.0.header(r.header, received);
        let refuse = |header: &mut api::ResponseHeader, why: &str| {
            header.error = Some(api::CommonError {
                code: api::common_error::Code::InvalidRequest as i32,
                message: why.to_owned(),
                data: None,
            });
        };
        let mut id = 0;
        if lease.status != api::lease_use_result::Status::Ok as i32 {
            // The lease result says why.
        } else if !motors_on {
            refuse(&mut header, "the motors are off");
        } else {
            use api::manipulation_api_request::ManipulationCmd;
            let outcome = match &r.manipulation_cmd {
                Some(ManipulationCmd::PickObjectInImage(pick)) => Some(self.pick(pick)),
                Some(ManipulationCmd::PickObject(pick)) => Some(self.pick_at(pick)),
                _ => None,
            };
            match outcome {
                Some((state, why)) => {
                    if !why.is_empty() {
                        tracing::info!("{}: grasp: {why}", self.0.place.name);
                    }
                    let mut grasps = self.0.grasps.lock().unwrap_or_else(PoisonError::into_inner);
                    id = i32::try_from(grasps.len() + 1).unwrap_or(i32::MAX);
                    grasps.insert(id, state);
                }
                None => refuse(
                    &mut header,
                    "the emulator's grasp planner takes pick_object_in_image and pick_object",
                ),
            }
        }
        Ok(Response::new(api::ManipulationApiResponse {
            header: Some(header),
            manipulation_cmd_id: id,
            lease_use_result: Some(lease),
        }))
    }

    async fn manipulation_api_feedback(
        &self,
        request: Request<api::ManipulationApiFeedbackRequest>,
    ) -> Result<Response<api::ManipulationApiFeedbackResponse>, Status> {
        let received = self.0.now_ns();
        let r = request.into_inner();
        let state = self
            .0
            .grasps
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .get(&r.manipulation_cmd_id)
            .copied();
        let mut header = self.0.header(r.header, received);
        if state.is_none() {
            header.error = Some(api::CommonError {
                code: api::common_error::Code::InvalidRequest as i32,
                message: format!("no manipulation command {}", r.manipulation_cmd_id),
                data: None,
            });
        }
        Ok(Response::new(api::ManipulationApiFeedbackResponse {
            header: Some(header),
            manipulation_cmd_id: r.manipulation_cmd_id,
            current_state: state.unwrap_or(api::ManipulationFeedbackState::ManipStateUnknown)
                as i32,
            transforms_snapshot_manipulation_data: None,
        }))
    }
}
