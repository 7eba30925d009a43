//! The Spot API from Rust: its gRPC services, generated at build time
//! (see `build.rs`) from the pinned `bosdyn-api` wheel's embedded
//! descriptors into `OUT_DIR` only (Boston Dynamics' licence forbids
//! redistributing them; `tests/untracked.rs` checks nothing of them is
//! committed), and the client side a bridge needs ([`client::Spot`]:
//! TLS by authority, the token, the answer headers, time sync; the
//! lease kept, our e-stop endpoint checked in, motor power, body
//! velocity until an end time on the robot's clock with the arm and the
//! claw, trajectories, camera frames, grasps by pixel, GraphNav
//! localisation, frame trees).

pub mod client;
pub mod command;
pub mod estop;
pub mod frames;
pub mod graph_nav;
pub mod image;
pub mod lease;
pub mod manipulation;
pub mod power;
pub mod time;

/// The generated code: `bosdyn::api::*` as the Spot SDK names it.
#[allow(
    missing_docs,
    missing_debug_implementations,
    clippy::all,
    clippy::pedantic,
    clippy::nursery,
    clippy::unwrap_used,
    clippy::expect_used
)]
mod generated {
    include!(concat!(env!("OUT_DIR"), "/spot_api.rs"));
}

pub use generated::bosdyn;
/// The well-known types the generated code uses.
pub use prost_types;
