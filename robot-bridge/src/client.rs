//! The `Robot` API actors use: one robot of a bridge, addressed by name,
//! plus the fixed camera and (simulation only) the world. The same calls
//! work against any server of `proto/robot.proto`.

use nalgebra::Isometry3;
use tonic::transport::{Channel, Endpoint};

use crate::pb;
use crate::pb::camera_service_client::CameraServiceClient;
use crate::pb::robot_service_client::RobotServiceClient;
use crate::pb::world_service_client::WorldServiceClient;
use crate::server::{MAX_MESSAGE_BYTES, extrinsics_in};
use crate::world::{Command, Gripper, Pose2};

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
    /// A reply that does not decode.
    #[error("robot bridge sent a malformed {0}")]
    Malformed(&'static str),
}

/// A decoded RGB-D frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Camera name.
    pub camera: String,
    /// Width = height, pixels.
    pub px: u32,
    /// RGB bytes, row-major.
    pub rgb: Vec<u8>,
    /// Depth along the optical axis, metres (0: nothing).
    pub depth_m: Vec<f32>,
    /// Intrinsics `[fx, fy, cx, cy]`.
    pub intrinsics: [f64; 4],
    /// Camera-to-playpen transform.
    pub extrinsics: Isometry3<f64>,
    /// Simulated time of the frame.
    pub sim_time_s: f64,
}

impl Frame {
    /// Decodes a wire image, checking its sizes.
    pub fn decode(img: &pb::RgbdImage) -> Result<Self, BridgeError> {
        let n = (img.width as usize) * (img.height as usize);
        if img.width != img.height || img.rgb.len() != 3 * n || img.depth_m.len() != 4 * n {
            return Err(BridgeError::Malformed("image (sizes disagree)"));
        }
        let k = img
            .intrinsics
            .ok_or(BridgeError::Malformed("image (no intrinsics)"))?;
        let e = img
            .extrinsics
            .ok_or(BridgeError::Malformed("image (no extrinsics)"))?;
        Ok(Self {
            camera: img.camera.clone(),
            px: img.width,
            rgb: img.rgb.clone(),
            depth_m: img
                .depth_m
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect(),
            intrinsics: [k.fx, k.fy, k.cx, k.cy],
            extrinsics: extrinsics_in(&e),
            sim_time_s: img.sim_time_s,
        })
    }
}

async fn channel(addr: &str) -> Result<Channel, BridgeError> {
    let uri = if addr.contains("://") {
        addr.to_owned()
    } else {
        format!("http://{addr}")
    };
    let connect = |source| BridgeError::Connect {
        addr: addr.to_owned(),
        source,
    };
    Endpoint::from_shared(uri)
        .map_err(connect)?
        .connect_timeout(std::time::Duration::from_secs(5))
        .tcp_nodelay(true)
        .initial_stream_window_size(Some(4 << 20))
        .initial_connection_window_size(Some(8 << 20))
        .connect()
        .await
        .map_err(connect)
}

fn pose_pb(p: Pose2) -> pb::Pose2 {
    pb::Pose2 {
        x: p.x,
        y: p.y,
        yaw: p.yaw,
    }
}

/// One robot of a bridge.
#[derive(Debug, Clone)]
pub struct Robot {
    name: String,
    robots: RobotServiceClient<Channel>,
}

impl Robot {
    /// Connects to robot `name` at bridge `addr` (`host:port`) and checks
    /// that the bridge knows it.
    pub async fn connect(addr: &str, name: &str) -> Result<Self, BridgeError> {
        let channel = channel(addr).await?;
        let mut robot = Self {
            name: name.to_owned(),
            robots: RobotServiceClient::new(channel)
                .max_decoding_message_size(MAX_MESSAGE_BYTES)
                .max_encoding_message_size(MAX_MESSAGE_BYTES),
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
        };
        Ok(self.robots.get_observation(req).await?.into_inner())
    }

    /// One control step.
    pub async fn command(&mut self, c: &Command) -> Result<pb::CommandReply, BridgeError> {
        let gripper = match c.gripper {
            Gripper::Keep => pb::Gripper::Keep,
            Gripper::Open => pb::Gripper::Open,
            Gripper::Close => pb::Gripper::Close,
        };
        let req = pb::CommandRequest {
            robot: self.name.clone(),
            base_dx_m: c.base_dx_m,
            base_dy_m: c.base_dy_m,
            base_dyaw_rad: c.base_dyaw_rad,
            hand: Some(pb::HandPose {
                x: c.hand.x,
                y: c.hand.y,
                z: c.hand.z,
                yaw: c.hand.yaw,
            }),
            gripper: gripper as i32,
        };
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
            waypoints: waypoints.iter().map(|w| pose_pb(*w)).collect(),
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
    cameras: CameraServiceClient<Channel>,
    world: WorldServiceClient<Channel>,
}

impl Playpen {
    /// Connects to the bridge at `addr`.
    pub async fn connect(addr: &str) -> Result<Self, BridgeError> {
        let channel = channel(addr).await?;
        Ok(Self {
            cameras: CameraServiceClient::new(channel.clone())
                .max_decoding_message_size(MAX_MESSAGE_BYTES),
            world: WorldServiceClient::new(channel).max_decoding_message_size(MAX_MESSAGE_BYTES),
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

    /// The world service client, for resets, poses, stepping and ground
    /// truth (tests and evaluation only).
    pub fn world(&mut self) -> &mut WorldServiceClient<Channel> {
        &mut self.world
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
                pose: Some(pose_pb(pose)),
            }],
            camera: "third_person".into(),
            image_px,
        };
        Ok(self.world.render(req).await?.into_inner())
    }
}
