//! The episode loop of the paper's Algorithm 1, against the robot bridge
//! and the reward server:
//!
//! 1. estimate the object from the cameras (reward server, never ground
//!    truth), plan to a pre-grasp pose (RRT* over the collision map),
//!    navigate, grasp with retries (auto-nav / auto-grasp);
//! 2. run H steps of prior + policy control, each base command checked by
//!    the safety layer, each step's reward from the reward server, each
//!    transition published with its provenance;
//! 3. stop early on success, release, and after K episodes switch the goal
//!    (goal-cycles); in sweeping, ask the resetting robot to put the bag
//!    back once it is in the target.
//!
//! Rewards are never made up: a step whose reward cannot be had after the
//! configured retries ends the episode, the transition before it is sent
//! marked truncated, and that step is not sent at all.
//!
//! Where things live: [`links`] holds the bridge and reward-server calls,
//! [`observation`] the state vector, [`action`] the action-to-command
//! mapping, [`map`] the pen's collision map, [`task`] one module per task
//! behind the [`Task`] trait (approach, grasp, prior, how an episode ends),
//! [`rig`] what a task may drive, `learn` and `steps` the learning loop,
//! `eval` the evaluation starts, [`reset`] the resetting robot and
//! [`summary`] the counters written at exit.

pub mod action;
mod eval;
mod learn;
pub mod links;
pub mod map;
pub mod observation;
pub mod record;
pub mod reset;
pub mod rig;
mod steps;
pub mod summary;
pub mod task;

pub use action::{
    ActionScale, ActionSpace, DUSTPAN_LIFT_M, DUSTPAN_RELEASE_ABOVE, HAND_NEUTRAL_X, command_of,
};
pub use learn::{LearnLoop, PixelObservation};
pub use links::{Links, LoopError, Seen};
pub use map::{collision_map, free_pose_facing, inside_pen};
pub use observation::{STATE_DIM, body_of, hand_of, observation};
pub use reset::ResetLoop;
pub use rig::Rig;
pub use summary::Summary;
pub use task::chair::chair_grasp_pose;
pub use task::dustpan::DustpanPrior;
pub use task::sweep::sweep_prior;
pub use task::{Task, task_for};
