//! The robot bridge: one process that owns the robots and serves them over
//! gRPC: `RobotService` (observe, command, grasp, release, navigate, stop),
//! `CameraService` (the fixed third-person RGB-D camera) and, in
//! simulation, `WorldService` (reset, poses, stepping, ground truth). The
//! protocol and its clients live in the `protocol` crate.
//!
//! - [`world`]: the simulated playpen (rapier2d physics, the dustpan model);
//! - [`render`]: RGB-D cameras by ray casting (parry3d);
//! - [`server`]: the gRPC services over a shared [`world::World`];
//! - [`snapshot`]: PNGs of every camera and a map, for people;
//! - [`spot_bridge`]: `robot-bridge spot`, the same services for real
//!   Spots through the Spot API;
//! - [`camera`]: `robot-bridge camera`, the fixed camera from a recording,
//!   and recordings of any camera service;
//! - [`spot_emulator`]: the Spot API served on loopback, to test the Spot
//!   path without a robot;
//! - [`spot_check`]: `robot-bridge spot check`, a Spot's report before practice.

/// The `[bridge]` section; its home is the `taskfile` crate, which the
/// actor reads without linking the simulator.
pub mod config {
    pub use taskfile::bridge::*;
}
pub mod camera;
pub mod render;
pub mod server;
pub mod snapshot;
pub mod spot_bridge;
pub mod spot_check;
pub mod spot_emulator;
pub mod world;
