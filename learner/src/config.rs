//! The `[learner]` section of a task file: the paper's hyperparameter
//! table plus the per-task values (#MinQ, temperature lr / init, target
//! entropy), network sizes and replay capacity.

use std::path::Path;

use serde::Deserialize;
use shm_schemas::config::{ConfigError, invalid};
use taskfile::{TaskFile, TaskFileError};

use crate::nets::Precision;
use crate::rlpd::RlpdConfig;

/// The `[learner]` section.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LearnerConfig {
    /// Minibatch size.
    pub batch_size: i64,
    /// Update-to-data ratio: critic steps per transition received.
    pub utd: i64,
    /// Discount.
    pub discount: f64,
    /// Polyak rate.
    pub tau: f64,
    /// Actor learning rate.
    pub actor_lr: f64,
    /// Critic learning rate.
    pub critic_lr: f64,
    /// Temperature learning rate.
    pub temp_lr: f64,
    /// Initial temperature.
    pub init_temperature: f64,
    /// Target entropy.
    pub target_entropy: f64,
    /// Critic ensemble size.
    pub critics: i64,
    /// Target critics minimised over.
    pub min_q: i64,
    /// Hidden widths of actor and critic.
    pub hidden: Vec<i64>,
    /// Width of the vector encoding.
    pub vector_latent: i64,
    /// Conv channels of the image encoders.
    pub conv_channels: i64,
    /// Latent per image source.
    pub image_latent: i64,
    /// DrQ random-shift padding (0: off).
    pub shift_pad: i64,
    /// fp32 or bf16 matrix products (`"fp32"` or `"bf16"`).
    pub precision: Precision,
    /// Transitions each replay buffer holds.
    pub replay_capacity: usize,
    /// Seed of networks and sampling.
    pub seed: u64,
    /// Transitions received before the first update.
    pub warmup: u64,
    /// Updates the learner may owe before the actors wait for it (the
    /// rate limiter's error buffer; see `shm_schemas::progress`). About an
    /// episode: the learner keeps working while the robots reset or walk.
    pub insert_slack: u64,
    /// Updates between two published weight versions.
    pub publish_every: u64,
    /// Updates between two checkpoints (one is also written at shutdown).
    pub checkpoint_every: u64,
    /// Weight of the behaviour-cloning term in the actor's loss (0, the
    /// default: none, the paper's RLPD; see `RlpdConfig::bc_weight`).
    pub bc_weight: f64,
}

impl Default for LearnerConfig {
    fn default() -> Self {
        let r = RlpdConfig::default();
        Self {
            batch_size: r.batch_size,
            utd: r.utd,
            discount: r.discount,
            tau: r.tau,
            actor_lr: r.actor_lr,
            critic_lr: r.critic_lr,
            temp_lr: r.temp_lr,
            init_temperature: r.init_temperature,
            target_entropy: r.target_entropy,
            critics: r.critics,
            min_q: r.min_q,
            hidden: r.hidden,
            vector_latent: 64,
            conv_channels: 32,
            image_latent: 50,
            shift_pad: r.shift_pad,
            precision: Precision::Fp32,
            replay_capacity: 200_000,
            seed: 0,
            warmup: 256,
            insert_slack: 16,
            publish_every: 10,
            checkpoint_every: 1000,
            bc_weight: r.bc_weight,
        }
    }
}

impl LearnerConfig {
    /// Reads the task file at `path` (all of it, checked) and returns its
    /// `[learner]`.
    pub fn load(path: &Path) -> Result<Self, TaskFileError> {
        Ok(Self::from_task(&TaskFile::load(path)?)?)
    }

    /// `[learner]` of a task file already read.
    pub fn from_task(file: &TaskFile) -> Result<Self, ConfigError> {
        file.component("learner", Self::validate)
    }

    /// Checks ranges; `path` names the file in errors.
    pub fn validate(&self, path: &Path) -> Result<(), ConfigError> {
        let invalid =
            |key, value: String, reason| Err(invalid(path, "learner", key, value, reason));
        let positive_ints = [
            ("batch_size", self.batch_size),
            ("utd", self.utd),
            ("critics", self.critics),
            ("min_q", self.min_q),
            ("vector_latent", self.vector_latent),
            ("conv_channels", self.conv_channels),
            ("image_latent", self.image_latent),
        ];
        for (key, value) in positive_ints {
            if value < 1 {
                return invalid(key, value.to_string(), "must be at least 1");
            }
        }
        if self.min_q > self.critics {
            return invalid(
                "min_q",
                self.min_q.to_string(),
                "cannot exceed the number of critics",
            );
        }
        for (key, value) in [
            ("actor_lr", self.actor_lr),
            ("critic_lr", self.critic_lr),
            ("temp_lr", self.temp_lr),
            ("init_temperature", self.init_temperature),
        ] {
            if !(value > 0.0 && value.is_finite()) {
                return invalid(key, value.to_string(), "must be a positive number");
            }
        }
        if !(0.0..=1.0).contains(&self.discount) {
            return invalid(
                "discount",
                self.discount.to_string(),
                "must be within 0..=1",
            );
        }
        if !(self.tau > 0.0 && self.tau <= 1.0) {
            return invalid("tau", self.tau.to_string(), "must be within (0, 1]");
        }
        if !self.target_entropy.is_finite() {
            return invalid(
                "target_entropy",
                self.target_entropy.to_string(),
                "must be finite",
            );
        }
        if self.hidden.is_empty() || self.hidden.iter().any(|h| *h < 1) {
            return invalid(
                "hidden",
                format!("{:?}", self.hidden),
                "must list at least one positive width",
            );
        }
        if !(0..=16).contains(&self.shift_pad) {
            return invalid(
                "shift_pad",
                self.shift_pad.to_string(),
                "must be within 0..=16",
            );
        }
        if !(self.bc_weight >= 0.0 && self.bc_weight.is_finite()) {
            return invalid(
                "bc_weight",
                self.bc_weight.to_string(),
                "must be a finite number, 0 or more",
            );
        }
        if self.checkpoint_every == 0 {
            return invalid("checkpoint_every", "0".to_owned(), "must be at least 1");
        }
        if !(1..=1_000_000).contains(&self.insert_slack) {
            // 0 would stop both sides: the learner waits for an insert the
            // actors may not make until it has updated.
            return invalid(
                "insert_slack",
                self.insert_slack.to_string(),
                "must be within 1..=1000000",
            );
        }
        if self.publish_every == 0 {
            return invalid("publish_every", "0".to_owned(), "must be at least 1");
        }
        if self.replay_capacity < self.batch_size as usize {
            return invalid(
                "replay_capacity",
                self.replay_capacity.to_string(),
                "must hold at least one batch",
            );
        }
        Ok(())
    }

    /// The update's hyperparameters.
    pub fn rlpd(&self) -> RlpdConfig {
        RlpdConfig {
            batch_size: self.batch_size,
            utd: self.utd,
            discount: self.discount,
            tau: self.tau,
            actor_lr: self.actor_lr,
            critic_lr: self.critic_lr,
            temp_lr: self.temp_lr,
            init_temperature: self.init_temperature,
            target_entropy: self.target_entropy,
            critics: self.critics,
            min_q: self.min_q,
            hidden: self.hidden.clone(),
            backup_entropy: true,
            shift_pad: self.shift_pad,
            precision: self.precision,
            batched_critics: true,
            bc_weight: self.bc_weight,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shm_schemas::config::parse_section;

    fn parse(text: &str) -> Result<LearnerConfig, ConfigError> {
        let path = Path::new("tasks/fixture.toml");
        let c: LearnerConfig = parse_section(path, text, "learner")?;
        c.validate(path)?;
        Ok(c)
    }

    #[test]
    fn the_paper_values_are_the_defaults() {
        let c = parse("").expect("defaults");
        assert_eq!((c.batch_size, c.utd, c.critics), (256, 4, 10));
        assert_eq!((c.actor_lr, c.critic_lr), (3e-4, 3e-4));
        assert_eq!(c.hidden, vec![256, 256]);
    }

    #[test]
    fn per_task_values_are_read() {
        let c = parse(
            "[learner]\nmin_q = 1\ntemp_lr = 1e-3\ninit_temperature = 0.1\ntarget_entropy = -2.0\nprecision = \"bf16\"\n",
        )
        .expect("valid");
        let r = c.rlpd();
        assert_eq!((r.min_q, r.temp_lr, r.init_temperature), (1, 1e-3, 0.1));
        assert_eq!(r.precision, Precision::Bf16);
        assert_eq!(r.bc_weight, 0.0, "no behaviour cloning unless asked for");
        let r = parse("[learner]\nbc_weight = 0.4\n").expect("valid").rlpd();
        assert_eq!(r.bc_weight, 0.4);
    }

    #[test]
    fn bad_values_name_file_and_key() {
        for (text, needle) in [
            ("[learner]\nmin_q = 11\n", "min_q = 11"),
            ("[learner]\nutd = 0\n", "utd = 0"),
            ("[learner]\ndiscount = 1.5\n", "discount = 1.5"),
            ("[learner]\nhidden = []\n", "hidden = []"),
            ("[learner]\nprecision = \"fp8\"\n", "fp8"),
            ("[learner]\nbatchsize = 3\n", "batchsize"),
            ("[learner]\nbc_weight = -0.5\n", "bc_weight = -0.5"),
            ("[learner]\nbc_weight = nan\n", "bc_weight = NaN"),
        ] {
            let msg = parse(text).expect_err(text).to_string();
            assert!(msg.contains(needle), "{text}: {msg}");
            assert!(msg.contains("tasks/fixture.toml"), "{msg}");
        }
    }
}
