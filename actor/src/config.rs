//! The `[actor]` section of a task file: where the robot bridge and the
//! reward server are, how prior and policy share control, the goal cycle,
//! the collision map's obstacles, the safety margin, and the retry budgets.

use std::path::Path;

use serde::Deserialize;
use shm_schemas::config::{ConfigError, invalid};
use taskfile::{TaskFile, TaskFileError};

use crate::control::PolicyMode;

/// Which controllers act (the paper's comparison).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum RunMode {
    /// Prior and policy, combined as `policy_mode` says.
    #[default]
    Ours,
    /// The policy alone (random until weights arrive).
    OnlyRl,
    /// The prior alone.
    OnlyPrior,
    /// Offline RL baseline: in training the prior alone acts and every
    /// transition goes to the learner's prior-data buffer (the learner
    /// never sees online data); in eval the learned policy acts alone.
    OfflineRl,
}

impl RunMode {
    /// Every mode's name, as `from_name` takes them.
    pub const NAMES: [&'static str; 4] = ["ours", "only-rl", "only-prior", "offline-rl"];

    /// The mode called `name` (`ours`, `only-rl`, `only-prior`, `offline-rl`).
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "ours" => Some(Self::Ours),
            "only-rl" => Some(Self::OnlyRl),
            "only-prior" => Some(Self::OnlyPrior),
            "offline-rl" => Some(Self::OfflineRl),
            _ => None,
        }
    }

    /// Whether this mode acts with a policy during training (`eval`: false)
    /// or evaluation (`eval`: true).
    pub fn uses_policy(self, eval: bool) -> bool {
        match self {
            Self::Ours | Self::OnlyRl => true,
            Self::OnlyPrior => false,
            Self::OfflineRl => eval,
        }
    }
}

/// How prior and policy are combined in `ours` (the paper's table).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Combine {
    /// Prior episodes first (the prior-data buffer), then the policy.
    Separate,
    /// The prior for `prior_steps` steps, then the policy.
    #[default]
    Sequential,
    /// Prior action + policy action, clipped.
    Residual,
}

/// Who acts in one episode, and where its transitions go.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EpisodeControl {
    /// How the policy takes part (None: the prior alone).
    pub policy: Option<PolicyMode>,
    /// The episode's transitions go to the learner's prior-data buffer.
    pub prior_data: bool,
}

/// The `[actor]` section.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActorConfig {
    /// The robot bridge, `host:port`.
    pub bridge: String,
    /// The reward server, `host:port`.
    pub reward: String,
    /// The file holding the robot bridge's bearer token (none: it needs
    /// none; launch writes one per run).
    pub bridge_token_file: Option<std::path::PathBuf>,
    /// The file holding the reward server's bearer token.
    pub reward_token_file: Option<std::path::PathBuf>,
    /// The CA certificate (PEM) that signed the robot bridge's TLS
    /// certificate (none: plain HTTP/2, for loopback).
    pub bridge_ca_file: Option<std::path::PathBuf>,
    /// The CA certificate that signed the reward server's.
    pub reward_ca_file: Option<std::path::PathBuf>,
    /// Which controllers act.
    pub mode: RunMode,
    /// How prior and policy share control in `ours`.
    pub combine: Combine,
    /// Sequential: steps the prior controls first (the paper's L).
    pub prior_steps: u32,
    /// Sequential: the policy takes over at once, before `prior_steps`,
    /// after a prior step that asked the base to move and left the
    /// object's estimate within this distance of where it was, metres (a
    /// chair jammed against the table: the prior's model does not know
    /// the chair, and would push on for the rest of its steps). 0: the
    /// prior keeps all of its steps.
    pub prior_stall_m: f64,
    /// Separate: prior episodes collected before the policy's.
    pub prior_episodes: u64,
    /// Episodes per goal before the goal cycle switches (the paper's K);
    /// in practice, with several goals, an episode that reaches the goal
    /// switches it at once (Algorithm 1's break, after the episode).
    pub episodes_per_goal: u64,
    /// Chairs: stop an episode at the first step that meets the success
    /// condition. Off by default, as in the paper's Algorithm 1, where an
    /// episode runs its whole horizon and only the goal switches after a
    /// success: stopping there ends the learner's episode on a terminal
    /// with the success reward alone, so every positive reward the steps
    /// after it would have earned is lost, and the critic learns to stay
    /// just short of the goal. Sweeping and the dustpan end by their own
    /// rules.
    pub early_stop: bool,
    /// Table top of the collision map `[x, y, half_x, half_y]` (none: no
    /// table): the prior's simplified model knows only this and the pen.
    pub table: Option<[f64; 4]>,
    /// Margin the safety layer keeps between the footprint and the
    /// railings or the table, metres.
    pub safety_margin_m: f64,
    /// Grasp attempts (each after a fresh estimate and approach) before
    /// the actor moves on to the next goal.
    pub grasp_attempts: u32,
    /// Reward-server calls tried per step before the episode is truncated.
    pub reward_attempts: u32,
    /// First back-off between reward-server attempts, milliseconds
    /// (doubled after each).
    pub reward_backoff_ms: u64,
    /// Episodes in a row skipped (the object not found or not grasped),
    /// or, when sweeping, the resetting robot's failed tries in a row to
    /// bring the bag back, after which the playpen puts the scene back (an
    /// intervention, counted); 0 never.
    pub stuck_after: u32,
    /// Sweeping: the prior keeps the broom within this of the bag, metres.
    pub sweep_radius_m: f64,
    /// Sweeping: where the resetting robot drops the bag, `[x0, y0, x1, y1]`.
    pub reset_region: [f64; 4],
    /// Sweeping: where the resetting robot waits between resets `[x, y, yaw]`.
    pub reset_home: [f64; 3],
    /// Seed of the actor's sampling (planner, policy, priors).
    pub seed: u64,
    /// When the actor waits for the learner to hold the update-to-data
    /// ratio: `auto` (before every transition in the playpen, between
    /// episodes on real robots), `step`, `episode` or `never`.
    pub wait_for_learner: crate::pace::WaitForLearner,
}

impl Default for ActorConfig {
    fn default() -> Self {
        Self {
            bridge: "127.0.0.1:50061".into(),
            reward: "127.0.0.1:50062".into(),
            bridge_token_file: None,
            reward_token_file: None,
            bridge_ca_file: None,
            reward_ca_file: None,
            mode: RunMode::Ours,
            combine: Combine::Sequential,
            prior_steps: 8,
            prior_stall_m: 0.0,
            prior_episodes: 20,
            episodes_per_goal: 5,
            early_stop: false,
            table: None,
            safety_margin_m: 0.1,
            grasp_attempts: 3,
            reward_attempts: 5,
            reward_backoff_ms: 200,
            stuck_after: 3,
            sweep_radius_m: 0.5,
            reset_region: [1.0, 1.0, 2.5, 4.0],
            reset_home: [4.6, 0.8, std::f64::consts::PI],
            seed: 0,
            wait_for_learner: crate::pace::WaitForLearner::Auto,
        }
    }
}

impl ActorConfig {
    /// Who acts in episode `episode` (counted from 0) under this mode:
    /// `ours` runs `prior_episodes` prior-only episodes first when combining
    /// separately, and the prior alone until weights arrive (except a
    /// residual agent, whose random residual explores as only RL does from
    /// the start); offline RL
    /// collects with the prior alone and evaluates the policy alone; eval
    /// never runs prior-data episodes.
    pub fn episode_control(&self, episode: u64, eval: bool, no_weights: bool) -> EpisodeControl {
        let separate_prior = self.mode == RunMode::Ours
            && self.combine == Combine::Separate
            && episode < self.prior_episodes
            && !eval;
        let offline_data = self.mode == RunMode::OfflineRl && !eval;
        let policy = match (self.mode, self.combine) {
            (RunMode::OnlyPrior, _) => None,
            (RunMode::OfflineRl, _) if offline_data => None,
            (RunMode::OfflineRl | RunMode::OnlyRl, _) => Some(PolicyMode::Separate),
            // A residual agent explores from its first step, as only RL
            // does: its residual is random until weights come (the prior
            // plus nothing would only teach it what standing still earns).
            (RunMode::Ours, Combine::Residual) => Some(PolicyMode::Residual),
            (RunMode::Ours, _) if no_weights || separate_prior => None,
            (RunMode::Ours, Combine::Separate) => Some(PolicyMode::Separate),
            (RunMode::Ours, Combine::Sequential) => Some(PolicyMode::Sequential {
                prior_steps: self.prior_steps,
            }),
        };
        EpisodeControl {
            policy,
            prior_data: separate_prior || offline_data,
        }
    }

    /// Whether practice needs the scene put back after `stuck_in_a_row`
    /// skipped episodes, or failed resets, in a row: in training only (an
    /// evaluation reports what it meets), after `stuck_after` of them, for every task
    /// (a sweep whose bag neither robot can see, or that lies where the
    /// resetting robot cannot pick it up, would otherwise stall the run).
    pub fn needs_intervention(&self, eval: bool, stuck_in_a_row: u32) -> bool {
        !eval && self.stuck_after > 0 && stuck_in_a_row >= self.stuck_after
    }

    /// Reads the task file at `path` (all of it, checked) and returns its
    /// `[actor]`.
    pub fn load(path: &Path) -> Result<Self, TaskFileError> {
        Ok(Self::from_task(&TaskFile::load(path)?)?)
    }

    /// `[actor]` of a task file already read.
    pub fn from_task(file: &TaskFile) -> Result<Self, ConfigError> {
        file.component("actor", Self::validate)
    }

    /// Checks every field; `path` names the file in errors.
    pub fn validate(&self, path: &Path) -> Result<(), ConfigError> {
        let bad = |key, value: String, reason| Err(invalid(path, "actor", key, value, reason));
        for (key, addr) in [("bridge", &self.bridge), ("reward", &self.reward)] {
            if addr.trim().is_empty() || !addr.contains(':') {
                return bad(key, addr.clone(), "must be host:port");
            }
        }
        if !(self.prior_stall_m.is_finite() && (0.0..=1.0).contains(&self.prior_stall_m)) {
            return bad(
                "prior_stall_m",
                self.prior_stall_m.to_string(),
                "must be within 0..=1 (0: the prior keeps all its steps)",
            );
        }
        if self.episodes_per_goal == 0 {
            return bad("episodes_per_goal", "0".into(), "must be at least 1");
        }
        if !(self.safety_margin_m.is_finite() && (0.0..=1.0).contains(&self.safety_margin_m)) {
            return bad(
                "safety_margin_m",
                self.safety_margin_m.to_string(),
                "must be within 0..=1",
            );
        }
        if self.grasp_attempts == 0 || self.reward_attempts == 0 {
            return bad(
                "grasp_attempts",
                format!(
                    "{} / reward_attempts {}",
                    self.grasp_attempts, self.reward_attempts
                ),
                "must be at least 1",
            );
        }
        if let Some(t) = self.table
            && (t.iter().any(|v| !v.is_finite()) || t[2] <= 0.0 || t[3] <= 0.0)
        {
            return bad(
                "table",
                format!("{t:?}"),
                "must be [x, y, half_x, half_y], positive halves",
            );
        }
        let r = self.reset_region;
        if r.iter().any(|v| !v.is_finite()) || r[2] <= r[0] || r[3] <= r[1] {
            return bad(
                "reset_region",
                format!("{r:?}"),
                "must be [x0, y0, x1, y1] with x1 > x0, y1 > y0",
            );
        }
        if !(self.sweep_radius_m.is_finite() && self.sweep_radius_m > 0.0) {
            return bad(
                "sweep_radius_m",
                self.sweep_radius_m.to_string(),
                "must be positive",
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scene_is_put_back_after_stuck_after_skips_in_training_only() {
        let cfg = ActorConfig::default();
        assert_eq!(cfg.stuck_after, 3);
        assert!(!cfg.needs_intervention(false, 2));
        assert!(cfg.needs_intervention(false, 3));
        assert!(cfg.needs_intervention(false, 7));
        assert!(
            !cfg.needs_intervention(true, 7),
            "an evaluation reports what it meets"
        );
        let never = ActorConfig {
            stuck_after: 0,
            ..ActorConfig::default()
        };
        assert!(!never.needs_intervention(false, 100));
    }

    #[test]
    fn a_prior_stall_distance_outside_0_to_1_is_refused_by_name() {
        let path = Path::new("deploy/tasks/chair-tablemiddle.toml");
        for bad in [-0.01, 1.5, f64::NAN] {
            let cfg = ActorConfig {
                prior_stall_m: bad,
                ..ActorConfig::default()
            };
            let e = cfg.validate(path).expect_err("refused").to_string();
            assert!(
                e.contains("prior_stall_m") && e.contains(&bad.to_string()),
                "{e}"
            );
        }
        for good in [0.0, 0.05, 1.0] {
            let cfg = ActorConfig {
                prior_stall_m: good,
                ..ActorConfig::default()
            };
            assert!(cfg.validate(path).is_ok(), "{good}");
        }
    }

    fn with(mode: RunMode, combine: Combine) -> ActorConfig {
        ActorConfig {
            mode,
            combine,
            prior_episodes: 2,
            prior_steps: 8,
            ..ActorConfig::default()
        }
    }

    #[test]
    fn every_mode_has_its_name() {
        for name in RunMode::NAMES {
            assert!(RunMode::from_name(name).is_some(), "{name}");
        }
        assert_eq!(RunMode::from_name("offline-rl"), Some(RunMode::OfflineRl));
        assert_eq!(RunMode::from_name("offline"), None);
    }

    #[test]
    fn offline_rl_collects_with_the_prior_into_prior_data_and_evaluates_the_policy() {
        let cfg = with(RunMode::OfflineRl, Combine::Sequential);
        for episode in [0, 5, 500] {
            let train = cfg.episode_control(episode, false, false);
            assert_eq!(train.policy, None, "the prior alone collects");
            assert!(train.prior_data, "never online data");
        }
        let eval = cfg.episode_control(0, true, false);
        assert_eq!(eval.policy, Some(PolicyMode::Separate), "the policy alone");
        assert!(!eval.prior_data);
        assert!(!RunMode::OfflineRl.uses_policy(false));
        assert!(RunMode::OfflineRl.uses_policy(true));
    }

    #[test]
    fn ours_and_the_baselines_pick_their_controllers() {
        // Separate: prior-data episodes first, then the policy alone.
        let sep = with(RunMode::Ours, Combine::Separate);
        let first = sep.episode_control(0, false, false);
        assert_eq!((first.policy, first.prior_data), (None, true));
        let later = sep.episode_control(2, false, false);
        assert_eq!(
            (later.policy, later.prior_data),
            (Some(PolicyMode::Separate), false)
        );
        // Eval runs no prior-data episodes.
        assert_eq!(
            sep.episode_control(0, true, false).policy,
            Some(PolicyMode::Separate)
        );
        // Sequential: without weights the prior acts alone.
        let seq = with(RunMode::Ours, Combine::Sequential);
        assert_eq!(
            seq.episode_control(0, false, false).policy,
            Some(PolicyMode::Sequential { prior_steps: 8 })
        );
        assert_eq!(seq.episode_control(0, false, true).policy, None);
        assert_eq!(
            with(RunMode::Ours, Combine::Residual)
                .episode_control(9, false, false)
                .policy,
            Some(PolicyMode::Residual)
        );
        // A residual agent's random residual explores before weights come.
        assert_eq!(
            with(RunMode::Ours, Combine::Residual)
                .episode_control(0, false, true)
                .policy,
            Some(PolicyMode::Residual)
        );
        let only_rl = with(RunMode::OnlyRl, Combine::Residual).episode_control(0, false, true);
        assert_eq!(
            (only_rl.policy, only_rl.prior_data),
            (Some(PolicyMode::Separate), false)
        );
        let only_prior =
            with(RunMode::OnlyPrior, Combine::Residual).episode_control(0, true, false);
        assert_eq!((only_prior.policy, only_prior.prior_data), (None, false));
    }
}
