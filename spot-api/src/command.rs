//! Body commands: a velocity held until an end time on the robot's
//! clock (with the arm's Cartesian target in the body frame and the claw
//! in the same synchronized command), a trajectory to a pose, stand, stop
//! and a safe power-off. No command goes out before time sync has converged
//! ([`crate::client::Spot::sync_time`]); an end time the robot finds
//! already past (`STATUS_EXPIRED`) is retried with a fresh one at most
//! [`COMMAND_ATTEMPTS`] times and then named in the error.

use std::time::Duration;

use crate::bosdyn::api;
use crate::client::{Spot, SpotError, check_header, rpc, services, status_name};

const SERVICE: &str = "RobotCommandService";

/// Tries of a command whose end time the robot finds expired.
pub const COMMAND_ATTEMPTS: u32 = 3;

async fn send(
    spot: &Spot,
    lease: &api::Lease,
    command: api::RobotCommand,
) -> Result<api::RobotCommandResponse, SpotError> {
    let r = api::robot_command_service_client::RobotCommandServiceClient::new(
        spot.service(SERVICE, services::ROBOT_COMMAND)?,
    )
    .robot_command(api::RobotCommandRequest {
        header: Some(spot.header()),
        lease: Some(lease.clone()),
        command: Some(command),
        clock_identifier: String::new(),
    })
    .await
    .map_err(rpc(SERVICE))?
    .into_inner();
    check_header(SERVICE, r.header.as_ref())?;
    crate::lease::lease_use(r.lease_use_result.as_ref())?;
    Ok(r)
}

fn refused(r: &api::RobotCommandResponse) -> SpotError {
    let name = status_name(r.status, api::robot_command_response::Status::as_str_name);
    SpotError::Refused {
        service: SERVICE,
        status: if r.message.is_empty() {
            name
        } else {
            format!("{name}: {}", r.message)
        },
    }
}

/// What the arm and the gripper do over a step, besides the base.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Limbs {
    /// The hand's target in the `body` frame: x, y, z (metres) and yaw
    /// (radians), reached by the step's end.
    pub hand: Option<[f64; 4]>,
    /// The claw's opening: 0 closed, 1 fully open.
    pub gripper_open: Option<f64>,
}

/// The claw's angle fully open, radians (0 is closed).
pub const GRIPPER_OPEN_RAD: f64 = -std::f64::consts::FRAC_PI_2;

/// Sends the command `build` makes from the clock (its end times on the
/// robot's clock), again with fresh times while the robot finds them
/// expired, at most [`COMMAND_ATTEMPTS`] times; the command's id.
async fn timed(
    spot: &Spot,
    lease: &api::Lease,
    build: impl Fn(&crate::time::ClockSkew) -> api::RobotCommand,
) -> Result<u32, SpotError> {
    use api::robot_command_response::Status;
    let clock = spot.clock().ok_or_else(|| SpotError::TimeSync {
        rounds: 0,
        status: "no estimate yet: no command goes out before time sync".to_owned(),
    })?;
    let mut last = None;
    for _ in 0..COMMAND_ATTEMPTS {
        let r = send(spot, lease, build(&clock)).await?;
        match Status::try_from(r.status) {
            Ok(Status::Ok) => return Ok(r.robot_command_id),
            Ok(Status::Expired) => {
                tracing::warn!(
                    "{SERVICE}: {}; trying again with a fresh end time",
                    refused(&r)
                );
                last = Some(r);
            }
            _ => return Err(refused(&r)),
        }
    }
    Err(last.map_or(
        SpotError::Refused {
            service: SERVICE,
            status: "no attempt".to_owned(),
        },
        |r| refused(&r),
    ))
}

/// A base command with its mobility parameters (none: the robot's).
fn mobility(
    command: api::mobility_command::request::Command,
    params: Option<prost_types::Any>,
) -> api::mobility_command::Request {
    api::mobility_command::Request {
        params,
        command: Some(command),
    }
}

fn synchronized(
    mobility: Option<api::mobility_command::Request>,
    arm: Option<api::arm_command::request::Command>,
    gripper: Option<api::gripper_command::request::Command>,
) -> api::RobotCommand {
    api::RobotCommand {
        command: Some(api::robot_command::Command::SynchronizedCommand(
            api::synchronized_command::Request {
                mobility_command: mobility,
                arm_command: arm.map(|c| api::arm_command::Request {
                    params: None,
                    command: Some(c),
                }),
                gripper_command: gripper
                    .map(|c| api::gripper_command::Request { command: Some(c) }),
            },
        )),
    }
}

/// Holds the body twist `v` (forward and leftward m/s, rad/s, body frame)
/// for `hold`; the command's id.
pub async fn velocity(
    spot: &Spot,
    lease: &api::Lease,
    v: [f64; 3],
    hold: Duration,
) -> Result<u32, SpotError> {
    step(spot, lease, v, hold, Limbs::default()).await
}

/// One control step: the body twist `v` held for `hold`, the hand moved
/// to its target in the body frame over the same time, the claw set; the
/// command's id.
pub async fn step(
    spot: &Spot,
    lease: &api::Lease,
    v: [f64; 3],
    hold: Duration,
    limbs: Limbs,
) -> Result<u32, SpotError> {
    timed(spot, lease, |clock| {
        let base = api::mobility_command::request::Command::Se2VelocityRequest(
            api::se2_velocity_command::Request {
                end_time: Some(clock.robot_deadline(hold)),
                se2_frame_name: "body".to_owned(),
                velocity: Some(api::Se2Velocity {
                    linear: Some(api::Vec2 { x: v[0], y: v[1] }),
                    angular: v[2],
                }),
                slew_rate_limit: None,
            },
        );
        let arm = limbs.hand.map(|[x, y, z, yaw]| {
            let pose = crate::frames::from_planar([x, y, yaw], z);
            api::arm_command::request::Command::ArmCartesianCommand(
                api::arm_cartesian_command::Request {
                    root_frame_name: "body".to_owned(),
                    pose_trajectory_in_task: Some(api::Se3Trajectory {
                        points: vec![api::Se3TrajectoryPoint {
                            pose: Some(crate::frames::se3(&pose)),
                            velocity: None,
                            time_since_reference: Some(crate::time::duration_from_nanos(
                                hold.as_nanos() as i128,
                            )),
                        }],
                        reference_time: Some(clock.robot_deadline(Duration::ZERO)),
                        ..Default::default()
                    }),
                    ..Default::default()
                },
            )
        });
        let gripper = limbs.gripper_open.map(|open| {
            api::gripper_command::request::Command::ClawGripperCommand(
                api::claw_gripper_command::Request {
                    trajectory: Some(api::ScalarTrajectory {
                        points: vec![api::ScalarTrajectoryPoint {
                            point: open.clamp(0.0, 1.0) * GRIPPER_OPEN_RAD,
                            velocity: None,
                            time_since_reference: None,
                        }],
                        ..Default::default()
                    }),
                    ..Default::default()
                },
            )
        });
        synchronized(Some(mobility(base, None)), arm, gripper)
    })
    .await
}

/// `spot.MobilityParams` with the body's speed limits (forward and
/// sideways m/s, rad/s), as the `Any` a mobility command carries.
fn speed_limits(limits: [f64; 3]) -> prost_types::Any {
    use prost::Message;
    let [vx, vy, w] = limits;
    let params = crate::bosdyn::api::spot::MobilityParams {
        vel_limit: Some(api::Se2VelocityLimit {
            max_vel: Some(api::Se2Velocity {
                linear: Some(api::Vec2 { x: vx, y: vy }),
                angular: w,
            }),
            min_vel: Some(api::Se2Velocity {
                linear: Some(api::Vec2 { x: -vx, y: -vy }),
                angular: -w,
            }),
        }),
        ..Default::default()
    };
    prost_types::Any {
        type_url: "type.googleapis.com/bosdyn.api.spot.MobilityParams".to_owned(),
        value: params.encode_to_vec(),
    }
}

/// Walks the body to `goal` (x, y, yaw) in `frame` (`vision`, `odom`) by
/// Spot's own trajectory controller within the speed `limits` (forward
/// and sideways m/s, rad/s), the command ending after `within`; the
/// command's id. Whether it arrived is the robot state's to tell.
pub async fn trajectory(
    spot: &Spot,
    lease: &api::Lease,
    frame: &str,
    goal: [f64; 3],
    limits: [f64; 3],
    within: Duration,
) -> Result<u32, SpotError> {
    timed(spot, lease, |clock| {
        let base = api::mobility_command::request::Command::Se2TrajectoryRequest(
            api::se2_trajectory_command::Request {
                end_time: Some(clock.robot_deadline(within)),
                se2_frame_name: frame.to_owned(),
                trajectory: Some(api::Se2Trajectory {
                    points: vec![api::Se2TrajectoryPoint {
                        pose: Some(crate::frames::se2(goal)),
                        time_since_reference: Some(crate::time::duration_from_nanos(0)),
                    }],
                    reference_time: Some(clock.robot_deadline(Duration::ZERO)),
                    ..Default::default()
                }),
            },
        );
        synchronized(Some(mobility(base, Some(speed_limits(limits)))), None, None)
    })
    .await
}

/// Stops the body.
pub async fn stop(spot: &Spot, lease: &api::Lease) -> Result<(), SpotError> {
    full_body(
        spot,
        lease,
        api::full_body_command::request::Command::StopRequest(api::stop_command::Request {}),
    )
    .await
}

/// Stands the body up (before it walks).
pub async fn stand(spot: &Spot, lease: &api::Lease) -> Result<(), SpotError> {
    let command = synchronized(
        Some(mobility(
            api::mobility_command::request::Command::StandRequest(api::stand_command::Request {}),
            None,
        )),
        None,
        None,
    );
    let r = send(spot, lease, command).await?;
    if r.status == api::robot_command_response::Status::Ok as i32 {
        Ok(())
    } else {
        Err(refused(&r))
    }
}

/// Sits the body down and cuts its power (how a Spot is powered off: a
/// power-off straight from the power service drops a standing robot),
/// then waits until the robot state says the motors are off
/// ([`crate::power::POWER_TIMEOUT`] at most).
pub async fn safe_power_off(spot: &Spot, lease: &api::Lease) -> Result<(), SpotError> {
    full_body(
        spot,
        lease,
        api::full_body_command::request::Command::SafePowerOffRequest(
            api::safe_power_off_command::Request {
                ..Default::default()
            },
        ),
    )
    .await?;
    let started = std::time::Instant::now();
    while crate::power::motors(&crate::power::robot_state(spot).await?).0 {
        if started.elapsed() > crate::power::POWER_TIMEOUT {
            return Err(SpotError::Refused {
                service: SERVICE,
                status: "the motors are still on after a safe power-off".to_owned(),
            });
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    Ok(())
}

async fn full_body(
    spot: &Spot,
    lease: &api::Lease,
    what: api::full_body_command::request::Command,
) -> Result<(), SpotError> {
    let command = api::RobotCommand {
        command: Some(api::robot_command::Command::FullBodyCommand(
            api::full_body_command::Request {
                params: None,
                command: Some(what),
            },
        )),
    };
    let r = send(spot, lease, command).await?;
    if r.status == api::robot_command_response::Status::Ok as i32 {
        Ok(())
    } else {
        Err(refused(&r))
    }
}

/// The body's pose in `frame` (x, y, yaw) from a robot state's frame tree,
/// where `frame` is the body's parent (the emulator's `vision`).
pub fn body_pose(state: &api::RobotState, frame: &str) -> Option<[f64; 3]> {
    let edge = state
        .kinematic_state
        .as_ref()?
        .transforms_snapshot
        .as_ref()?
        .child_to_parent_edge_map
        .get("body")?;
    if edge.parent_frame_name != frame {
        return None;
    }
    let pose = edge.parent_tform_child.as_ref()?;
    let p = pose.position.unwrap_or_default();
    let q = pose.rotation.unwrap_or_default();
    let yaw = (2.0 * (q.w * q.z + q.x * q.y)).atan2(1.0 - 2.0 * (q.y * q.y + q.z * q.z));
    Some([p.x, p.y, yaw])
}
