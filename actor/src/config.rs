//! The `[actor]` section of a task file: where the robot bridge and the
//! reward server are, how prior and policy share control, the goal cycle,
//! the collision map's obstacles, the safety margin, and the retry budgets.

use std::path::Path;

use serde::Deserialize;
use shm_schemas::config::{ConfigError, invalid, load_validated};

/// Which controllers act (the paper's comparison).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum RunMode {
    /// Prior and policy, combined as `policy_mode` says.
    #[default]
    Ours,
    /// The policy alone (random until weights arrive).
    OnlyRl,
    /// The prior alone.
    OnlyPrior,
}

impl RunMode {
    /// The mode called `name` (`ours`, `only-rl`, `only-prior`).
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "ours" => Some(Self::Ours),
            "only-rl" => Some(Self::OnlyRl),
            "only-prior" => Some(Self::OnlyPrior),
            _ => None,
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

/// The `[actor]` section.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActorConfig {
    /// The robot bridge, `host:port`.
    pub bridge: String,
    /// The reward server, `host:port`.
    pub reward: String,
    /// Which controllers act.
    pub mode: RunMode,
    /// How prior and policy share control in `ours`.
    pub combine: Combine,
    /// Sequential: steps the prior controls first (the paper's L).
    pub prior_steps: u32,
    /// Separate: prior episodes collected before the policy's.
    pub prior_episodes: u64,
    /// Episodes per goal before the goal cycle switches (the paper's K).
    pub episodes_per_goal: u64,
    /// Stop an episode early once a step meets the success condition.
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
    /// Sweeping: the prior keeps the broom within this of the bag, metres.
    pub sweep_radius_m: f64,
    /// Sweeping: where the resetting robot drops the bag, `[x0, y0, x1, y1]`.
    pub reset_region: [f64; 4],
    /// Sweeping: where the resetting robot waits between resets `[x, y, yaw]`.
    pub reset_home: [f64; 3],
    /// Seed of the actor's sampling (planner, policy, priors).
    pub seed: u64,
}

impl Default for ActorConfig {
    fn default() -> Self {
        Self {
            bridge: "127.0.0.1:50061".into(),
            reward: "127.0.0.1:50062".into(),
            mode: RunMode::Ours,
            combine: Combine::Sequential,
            prior_steps: 8,
            prior_episodes: 20,
            episodes_per_goal: 5,
            early_stop: true,
            table: None,
            safety_margin_m: 0.1,
            grasp_attempts: 3,
            reward_attempts: 5,
            reward_backoff_ms: 200,
            sweep_radius_m: 0.5,
            reset_region: [1.0, 1.0, 2.5, 4.0],
            reset_home: [4.6, 0.8, std::f64::consts::PI],
            seed: 0,
        }
    }
}

impl ActorConfig {
    /// Reads and checks `[actor]` of a task file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        load_validated(path, "actor", Self::validate)
    }

    /// Checks every field; `path` names the file in errors.
    pub fn validate(&self, path: &Path) -> Result<(), ConfigError> {
        let bad = |key, value: String, reason| Err(invalid(path, "actor", key, value, reason));
        for (key, addr) in [("bridge", &self.bridge), ("reward", &self.reward)] {
            if addr.trim().is_empty() || !addr.contains(':') {
                return bad(key, addr.clone(), "must be host:port");
            }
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
