//! `GraphNavService`, the part a bridge needs: `SetLocalization` from the
//! nearest fiducial in view and `GetLocalizationState`. The robot's map
//! is the playpen's, recorded with five fiducials on the railings; its
//! `seed` frame lies where [`super::Behaviour::playpen_in_map`] says
//! relative to the playpen's frame (a map's seed is wherever its
//! recording began). A fiducial is in view within [`FIDUCIAL_RANGE_M`] of
//! the body; with none, `STATUS_NO_MATCHING_FIDUCIAL`. Every other
//! GraphNav call is `UNIMPLEMENTED`.

use std::sync::{Arc, PoisonError};

use nalgebra::Isometry3;
use spot_api::bosdyn::api::graph_nav as gn;
use spot_api::frames::{from_planar, se3};
use taskfile::bridge::{PEN_X_M, PEN_Y_M};
use tonic::{Request, Response, Status};

use super::{BODY_HEIGHT_M, Robot};

/// How far a fiducial can be seen, metres.
pub const FIDUCIAL_RANGE_M: f64 = 4.0;

/// The fiducials: id and where they hang in the playpen (x, y), one on
/// each railing's middle and one in the origin's corner.
pub const FIDUCIALS: [(u32, [f64; 2]); 5] = [
    (1, [0.0, PEN_Y_M / 2.0]),
    (2, [PEN_X_M / 2.0, 0.0]),
    (3, [PEN_X_M, PEN_Y_M / 2.0]),
    (4, [PEN_X_M / 2.0, PEN_Y_M]),
    (5, [0.0, 0.0]),
];

/// The service.
#[derive(Debug)]
pub struct GraphNav(pub Arc<Robot>);

impl GraphNav {
    /// The map's seed frame in the playpen.
    fn playpen_tform_seed(&self) -> Isometry3<f64> {
        from_planar(self.0.behaviour.playpen_in_map, 0.0).inverse()
    }

    /// The nearest fiducial in view of the body now.
    fn nearest_fiducial(&self) -> Option<(u32, f64)> {
        let body = self.0.place.sim.world().robot_pose(self.0.place.index);
        FIDUCIALS
            .iter()
            .map(|(id, [x, y])| (*id, (x - body.x).hypot(y - body.y)))
            .filter(|(_, d)| *d <= FIDUCIAL_RANGE_M)
            .min_by(|a, b| a.1.total_cmp(&b.1))
    }

    /// Where the body is on the map now, if localised.
    fn localization(&self, at: Option<spot_api::prost_types::Timestamp>) -> gn::Localization {
        let Some(id) = *self
            .0
            .localized_at
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
        else {
            return gn::Localization::default();
        };
        let pose = self.0.place.sim.world().robot_pose(self.0.place.index);
        let playpen_body = from_planar([pose.x, pose.y, pose.yaw], BODY_HEIGHT_M);
        let seed_body = self.playpen_tform_seed().inverse() * playpen_body;
        let (_, [fx, fy]) = FIDUCIALS[FIDUCIALS
            .iter()
            .position(|(f, _)| *f == id)
            .unwrap_or_default()];
        let waypoint = from_planar([fx, fy, 0.0], 0.0);
        gn::Localization {
            waypoint_id: format!("waypoint-at-fiducial-{id}"),
            waypoint_tform_body: Some(se3(&(waypoint.inverse() * playpen_body))),
            seed_tform_body: Some(se3(&seed_body)),
            timestamp: at,
        }
    }
}

#[tonic::async_trait]
impl gn::graph_nav_service_server::GraphNavService for GraphNav {
    async fn set_localization(
        &self,
        request: Request<gn::SetLocalizationRequest>,
    ) -> Result<Response<gn::SetLocalizationResponse>, Status> {
        use gn::set_localization_request::FiducialInit;
        use gn::set_localization_response::Status as S;
        let received = self.0.now_ns();
        let r = request.into_inner();
        let status = match FiducialInit::try_from(r.fiducial_init) {
            Ok(FiducialInit::Nearest | FiducialInit::NearestAtTarget) => {
                match self.nearest_fiducial() {
                    Some((id, _)) => {
                        *self
                            .0
                            .localized_at
                            .lock()
                            .unwrap_or_else(PoisonError::into_inner) = Some(id);
                        S::Ok
                    }
                    None => S::NoMatchingFiducial,
                }
            }
            Ok(FiducialInit::Specific) => {
                let seen = self.nearest_fiducial().is_some_and(|_| {
                    let body = self.0.place.sim.world().robot_pose(self.0.place.index);
                    FIDUCIALS.iter().any(|(id, [x, y])| {
                        *id as i32 == r.use_fiducial_id
                            && (x - body.x).hypot(y - body.y) <= FIDUCIAL_RANGE_M
                    })
                });
                if seen {
                    *self
                        .0
                        .localized_at
                        .lock()
                        .unwrap_or_else(PoisonError::into_inner) =
                        u32::try_from(r.use_fiducial_id).ok();
                    S::Ok
                } else {
                    S::NoMatchingFiducial
                }
            }
            // Localising without a fiducial needs an initial guess the
            // emulator does not check: refused as a robot refuses a
            // guess it cannot match.
            _ => S::Failed,
        };
        let now = Some(spot_api::time::from_nanos(self.0.now_ns()));
        #[allow(deprecated)]
        let reply = gn::SetLocalizationResponse {
            header: Some(self.0.header(r.header, received)),
            status: status as i32,
            localization: (status == S::Ok).then(|| self.localization(now)),
            ..Default::default()
        };
        Ok(Response::new(reply))
    }

    async fn get_localization_state(
        &self,
        request: Request<gn::GetLocalizationStateRequest>,
    ) -> Result<Response<gn::GetLocalizationStateResponse>, Status> {
        let received = self.0.now_ns();
        let r = request.into_inner();
        let now = Some(spot_api::time::from_nanos(received));
        Ok(Response::new(gn::GetLocalizationStateResponse {
            header: Some(self.0.header(r.header, received)),
            localization: Some(self.localization(now)),
            robot_kinematics: Some(super::robot_state::kinematics(&self.0, now)),
            ..Default::default()
        }))
    }
}
