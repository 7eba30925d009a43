//! The robot bridge: one process that owns the robots and serves them over
//! gRPC: `RobotService` (observe, command, grasp, release, navigate, stop),
//! `CameraService` (the fixed third-person RGB-D camera) and, in
//! simulation, `WorldService` (reset, poses, stepping, ground truth).
//!
//! - [`world`]: the simulated playpen (rapier2d physics, the dustpan model);
//! - [`render`]: RGB-D cameras by ray casting (parry3d);
//! - [`server`]: the gRPC services over a shared [`world::World`];
//! - [`client`]: the `Robot` API actors use, which a real-Spot backend
//!   serving the same protocol will also satisfy;
//! - [`snapshot`]: PNGs of every camera and a map, for people.

pub mod client;
pub mod config;
pub mod render;
pub mod server;
pub mod snapshot;
pub mod world;

/// The generated protocol (`proto/robot.proto`).
#[allow(missing_docs, clippy::all, missing_debug_implementations)]
pub mod pb {
    tonic::include_proto!("autopractice.robot.v1");
}
