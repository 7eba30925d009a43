//! The wire: every gRPC protocol of the workspace and what both ends of
//! a link share. No simulator, no libtorch: an actor links this crate,
//! not the servers.
//!
//! - [`pb`]: the generated code of `proto/` (`common.proto` declares the
//!   poses, intrinsics and RGB-D images that `robot.proto` and
//!   `reward.proto` share; `transport_bench.proto` is the transport
//!   benchmark's gRPC baseline);
//! - [`pose`]: [`Pose2`], its nalgebra and wire conversions;
//! - [`command`]: one control step ([`Command`], [`HandPose`],
//!   [`Gripper`]) and its request form both ways;
//! - [`camera`]: [`camera::Intrinsics`], `Pose3` and RGB-D images both
//!   ways, checked;
//! - [`channel`]: message-size limits, HTTP/2 windows, endpoints and
//!   server builders;
//! - [`robot`]: the robots' client ([`robot::Robot`], [`robot::Playpen`]);
//! - [`reward`]: the reward server's client.
//!
//! Start with `proto/robot.proto` and [`robot::Robot`].

pub mod camera;
pub mod channel;
pub mod command;
pub mod pb;
pub mod pose;
pub mod reward;
pub mod robot;

pub use command::{Command, Gripper, HandPose};
pub use pose::{Pose2, wrap_angle};
