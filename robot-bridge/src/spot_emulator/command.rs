//! `RobotCommandService`: synchronized commands of the base (velocity
//! held until an end time on the robot's clock in the `body` frame, a
//! trajectory to poses in `vision`/`odom` walked by the playpen's own
//! controller, stand), the arm (the hand's Cartesian target in the body
//! frame) and the claw; stop; a safe power-off (the body stops and its
//! motors are cut). A command needs the lease in force and the motors
//! on; an end time already past is `STATUS_EXPIRED`, one more than
//! [`MAX_AHEAD_S`] ahead `STATUS_TOO_DISTANT`, each with the times in the
//! message; a target the playpen refuses is `STATUS_INVALID_REQUEST`
//! naming the field. Other commands are `STATUS_UNSUPPORTED`.

use std::sync::Arc;

use spot_api::bosdyn::api;
use tonic::{Request, Response, Status};

use super::Robot;

/// How far ahead an end time may lie, seconds.
pub const MAX_AHEAD_S: f64 = 10.0;

/// The service.
#[derive(Debug)]
pub struct Command(pub Arc<Robot>);

/// What a command came to: its status and the robot's words.
type Decision = (api::robot_command_response::Status, String);

/// Seconds from `received_ns` to `end`, refused when already past or
/// more than [`MAX_AHEAD_S`] ahead.
fn ahead(
    end: Option<&spot_api::prost_types::Timestamp>,
    received_ns: i128,
) -> Result<f64, Decision> {
    use api::robot_command_response::Status as S;
    let Some(end) = end else {
        return Err((S::InvalidRequest, "end_time is missing".to_owned()));
    };
    let ahead_s = (spot_api::time::nanos(end) - received_ns) as f64 / 1e9;
    if ahead_s <= 0.0 {
        return Err((
            S::Expired,
            format!(
                "the end time is {:.3} s before the robot's current time",
                -ahead_s
            ),
        ));
    }
    if ahead_s > MAX_AHEAD_S {
        return Err((
            S::TooDistant,
            format!("the end time is {ahead_s:.3} s ahead (at most {MAX_AHEAD_S} s)"),
        ));
    }
    Ok(ahead_s)
}

fn world_error(e: impl std::fmt::Display) -> Decision {
    (
        api::robot_command_response::Status::InvalidRequest,
        e.to_string(),
    )
}

/// The base's part of a synchronized command.
fn mobility(
    robot: &Robot,
    m: &api::mobility_command::Request,
    received_ns: i128,
) -> Result<(), Decision> {
    use api::mobility_command::request::Command as Mobility;
    use api::robot_command_response::Status as S;
    let place = &robot.place;
    match &m.command {
        // The emulated body stands whenever its motors are on.
        Some(Mobility::StandRequest(_)) => Ok(()),
        Some(Mobility::Se2VelocityRequest(v)) => {
            if v.se2_frame_name != "body" {
                return Err((
                    S::UnknownFrame,
                    format!(
                        "se2_frame_name {:?}: the emulator takes \"body\"",
                        v.se2_frame_name
                    ),
                ));
            }
            let ahead_s = ahead(v.end_time.as_ref(), received_ns)?;
            let vel = v.velocity.unwrap_or_default();
            let linear = vel.linear.unwrap_or_default();
            let mut world = place.sim.world();
            let until = world.time_s() + ahead_s;
            world
                .hold_velocity(place.index, [linear.x, linear.y, vel.angular], until)
                .map_err(world_error)
        }
        Some(Mobility::Se2TrajectoryRequest(t)) => {
            if !matches!(t.se2_frame_name.as_str(), "vision" | "odom") {
                return Err((
                    S::UnknownFrame,
                    format!(
                        "se2_frame_name {:?}: the emulator takes \"vision\" or \"odom\"",
                        t.se2_frame_name
                    ),
                ));
            }
            let ahead_s = ahead(t.end_time.as_ref(), received_ns)?;
            let points = t
                .trajectory
                .as_ref()
                .map(|t| t.points.as_slice())
                .unwrap_or_default();
            if points.is_empty() {
                return Err((S::InvalidRequest, "the trajectory has no points".to_owned()));
            }
            // The robot's own controller walks through the points.
            let waypoints: Vec<_> = points
                .iter()
                .map(|p| {
                    let pose = p.pose.unwrap_or_default();
                    let xy = pose.position.unwrap_or_default();
                    robot.vision_to_playpen([xy.x, xy.y, pose.angle])
                })
                .collect();
            place
                .sim
                .world()
                .navigate(place.index, &waypoints, ahead_s)
                .map_err(world_error)
        }
        _ => Err((
            S::Unsupported,
            "the emulator's base obeys SE2 velocity, SE2 trajectories and stand".to_owned(),
        )),
    }
}

/// The arm's part: a Cartesian target of the hand in the body frame.
fn arm(robot: &Robot, a: &api::arm_command::Request) -> Result<(), Decision> {
    use api::arm_command::request::Command as Arm;
    use api::robot_command_response::Status as S;
    let Some(Arm::ArmCartesianCommand(c)) = &a.command else {
        return Err((
            S::Unsupported,
            "the emulator's arm obeys Cartesian commands only".to_owned(),
        ));
    };
    if c.root_frame_name != "body" {
        return Err((
            S::UnknownFrame,
            format!(
                "root_frame_name {:?}: the emulator takes \"body\"",
                c.root_frame_name
            ),
        ));
    }
    let Some(last) = c
        .pose_trajectory_in_task
        .as_ref()
        .and_then(|t| t.points.last())
        .and_then(|p| p.pose.as_ref())
    else {
        return Err((
            S::InvalidRequest,
            "pose_trajectory_in_task has no pose".to_owned(),
        ));
    };
    let pose = spot_api::frames::iso(last);
    let [x, y, yaw] = spot_api::frames::planar(&pose);
    let hand = crate::world::HandPose {
        x,
        y,
        z: pose.translation.vector.z + super::BODY_HEIGHT_M,
        yaw,
    };
    let place = &robot.place;
    place
        .sim
        .world()
        .set_hand_target(place.index, hand)
        .map_err(world_error)
}

/// The claw's part: open beyond a third of its range, else closed.
fn gripper(robot: &Robot, g: &api::gripper_command::Request) -> Result<(), Decision> {
    use api::gripper_command::request::Command as Gripper;
    let Some(target) = g
        .command
        .as_ref()
        .and_then(|Gripper::ClawGripperCommand(c)| c.trajectory.as_ref())
        .and_then(|t| t.points.last())
    else {
        return Err((
            api::robot_command_response::Status::InvalidRequest,
            "the claw's trajectory has no points".to_owned(),
        ));
    };
    let open = target.point < spot_api::command::GRIPPER_OPEN_RAD / 3.0;
    let place = &robot.place;
    if let Some(event) = place.sim.world().set_gripper(place.index, open) {
        tracing::info!("{}: {event}", place.name);
    }
    Ok(())
}

fn decide(robot: &Robot, command: Option<&api::RobotCommand>, received_ns: i128) -> Decision {
    use api::full_body_command::request::Command as FullBody;
    use api::robot_command::Command as Kind;
    use api::robot_command_response::Status as S;
    let place = &robot.place;
    match command.and_then(|c| c.command.as_ref()) {
        Some(Kind::FullBodyCommand(f))
            if matches!(f.command, Some(FullBody::SafePowerOffRequest(_))) =>
        {
            // Sits (the emulated body has nothing to sit) and cuts power.
            {
                let mut world = place.sim.world();
                let now = world.time_s();
                let _ = world.hold_velocity(place.index, [0.0; 3], now);
            }
            robot.body().motors_on = false;
            tracing::info!("{}: safe power-off: sat down, motors cut", place.name);
            (S::Ok, String::new())
        }
        Some(Kind::FullBodyCommand(f)) if matches!(f.command, Some(FullBody::StopRequest(_))) => {
            place.sim.world().stop(place.index);
            (S::Ok, String::new())
        }
        Some(Kind::SynchronizedCommand(sync)) => {
            let parts = || -> Result<(), Decision> {
                if let Some(m) = &sync.mobility_command {
                    mobility(robot, m, received_ns)?;
                }
                if let Some(a) = &sync.arm_command {
                    arm(robot, a)?;
                }
                if let Some(g) = &sync.gripper_command {
                    gripper(robot, g)?;
                }
                Ok(())
            };
            match parts() {
                Ok(()) => (S::Ok, String::new()),
                Err(refused) => refused,
            }
        }
        _ => (
            S::Unsupported,
            "the emulator obeys synchronized commands (base, arm, claw), stop and safe power-off"
                .to_owned(),
        ),
    }
}

#[tonic::async_trait]
impl api::robot_command_service_server::RobotCommandService for Command {
    async fn robot_command(
        &self,
        request: Request<api::RobotCommandRequest>,
    ) -> Result<Response<api::RobotCommandResponse>, Status> {
        let received = self.0.now_ns();
        let r = request.into_inner();
        use api::robot_command_response::Status as S;
        let (lease, motors_on) = self.0.lease_and_motors(r.lease.as_ref());
        let (status, message) = if lease.status != api::lease_use_result::Status::Ok as i32 {
            (S::Unknown, "the lease is not the one in force".to_owned())
        } else if !motors_on {
            (S::NotPoweredOn, "the motors are off".to_owned())
        } else {
            decide(&self.0, r.command.as_ref(), received)
        };
        let id = if status == S::Ok {
            self.0.next_command_id()
        } else {
            0
        };
        Ok(Response::new(api::RobotCommandResponse {
            header: Some(self.0.header(r.header, received)),
            lease_use_result: Some(lease),
            status: status as i32,
            message,
            robot_command_id: id,
        }))
    }

    async fn robot_command_feedback(
        &self,
        _: Request<api::RobotCommandFeedbackRequest>,
    ) -> Result<Response<api::RobotCommandFeedbackResponse>, Status> {
        Err(Status::unimplemented(
            "the emulator gives no command feedback yet",
        ))
    }

    async fn clear_behavior_fault(
        &self,
        _: Request<api::ClearBehaviorFaultRequest>,
    ) -> Result<Response<api::ClearBehaviorFaultResponse>, Status> {
        Err(Status::unimplemented(
            "the emulator has no behaviour faults",
        ))
    }
}
