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
//! - [`recorded`]: recorded camera frames on disk (the fixed camera's
//!   recordings, photographed goals), and resizing a frame;
//! - [`channel`]: message-size limits, HTTP/2 windows, endpoints and
//!   server builders;
//! - [`incoming`]: the connections a server holds, bounded;
//! - [`codec`]: protobuf on the wire, an undecodable request being the
//!   caller's error;
//! - [`robot`]: the robots' client ([`robot::Robot`], [`robot::Playpen`]);
//! - [`reward`]: the reward server's client;
//! - [`auth`]: bearer tokens, checked by servers and stamped by clients.
//!
//! Start with `proto/robot.proto` and [`robot::Robot`].

pub mod auth;
pub mod camera;
pub mod channel;
pub mod codec;
pub mod command;
pub mod incoming;
pub mod pb;
pub mod pose;
pub mod recorded;
pub mod reward;
pub mod robot;

pub use command::{Command, Gripper, HandPose};
pub use pose::{Pose2, wrap_angle};

/// The longest piece of a caller's string an error message repeats.
pub const QUOTE_MAX_CHARS: usize = 64;

/// `s` quoted for an error message, cut to [`QUOTE_MAX_CHARS`] characters
/// (with its full length said), so that a megabyte name sent by a careless
/// or hostile client is not echoed back or logged whole.
pub fn quote(s: &str) -> String {
    if s.chars().count() <= QUOTE_MAX_CHARS {
        return format!("{s:?}");
    }
    let head: String = s.chars().take(QUOTE_MAX_CHARS).collect();
    format!("{head:?}... ({} bytes)", s.len())
}

#[cfg(test)]
mod tests {
    #[test]
    fn long_strings_are_quoted_cut_short() {
        assert_eq!(super::quote("spot-9"), "\"spot-9\"");
        let long = "x".repeat(1 << 20);
        let q = super::quote(&long);
        assert!(q.len() < 100, "{q}");
        assert!(q.ends_with("... (1048576 bytes)"), "{q}");
    }
}
