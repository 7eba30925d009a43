//! The learning or resetting robot's counters, written as
//! `actor-<robot>.json` (or `eval-<robot>.json`) at exit; the tests crate
//! and launch read them by field name.

use serde::Serialize;

use super::links::{StageTimes, WalkCounts};
use crate::policy::WeightsCounters;

/// Counters of one actor, written as JSON at exit.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Summary {
    /// Robot name.
    pub robot: String,
    /// `learn` or `reset`.
    pub role: String,
    /// `ours`, `only-rl`, `only-prior`.
    pub mode: String,
    /// Episodes run to their end (or early stop).
    pub episodes: u64,
    /// Episodes that succeeded.
    pub successes: u64,
    /// Episodes ended early because no reward could be had.
    pub truncated_no_reward: u64,
    /// Episodes skipped: the object could not be found or grasped.
    pub skipped: u64,
    /// Transitions delivered to the learner.
    pub sent: u64,
    /// Transitions the transport could not deliver.
    pub dropped: u64,
    /// Transitions sent again to a learner that restarted.
    pub resent: u64,
    /// Transitions sent that the learner had not confirmed as durable when
    /// this actor stopped (0 unless the learner was down at the end).
    pub unconfirmed: u64,
    /// Steps whose base command the safety layer clipped.
    pub safety_clips: u64,
    /// Grasp attempts that failed.
    pub grasp_failures: u64,
    /// Prior steps that stalled and ended the prior's turn early
    /// (`[actor] prior_stall_m`).
    pub prior_stalls: u64,
    /// Goal switches of the goal cycle.
    pub goal_switches: u64,
    /// Reset cycles requested (learn) or done (reset).
    pub resets: u64,
    /// Reset requests that failed or timed out.
    pub reset_failures: u64,
    /// Newest policy version applied, weight updates applied and refused
    /// (`weights_version`, `weights_applied`, `weights_refused`).
    #[serde(flatten)]
    pub weights: WeightsCounters,
    /// Eval: success rate of the episodes.
    pub eval_success_rate: Option<f64>,
    /// Times the object could not be found or grasped in `[actor]
    /// stuck_after` episodes in a row and the playpen put the scene back
    /// (on real robots: a person).
    pub interventions: u64,
    /// Times the actor waited for the learner (the update-to-data ratio).
    pub learner_waits: u64,
    /// How the auto-nav's walks ended (arrived, no_path, blocked,
    /// timed_out, other).
    pub walks: WalkCounts,
    /// Seconds spent per stage over the run (observe, motion, render,
    /// reward, policy, transport, learner_wait).
    pub stage_s: StageTimes,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_json_keeps_its_field_names_and_order() {
        let summary = Summary {
            robot: "spot-1".into(),
            weights: WeightsCounters {
                weights_version: 7,
                weights_applied: 2,
                weights_refused: 1,
            },
            eval_success_rate: Some(0.5),
            ..Summary::default()
        };
        assert_eq!(
            serde_json::to_string(&summary).expect("json"),
            "{\"robot\":\"spot-1\",\"role\":\"\",\"mode\":\"\",\"episodes\":0,\"successes\":0,\
             \"truncated_no_reward\":0,\"skipped\":0,\"sent\":0,\"dropped\":0,\"resent\":0,\"unconfirmed\":0,\
             \"safety_clips\":0,\"grasp_failures\":0,\"prior_stalls\":0,\"goal_switches\":0,\"resets\":0,\
             \"reset_failures\":0,\"weights_version\":7,\"weights_applied\":2,\
             \"weights_refused\":1,\"eval_success_rate\":0.5,\"interventions\":0,\
             \"learner_waits\":0,\"walks\":{\"arrived\":0,\"no_path\":0,\"blocked\":0,\
             \"timed_out\":0,\"other\":0},\"stage_s\":{\"observe\":0.0,\"planning\":0.0,\"motion\":0.0,\
             \"render\":0.0,\"reward\":0.0,\"policy\":0.0,\"transport\":0.0,\"learner_wait\":0.0}}"
        );
    }
}
