//! What differs between the tasks, behind one trait: the learning loop asks
//! its [`Task`] instead of asking which task it runs, so a new task is a new
//! module here and a line in [`task_for`], not a change to the loop.

pub mod chair;
pub mod dustpan;
pub mod sweep;

use protocol::pb::reward::ObjectState;
use protocol::{Command, HandPose, Pose2};
use rand::rngs::StdRng;
use taskfile::TaskFamily;

use super::action::ActionSpace;
use super::links::LoopError;
use super::rig::Rig;
use crate::config::ActorConfig;

/// The task of a `[task] name` (`chair-*`, `dustpan-*`, `sweep*`).
pub fn task_for(name: &str) -> Option<Box<dyn Task>> {
    Some(match TaskFamily::of_task(name)? {
        TaskFamily::Chair => Box::new(chair::Chair),
        TaskFamily::Dustpan => Box::new(dustpan::Dustpan),
        TaskFamily::Sweep => Box::new(sweep::Sweep),
    })
}

/// One way to approach the object.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Approach {
    /// The ideal pose to stand at.
    pub stand: Pose2,
    /// Where the hand grasps (or the broom pushes), playpen x, y, z.
    pub grip: [f64; 3],
    /// The point the robot faces from `stand`; near a railing the stand
    /// pose is turned around it.
    pub facing: (f64, f64),
}

/// How taking hold at the pre-grasp pose went.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Hold {
    /// In position (and holding the object where the task needs it).
    Ready,
    /// The grasp failed, for this reason; the loop tries again.
    Failed(String),
}

/// What a prior sees at one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepView {
    /// The step, from 0.
    pub step: u32,
    /// Steps per episode.
    pub horizon: u32,
    /// The body before the step.
    pub body: Pose2,
    /// The hand before the step.
    pub hand: HandPose,
    /// The object's latest estimate.
    pub object: ObjectState,
}

/// One episode's prior: the action it proposes at each step.
pub trait Prior {
    /// The prior action at `now`, in the task's action space.
    fn act(&mut self, now: &StepView, rng: &mut StdRng) -> Vec<f32>;
}

/// One task as the learning loop runs it.
pub trait Task: std::fmt::Debug {
    /// The object the robot handles (the world service's name for it).
    fn object(&self) -> &'static str;

    /// Its name for the reward server.
    fn reward_name(&self) -> &'static str;

    /// How an action drives the robot.
    fn action_space(&self) -> ActionSpace;

    /// The goal states of the goal cycle, from the `[task] goals` poses.
    fn goals(&self, rig: &mut Rig, poses: &[[f64; 3]]) -> Result<Vec<ObjectState>, LoopError>;

    /// Called with each estimate before the approach: `Ok(true)` when the
    /// object was first put into a startable state and is to be looked at
    /// again.
    fn tidy(&self, _rig: &mut Rig, _object: &ObjectState) -> Result<bool, LoopError> {
        Ok(false)
    }

    /// The ways to approach `object` from `body`, best first (reversed
    /// after a failed grasp).
    fn approach(&self, object: &ObjectState, goal: &ObjectState, body: Pose2) -> Vec<Approach>;

    /// How far the approach may turn around its facing point, degrees.
    fn approach_turn_deg(&self) -> f64;

    /// At the pre-grasp pose: grasp at `grip` where the task holds the
    /// object. `turned_rad` is how far the pose the robot stands at is
    /// turned from the approach's ideal one (near a railing, say).
    fn take_hold(&self, rig: &mut Rig, grip: [f64; 3], turned_rad: f64) -> Result<Hold, LoopError>;

    /// The episode's prior, for a robot starting at `start` towards `goal`.
    fn prior(
        &self,
        rig: &Rig,
        goal: &ObjectState,
        start: Pose2,
        rng: &mut StdRng,
    ) -> Box<dyn Prior>;

    /// Changes a step's command before it is sent (`last`: the episode's
    /// last step).
    fn finish_command(&self, _command: &mut Command, _last: bool) {}

    /// After a step's command, before the reward server looks.
    fn after_command(&self, _rig: &mut Rig, _last: bool) -> Result<(), LoopError> {
        Ok(())
    }

    /// Whether the reward server is told of the last step (it judges that
    /// one differently).
    fn judges_last_step(&self) -> bool {
        false
    }

    /// Whether the episode stops after this step, before its horizon.
    fn stops_early(&self, cfg: &ActorConfig, last: bool, success: bool) -> bool;

    /// Whether the robot holds the object during an episode, so lets go of
    /// it when an episode is cut short or skipped.
    fn holds_object(&self) -> bool;

    /// After an episode's last transition.
    fn after_episode(&self, _rig: &mut Rig) -> Result<(), LoopError> {
        Ok(())
    }

    /// Whether the episode succeeded, from its rewards and whether any step
    /// met the success condition.
    fn episode_success(&self, _rewards: &[f64], success: bool) -> bool {
        success
    }

    /// Whether the resetting robot puts the object back after each success
    /// and at each goal switch.
    fn reset_robot_puts_back(&self) -> bool {
        false
    }

    /// Eval: where the object is placed after the scene's reset, for goal
    /// `current` of `poses`; `None` leaves it where the scene puts it.
    fn eval_start(
        &self,
        _poses: &[[f64; 3]],
        _current: usize,
        _cfg: &ActorConfig,
        _rng: &mut StdRng,
    ) -> Option<Pose2> {
        None
    }
}

/// Makes the draw of the dustpan prior's wrist direction, for tasks without
/// that prior: every episode of every task drew it before the tasks had
/// their own priors, and a seed should keep giving the same episodes.
fn skip_wrist_draw(rng: &mut StdRng) {
    let _ = dustpan::DustpanPrior::new(rng);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(name: &str) -> Option<(&'static str, &'static str)> {
        task_for(name).map(|t| (t.object(), t.reward_name()))
    }

    #[test]
    fn a_task_name_selects_its_task() {
        assert_eq!(names("chair-tablecorner"), Some(("chair", "chair")));
        assert_eq!(names("chair-tablemiddle"), Some(("chair", "chair")));
        assert_eq!(names("dustpan-standup"), Some(("dustpan", "dustpan")));
        assert_eq!(names("sweep"), Some(("bag", "sweep")));
        assert_eq!(names("sweep-bag"), Some(("bag", "sweep")));
    }

    #[test]
    fn an_unknown_task_name_is_refused() {
        for name in ["", "table", "Chair-tablecorner", "my-chair", "swee", "dust"] {
            assert!(task_for(name).is_none(), "{name:?} selected a task");
        }
    }

    #[test]
    fn each_task_acts_in_its_own_action_space() {
        let space = |n: &str| task_for(n).map(|t| t.action_space());
        assert_eq!(space("chair-x"), Some(ActionSpace::BaseAndHand));
        assert_eq!(space("sweep"), Some(ActionSpace::BaseAndHand));
        assert_eq!(space("dustpan-x"), Some(ActionSpace::Wrist));
    }

    #[test]
    fn only_sweeping_pushes_and_is_reset_by_the_other_robot() {
        for (name, holds, reset) in [
            ("chair-x", true, false),
            ("dustpan-x", true, false),
            ("sweep", false, true),
        ] {
            let t = task_for(name).expect("a task");
            assert_eq!(t.holds_object(), holds, "{name}");
            assert_eq!(t.reset_robot_puts_back(), reset, "{name}");
        }
    }

    #[test]
    fn an_early_stop_follows_each_task() {
        let mut cfg = ActorConfig::default();
        let chair = task_for("chair-x").expect("chair");
        let dustpan = task_for("dustpan-x").expect("dustpan");
        let sweep = task_for("sweep").expect("sweep");
        cfg.early_stop = false;
        assert!(!chair.stops_early(&cfg, false, true));
        cfg.early_stop = true;
        assert!(chair.stops_early(&cfg, false, true));
        assert!(!chair.stops_early(&cfg, true, false));
        // The dustpan's episode ends with the release, success or not.
        assert!(dustpan.stops_early(&cfg, true, false));
        assert!(!dustpan.stops_early(&cfg, false, true));
        assert!(sweep.stops_early(&cfg, false, true));
        assert!(!sweep.stops_early(&cfg, true, false));
    }

    #[test]
    fn a_chair_episode_succeeds_on_its_rewards_the_others_on_the_condition() {
        let chair = task_for("chair-x").expect("chair");
        let sweep = task_for("sweep").expect("sweep");
        assert!(chair.episode_success(&[0.2, 1.5, 0.3], false));
        assert!(!chair.episode_success(&[0.2, 1.0], true));
        assert!(sweep.episode_success(&[0.0], true));
        assert!(!sweep.episode_success(&[5.0], false));
    }
}
