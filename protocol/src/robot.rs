//! The robots' client: [`Robot`] (one robot of a bridge, addressed by
//! name) and [`Playpen`] (the fixed camera and, in simulation only, the
//! world). The same calls work against any server of `proto/robot.proto`:
//! the simulated playpen or a real-Spot bridge.

use tonic::transport::Channel;

use crate::auth::{AccessError, Authed, ClientAccess};
use crate::channel::ROBOT_MAX_MESSAGE_BYTES;
use crate::command::Command;
use crate::pb::robot as pb;
use crate::pb::robot::camera_service_client::CameraServiceClient;
use crate::pb::robot::robot_service_client::RobotServiceClient;
use crate::pb::robot::world_service_client::WorldServiceClient;
use crate::pose::Pose2;

/// Why a bridge call failed.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// The bridge could not be reached.
    #[error("cannot reach the robot bridge at {addr}: {source}")]
    Connect {
        /// The address.
        addr: String,
        /// The transport error.
        source: tonic::transport::Error,
    },
    /// The bridge refused or failed the call.
    #[error("robot bridge: {0}")]
    Status(#[from] tonic::Status),
    /// The address or the TLS settings are unusable.
    #[error("robot bridge: {0}")]
    Access(#[from] AccessError),
}

async fn channel(addr: &str, access: &ClientAccess) -> Result<Channel, BridgeError> {
    access
        .endpoint(addr)?
        .connect()
        .await
        .map_err(|source| BridgeError::Connect {
            addr: addr.to_owned(),
            source,
        })
}

/// One robot of a bridge.
#[derive(Debug, Clone)]
pub struct Robot {
    name: String,
    robots: RobotServiceClient<Authed>,
}

impl Robot {
    /// Connects to robot `name` at bridge `addr` (`host:port`) and checks
    /// that the bridge knows it.
    pub async fn connect(addr: &str, name: &str) -> Result<Self, BridgeError> {
        Self::connect_with(addr, name, &ClientAccess::none()).await
    }

    /// [`Robot::connect`] with `access`'s token on every call, over TLS
    /// when it has a CA.
    pub async fn connect_with(
        addr: &str,
        name: &str,
        access: &ClientAccess,
    ) -> Result<Self, BridgeError> {
        let channel = channel(addr, access).await?;
        let mut robot = Self {
            name: name.to_owned(),
            robots: RobotServiceClient::new(access.on(channel))
                .max_decoding_message_size(ROBOT_MAX_MESSAGE_BYTES)
                .max_encoding_message_size(ROBOT_MAX_MESSAGE_BYTES),
        };
        robot.observe(false).await?;
        Ok(robot)
    }

    /// Another robot of the same bridge, over this robot's connection.
    pub fn peer(&self, name: &str) -> Self {
        Self {
            name: name.to_owned(),
            robots: self.robots.clone(),
        }
    }

    /// The robot's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The robot's state, with its front cameras when `with_images`.
    pub async fn observe(&mut self, with_images: bool) -> Result<pb::Observation, BridgeError> {
        let req = pb::ObservationRequest {
            robot: self.name.clone(),
            with_images,
            image_px: 0,
            surround: false,
        };
        Ok(self.robots.get_observation(req).await?.into_inner())
    }

    /// The observation with the front cameras rendered at `image_px`
    /// (0: the configured size).
    pub async fn observe_at(&mut self, image_px: u32) -> Result<pb::Observation, BridgeError> {
        let req = pb::ObservationRequest {
            robot: self.name.clone(),
            with_images: true,
            image_px,
            surround: false,
        };
        Ok(self.robots.get_observation(req).await?.into_inner())
    }

    /// The observation with all five body cameras rendered (the front
    /// pair, then left, right and back): what the robot can see around it.
    pub async fn observe_surround(&mut self) -> Result<pb::Observation, BridgeError> {
        let req = pb::ObservationRequest {
            robot: self.name.clone(),
            with_images: true,
            image_px: 0,
            surround: true,
        };
        Ok(self.robots.get_observation(req).await?.into_inner())
    }

    /// One control step.
    pub async fn command(&mut self, c: &Command) -> Result<pb::CommandReply, BridgeError> {
        let req = c.to_request(&self.name);
        Ok(self.robots.command(req).await?.into_inner())
    }

    /// Grasps the graspable part nearest a playpen point.
    pub async fn grasp_point(&mut self, p: [f64; 3]) -> Result<pb::GraspReply, BridgeError> {
        let req = pb::GraspRequest {
            robot: self.name.clone(),
            target: Some(pb::grasp_request::Target::Point(pb::Point3 {
                x: p[0],
                y: p[1],
                z: p[2],
            })),
        };
        Ok(self.robots.grasp(req).await?.into_inner())
    }

    /// Grasps what pixel `(u, v)` of `camera` sees.
    pub async fn grasp_pixel(
        &mut self,
        camera: &str,
        u: u32,
        v: u32,
    ) -> Result<pb::GraspReply, BridgeError> {
        let req = pb::GraspRequest {
            robot: self.name.clone(),
            target: Some(pb::grasp_request::Target::Pixel(pb::PixelHint {
                camera: camera.to_owned(),
                u,
                v,
                image_px: 0,
            })),
        };
        Ok(self.robots.grasp(req).await?.into_inner())
    }

    /// Opens the hand.
    pub async fn release(&mut self) -> Result<pb::ReleaseReply, BridgeError> {
        let req = pb::RobotRequest {
            robot: self.name.clone(),
        };
        Ok(self.robots.release(req).await?.into_inner())
    }

    /// Walks through `waypoints` with the bridge's own controller.
    pub async fn navigate_to(
        &mut self,
        waypoints: &[Pose2],
        timeout_s: f64,
    ) -> Result<pb::NavigateReply, BridgeError> {
        let req = pb::NavigateRequest {
            robot: self.name.clone(),
            waypoints: waypoints.iter().map(|w| w.to_wire()).collect(),
            timeout_s,
        };
        Ok(self.robots.navigate_to(req).await?.into_inner())
    }

    /// Stops all motion.
    pub async fn stop(&mut self) -> Result<(), BridgeError> {
        let req = pb::RobotRequest {
            robot: self.name.clone(),
        };
        self.robots.stop(req).await?;
        Ok(())
    }
}

/// The fixed cameras and, in simulation, the world.
#[derive(Debug, Clone)]
pub struct Playpen {
    cameras: CameraServiceClient<Authed>,
    world: WorldServiceClient<Authed>,
}

impl Playpen {
    /// Connects to the bridge at `addr`.
    pub async fn connect(addr: &str) -> Result<Self, BridgeError> {
        Self::connect_with(addr, &ClientAccess::none()).await
    }

    /// [`Playpen::connect`] with `access` (token, TLS).
    pub async fn connect_with(addr: &str, access: &ClientAccess) -> Result<Self, BridgeError> {
        let channel = channel(addr, access).await?;
        Ok(Self {
            cameras: CameraServiceClient::new(access.on(channel.clone()))
                .max_decoding_message_size(ROBOT_MAX_MESSAGE_BYTES),
            world: WorldServiceClient::new(access.on(channel))
                .max_decoding_message_size(ROBOT_MAX_MESSAGE_BYTES),
        })
    }

    /// The third-person camera's frame (`image_px` 0: configured size).
    pub async fn third_person(&mut self, image_px: u32) -> Result<pb::RgbdImage, BridgeError> {
        let req = pb::ImageRequest {
            camera: "third_person".into(),
            image_px,
        };
        Ok(self.cameras.get_image(req).await?.into_inner())
    }

    /// The camera service client (any camera by name).
    pub fn cameras(&mut self) -> &mut CameraServiceClient<Authed> {
        &mut self.cameras
    }

    /// The world service client, for resets, poses, stepping and ground
    /// truth (tests and evaluation only).
    pub fn world(&mut self) -> &mut WorldServiceClient<Authed> {
        &mut self.world
    }

    /// How the playpen's time advances (`SetTiming` changing nothing);
    /// `None` when the bridge has no world service (a real robot's).
    pub async fn timing(&mut self) -> Result<Option<pb::WorldTime>, BridgeError> {
        let req = pb::TimingRequest {
            mode: pb::TimeMode::TimeUnchanged as i32,
            speedup: 0.0,
        };
        match self.world.set_timing(req).await {
            Ok(r) => Ok(Some(r.into_inner())),
            Err(s) if s.code() == tonic::Code::Unimplemented => Ok(None),
            Err(s) => Err(s.into()),
        }
    }

    /// A goal image: the third-person camera with `object` drawn at `pose`.
    pub async fn goal_image(
        &mut self,
        object: &str,
        pose: Pose2,
        image_px: u32,
    ) -> Result<pb::RgbdImage, BridgeError> {
        let req = pb::RenderRequest {
            overrides: vec![pb::ObjectPose {
                object: object.to_owned(),
                pose: Some(pose.to_wire()),
            }],
            camera: "third_person".into(),
            image_px,
        };
        Ok(self.world.render(req).await?.into_inner())
    }
}
