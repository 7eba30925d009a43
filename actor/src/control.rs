//! How prior and policy share control of an episode (the paper's
//! separate / sequential / residual modes), and the goal cycle that
//! switches the goal after a number of trajectories.

use shm_schemas::Controller;

/// How the behaviour prior and the learned policy are combined.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PolicyMode {
    /// Prior episodes fill the prior-data buffer; online episodes are the
    /// policy's alone.
    Separate,
    /// The prior acts for the first `prior_steps` steps, then the policy.
    Sequential {
        /// Steps the prior controls at the start of each episode.
        prior_steps: u32,
    },
    /// The policy's action is added to the prior's, then clipped.
    Residual,
}

impl PolicyMode {
    /// The mode once the prior stalled at `step`: a sequential prior's
    /// turn ends after that step.
    pub fn after_stall(self, step: u32) -> Self {
        match self {
            Self::Sequential { prior_steps } => Self::Sequential {
                prior_steps: prior_steps.min(step + 1),
            },
            mode => mode,
        }
    }
}

/// Whether a prior step stalled: it asked the base to move (at least a
/// quarter of a step's limit along an axis or in the turn) and the
/// object's estimate moved less than `stall_m` (x, y) during it. `stall_m`
/// 0 never stalls.
pub fn prior_stalled(
    prior_action: &[f32],
    before: [f64; 2],
    after: [f64; 2],
    stall_m: f64,
) -> bool {
    let asked = prior_action.iter().take(3).any(|a| a.abs() >= 0.25);
    let moved = (after[0] - before[0]).hypot(after[1] - before[1]);
    stall_m > 0.0 && asked && moved < stall_m
}

/// The action to apply at `step` and which controller produced it.
/// Actions live in [-1, 1] per dimension; a residual sum is clipped there.
pub fn compose(
    mode: PolicyMode,
    step: u32,
    prior_action: &[f32],
    policy_action: &[f32],
) -> (Vec<f32>, Controller) {
    match mode {
        PolicyMode::Separate => (policy_action.to_vec(), Controller::Policy),
        PolicyMode::Sequential { prior_steps } if step < prior_steps => {
            (prior_action.to_vec(), Controller::Prior)
        }
        PolicyMode::Sequential { .. } => (policy_action.to_vec(), Controller::Policy),
        PolicyMode::Residual => (
            prior_action
                .iter()
                .zip(policy_action)
                .map(|(p, r)| (p + r).clamp(-1.0, 1.0))
                .collect(),
            Controller::Residual,
        ),
    }
}

/// The action a transition stores: the agent's own action in the MDP it
/// learns, so that the critic's Q(s, a) and the actor's Q(s, pi(s)) speak
/// of the same thing. The safety layer (and, for a residual agent, the
/// prior it is added to) is part of that MDP's dynamics, not of the action.
/// - A residual agent (`ours` with residual combination) acts with its
///   residual: the policy's action when it took part, zero where the prior
///   acted alone (prior + 0 is what ran).
/// - Any other agent acts with the action that drove the step (the
///   prior's or the policy's), clamped to [-1, 1] as the command reads it.
pub fn learned_action(
    residual_agent: bool,
    controller: Controller,
    action: &[f32],
    policy_action: &[f32],
) -> Vec<f32> {
    let clamp = |a: &[f32]| a.iter().map(|x| x.clamp(-1.0, 1.0)).collect();
    match (residual_agent, controller) {
        (true, Controller::Residual) => clamp(policy_action),
        (true, _) => vec![0.0; action.len()],
        (false, _) => clamp(action),
    }
}

/// The goal cycle: goals in turn, `trajectories_per_goal` episodes each.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GoalCycle {
    goals: usize,
    trajectories_per_goal: u64,
    current: usize,
    done_for_current: u64,
    cycles: u64,
}

impl GoalCycle {
    /// A cycle over `goals` goals (at least one), starting at goal 0.
    pub fn new(goals: usize, trajectories_per_goal: u64) -> Self {
        Self {
            goals: goals.max(1),
            trajectories_per_goal: trajectories_per_goal.max(1),
            current: 0,
            done_for_current: 0,
            cycles: 0,
        }
    }

    /// The goal being practised.
    pub fn current(&self) -> usize {
        self.current
    }

    /// Goal switches so far.
    pub fn switches(&self) -> u64 {
        self.cycles
    }

    /// Records a finished trajectory; returns the new goal when it switches:
    /// after `trajectories_per_goal` trajectories, or at once when this one
    /// `reached` the goal (Algorithm 1's optional break: practising again
    /// from the goal itself would be no practice).
    pub fn trajectory_done(&mut self, reached: bool) -> Option<usize> {
        self.done_for_current += 1;
        if self.done_for_current < self.trajectories_per_goal && !reached {
            return None;
        }
        self.done_for_current = 0;
        self.current = (self.current + 1) % self.goals;
        self.cycles += 1;
        Some(self.current)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_residual_agent_learns_its_residual_and_others_what_drove_the_step() {
        let (prior, policy) = ([0.8, -0.75], [0.5, 1.5]);
        let (sum, c) = compose(PolicyMode::Residual, 3, &prior, &policy);
        assert_eq!(sum, vec![1.0, 0.75]);
        // The residual agent: its own output, clamped; zero where the prior
        // acted alone.
        assert_eq!(learned_action(true, c, &sum, &policy), vec![0.5, 1.0]);
        assert_eq!(
            learned_action(true, Controller::Prior, &prior, &policy),
            vec![0.0, 0.0]
        );
        // Sequential: the prior's action in its steps, the policy's after.
        let seq = PolicyMode::Sequential { prior_steps: 2 };
        let (a, c) = compose(seq, 0, &prior, &policy);
        assert_eq!(learned_action(false, c, &a, &policy), vec![0.8, -0.75]);
        let (a, c) = compose(seq, 5, &prior, &policy);
        assert_eq!(learned_action(false, c, &a, &policy), vec![0.5, 1.0]);
    }

    #[test]
    fn sequential_hands_over_after_the_prior_steps() {
        let mode = PolicyMode::Sequential { prior_steps: 3 };
        let prior = [0.5, -0.5];
        let policy = [0.1, 0.2];
        for step in 0..3 {
            assert_eq!(
                compose(mode, step, &prior, &policy),
                (prior.to_vec(), Controller::Prior)
            );
        }
        assert_eq!(
            compose(mode, 3, &prior, &policy),
            (policy.to_vec(), Controller::Policy)
        );
    }

    #[test]
    fn a_stalled_prior_hands_over_after_its_stalled_step() {
        let mode = PolicyMode::Sequential { prior_steps: 8 };
        let (prior, policy) = ([0.5, -0.5], [0.1, 0.2]);
        let stalled = mode.after_stall(2);
        assert_eq!(stalled, PolicyMode::Sequential { prior_steps: 3 });
        assert_eq!(compose(stalled, 2, &prior, &policy).1, Controller::Prior);
        assert_eq!(compose(stalled, 3, &prior, &policy).1, Controller::Policy);
        // A stall after the prior's turn changes nothing; other modes none.
        assert_eq!(mode.after_stall(12), mode);
        assert_eq!(PolicyMode::Residual.after_stall(0), PolicyMode::Residual);
    }

    #[test]
    fn a_prior_stalls_when_it_asks_to_move_and_the_object_stays() {
        let push = [0.6, 1.0, 0.0, 0.0, 0.0];
        assert!(prior_stalled(&push, [4.0, 2.5], [4.01, 2.49], 0.05));
        assert!(
            !prior_stalled(&push, [4.0, 2.5], [4.1, 2.5], 0.05),
            "it moved"
        );
        // Standing still (a prior at its goal) is not a stall.
        let still = [0.1, 0.0, -0.2, 0.0, 0.0];
        assert!(!prior_stalled(&still, [4.0, 2.5], [4.0, 2.5], 0.05));
        // A turn alone asks for motion.
        assert!(prior_stalled(
            &[0.0, 0.0, 0.5],
            [4.0, 2.5],
            [4.0, 2.5],
            0.05
        ));
        assert!(
            !prior_stalled(&push, [4.0, 2.5], [4.0, 2.5], 0.0),
            "0: never"
        );
    }

    #[test]
    fn residual_adds_and_clips() {
        let (action, controller) = compose(
            PolicyMode::Residual,
            0,
            &[0.8, -0.3, 0.0],
            &[0.5, -0.9, 0.25],
        );
        assert_eq!(controller, Controller::Residual);
        assert_eq!(action, vec![1.0, -1.0, 0.25]);
        let (action, _) = compose(PolicyMode::Separate, 5, &[0.8], &[-0.2]);
        assert_eq!(action, vec![-0.2]);
    }

    #[test]
    fn the_goal_switches_after_k_trajectories_and_wraps() {
        let mut cycle = GoalCycle::new(2, 3);
        let switches: Vec<Option<usize>> = (0..7).map(|_| cycle.trajectory_done(false)).collect();
        assert_eq!(
            switches,
            vec![None, None, Some(1), None, None, Some(0), None]
        );
        assert_eq!(cycle.current(), 0);
        assert_eq!(cycle.switches(), 2);
    }

    #[test]
    fn a_trajectory_that_reaches_the_goal_switches_it_at_once() {
        let mut cycle = GoalCycle::new(2, 5);
        assert_eq!(cycle.trajectory_done(false), None);
        assert_eq!(cycle.trajectory_done(true), Some(1));
        // The count starts again for the new goal.
        let next: Vec<Option<usize>> = (0..5).map(|_| cycle.trajectory_done(false)).collect();
        assert_eq!(next, vec![None, None, None, None, Some(0)]);
        assert_eq!(cycle.switches(), 2);
    }
}
