//! RLPD (SAC with a critic ensemble, in-target minimisation over a random
//! subset, LayerNorm critics, symmetric sampling) with DrQ's random shift.
//!
//! One [`Rlpd::update`] takes `utd * batch_size` transitions: `utd` critic
//! steps on consecutive minibatches (each followed by a Polyak update of the
//! target critic), then one actor step and one temperature step on the last
//! minibatch, as the RLPD reference does.

use rand::SeedableRng;
use rand::rngs::StdRng;
use rand::seq::index::sample as sample_indices;
use tch::{Device, Kind, Tensor, nn};

use crate::fused::{self, FusedOpError};
use crate::nets::Precision;
use crate::nets::encoder::{EncoderSpec, ObsBatch, ObsEncoder, random_shift};
use crate::nets::ensemble::{CriticEnsemble, Critics, LoopedCritics};
use crate::optim::Adam;
use crate::policy::Policy;

/// Hyperparameters of the update (the paper's tables; per task from config).
#[derive(Debug, Clone, PartialEq)]
pub struct RlpdConfig {
    /// Minibatch size.
    pub batch_size: i64,
    /// Critic steps per update (update-to-data ratio).
    pub utd: i64,
    /// Discount.
    pub discount: f64,
    /// Polyak rate of the target critic.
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
    /// Critics in the ensemble.
    pub critics: i64,
    /// Target critics minimised over (#MinQ).
    pub min_q: i64,
    /// Hidden widths of actor and critic MLPs.
    pub hidden: Vec<i64>,
    /// Subtract the entropy term in the TD target.
    pub backup_entropy: bool,
    /// DrQ random-shift padding in pixels (0: no augmentation).
    pub shift_pad: i64,
    /// fp32 or bf16 matrix products.
    pub precision: Precision,
    /// Critic ensemble as one batched computation (true) or a loop of modules.
    pub batched_critics: bool,
    /// Weight of a behaviour-cloning term in the actor's loss (TD3+BC,
    /// Fujimoto and Gu 2021): the mean squared distance between the
    /// policy's sampled action and the batch's stored one, times the
    /// batch's mean |Q| so that the weight does not depend on the reward's
    /// scale (TD3+BC's alpha of 2.5 is 0.4 here). 0, the default, is
    /// RLPD's update as the paper runs it. For offline RL, whose critics
    /// are never corrected on the policy's own actions.
    pub bc_weight: f64,
}

impl Default for RlpdConfig {
    fn default() -> Self {
        Self {
            batch_size: 256,
            utd: 4,
            discount: 0.99,
            tau: 0.005,
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            temp_lr: 1e-4,
            init_temperature: 0.1,
            target_entropy: -2.0,
            critics: 10,
            min_q: 2,
            hidden: vec![256, 256],
            backup_entropy: true,
            shift_pad: 4,
            precision: Precision::Fp32,
            batched_critics: true,
            bc_weight: 0.0,
        }
    }
}

/// A batch of transitions; rows are minibatch-major for `utd` steps.
#[derive(Debug)]
pub struct Batch {
    /// Observations.
    pub obs: ObsBatch,
    /// Actions `[B, A]` in [-1, 1].
    pub actions: Tensor,
    /// Rewards `[B]`.
    pub rewards: Tensor,
    /// 0 where the transition ended the episode in a terminal state, else 1.
    pub masks: Tensor,
    /// Next observations.
    pub next_obs: ObsBatch,
}

impl Batch {
    fn rows(&self, start: i64, len: i64) -> Batch {
        let narrow_obs = |o: &ObsBatch| ObsBatch {
            vectors: o.vectors.narrow(0, start, len),
            images: o.images.iter().map(|i| i.narrow(0, start, len)).collect(),
        };
        Batch {
            obs: narrow_obs(&self.obs),
            actions: self.actions.narrow(0, start, len),
            rewards: self.rewards.narrow(0, start, len),
            masks: self.masks.narrow(0, start, len),
            next_obs: narrow_obs(&self.next_obs),
        }
    }

    /// Rows in the batch.
    pub fn len(&self) -> i64 {
        self.actions.size()[0]
    }

    /// Whether the batch is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// What one update measured.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct UpdateInfo {
    /// Mean critic loss over the `utd` critic steps.
    pub critic_loss: f64,
    /// Actor loss.
    pub actor_loss: f64,
    /// Temperature after the step.
    pub temperature: f64,
    /// Policy entropy estimate (-mean log pi).
    pub entropy: f64,
    /// Mean Q of the sampled actions.
    pub q_mean: f64,
}

/// Why an update could not run.
#[derive(Debug, thiserror::Error)]
pub enum RlpdUpdateError {
    /// The batch has the wrong number of rows.
    #[error("update needs utd x batch_size = {expected} rows, got {got}")]
    BatchRows {
        /// `utd * batch_size`.
        expected: i64,
        /// Rows given.
        got: i64,
    },
    /// A loss became NaN or infinite.
    #[error("{which} loss is not finite ({value}) at update {update}")]
    NotFinite {
        /// Which loss.
        which: &'static str,
        /// Its value.
        value: f64,
        /// Update counter.
        update: u64,
    },
    /// An optimizer or Polyak step was refused by libtorch.
    #[error("update {update}: {source}")]
    Step {
        /// Update counter.
        update: u64,
        /// What libtorch said.
        source: FusedOpError,
    },
    /// DrQ's random shift refused the batch's images (not `[B, C, H, W]`).
    #[error("update {update}: the random shift of the batch's images: {source}")]
    Shift {
        /// Update counter.
        update: u64,
        /// What the shift said.
        source: FusedOpError,
    },
}

/// The TD target `r + discount * mask * (min_subset Q' - alpha * log pi(a'|s'))`;
/// `next_q_min` is already minimised over the random subset of target
/// critics, `entropy` carries `(log pi(a'|s'), alpha)` when the entropy term
/// is backed up.
pub fn td_target(
    rewards: &Tensor,
    masks: &Tensor,
    next_q_min: &Tensor,
    entropy: Option<(&Tensor, &Tensor)>,
    discount: f64,
) -> Tensor {
    let next_v = match entropy {
        Some((log_probs, alpha)) => next_q_min - alpha * log_probs,
        None => next_q_min.shallow_clone(),
    };
    rewards + discount * masks * next_v
}

/// Mean over members and rows of `(Q_i - target)^2`; `qs: [E, B]`, `target: [B]`.
pub fn critic_loss(qs: &Tensor, target: &Tensor) -> Tensor {
    (qs - target.unsqueeze(0)).square().mean(Kind::Float)
}

/// The RLPD agent: networks, targets, optimizers, temperature.
#[derive(Debug)]
pub struct Rlpd {
    config: RlpdConfig,
    device: Device,
    critic_vs: nn::VarStore,
    critic_encoder: ObsEncoder,
    critic: Critics,
    target_vs: nn::VarStore,
    target_encoder: ObsEncoder,
    target_critic: Critics,
    /// The target critic's variables and, in the same order, the critic's
    /// they follow (Polyak averaging).
    polyak_targets: Vec<Tensor>,
    polyak_sources: Vec<Tensor>,
    policy: Policy,
    temp_vs: nn::VarStore,
    log_alpha: Tensor,
    critic_opt: Adam,
    actor_opt: Adam,
    temp_opt: Adam,
    rng: StdRng,
    updates: u64,
}

fn build_critics(path: &nn::Path, config: &RlpdConfig, inputs: i64) -> Critics {
    if config.batched_critics {
        Critics::Batched(CriticEnsemble::new(
            path,
            config.critics,
            inputs,
            &config.hidden,
        ))
    } else {
        Critics::Looped(LoopedCritics::new(
            path,
            config.critics,
            inputs,
            &config.hidden,
        ))
    }
}

impl Rlpd {
    /// A fresh agent for observations `spec` and `action_dim` actions.
    pub fn new(
        spec: &EncoderSpec,
        action_dim: i64,
        config: RlpdConfig,
        device: Device,
        seed: u64,
    ) -> Result<Self, tch::TchError> {
        tch::manual_seed(seed as i64);
        let critic_vs = nn::VarStore::new(device);
        let critic_encoder = ObsEncoder::new(&(critic_vs.root() / "encoder"), spec);
        let critic_inputs = critic_encoder.latent_dim() + action_dim;
        let critic = build_critics(&(critic_vs.root() / "critic"), &config, critic_inputs);

        let mut target_vs = nn::VarStore::new(device);
        let target_encoder = ObsEncoder::new(&(target_vs.root() / "encoder"), spec);
        let target_critic = build_critics(&(target_vs.root() / "critic"), &config, critic_inputs);
        target_vs.copy(&critic_vs)?;
        target_vs.freeze();
        let source = critic_vs.variables();
        let (polyak_targets, polyak_sources): (Vec<Tensor>, Vec<Tensor>) = target_vs
            .variables()
            .into_iter()
            .filter_map(|(name, t)| source.get(&name).map(|s| (t, s.shallow_clone())))
            .unzip();

        let policy = Policy::new(spec, &config.hidden, action_dim, config.precision, device);

        let temp_vs = nn::VarStore::new(device);
        let log_alpha = temp_vs.root().var(
            "log_alpha",
            &[1],
            nn::Init::Const(config.init_temperature.ln()),
        );
        let critic_opt = Adam::new(&critic_vs, config.critic_lr);
        let actor_opt = Adam::new(policy.vars(), config.actor_lr);
        let temp_opt = Adam::new(&temp_vs, config.temp_lr);
        Ok(Self {
            config,
            device,
            critic_vs,
            critic_encoder,
            critic,
            target_vs,
            target_encoder,
            target_critic,
            polyak_targets,
            polyak_sources,
            policy,
            temp_vs,
            log_alpha,
            critic_opt,
            actor_opt,
            temp_opt,
            rng: StdRng::seed_from_u64(seed),
            updates: 0,
        })
    }

    /// The update hyperparameters.
    pub fn config(&self) -> &RlpdConfig {
        &self.config
    }

    /// The device the networks live on.
    pub fn device(&self) -> Device {
        self.device
    }

    /// Updates done so far.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// The current temperature.
    pub fn temperature(&self) -> f64 {
        self.log_alpha.exp().double_value(&[0])
    }

    /// The policy being trained (what actors load for inference).
    pub fn policy(&self) -> &Policy {
        &self.policy
    }

    fn var_stores(&self) -> [(&'static str, &nn::VarStore); 4] {
        [
            ("critic", &self.critic_vs),
            ("target", &self.target_vs),
            ("actor", self.policy.vars()),
            ("temperature", &self.temp_vs),
        ]
    }

    /// Everything a checkpoint needs: every network, the target, the
    /// temperature, the optimizers' moments and the update counter.
    pub fn state_tensors(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        for (store, vs) in self.var_stores() {
            for (name, t) in vs.variables() {
                out.push((format!("{store}/{name}"), t));
            }
        }
        out.extend(self.critic_opt.state("opt_critic"));
        out.extend(self.actor_opt.state("opt_actor"));
        out.extend(self.temp_opt.state("opt_temperature"));
        out.push((
            "updates".to_owned(),
            Tensor::from_slice(&[self.updates as i64]),
        ));
        out
    }

    /// Restores [`Rlpd::state_tensors`]; every tensor must be present with
    /// its shape, or nothing sensible can continue.
    pub fn load_state_tensors(
        &mut self,
        get: &dyn Fn(&str) -> Option<Tensor>,
    ) -> Result<(), String> {
        for (store, vs) in self.var_stores() {
            for (name, var) in vs.variables() {
                let key = format!("{store}/{name}");
                let src = get(&key).ok_or_else(|| format!("missing {key}"))?;
                if src.size() != var.size() {
                    return Err(format!(
                        "{key}: shape {:?}, expected {:?}",
                        src.size(),
                        var.size()
                    ));
                }
                tch::no_grad(|| var.shallow_clone().copy_(&src.to_device(var.device())));
            }
        }
        self.critic_opt.load_state("opt_critic", get)?;
        self.actor_opt.load_state("opt_actor", get)?;
        self.temp_opt.load_state("opt_temperature", get)?;
        let updates = get("updates").ok_or("missing updates")?;
        self.updates = updates.int64_value(&[0]).max(0) as u64;
        Ok(())
    }

    /// Re-seeds this agent's random streams (minimum subsets, policy noise)
    /// from `seed`: done at every checkpoint, and on resume with the seed the
    /// checkpoint recorded, so a resumed run draws the same numbers.
    pub fn reseed(&mut self, seed: u64) {
        self.rng = StdRng::seed_from_u64(seed);
        tch::manual_seed(seed as i64);
    }

    /// The critics' mean Q of `actions` in `obs`, one value per row (no
    /// gradients): what the critic expects of a step, to set against the
    /// return that followed.
    pub fn q_estimate(&self, obs: &ObsBatch, actions: &Tensor) -> Tensor {
        tch::no_grad(|| {
            let precision = self.config.precision;
            let z = self.critic_encoder.forward(obs, precision);
            self.critic
                .forward(
                    &Tensor::cat(&[z, actions.shallow_clone()], -1),
                    None,
                    precision,
                )
                .to_kind(tch::Kind::Float)
                .mean_dim(0, false, tch::Kind::Float)
                .view([-1])
        })
    }

    /// Actions for `obs`: sampled (training) or the tanh of the mean (eval).
    pub fn act(&self, obs: &ObsBatch, deterministic: bool) -> Tensor {
        self.policy.act(obs, deterministic)
    }

    fn augment(&self, obs: &ObsBatch) -> Result<ObsBatch, RlpdUpdateError> {
        if self.config.shift_pad == 0 || obs.images.is_empty() {
            return Ok(ObsBatch {
                vectors: obs.vectors.shallow_clone(),
                images: obs.images.iter().map(Tensor::shallow_clone).collect(),
            });
        }
        let images = obs
            .images
            .iter()
            .map(|i| random_shift(i, self.config.shift_pad))
            .collect::<Result<_, _>>()
            .map_err(|source| RlpdUpdateError::Shift {
                update: self.updates,
                source,
            })?;
        Ok(ObsBatch {
            vectors: obs.vectors.shallow_clone(),
            images,
        })
    }

    /// One RLPD update on `utd * batch_size` rows.
    pub fn update(&mut self, batch: &Batch) -> Result<UpdateInfo, RlpdUpdateError> {
        let (utd, b) = (self.config.utd, self.config.batch_size);
        if batch.len() != utd * b {
            return Err(RlpdUpdateError::BatchRows {
                expected: utd * b,
                got: batch.len(),
            });
        }
        let mut critic_loss = 0.0;
        let mut last = None;
        for step in 0..utd {
            let minibatch = batch.rows(step * b, b);
            let minibatch = Batch {
                obs: self.augment(&minibatch.obs)?,
                next_obs: self.augment(&minibatch.next_obs)?,
                ..minibatch
            };
            critic_loss += self.critic_step(&minibatch)?;
            last = Some(minibatch);
        }
        let Some(minibatch) = last else {
            return Err(RlpdUpdateError::BatchRows {
                expected: utd * b,
                got: 0,
            });
        };
        let mut info = self.actor_and_temperature_step(&minibatch)?;
        info.critic_loss = critic_loss / utd as f64;
        self.updates += 1;
        Ok(info)
    }

    fn critic_step(&mut self, mb: &Batch) -> Result<f64, RlpdUpdateError> {
        let precision = self.config.precision;
        let alpha = self.log_alpha.exp().detach();
        let target = tch::no_grad(|| {
            let z_next = self.policy.encoder().forward(&mb.next_obs, precision);
            let (next_actions, next_log_probs) = self.policy.actor().sample(&z_next, precision);
            let subset: Vec<i64> = sample_indices(
                &mut self.rng,
                self.config.critics as usize,
                self.config.min_q as usize,
            )
            .into_iter()
            .map(|i| i as i64)
            .collect();
            let index = Tensor::from_slice(&subset).to_device(self.device);
            let zt = self.target_encoder.forward(&mb.next_obs, precision);
            let next_q = self
                .target_critic
                .forward(
                    &Tensor::cat(&[zt, next_actions], -1),
                    Some(&index),
                    precision,
                )
                .amin(0, false);
            td_target(
                &mb.rewards,
                &mb.masks,
                &next_q,
                self.config
                    .backup_entropy
                    .then_some((&next_log_probs, &alpha)),
                self.config.discount,
            )
        });
        let z = self.critic_encoder.forward(&mb.obs, precision);
        let qs = self.critic.forward(
            &Tensor::cat(&[z, mb.actions.shallow_clone()], -1),
            None,
            precision,
        );
        let loss = critic_loss(&qs, &target);
        let value = loss.double_value(&[]);
        if !value.is_finite() {
            return Err(RlpdUpdateError::NotFinite {
                which: "critic",
                value,
                update: self.updates,
            });
        }
        let update = self.updates;
        let step_failed = |source| RlpdUpdateError::Step { update, source };
        self.critic_opt.backward_step(&loss).map_err(step_failed)?;
        fused::lerp_all(
            &self.polyak_targets.iter().collect::<Vec<_>>(),
            &self.polyak_sources.iter().collect::<Vec<_>>(),
            self.config.tau,
        )
        .map_err(step_failed)?;
        Ok(value)
    }

    fn actor_and_temperature_step(&mut self, mb: &Batch) -> Result<UpdateInfo, RlpdUpdateError> {
        let precision = self.config.precision;
        let alpha = self.log_alpha.exp().detach();
        let z_critic = tch::no_grad(|| self.critic_encoder.forward(&mb.obs, precision));
        // Gradients flow through the critic to the action only.
        self.critic_vs.freeze();
        let z = self.policy.encoder().forward(&mb.obs, precision);
        let (actions, log_probs) = self.policy.actor().sample(&z, precision);
        let q = self
            .critic
            .forward(
                &Tensor::cat(&[z_critic, actions.shallow_clone()], -1),
                None,
                precision,
            )
            .mean_dim(0, false, Kind::Float);
        let sac_loss = (&alpha * &log_probs - &q).mean(Kind::Float);
        let actor_loss = if self.config.bc_weight > 0.0 {
            let scale = q.abs().mean(Kind::Float).detach();
            let distance = (&actions - &mb.actions).square().mean(Kind::Float);
            sac_loss + scale * distance * self.config.bc_weight
        } else {
            sac_loss
        };
        let actor_value = actor_loss.double_value(&[]);
        if !actor_value.is_finite() {
            self.critic_vs.unfreeze();
            return Err(RlpdUpdateError::NotFinite {
                which: "actor",
                value: actor_value,
                update: self.updates,
            });
        }
        let stepped = self.actor_opt.backward_step(&actor_loss);
        self.critic_vs.unfreeze();
        let update = self.updates;
        let step_failed = |source| RlpdUpdateError::Step { update, source };
        stepped.map_err(step_failed)?;

        let log_probs = log_probs.detach();
        let entropy = -log_probs.mean(Kind::Float).double_value(&[]);
        let temp_loss =
            (self.log_alpha.exp() * (-&log_probs - self.config.target_entropy)).mean(Kind::Float);
        self.temp_opt
            .backward_step(&temp_loss)
            .map_err(step_failed)?;
        Ok(UpdateInfo {
            critic_loss: 0.0,
            actor_loss: actor_value,
            temperature: self.temperature(),
            entropy,
            q_mean: q.mean(Kind::Float).double_value(&[]),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(v: &[f32]) -> Tensor {
        Tensor::from_slice(v)
    }

    #[test]
    fn td_target_and_critic_loss_by_hand() {
        // Two transitions; the second ends in a terminal state.
        let rewards = t(&[1.0, -0.5]);
        let masks = t(&[1.0, 0.0]);
        // Target critics over the subset gave Q'=[2, 7] and [3, 9]: min [2, 3].
        let next_qs = Tensor::stack(&[t(&[2.0, 3.0]), t(&[7.0, 9.0])], 0);
        let next_q_min = next_qs.amin(0, false);
        let log_probs = t(&[-1.0, 4.0]);
        let alpha = t(&[0.5]);
        let target = td_target(
            &rewards,
            &masks,
            &next_q_min,
            Some((&log_probs, &alpha)),
            0.9,
        );
        // 1 + 0.9 * (2 - 0.5 * -1) = 3.25;  -0.5 + 0 = -0.5.
        assert_eq!(
            Vec::<f32>::try_from(&target).expect("vec"),
            vec![3.25, -0.5]
        );
        let plain = td_target(&rewards, &masks, &next_q_min, None, 0.9);
        assert_eq!(Vec::<f32>::try_from(&plain).expect("vec"), vec![2.8, -0.5]);
        // Three critics: errors (3.25-3, -0.5-0), (3.25-4, -0.5+1), (3.25-3.25, -0.5+0.5).
        let qs = Tensor::stack(&[t(&[3.0, 0.0]), t(&[4.0, -1.0]), t(&[3.25, -0.5])], 0);
        let loss = critic_loss(&qs, &target).double_value(&[]);
        let expected = (0.0625 + 0.25 + 0.5625 + 0.25 + 0.0 + 0.0) / 6.0;
        assert!((loss - expected).abs() < 1e-6, "{loss} vs {expected}");
    }

    /// A four-number observation and small encoders.
    fn small_spec() -> EncoderSpec {
        EncoderSpec {
            vector_dim: 4,
            vector_latent: 8,
            images: vec![],
            conv_channels: 8,
            image_latent: 8,
        }
    }

    #[test]
    fn an_update_needs_utd_minibatches() {
        let spec = small_spec();
        let config = RlpdConfig {
            batch_size: 8,
            utd: 2,
            hidden: vec![16, 16],
            critics: 3,
            ..RlpdConfig::default()
        };
        let mut agent = Rlpd::new(&spec, 2, config, Device::Cpu, 0).expect("agent");
        let rows = |n: i64| Batch {
            obs: ObsBatch::vectors_only(Tensor::zeros([n, 4], (Kind::Float, Device::Cpu))),
            actions: Tensor::zeros([n, 2], (Kind::Float, Device::Cpu)),
            rewards: Tensor::ones([n], (Kind::Float, Device::Cpu)),
            masks: Tensor::ones([n], (Kind::Float, Device::Cpu)),
            next_obs: ObsBatch::vectors_only(Tensor::zeros([n, 4], (Kind::Float, Device::Cpu))),
        };
        let err = agent.update(&rows(8)).expect_err("one minibatch only");
        assert!(err.to_string().contains("16 rows, got 8"), "{err}");
        let before = agent.temperature();
        let info = agent.update(&rows(16)).expect("update");
        assert_eq!(agent.updates(), 1);
        assert!(info.critic_loss.is_finite() && info.actor_loss.is_finite());
        assert_ne!(agent.temperature(), before, "the temperature is learned");
    }

    /// With the behaviour-cloning term the policy keeps to the batch's
    /// actions; without it, it follows only the critics.
    #[test]
    fn the_behaviour_cloning_term_pulls_the_policy_to_the_data_actions() {
        let spec = small_spec();
        let n = 32;
        let obs = || {
            let v = Tensor::arange(n * 4, (Kind::Float, Device::Cpu)).reshape([n, 4]) / (n * 4);
            ObsBatch::vectors_only(v)
        };
        let data_action = Tensor::from_slice(&[0.7f32, -0.7]).repeat([n, 1]);
        let batch = || Batch {
            obs: obs(),
            actions: data_action.shallow_clone(),
            rewards: Tensor::zeros([n], (Kind::Float, Device::Cpu)),
            masks: Tensor::ones([n], (Kind::Float, Device::Cpu)),
            next_obs: obs(),
        };
        let distance_after = |bc_weight: f64| {
            let config = RlpdConfig {
                batch_size: 16,
                utd: 2,
                hidden: vec![32, 32],
                critics: 2,
                actor_lr: 3e-3,
                bc_weight,
                ..RlpdConfig::default()
            };
            let mut agent = Rlpd::new(&spec, 2, config, Device::Cpu, 3).expect("agent");
            for _ in 0..150 {
                agent.update(&batch()).expect("update");
            }
            let acted = agent.act(&obs(), true);
            (acted - &data_action)
                .abs()
                .mean(Kind::Float)
                .double_value(&[])
        };
        let (free, cloned) = (distance_after(0.0), distance_after(4.0));
        assert!(
            cloned < 0.1 && cloned < free / 3.0,
            "mean |action - data action|: {cloned:.3} with the term, {free:.3} without"
        );
    }
}
