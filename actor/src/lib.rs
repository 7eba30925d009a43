//! One robot's actor process.
//!
//! [`episode`] runs the paper's Algorithm 1 against the robot bridge and
//! the reward server (auto-nav / auto-grasp, H steps of prior + policy,
//! rewards from the reward server only, goal-cycles, the sweeping task's
//! resetting robot, eval); [`config`] is its `[actor]` section. The
//! synthetic episode source ([`synthetic`]) exercises the transport without
//! a robot (`actor --synthetic`); both act with [`policy`] and ask for
//! resets through [`handshake`]. [`planning`] holds the chair prior's RRT* in SE(2) and
//! the world-to-body conversion of its waypoints, and [`chair_prior`] turns
//! them into the policy's action space; [`safety`] clips every
//! base command to keep the footprint's margin; [`control`] composes prior
//! and policy (separate, sequential, residual) and runs the goal cycle;
//! [`pace`] holds the update-to-data ratio on the actor's side (it waits
//! for the learner). [`recording`] writes a run's episodes as a rerun
//! recording and [`video`] an evaluation episode as an animated image.

pub mod chair_prior;
pub mod config;
pub mod control;
pub mod episode;
pub mod handshake;
pub mod pace;
pub mod planning;
pub mod policy;
pub mod recording;
pub mod safety;
pub use shm_schemas::robots;
pub mod synthetic;
pub mod video;
