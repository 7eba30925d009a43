//! The actor's side of the update-to-data ratio: it waits for the learner
//! when the learner owes more updates than the limiter allows
//! (`shm_schemas::progress`).
//!
//! - In the playpen it waits before each transition goes out: the world's
//!   clock (fast mode) does not move while it waits, so the ratio holds at
//!   every step and nothing about the task changes.
//! - On a real robot it never waits within an episode (a robot frozen in
//!   the middle of a motion is neither safe nor the same task): it waits
//!   between episodes until the learner owes nothing, and runs the next
//!   episode through. The ratio then holds over the run to within one
//!   episode.
//! - Either way, each episode starts once the learner owes nothing, with
//!   the policy version the learner published by then: the weights an
//!   episode acts with follow from the data, not from the timing.

use std::time::{Duration, Instant};

use serde::Deserialize;
use shm_schemas::{
    LearnerProgress, ProgressSubscriber, Redelivery, TransitionPublisher, Transport,
};

/// When an actor waits for the learner (`[actor] wait_for_learner`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum WaitForLearner {
    /// `step` in the simulated playpen (the bridge has a world service),
    /// `episode` on real robots.
    #[default]
    Auto,
    /// Before every transition.
    Step,
    /// Between episodes only.
    Episode,
    /// Never: the learner falls behind when it is slower (the achieved
    /// ratio in `metrics.csv` says by how much).
    Never,
}

/// Where an actor stands with the learner.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pacing {
    /// Wait before every transition.
    Step,
    /// Wait between episodes.
    Episode,
}

impl WaitForLearner {
    /// The pacing this setting gives, `playpen` saying whether the bridge
    /// is the simulated playpen; `None`: never wait.
    pub fn pacing(self, playpen: bool) -> Option<Pacing> {
        match self {
            Self::Auto if playpen => Some(Pacing::Step),
            Self::Auto | Self::Episode => Some(Pacing::Episode),
            Self::Step => Some(Pacing::Step),
            Self::Never => None,
        }
    }
}

/// Why a wait ended without the learner's go-ahead.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stopped;

/// An actor's reader of the learner's progress, and its waits.
#[derive(Debug)]
pub struct Pacer {
    progress: ProgressSubscriber,
    actor_id: u32,
    pacing: Pacing,
    /// Times it waited.
    pub waits: u64,
    /// Seconds it waited, in all (the actor's `learner_wait` stage).
    pub waited_s: f64,
}

/// How often a waiting actor looks at the learner's progress (and at
/// the weights it was told are published).
pub const POLL: Duration = Duration::from_micros(500);
/// A wait longer than this is logged (and again at every multiple).
const SAY_AFTER: Duration = Duration::from_secs(30);

impl Pacer {
    /// Paces actor `actor_id` by the learner's progress on `transport`.
    pub fn new(
        transport: &Transport,
        actor_id: u32,
        pacing: Pacing,
    ) -> Result<Self, shm_schemas::ServiceOpenError> {
        Ok(Self {
            progress: transport.progress_subscriber()?,
            actor_id,
            pacing,
            waits: 0,
            waited_s: 0.0,
        })
    }

    /// How this actor is paced.
    pub fn pacing(&self) -> Pacing {
        self.pacing
    }

    /// Waits (step pacing) until `publisher`'s next transition may go
    /// out: the learner owes at most the slack once it lands, and it is
    /// within the run's budget (past it the actor waits for the stop, so
    /// the run stores exactly its budget). While it waits, `redelivery`
    /// sends a restarted learner what it lost (until then the learner
    /// counts those as in flight, and the wait would never end).
    pub fn before_send(
        &mut self,
        transport: &Transport,
        publisher: &mut TransitionPublisher,
        redelivery: Option<&mut Redelivery>,
    ) -> Result<(), Stopped> {
        if self.pacing != Pacing::Step {
            return Ok(());
        }
        let (id, next_seq) = (self.actor_id, publisher.next_seq());
        let mut said = false;
        self.wait_for(transport, publisher, redelivery, |p| {
            if !p.within_budget(id, next_seq) {
                if !said {
                    said = true;
                    tracing::info!(
                        budget = p.budget,
                        "the run's budget is sent; waiting for the stop"
                    );
                }
                return false;
            }
            p.may_insert(id, next_seq)
        })
        .map(drop)
    }

    /// Waits before an episode until the learner owes nothing, counting
    /// `publisher`'s transitions sent so far (and sends a restarted learner
    /// what it lost, as [`Pacer::before_send`] does). Returns the policy
    /// version the learner has published by then: the episode acts with
    /// it, so which weights an episode gets is a function of the data
    /// alone, not of the timing, and a playpen run repeats from its seed.
    /// `None` when the learner's progress cannot be read.
    pub fn before_episode(
        &mut self,
        transport: &Transport,
        publisher: &mut TransitionPublisher,
        redelivery: Option<&mut Redelivery>,
    ) -> Result<Option<u64>, Stopped> {
        let (id, next_seq) = (self.actor_id, publisher.next_seq());
        let progress = self.wait_for(transport, publisher, redelivery, |p| {
            p.caught_up(id, next_seq)
        })?;
        Ok(progress.map(|p| p.weights_version))
    }

    /// Waits until `ready` holds of the learner's newest progress, and
    /// returns it (`None`: the progress port broke, and the actor goes on).
    fn wait_for(
        &mut self,
        transport: &Transport,
        publisher: &mut TransitionPublisher,
        mut redelivery: Option<&mut Redelivery>,
        mut ready: impl FnMut(&LearnerProgress) -> bool,
    ) -> Result<Option<LearnerProgress>, Stopped> {
        let started = Instant::now();
        let mut said = Duration::ZERO;
        let progress = loop {
            if let Some(r) = redelivery.as_deref_mut()
                && let Err(e) = r.sync(publisher)
            {
                tracing::warn!("{e}; cannot send again what the learner lost");
            }
            let newest = match self.progress.latest() {
                Ok(p) => p,
                Err(e) => {
                    // A broken progress port must not stall practice.
                    tracing::warn!("{e}; going on without waiting for the learner");
                    return Ok(None);
                }
            };
            if let Some(p) = newest
                && ready(&p)
            {
                break p;
            }
            let waited = started.elapsed();
            if waited >= said + SAY_AFTER {
                said = waited;
                match newest {
                    Some(p) => tracing::info!(
                        waited_s = waited.as_secs(),
                        updates = p.updates,
                        inserts = p.inserts,
                        owed = p.limiter().owed(p.inserts, p.updates),
                        "waiting for the learner to catch up (update-to-data ratio)"
                    ),
                    None => tracing::warn!(
                        waited_s = waited.as_secs(),
                        "no progress from the learner yet; waiting for it"
                    ),
                }
            }
            if !transport.wait(POLL) {
                self.waited_s += started.elapsed().as_secs_f64();
                return Err(Stopped);
            }
        };
        let waited = started.elapsed();
        if waited > POLL {
            self.waits += 1;
        }
        self.waited_s += waited.as_secs_f64();
        Ok(Some(progress))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auto_waits_per_step_in_the_playpen_and_per_episode_on_robots() {
        assert_eq!(WaitForLearner::Auto.pacing(true), Some(Pacing::Step));
        assert_eq!(WaitForLearner::Auto.pacing(false), Some(Pacing::Episode));
        assert_eq!(WaitForLearner::Step.pacing(false), Some(Pacing::Step));
        assert_eq!(WaitForLearner::Episode.pacing(true), Some(Pacing::Episode));
        assert_eq!(WaitForLearner::Never.pacing(true), None);
    }
}
