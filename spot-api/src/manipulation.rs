//! Grasps by Spot's own grasp planner (`ManipulationApiService`): the
//! object under one pixel of a camera frame, with the camera's transforms
//! snapshot and its pinhole model as the frame was taken, or the object
//! at a point of the robot's frame tree; then the
//! command's feedback until the grasp succeeded, failed or ran out of
//! time.

use std::time::{Duration, Instant};

use crate::bosdyn::api;
use crate::client::{Spot, SpotError, check_header, rpc, services, status_name};

const SERVICE: &str = "ManipulationApiService";

/// What to grasp.
#[derive(Debug, Clone)]
pub enum Target {
    /// The object under a pixel of a camera frame (`PickObjectInImage`).
    Pixel(PixelTarget),
    /// The object at a point of a frame of the robot's tree
    /// (`PickObject`): where no camera frame shows it.
    Point {
        /// The frame (`vision`, `odom`).
        frame: String,
        /// x, y, z in it, metres.
        xyz: [f64; 3],
    },
}

/// A pixel of a frame and what the robot needs to find it in the world.
#[derive(Debug, Clone)]
pub struct PixelTarget {
    /// Column and row, pixels.
    pub pixel: [f64; 2],
    /// The frame's sensor frame name.
    pub sensor_frame: String,
    /// The frame's transforms snapshot.
    pub snapshot: api::FrameTreeSnapshot,
    /// fx, fy, cx, cy.
    pub intrinsics: [f64; 4],
}

fn client(
    spot: &Spot,
) -> Result<
    api::manipulation_api_service_client::ManipulationApiServiceClient<crate::client::Authed>,
    SpotError,
> {
    Ok(
        api::manipulation_api_service_client::ManipulationApiServiceClient::new(
            spot.service(SERVICE, services::MANIPULATION)?,
        ),
    )
}

/// Starts a grasp of `target`; the command's id.
pub async fn pick(spot: &Spot, lease: &api::Lease, target: &Target) -> Result<i32, SpotError> {
    use api::image_source::PinholeModel;
    use api::image_source::pinhole_model::CameraIntrinsics;
    use api::manipulation_api_request::ManipulationCmd;
    let command = match target {
        Target::Pixel(target) => {
            let [fx, fy, cx, cy] = target.intrinsics;
            ManipulationCmd::PickObjectInImage(api::PickObjectInImage {
                pixel_xy: Some(api::Vec2 {
                    x: target.pixel[0],
                    y: target.pixel[1],
                }),
                transforms_snapshot_for_camera: Some(target.snapshot.clone()),
                frame_name_image_sensor: target.sensor_frame.clone(),
                camera_model: Some(PinholeModel {
                    intrinsics: Some(CameraIntrinsics {
                        focal_length: Some(api::Vec2 { x: fx, y: fy }),
                        principal_point: Some(api::Vec2 { x: cx, y: cy }),
                        skew: Some(api::Vec2::default()),
                    }),
                }),
                grasp_params: None,
                // Gaze at the target but never walk: the bridge's railing
                // clipping does not see a walk the grasp planner makes.
                walk_gaze_mode: api::WalkGazeMode::PickAutoGaze as i32,
            })
        }
        Target::Point { frame, xyz } => ManipulationCmd::PickObject(api::PickObject {
            frame_name: frame.clone(),
            object_rt_frame: Some(api::Vec3 {
                x: xyz[0],
                y: xyz[1],
                z: xyz[2],
            }),
            grasp_params: None,
        }),
    };
    let r = client(spot)?
        .manipulation_api(api::ManipulationApiRequest {
            header: Some(spot.header()),
            lease: Some(lease.clone()),
            manipulation_cmd: Some(command),
        })
        .await
        .map_err(rpc(SERVICE))?
        .into_inner();
    check_header(SERVICE, r.header.as_ref())?;
    crate::lease::lease_use(r.lease_use_result.as_ref())?;
    Ok(r.manipulation_cmd_id)
}

/// Where the command `id` stands.
pub async fn feedback(spot: &Spot, id: i32) -> Result<api::ManipulationFeedbackState, SpotError> {
    let r = client(spot)?
        .manipulation_api_feedback(api::ManipulationApiFeedbackRequest {
            header: Some(spot.header()),
            manipulation_cmd_id: id,
        })
        .await
        .map_err(rpc(SERVICE))?
        .into_inner();
    check_header(SERVICE, r.header.as_ref())?;
    api::ManipulationFeedbackState::try_from(r.current_state).map_err(|_| SpotError::Refused {
        service: SERVICE,
        status: format!("an unknown feedback state {}", r.current_state),
    })
}

/// Grasps `target` and waits for the outcome (`within` at most):
/// `Ok(Ok(()))` held, `Ok(Err(why))` the robot could not grasp it (its
/// state named), `Err` a failed call.
pub async fn grasp(
    spot: &Spot,
    lease: &api::Lease,
    target: &Target,
    within: Duration,
) -> Result<Result<(), String>, SpotError> {
    use api::ManipulationFeedbackState as S;
    let id = pick(spot, lease, target).await?;
    let started = Instant::now();
    loop {
        let state = feedback(spot, id).await?;
        match state {
            S::ManipStateGraspSucceeded => return Ok(Ok(())),
            S::ManipStateGraspFailed
            | S::ManipStateGraspPlanningNoSolution
            | S::ManipStateGraspFailedToRaycastIntoMap => {
                return Ok(Err(status_name(state as i32, S::as_str_name)));
            }
            _ if started.elapsed() > within => {
                // Not left running on the robot.
                crate::command::stop(spot, lease).await?;
                return Ok(Err(format!(
                    "no outcome within {:.1} s (last {})",
                    within.as_secs_f64(),
                    state.as_str_name()
                )));
            }
            _ => tokio::time::sleep(Duration::from_millis(50)).await,
        }
    }
}
