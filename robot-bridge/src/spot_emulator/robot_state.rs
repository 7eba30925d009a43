//! `RobotStateService`: the motors' power, the e-stop's state, a battery
//! that never runs down, the claw, and the frame tree (the body in the
//! `vision` and `odom` frames, which start where the body stood when the
//! emulator started, and the hand in the body's), with the acquisition
//! time on the robot's clock.

use std::sync::Arc;

use spot_api::bosdyn::api;
use tonic::{Request, Response, Status};

use super::Robot;

/// The service.
#[derive(Debug)]
pub struct RobotState(pub Arc<Robot>);

// prost keeps the first of a proto enum's aliased names: `StateOn` and
// `StateOff` (deprecated) are MOTOR_POWER_STATE_ON and _OFF.
#[allow(deprecated)]
#[tonic::async_trait]
impl api::robot_state_service_server::RobotStateService for RobotState {
    async fn get_robot_state(
        &self,
        request: Request<api::RobotStateRequest>,
    ) -> Result<Response<api::RobotStateResponse>, Status> {
        let received = self.0.now_ns();
        let r = request.into_inner();
        let mut body = self.0.body();
        body.judge();
        let now = Some(spot_api::time::from_nanos(received));
        use api::e_stop_state::{State, Type};
        use api::power_state::MotorPowerState;
        let reason = body.estop_reason();
        let state = api::RobotState {
            power_state: Some(api::PowerState {
                timestamp: now,
                motor_power_state: if body.motors_on {
                    MotorPowerState::StateOn
                } else {
                    MotorPowerState::StateOff
                } as i32,
                motor_power_error_message: body.cut_because.clone(),
                ..Default::default()
            }),
            estop_states: vec![api::EStopState {
                timestamp: now,
                name: "software_estop".to_owned(),
                r#type: Type::Software as i32,
                state: if reason.is_some() {
                    State::Estopped
                } else {
                    State::NotEstopped
                } as i32,
                state_description: reason.unwrap_or_default(),
            }],
            kinematic_state: Some(kinematics(&self.0, now)),
            manipulator_state: Some(manipulator(&self.0)),
            // The emulated battery never runs down.
            battery_states: vec![api::BatteryState {
                timestamp: now,
                identifier: "emulated".to_owned(),
                charge_percentage: Some(100.0),
                ..Default::default()
            }],
            ..Default::default()
        };
        drop(body);
        Ok(Response::new(api::RobotStateResponse {
            header: Some(self.0.header(r.header, received)),
            robot_state: Some(state),
        }))
    }

    async fn get_robot_metrics(
        &self,
        _: Request<api::RobotMetricsRequest>,
    ) -> Result<Response<api::RobotMetricsResponse>, Status> {
        Err(Status::unimplemented("the emulator keeps no metrics"))
    }

    async fn get_robot_hardware_configuration(
        &self,
        _: Request<api::RobotHardwareConfigurationRequest>,
    ) -> Result<Response<api::RobotHardwareConfigurationResponse>, Status> {
        Err(Status::unimplemented(
            "the emulator has no hardware configuration",
        ))
    }

    async fn get_robot_link_model(
        &self,
        _: Request<api::RobotLinkModelRequest>,
    ) -> Result<Response<api::RobotLinkModelResponse>, Status> {
        Err(Status::unimplemented("the emulator has no link models"))
    }
}

/// The frame tree a Spot reports: `vision` at the root (where the body
/// stood at start, on the floor), `odom` on it, `body` under it
/// ([`super::BODY_HEIGHT_M`] up when standing) and `hand` under the body.
pub(super) fn kinematics(
    robot: &Robot,
    at: Option<spot_api::prost_types::Timestamp>,
) -> api::KinematicState {
    use spot_api::frames::{from_planar, se3};
    let body = robot.body_in_vision();
    let hand = robot.place.sim.world().observe(robot.place.index).hand;
    let body_hand = from_planar([hand.x, hand.y, hand.yaw], hand.z - super::BODY_HEIGHT_M);
    let edge =
        |parent: &str, pose: &nalgebra::Isometry3<f64>| api::frame_tree_snapshot::ParentEdge {
            parent_frame_name: parent.to_owned(),
            parent_tform_child: Some(se3(pose)),
        };
    let identity = nalgebra::Isometry3::identity();
    let edges = [
        ("vision".to_owned(), edge("", &identity)),
        ("odom".to_owned(), edge("vision", &identity)),
        // The ground plane estimate: the floor, at the vision frame's z = 0.
        ("gpe".to_owned(), edge("vision", &identity)),
        ("body".to_owned(), edge("vision", &body)),
        ("hand".to_owned(), edge("body", &body_hand)),
    ];
    api::KinematicState {
        acquisition_timestamp: at,
        transforms_snapshot: Some(api::FrameTreeSnapshot {
            child_to_parent_edge_map: edges.into_iter().collect(),
        }),
        ..Default::default()
    }
}

/// The claw: how open and whether it holds something.
fn manipulator(robot: &Robot) -> api::ManipulatorState {
    let seen = robot.place.sim.world().observe(robot.place.index);
    api::ManipulatorState {
        gripper_open_percentage: if seen.gripper_open { 100.0 } else { 0.0 },
        is_gripper_holding_item: seen.holding.is_some(),
        ..Default::default()
    }
}
