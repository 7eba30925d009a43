//! One learner run: transitions in, RLPD updates at the enforced
//! update-to-data ratio, and the interval metrics.
//!
//! The ratio is a rate limiter on both sides ([`SampleToInsertRatio`]):
//! after `warmup` transitions, one update (`utd` critic steps) is allowed
//! per transition received, counted across every actor, and the learner
//! waits when it is ahead; the actors, told the learner's progress, wait
//! when it owes more than `insert_slack` updates. The achieved ratio is
//! critic steps per transition received after the warm-up.

use std::collections::{HashMap, VecDeque};
use std::time::Instant;

use std::path::Path;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use shm_schemas::{SampleToInsertRatio, TransitionFlags, TransitionHeader};
use tch::Device;

use crate::checkpoint::{self, Blocks, CheckpointError};
use crate::journal::{Ledger, Ledgers};
use crate::nets::encoder::EncoderSpec;
use crate::replay::{Replay, ReplayInsertError, ReplaySpec, Visible, sample_symmetric_within};
use crate::rlpd::{Rlpd, RlpdConfig, RlpdUpdateError, UpdateInfo};

/// Episodes over which return and success are averaged in a metrics row.
const WINDOW: usize = 20;

/// Episodes are at least this long in every task (dustpan's horizon); it
/// only sizes the frame rings.
const SHORTEST_EPISODE: usize = 8;

/// Sizes of a session.
#[derive(Debug, Clone)]
pub struct SessionSpec {
    /// The update.
    pub rlpd: RlpdConfig,
    /// Encoder sizes (vector part; image sources come from the replay).
    pub vector_dim: i64,
    /// Width of the vector encoding.
    pub vector_latent: i64,
    /// Conv channels.
    pub conv_channels: i64,
    /// Latent per image source.
    pub image_latent: i64,
    /// Action length.
    pub action_dim: i64,
    /// Replay of each data source.
    pub replay: ReplaySpec,
    /// Transitions received before the first update.
    pub warmup: u64,
    /// Updates owed before the actors wait.
    pub insert_slack: u64,
    /// Seed.
    pub seed: u64,
}

impl SessionSpec {
    /// The session a task's `[learner]` and `[observation]` describe (what
    /// the learner binary runs).
    pub fn from_config(
        lc: &crate::config::LearnerConfig,
        obs: &shm_schemas::ObservationConfig,
    ) -> Self {
        Self {
            rlpd: lc.rlpd(),
            vector_dim: obs.vector_dim as i64,
            vector_latent: lc.vector_latent,
            conv_channels: lc.conv_channels,
            image_latent: lc.image_latent,
            action_dim: obs.action_dim as i64,
            replay: ReplaySpec {
                capacity: lc.replay_capacity,
                obs_dim: obs.vector_dim,
                action_dim: obs.action_dim,
                layout: obs.frame_layout(),
                frame_stack: obs.frame_stack,
                min_episode_len: SHORTEST_EPISODE,
            },
            warmup: lc.warmup,
            insert_slack: lc.insert_slack,
            seed: lc.seed,
        }
    }
}

/// One row of `metrics.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct MetricsRow {
    /// Seconds since the session started.
    pub elapsed_s: f64,
    /// Updates so far.
    pub updates: u64,
    /// Transitions received and stored.
    pub transitions: u64,
    /// Episodes finished.
    pub episodes: u64,
    /// Mean return of the last episodes (NaN before the first).
    pub mean_return: f64,
    /// Success rate of the last episodes (NaN before the first).
    pub success_rate: f64,
    /// Critic loss of the last update.
    pub critic_loss: f64,
    /// Actor loss of the last update.
    pub actor_loss: f64,
    /// Temperature.
    pub temperature: f64,
    /// Updates per second over the interval.
    pub updates_per_s: f64,
    /// Critic steps per transition received after the warm-up, so far.
    pub achieved_utd: f64,
    /// Mean policy staleness (updates since the acting weights) of the
    /// interval's transitions.
    pub mean_staleness: f64,
    /// Transitions the replay refused.
    pub refused: u64,
    /// Transitions the transport refused (invalid, wrong schema or layout).
    pub rejected: u64,
    /// Transitions lost in transport.
    pub lost: u64,
    /// Transitions held in the online buffer.
    pub online_buffer: usize,
    /// Transitions held in the prior-data buffer.
    pub prior_buffer: usize,
    /// Fraction of the interval the learner spent in updates.
    pub busy_fraction: f64,
    /// Policy entropy estimate of the last update (-mean log pi).
    pub entropy: f64,
    /// Mean Q of the policy's actions in the last update's batch.
    pub q_mean: f64,
}

impl MetricsRow {
    /// Header of `metrics.csv`.
    pub const CSV_HEADER: &'static str = "elapsed_s,updates,transitions,episodes,mean_return,success_rate,critic_loss,actor_loss,temperature,updates_per_s,achieved_utd,mean_staleness,refused,rejected,lost,online_buffer,prior_buffer,busy_fraction,entropy,q_mean";

    /// The row as CSV.
    pub fn csv(&self) -> String {
        format!(
            "{:.3},{},{},{},{:.4},{:.4},{:.5},{:.5},{:.5},{:.2},{:.4},{:.2},{},{},{},{},{},{:.4},{:.4},{:.4}",
            self.elapsed_s,
            self.updates,
            self.transitions,
            self.episodes,
            self.mean_return,
            self.success_rate,
            self.critic_loss,
            self.actor_loss,
            self.temperature,
            self.updates_per_s,
            self.achieved_utd,
            self.mean_staleness,
            self.refused,
            self.rejected,
            self.lost,
            self.online_buffer,
            self.prior_buffer,
            self.busy_fraction,
            self.entropy,
            self.q_mean
        )
    }
}

/// One finished episode as the learner saw it: a row of `episodes.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeStat {
    /// Transitions received when it ended.
    pub transitions: u64,
    /// Updates done when it ended.
    pub updates: u64,
    /// The actor that ran it.
    pub actor: u32,
    /// The actor's episode number.
    pub episode: u64,
    /// Its transitions.
    pub steps: u32,
    /// Sum of rewards.
    pub return_: f64,
    /// Discounted return from its first step (the discount of the update).
    pub discounted_return: f64,
    /// The critics' mean Q of its first step when it arrived (NaN for
    /// image observations, which the learner does not re-encode here).
    pub q_first: f64,
    /// 1 when its last transition was terminal (no bootstrap), 0 when
    /// truncated (the target bootstraps).
    pub terminal: u8,
    /// 1 when it succeeded.
    pub success: u8,
    /// From the prior-data buffer's source (1) or online (0).
    pub prior_data: u8,
}

impl EpisodeStat {
    /// Header of `episodes.csv`.
    pub const CSV_HEADER: &'static str = "transitions,updates,actor,episode,steps,return,discounted_return,q_first,terminal,success,prior_data";

    /// The row as CSV.
    pub fn csv(&self) -> String {
        format!(
            "{},{},{},{},{},{:.4},{:.4},{:.4},{},{},{}",
            self.transitions,
            self.updates,
            self.actor,
            self.episode,
            self.steps,
            self.return_,
            self.discounted_return,
            self.q_first,
            self.terminal,
            self.success,
            self.prior_data
        )
    }
}

/// An episode in progress, per actor.
#[derive(Debug, Clone, Copy)]
struct EpisodeSoFar {
    steps: u32,
    discounted: f64,
    q_first: f64,
}

/// A learner run in progress.
#[derive(Debug)]
pub struct Session {
    spec: SessionSpec,
    agent: Rlpd,
    online: Replay,
    prior: Replay,
    rng: StdRng,
    device: Device,
    transitions: u64,
    refused: u64,
    episodes: u64,
    returns_in_progress: HashMap<u32, f64>,
    episodes_in_progress: HashMap<u32, EpisodeSoFar>,
    finished: Vec<EpisodeStat>,
    recent_returns: VecDeque<f64>,
    recent_success: VecDeque<bool>,
    staleness_sum: f64,
    staleness_count: u64,
    last: UpdateInfo,
    busy_s: f64,
    started: Instant,
    last_row_at: Instant,
    updates_at_last_row: u64,
    ledgers: Ledgers,
    /// The buffers' sizes after each of the newest stored transitions not
    /// yet behind every update ([`Session::visible_to_next_update`]): the
    /// last is transition number `transitions`.
    earned: VecDeque<Visible>,
}

impl Session {
    /// A fresh session on `device`.
    pub fn new(spec: SessionSpec, device: Device) -> Result<Self, tch::TchError> {
        let online = Replay::new(spec.replay.clone());
        let prior = Replay::new(spec.replay.clone());
        let encoder = EncoderSpec {
            vector_dim: spec.vector_dim,
            vector_latent: spec.vector_latent,
            images: online.image_specs(),
            conv_channels: spec.conv_channels,
            image_latent: spec.image_latent,
        };
        let agent = Rlpd::new(
            &encoder,
            spec.action_dim,
            spec.rlpd.clone(),
            device,
            spec.seed,
        )?;
        let now = Instant::now();
        Ok(Self {
            rng: StdRng::seed_from_u64(spec.seed ^ 0x5eed),
            spec,
            agent,
            online,
            prior,
            device,
            transitions: 0,
            refused: 0,
            episodes: 0,
            ledgers: Ledgers::default(),
            returns_in_progress: HashMap::new(),
            episodes_in_progress: HashMap::new(),
            finished: Vec::new(),
            recent_returns: VecDeque::new(),
            recent_success: VecDeque::new(),
            staleness_sum: 0.0,
            staleness_count: 0,
            last: UpdateInfo::default(),
            busy_s: 0.0,
            started: now,
            last_row_at: now,
            updates_at_last_row: 0,
            earned: VecDeque::new(),
        })
    }

    /// The agent.
    pub fn agent(&self) -> &Rlpd {
        &self.agent
    }

    /// Transitions stored so far.
    pub fn transitions(&self) -> u64 {
        self.transitions
    }

    /// What this session was built from.
    pub fn spec(&self) -> &SessionSpec {
        &self.spec
    }

    /// The online and prior buffers.
    pub fn buffers(&self) -> (&Replay, &Replay) {
        (&self.online, &self.prior)
    }

    /// Online and prior buffer sizes.
    pub fn buffer_lens(&self) -> (usize, usize) {
        (self.online.len(), self.prior.len())
    }

    /// Takes in sequence number `header.publisher_seq` of publisher
    /// `origin`: `true` when it is new and goes on to [`Session::ingest`],
    /// `false` for a second delivery of one already taken in.
    pub fn admit(&mut self, origin: u128, header: &TransitionHeader) -> bool {
        self.ledgers
            .admit(origin, header.actor_id, header.publisher_seq)
    }

    /// What was taken in of each publisher.
    pub fn ledgers(&self) -> &Ledgers {
        &self.ledgers
    }

    /// Stores one received (validated) transition and updates the episode
    /// statistics. A refused transition is counted and not trained on.
    pub fn ingest(
        &mut self,
        header: &TransitionHeader,
        payload: &[u8],
    ) -> Result<(), ReplayInsertError> {
        let buffer = if header.flags.contains(TransitionFlags::PRIOR_DATA) {
            &mut self.prior
        } else {
            &mut self.online
        };
        if let Err(e) = buffer.insert(header, payload) {
            self.refused += 1;
            return Err(e);
        }
        self.transitions += 1;
        self.earned
            .push_back(Visible::all(&self.online, Some(&self.prior)));
        self.staleness_sum += self.agent.updates().saturating_sub(header.policy_version) as f64;
        self.staleness_count += 1;
        let q_first = if header.flags.contains(TransitionFlags::FIRST) {
            self.q_of(header)
        } else {
            f64::NAN
        };
        let ret = self
            .returns_in_progress
            .entry(header.actor_id)
            .or_insert(0.0);
        if header.flags.contains(TransitionFlags::FIRST) {
            *ret = 0.0;
        }
        *ret += f64::from(header.reward);
        let so_far = self
            .episodes_in_progress
            .entry(header.actor_id)
            .or_insert(EpisodeSoFar {
                steps: 0,
                discounted: 0.0,
                q_first,
            });
        if header.flags.contains(TransitionFlags::FIRST) {
            *so_far = EpisodeSoFar {
                steps: 0,
                discounted: 0.0,
                q_first,
            };
        }
        so_far.discounted +=
            self.agent.config().discount.powi(so_far.steps as i32) * f64::from(header.reward);
        so_far.steps += 1;
        let so_far = *so_far;
        if header.flags.contains(TransitionFlags::TERMINAL)
            || header.flags.contains(TransitionFlags::TRUNCATED)
        {
            let finished = *ret;
            self.episodes += 1;
            self.finished.push(EpisodeStat {
                transitions: self.transitions,
                updates: self.agent.updates(),
                actor: header.actor_id,
                episode: header.episode,
                steps: so_far.steps,
                return_: finished,
                discounted_return: so_far.discounted,
                q_first: so_far.q_first,
                terminal: u8::from(header.flags.contains(TransitionFlags::TERMINAL)),
                success: u8::from(header.flags.contains(TransitionFlags::SUCCESS)),
                prior_data: u8::from(header.flags.contains(TransitionFlags::PRIOR_DATA)),
            });
            push_window(&mut self.recent_returns, finished);
            push_window(
                &mut self.recent_success,
                header.flags.contains(TransitionFlags::SUCCESS),
            );
        }
        Ok(())
    }

    /// The rate limiter this session runs.
    pub fn limiter(&self) -> SampleToInsertRatio {
        SampleToInsertRatio {
            min_size_to_sample: self.spec.warmup,
            error_buffer: self.spec.insert_slack,
        }
    }

    /// The episodes finished since the last call (rows of `episodes.csv`).
    pub fn take_finished(&mut self) -> Vec<EpisodeStat> {
        std::mem::take(&mut self.finished)
    }

    /// The critics' estimate of a transition's first step (state
    /// observations only; NaN with images or before any update).
    fn q_of(&self, header: &TransitionHeader) -> f64 {
        if !self.online.image_specs().is_empty() || self.agent.updates() == 0 {
            return f64::NAN;
        }
        let obs = header.obs();
        let action = header.action();
        let batch = crate::nets::encoder::ObsBatch::vectors_only(
            tch::Tensor::from_slice(obs)
                .view([1, obs.len() as i64])
                .to_device(self.device),
        );
        let a = tch::Tensor::from_slice(action)
            .view([1, action.len() as i64])
            .to_device(self.device);
        self.agent.q_estimate(&batch, &a).double_value(&[0])
    }

    /// Updates the data allows but not yet done (0 when the learner is at
    /// or ahead of the ratio).
    pub fn updates_owed(&self) -> u64 {
        self.limiter().owed(self.transitions, self.agent.updates())
    }

    /// Critic steps per transition received after the warm-up (0 before).
    pub fn achieved_utd(&self) -> f64 {
        let data = self.transitions.saturating_sub(self.spec.warmup);
        if data == 0 {
            return 0.0;
        }
        (self.agent.updates() * self.agent.config().utd as u64) as f64 / data as f64
    }

    /// What the next update may draw from: the buffers as they were when
    /// the transition that earned it (number `warmup + updates + 1`) was
    /// stored. What arrived after it waits for the updates it earns, so
    /// an update's batch does not depend on how far the actors ran ahead
    /// (every row, for an update earned before a resume: those sizes were
    /// not kept).
    fn visible_to_next_update(&mut self) -> Visible {
        let earner = self.spec.warmup + self.agent.updates() + 1;
        // The front entry is of transition number `first`.
        let transitions = self.transitions;
        let first = |earned: &VecDeque<Visible>| transitions + 1 - earned.len() as u64;
        while first(&self.earned) < earner && !self.earned.is_empty() {
            self.earned.pop_front();
        }
        match self.earned.front() {
            Some(v) if first(&self.earned) == earner => *v,
            _ => Visible::all(&self.online, Some(&self.prior)),
        }
    }

    /// Runs one update if the ratio allows it; `Ok(None)` when it does not.
    pub fn maybe_update(&mut self) -> Result<Option<UpdateInfo>, RlpdUpdateError> {
        if !self
            .limiter()
            .may_sample(self.transitions, self.agent.updates())
        {
            return Ok(None);
        }
        let started = Instant::now();
        let c = self.agent.config();
        let n = (c.batch_size * c.utd) as usize;
        let utd = c.utd as usize;
        let visible = self.visible_to_next_update();
        let Some(batch) = sample_symmetric_within(
            &self.online,
            Some(&self.prior),
            visible,
            n,
            utd,
            &mut self.rng,
            self.device,
        ) else {
            return Ok(None);
        };
        let info = self.agent.update(&batch)?;
        self.last = info;
        self.busy_s += started.elapsed().as_secs_f64();
        Ok(Some(info))
    }

    /// The metrics since the last row (`rejected` and `lost` are the
    /// transport's to fill in).
    pub fn metrics_row(&mut self) -> MetricsRow {
        let now = Instant::now();
        let dt = now.duration_since(self.last_row_at).as_secs_f64().max(1e-9);
        let updates = self.agent.updates();
        let mean = |v: &VecDeque<f64>| {
            if v.is_empty() {
                f64::NAN
            } else {
                v.iter().sum::<f64>() / v.len() as f64
            }
        };
        let success: VecDeque<f64> = self
            .recent_success
            .iter()
            .map(|s| if *s { 1.0 } else { 0.0 })
            .collect();
        let row = MetricsRow {
            elapsed_s: now.duration_since(self.started).as_secs_f64(),
            updates,
            transitions: self.transitions,
            episodes: self.episodes,
            mean_return: mean(&self.recent_returns),
            success_rate: mean(&success),
            critic_loss: self.last.critic_loss,
            actor_loss: self.last.actor_loss,
            temperature: self.agent.temperature(),
            updates_per_s: (updates - self.updates_at_last_row) as f64 / dt,
            achieved_utd: self.achieved_utd(),
            mean_staleness: if self.staleness_count == 0 {
                0.0
            } else {
                self.staleness_sum / self.staleness_count as f64
            },
            refused: self.refused,
            rejected: 0,
            lost: 0,
            online_buffer: self.online.len(),
            prior_buffer: self.prior.len(),
            busy_fraction: (self.busy_s / dt).min(1.0),
            entropy: if updates == 0 {
                f64::NAN
            } else {
                self.last.entropy
            },
            q_mean: if updates == 0 {
                f64::NAN
            } else {
                self.last.q_mean
            },
        };
        self.busy_s = 0.0;
        self.last_row_at = now;
        self.updates_at_last_row = updates;
        self.staleness_sum = 0.0;
        self.staleness_count = 0;
        row
    }
}

/// The checkpoint metadata's format; a resume refuses any other.
const SESSION_FORMAT: u32 = 1;

/// The session's counters and statistics in a checkpoint.
#[derive(Debug, Serialize, Deserialize)]
struct SessionMeta {
    format: u32,
    transitions: u64,
    refused: u64,
    episodes: u64,
    returns_in_progress: Vec<(u32, f64)>,
    recent_returns: Vec<f64>,
    recent_success: Vec<bool>,
    seed: u64,
    online_bytes: u64,
    /// What was taken in of each publisher (absent in older checkpoints).
    #[serde(default)]
    ledgers: Vec<(String, Ledger)>,
    /// The buffers' sizes the owed updates draw from, (online, prior) per
    /// transition, the last being the last stored (absent in older
    /// checkpoints: those updates then draw from every row).
    #[serde(default)]
    earned: Vec<(usize, usize)>,
}

impl Session {
    fn reseed(&mut self, seed: u64) {
        self.rng = StdRng::seed_from_u64(seed);
        self.agent.reseed(seed.wrapping_add(1));
    }

    /// Writes a checkpoint of everything this session would need to go on:
    /// networks, target, temperature, optimizer moments, counters, both
    /// replay buffers, and a fresh seed for every random stream (the
    /// session re-seeds itself with it, as a resumed session will).
    pub fn save_checkpoint(&mut self, path: &Path) -> Result<(), CheckpointError> {
        let seed: u64 = self.rng.random();
        self.reseed(seed);
        let mut replay = Vec::new();
        self.online.encode(&mut replay);
        let online_bytes = replay.len() as u64;
        self.prior.encode(&mut replay);
        let mut in_progress: Vec<(u32, f64)> = self
            .returns_in_progress
            .iter()
            .map(|(a, r)| (*a, *r))
            .collect();
        in_progress.sort_by_key(|(a, _)| *a);
        let meta = SessionMeta {
            format: SESSION_FORMAT,
            transitions: self.transitions,
            refused: self.refused,
            episodes: self.episodes,
            returns_in_progress: in_progress,
            recent_returns: self.recent_returns.iter().copied().collect(),
            recent_success: self.recent_success.iter().copied().collect(),
            seed,
            online_bytes,
            ledgers: self.ledgers.to_meta(),
            earned: self.earned.iter().map(|v| (v.online, v.prior)).collect(),
        };
        let mismatch = |why: String| CheckpointError::Mismatch {
            path: path.to_owned(),
            why,
        };
        let blocks = Blocks {
            meta: serde_json::to_vec(&meta).map_err(|e| mismatch(e.to_string()))?,
            tensors: crate::tensors::encode(&self.agent.state_tensors()).map_err(mismatch)?,
            replay,
        };
        checkpoint::write(path, &blocks)
    }

    /// A session continuing exactly where the checkpoint at `path` stopped.
    pub fn resume(spec: SessionSpec, device: Device, path: &Path) -> Result<Self, CheckpointError> {
        let blocks = checkpoint::read(path)?;
        let mismatch = |why: String| CheckpointError::Mismatch {
            path: path.to_owned(),
            why,
        };
        let meta: SessionMeta =
            serde_json::from_slice(&blocks.meta).map_err(|e| mismatch(format!("metadata: {e}")))?;
        if meta.format != SESSION_FORMAT {
            return Err(mismatch(format!(
                "metadata format {}, this learner reads {SESSION_FORMAT}",
                meta.format
            )));
        }
        let mut session = Self::new(spec.clone(), device).map_err(|e| mismatch(e.to_string()))?;
        let tensors = crate::tensors::decode(&blocks.tensors).map_err(&mismatch)?;
        // A checksum proves the bytes are the ones written, not that what
        // was written is sound: a NaN weight would act NaN forever.
        let mut names: Vec<&String> = tensors.keys().collect();
        names.sort();
        for name in names {
            let t = &tensors[name];
            if t.is_floating_point() && t.isfinite().all().int64_value(&[]) == 0 {
                return Err(mismatch(format!(
                    "tensor {name} holds NaN or infinite values"
                )));
            }
        }
        session
            .agent
            .load_state_tensors(&|name| tensors.get(name).map(tch::Tensor::shallow_clone))
            .map_err(&mismatch)?;
        let split = (meta.online_bytes as usize).min(blocks.replay.len());
        let (online, prior) = blocks.replay.split_at(split);
        session.online = Replay::decode(spec.replay.clone(), online)
            .map_err(|e| mismatch(format!("online replay: {e}")))?;
        session.prior = Replay::decode(spec.replay, prior)
            .map_err(|e| mismatch(format!("prior replay: {e}")))?;
        let stored = (session.online.len() + session.prior.len()) as u64;
        let wrapped = session.online.len() >= session.online.spec().capacity
            || session.prior.len() >= session.prior.spec().capacity;
        if meta.transitions < stored || (!wrapped && meta.transitions != stored) {
            return Err(mismatch(format!(
                "{} transitions recorded, but the replay buffers hold {stored}",
                meta.transitions
            )));
        }
        if meta.episodes > meta.transitions {
            return Err(mismatch(format!(
                "{} episodes recorded in {} transitions",
                meta.episodes, meta.transitions
            )));
        }
        session.ledgers = Ledgers::from_meta(&meta.ledgers).map_err(&mismatch)?;
        session.transitions = meta.transitions;
        session.earned = meta
            .earned
            .iter()
            .map(|&(online, prior)| Visible { online, prior })
            .collect();
        session.refused = meta.refused;
        session.episodes = meta.episodes;
        session.returns_in_progress = meta.returns_in_progress.into_iter().collect();
        session.recent_returns = meta.recent_returns.into_iter().collect();
        session.recent_success = meta.recent_success.into_iter().collect();
        session.updates_at_last_row = session.agent.updates();
        session.reseed(meta.seed);
        Ok(session)
    }
}

fn push_window<T>(window: &mut VecDeque<T>, value: T) {
    window.push_back(value);
    while window.len() > WINDOW {
        window.pop_front();
    }
}
