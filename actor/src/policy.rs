//! The learner's policy on the acting side: the network with the newest
//! published weights, and the counters of the weights it took or refused,
//! shared by the robot loop's and the synthetic actor's summaries.

use learner::nets::encoder::ObsBatch;
use learner::policy::Policy;
use serde::Serialize;
use shm_schemas::WeightsSubscriber;

/// How long an actor waits for weights the learner says it published.
pub const WEIGHTS_DUE: std::time::Duration = std::time::Duration::from_secs(10);

/// What became of the published weights; part of each actor's summary.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct WeightsCounters {
    /// Newest policy version applied (0: the initial weights or none).
    pub weights_version: u64,
    /// Weight updates applied.
    pub weights_applied: u64,
    /// Weight updates refused (checksum, shape).
    pub weights_refused: u64,
}

/// The learner's policy as this actor runs it: the same network code,
/// loaded with the newest published weights between episodes.
#[derive(Debug)]
pub struct ActingPolicy {
    /// The network.
    pub policy: Policy,
    /// Where weights arrive (None: fixed weights loaded from a file).
    pub weights: Option<WeightsSubscriber>,
    /// Version loaded, if any.
    pub version: Option<u64>,
}

impl ActingPolicy {
    /// Applies the newest published weights if they are newer than ours.
    pub fn refresh(&mut self, summary: &mut WeightsCounters) {
        let Some(weights) = &mut self.weights else {
            return;
        };
        let update = match weights.latest() {
            Ok(Some(u)) => u,
            Ok(None) => return,
            Err(e) => {
                summary.weights_refused += 1;
                tracing::warn!("weights: {e}");
                return;
            }
        };
        if self.version.is_some_and(|v| update.version <= v) {
            return;
        }
        // Version 0 is the learner's untrained network: acting with it is
        // acting at random, and it would end "the prior alone until
        // trained weights arrive" after one episode.
        if update.version == 0 {
            return;
        }
        match self.policy.load_weights(&update.bytes) {
            Ok(()) => {
                if self.version.is_none() {
                    tracing::info!(version = update.version, "first policy weights applied");
                }
                self.version = Some(update.version);
                summary.weights_version = update.version;
                summary.weights_applied += 1;
            }
            Err(e) => {
                summary.weights_refused += 1;
                tracing::warn!(version = update.version, "refusing weights: {e}");
            }
        }
    }

    /// Applies the published weights until version `version` (or a newer
    /// one) is loaded: the learner named it as published, so it is on its
    /// way. `false` when a signal arrived meanwhile. Weights that do not
    /// come within [`WEIGHTS_DUE`] (refused ones, say) are given up on with
    /// a warning, and the episode acts with what it has.
    pub fn refresh_to(
        &mut self,
        version: u64,
        transport: &shm_schemas::Transport,
        summary: &mut WeightsCounters,
    ) -> bool {
        let started = std::time::Instant::now();
        loop {
            self.refresh(summary);
            // Version 0 is never applied (see `refresh`).
            if self.weights.is_none() || version == 0 || self.version.is_some_and(|v| v >= version)
            {
                return true;
            }
            if started.elapsed() >= WEIGHTS_DUE {
                tracing::warn!(
                    version,
                    have = self.version.unwrap_or(0),
                    "the published weights did not arrive; acting with the ones held"
                );
                return true;
            }
            if !transport.wait(crate::pace::POLL) {
                return false;
            }
        }
    }

    /// The network's action for one observation (`deterministic`: tanh of its
    /// mean, as in evaluation); zeros if its output is not a vector.
    pub fn act(&self, batch: &ObsBatch, deterministic: bool, action_dim: usize) -> Vec<f32> {
        Vec::<f32>::try_from(self.policy.act(batch, deterministic).view([-1]))
            .unwrap_or_else(|_| vec![0.0; action_dim])
    }
}
