//! One robot's actor process.
//!
//! Today this crate holds a synthetic episode source ([`synthetic`]) that
//! exercises the transport (transitions, weights, goal-cycle resets) without
//! a robot, acting with the learner's published policy: it is what
//! `actor --synthetic` runs until the simulated playpen and the reward
//! server exist. [`planning`] holds the chair prior's RRT* in SE(2) and
//! the world-to-body conversion of its waypoints, and [`chair_prior`] turns
//! them into the policy's action space; [`safety`] clips every
//! base command to keep the footprint's margin; [`control`] composes prior
//! and policy (separate, sequential, residual) and runs the goal cycle.
//! The real episode loop (Algorithm 1 of the paper) and the other priors
//! land here next.

pub mod chair_prior;
pub mod control;
pub mod planning;
pub mod safety;
pub use shm_schemas::robots;
pub mod synthetic;
