//! `RobotCommandService`: the body's velocity held until an end time on
//! the robot's clock (`SE2VelocityCommand` in the `body` frame), stand,
//! stop, and a safe power-off (the body stops and its motors are cut).
//! A command needs the lease in force and the motors on; an end time
//! already past is `STATUS_EXPIRED`, one more than [`MAX_AHEAD_S`] ahead
//! `STATUS_TOO_DISTANT`, each with the times in the message. Other
//! commands (trajectories, stand, the arm) are `STATUS_UNSUPPORTED` so
//! far.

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
fn decide(
    robot: &Robot,
    command: Option<&api::RobotCommand>,
    received_ns: i128,
) -> (api::robot_command_response::Status, String) {
    use api::full_body_command::request::Command as FullBody;
    use api::mobility_command::request::Command as Mobility;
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
            (S::Ok, String::new())
        }
        Some(Kind::SynchronizedCommand(sync))
            if matches!(
                sync.mobility_command
                    .as_ref()
                    .and_then(|m| m.command.as_ref()),
                Some(Mobility::StandRequest(_))
            ) =>
        {
            // The emulated body stands whenever its motors are on.
            (S::Ok, String::new())
        }
        Some(Kind::FullBodyCommand(f)) if matches!(f.command, Some(FullBody::StopRequest(_))) => {
            let mut world = place.sim.world();
            let now = world.time_s();
            match world.hold_velocity(place.index, [0.0; 3], now) {
                Ok(()) => (S::Ok, String::new()),
                Err(e) => (S::InvalidRequest, e.to_string()),
            }
        }
        Some(Kind::SynchronizedCommand(sync)) => {
            let Some(Mobility::Se2VelocityRequest(v)) = sync
                .mobility_command
                .as_ref()
                .and_then(|m| m.command.as_ref())
            else {
                return (
                    S::Unsupported,
                    "the emulator obeys SE2 velocity, stand, stop and safe power-off only"
                        .to_owned(),
                );
            };
            if v.se2_frame_name != "body" {
                return (
                    S::UnknownFrame,
                    format!(
                        "se2_frame_name {:?}: the emulator takes \"body\"",
                        v.se2_frame_name
                    ),
                );
            }
            let Some(end) = v.end_time.as_ref() else {
                return (S::InvalidRequest, "end_time is missing".to_owned());
            };
            let ahead_s = (spot_api::time::nanos(end) - received_ns) as f64 / 1e9;
            if ahead_s <= 0.0 {
                return (
                    S::Expired,
                    format!(
                        "the end time is {:.3} s before the robot's current time",
                        -ahead_s
                    ),
                );
            }
            if ahead_s > MAX_AHEAD_S {
                return (
                    S::TooDistant,
                    format!("the end time is {ahead_s:.3} s ahead (at most {MAX_AHEAD_S} s)"),
                );
            }
            let vel = v.velocity.unwrap_or_default();
            let linear = vel.linear.unwrap_or_default();
            let mut world = place.sim.world();
            let until = world.time_s() + ahead_s;
            match world.hold_velocity(place.index, [linear.x, linear.y, vel.angular], until) {
                Ok(()) => (S::Ok, String::new()),
                Err(e) => (S::InvalidRequest, e.to_string()),
            }
        }
        _ => (
            S::Unsupported,
            "the emulator obeys SE2 velocity, stand, stop and safe power-off only".to_owned(),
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
        let (lease, motors_on) = {
            let mut body = self.0.body();
            body.judge();
            (body.use_lease(r.lease.as_ref()), body.motors_on)
        };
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
