//! The robot bridge: one process that owns the robots and serves them over
//! gRPC (`RobotService`, `CameraService`, and `WorldService` in simulation).
//!
//! Not built yet: this crate will hold the protocol (protos and their
//! codegen), the `Robot` client API actors use, the simulated playpen
//! (rapier2d physics, rendered RGB-D cameras) and the Spot backend.
