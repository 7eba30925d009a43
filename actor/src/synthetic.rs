//! Synthetic episodes: transitions with random vectors and patterned
//! frames, sent through the real transport, and the goal-cycle reset
//! handshake between a learning and a resetting robot. They stand in for
//! the robot until the simulated playpen exists; nothing here learns.

use std::time::{Duration, Instant};

use learner::nets::encoder::ObsBatch;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::Serialize;
use shm_schemas::{
    Controller, CycleChannel, CycleKind, CycleMessage, FrameLayout, Redelivery, TransitionFlags,
    TransitionHeader, TransitionPublisher, TransitionSendError, Transport,
};

use crate::handshake::{ResetAnswer, ResetRequest, request_reset};
use crate::pace::Pacer;
use crate::policy::{ActingPolicy, WeightsCounters};

/// Settings of the synthetic learning robot.
#[derive(Debug, Clone)]
pub struct SyntheticLearn {
    /// Steps per episode.
    pub horizon: u32,
    /// Vector observation length.
    pub vector_dim: usize,
    /// Action length.
    pub action_dim: usize,
    /// Steps per second to aim for (0: as fast as the transport allows).
    pub rate_hz: f64,
    /// Stop after this many episodes (None: until SIGINT/SIGTERM).
    pub episodes: Option<u64>,
    /// Episodes per goal cycle; after each cycle the bag is reset when the
    /// task has a resetting robot.
    pub episodes_per_cycle: u64,
    /// How long to wait for a reset before giving up on it.
    pub reset_timeout: Duration,
    /// Seed of the random vectors.
    pub seed: u64,
}

/// What a synthetic robot did; written as JSON at exit.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ActorSummary {
    /// Robot name.
    pub robot: String,
    /// `learn` or `reset`.
    pub role: String,
    /// Episodes completed.
    pub episodes: u64,
    /// Transitions delivered to the learner.
    pub sent: u64,
    /// Transitions the transport could not deliver (each retried).
    pub dropped: u64,
    /// Transitions sent again to a learner that restarted.
    pub resent: u64,
    /// Transitions sent that the learner had not confirmed as durable when
    /// this actor stopped (0 unless the learner was down at the end).
    pub unconfirmed: u64,
    /// Sends that had to wait for the learner.
    pub waited: u64,
    /// Reset cycles requested (learn) or completed (reset).
    pub resets: u64,
    /// Times it waited for the learner (the update-to-data ratio), and
    /// for how long in all.
    pub learner_waits: u64,
    /// Seconds of those waits.
    pub learner_wait_s: f64,
    /// Reset requests that timed out.
    pub reset_timeouts: u64,
    /// Newest weights version applied, weight updates applied and refused
    /// (`weights_version`, `weights_applied`, `weights_refused`).
    #[serde(flatten)]
    pub weights: WeightsCounters,
}

/// Runs the learning robot until `episodes` or until `transport.wait`
/// reports SIGINT/SIGTERM.
/// With `policy`, actions come from the learner's newest weights (state
/// observations only); without, or before any weights arrived, they are
/// uniformly random. With `pacer`, it waits for the learner as the robot
/// loop does (before each transition, or between episodes).
pub fn run_learn(
    transport: &Transport,
    publisher: &mut TransitionPublisher,
    mut cycle: Option<CycleChannel>,
    mut policy: Option<ActingPolicy>,
    mut pacer: Option<Pacer>,
    settings: &SyntheticLearn,
    summary: &mut ActorSummary,
) -> Result<(), TransitionSendError> {
    let result = learn_episodes(
        transport,
        publisher,
        &mut cycle,
        &mut policy,
        pacer.as_mut(),
        settings,
        summary,
    );
    if let Some(p) = &pacer {
        summary.learner_waits = p.waits;
        summary.learner_wait_s = p.waited_s;
    }
    result
}

fn learn_episodes(
    transport: &Transport,
    publisher: &mut TransitionPublisher,
    cycle: &mut Option<CycleChannel>,
    policy: &mut Option<ActingPolicy>,
    mut pacer: Option<&mut Pacer>,
    settings: &SyntheticLearn,
    summary: &mut ActorSummary,
) -> Result<(), TransitionSendError> {
    let mut rng = StdRng::seed_from_u64(settings.seed);
    let layout = *publisher.layout();
    let mut frames = FrameSet::new(&layout);
    let period = if settings.rate_hz > 0.0 {
        Duration::from_secs_f64(1.0 / settings.rate_hz)
    } else {
        Duration::ZERO
    };
    let mut next_step_at = Instant::now();
    let mut obs: Vec<f32> = (0..settings.vector_dim)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let mut episode = 0u64;
    let mut redelivery = match Redelivery::new(transport, publisher.actor_id()) {
        Ok(r) => Some(r),
        Err(e) => {
            tracing::warn!("{e}; a restarted learner will not get what it lost");
            None
        }
    };
    'episodes: while settings.episodes.is_none_or(|n| episode < n) {
        if let Some(p) = pacer.as_deref_mut()
            && p.before_episode(transport, publisher, redelivery.as_mut())
                .is_err()
        {
            break 'episodes;
        }
        if let Some(p) = policy.as_mut() {
            p.refresh(&mut summary.weights);
        }
        let version = policy.as_ref().and_then(|p| p.version);
        for step in 0..settings.horizon {
            let action: Vec<f32> = match (policy.as_ref(), version) {
                (Some(p), Some(_)) => {
                    let batch = ObsBatch::vectors_only(
                        tch::Tensor::from_slice(&obs).view([1, obs.len() as i64]),
                    );
                    p.act(&batch, false, settings.action_dim)
                }
                _ => (0..settings.action_dim)
                    .map(|_| rng.random_range(-1.0..1.0))
                    .collect(),
            };
            let next: Vec<f32> = obs
                .iter()
                .map(|v| (v + rng.random_range(-0.05..0.05)).clamp(-1.0, 1.0))
                .collect();
            let mut flags = TransitionFlags::empty();
            if step == 0 {
                flags = flags | TransitionFlags::FIRST;
                if layout.step_bytes() > 0 {
                    flags = flags | TransitionFlags::INITIAL_FRAMES;
                }
                if layout.goal_bytes() > 0 {
                    flags = flags | TransitionFlags::GOAL_FRAMES;
                }
            }
            if step + 1 == settings.horizon {
                flags = flags | TransitionFlags::TRUNCATED;
            }
            let mut header = TransitionHeader {
                episode,
                step,
                policy_version: version.unwrap_or(0),
                controller: if version.is_some() {
                    Controller::Policy as u8
                } else {
                    Controller::Prior as u8
                },
                flags,
                reward: -next.iter().map(|v| v.abs()).sum::<f32>() / next.len().max(1) as f32,
                ..TransitionHeader::default()
            };
            header
                .set_vectors(&obs, &next, &action, &vec![0.0; action.len()])
                .map_err(TransitionSendError::Invalid)?;
            frames.paint(episode, step);
            if let Some(r) = redelivery.as_mut() {
                r.sync(publisher)?;
            }
            if let Some(p) = pacer.as_deref_mut()
                && p.before_send(transport, publisher, redelivery.as_mut())
                    .is_err()
            {
                break 'episodes;
            }
            // The transition stays ours until it is delivered: retry on a
            // missing or busy learner until asked to stop; then until the
            // learner has made it durable.
            loop {
                let parts = frames.parts(flags);
                match publisher.send(&header, &parts) {
                    Ok(seq) => {
                        if let Some(r) = redelivery.as_mut() {
                            r.hold(&header, seq, &parts);
                        }
                        break;
                    }
                    Err(TransitionSendError::Invalid(e)) => {
                        return Err(TransitionSendError::Invalid(e));
                    }
                    Err(TransitionSendError::Interrupted { .. }) => break 'episodes,
                    Err(e) => {
                        tracing::warn!("{e}; retrying");
                        if !transport.wait(Duration::from_millis(100)) {
                            break 'episodes;
                        }
                        if let Some(r) = redelivery.as_mut() {
                            r.sync(publisher)?;
                        }
                    }
                }
            }
            obs = next;
            if !period.is_zero() {
                next_step_at += period;
                let now = Instant::now();
                if next_step_at > now && !transport.wait(next_step_at - now) {
                    break 'episodes;
                }
                if next_step_at < now {
                    next_step_at = now;
                }
            } else if !transport.wait(Duration::ZERO) {
                break 'episodes;
            }
        }
        episode += 1;
        summary.episodes = episode;
        if let Some(channel) = cycle.as_mut()
            && episode.is_multiple_of(settings.episodes_per_cycle)
        {
            let cycle_index = episode / settings.episodes_per_cycle;
            summary.resets += 1;
            let request = ResetRequest {
                cycle: cycle_index,
                object: None,
                timeout: settings.reset_timeout,
                poll: Duration::from_millis(2),
                waiting: "goal cycle done; waiting for the bag reset",
            };
            match request_reset(transport, channel, &request) {
                ResetAnswer::Stopped => break,
                ResetAnswer::TimedOut => summary.reset_timeouts += 1,
                ResetAnswer::Done | ResetAnswer::Failed | ResetAnswer::NotSent => {}
            }
        }
    }
    if let Some(r) = redelivery.as_mut() {
        summary.unconfirmed = r.settle(publisher, SETTLE) as u64;
        summary.resent = r.resent;
    }
    let stats = publisher.stats();
    summary.sent = stats.sent;
    summary.dropped = stats.dropped;
    summary.waited = stats.waited;
    Ok(())
}

/// How long a stopping actor waits for the learner to make what it sent
/// durable.
pub const SETTLE: Duration = Duration::from_secs(5);

/// Runs the resetting robot: answers every reset request after `reset_time`.
pub fn run_reset(
    transport: &Transport,
    channel: &mut CycleChannel,
    reset_time: Duration,
    summary: &mut ActorSummary,
) {
    let mut last_cycle = None;
    while transport.wait(Duration::from_millis(2)) {
        let message = match channel.try_recv() {
            Ok(Some(m)) => m,
            Ok(None) => continue,
            Err(e) => {
                tracing::warn!("{e}");
                continue;
            }
        };
        if message.kind() != Some(CycleKind::NeedsReset) || last_cycle == Some(message.cycle) {
            continue;
        }
        tracing::info!(cycle = message.cycle, "resetting the bag (synthetic)");
        let started = Instant::now();
        while started.elapsed() < reset_time {
            if !transport.wait(Duration::from_millis(5)) {
                return;
            }
        }
        match channel.send(CycleMessage::new(
            CycleKind::ResetDone,
            0,
            message.cycle,
            message.goal_index,
        )) {
            Ok(()) => {
                last_cycle = Some(message.cycle);
                summary.resets += 1;
            }
            Err(e) => tracing::warn!("{e}"),
        }
    }
}

/// Patterned frames of one layout: the initial, goal and current blocks.
#[derive(Debug)]
struct FrameSet {
    initial: Vec<u8>,
    goal: Vec<u8>,
    current: Vec<u8>,
}

impl FrameSet {
    fn new(layout: &FrameLayout) -> Self {
        Self {
            initial: vec![0; layout.step_bytes()],
            goal: vec![0; layout.goal_bytes()],
            current: vec![0; layout.step_bytes()],
        }
    }

    /// A cheap moving gradient, so consecutive frames differ.
    fn paint(&mut self, episode: u64, step: u32) {
        let shift = (episode as usize)
            .wrapping_mul(31)
            .wrapping_add(step as usize * 7);
        if step == 0 {
            self.initial.clone_from(&self.current);
            for (i, b) in self.goal.iter_mut().enumerate() {
                *b = (i + shift) as u8;
            }
        }
        for (i, b) in self.current.iter_mut().enumerate() {
            *b = (i / 3 + shift) as u8;
        }
    }

    fn parts(&self, flags: TransitionFlags) -> Vec<&[u8]> {
        let mut parts = Vec::with_capacity(3);
        if flags.contains(TransitionFlags::INITIAL_FRAMES) {
            parts.push(self.initial.as_slice());
        }
        if flags.contains(TransitionFlags::GOAL_FRAMES) {
            parts.push(self.goal.as_slice());
        }
        parts.push(self.current.as_slice());
        parts
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_summary_json_keeps_its_field_names_and_order() {
        let summary = ActorSummary {
            robot: "spot-2".into(),
            role: "reset".into(),
            reset_timeouts: 1,
            weights: WeightsCounters {
                weights_version: 4,
                weights_applied: 3,
                weights_refused: 0,
            },
            ..ActorSummary::default()
        };
        assert_eq!(
            serde_json::to_string(&summary).expect("json"),
            "{\"robot\":\"spot-2\",\"role\":\"reset\",\"episodes\":0,\"sent\":0,\
             \"dropped\":0,\"resent\":0,\"unconfirmed\":0,\"waited\":0,\"resets\":0,\"learner_waits\":0,\"learner_wait_s\":0.0,\
             \"reset_timeouts\":1,\
             \"weights_version\":4,\"weights_applied\":3,\"weights_refused\":0}"
        );
    }
}
