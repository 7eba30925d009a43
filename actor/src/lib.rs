//! One robot's actor process.
//!
//! Today this crate holds the robots of a task file ([`robots`]) and a
//! synthetic episode source ([`synthetic`]) that exercises the whole
//! transport (transitions, goal-cycle resets) without a robot: it is what
//! `actor --synthetic` runs until the simulated playpen, the reward server
//! and the learner exist. The real episode loop (Algorithm 1 of the paper),
//! priors, policy modes and the safety layer land here next.

pub mod robots;
pub mod synthetic;
