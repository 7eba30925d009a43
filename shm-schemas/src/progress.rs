//! The learner's progress, which paces the actors: the update-to-data
//! ratio as a rate limiter on both sides of the transport, modelled on
//! Reverb's `SampleToInsertRatio`.
//!
//! An *insert* is one transition the learner stored; a *sample* is one
//! update (which takes `utd` critic steps). After `warmup` inserts the
//! learner may run one update per insert, and no more ([`SampleToInsertRatio::may_sample`]);
//! an actor may insert only while the learner owes at most `slack` updates
//! once the insert lands ([`SampleToInsertRatio::may_insert`]). Between the
//! two the learner never runs ahead of the data and the data never runs
//! ahead of the learner by more than `slack` updates, so over a run the
//! achieved ratio (critic steps per insert after the warm-up) is the
//! configured one up to `slack` (plus, when actors wait only between
//! episodes, one episode) over the run's inserts.
//!
//! The learner publishes a [`LearnerProgress`] after every update and every
//! batch it receives (history 1: a late actor sees the newest at once). An
//! actor counts the run's inserts as the learner's stored ones plus its own
//! transitions the learner has not yet received, from the receipt the
//! message carries for it (the next sequence number the learner expects of
//! that actor), so a transition in flight is never counted twice or missed.
//!
//! The receipt also says how far the learner has made that actor's
//! transitions durable (journaled and fsynced, or in a checkpoint): an
//! actor holds every transition it sent until then ([`crate::Redelivery`]),
//! and sends them again to a learner that restarted (a new `epoch`), so a
//! learner killed at any moment loses nothing an actor sent.

use iceoryx2::prelude::ZeroCopySend;

use crate::SCHEMA_VERSION;

/// Actors a progress message carries receipts for.
pub const MAX_RECEIPTS: usize = 64;

/// The update-to-data ratio as a limiter: one update per insert after
/// `min_size_to_sample` inserts, inserts at most `error_buffer` updates
/// ahead of the learner.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SampleToInsertRatio {
    /// Inserts before the first update (the learner's warm-up).
    pub min_size_to_sample: u64,
    /// Updates the learner may owe once an insert lands.
    pub error_buffer: u64,
}

impl SampleToInsertRatio {
    /// Updates `inserts` allow that `updates` have not yet used.
    pub fn owed(&self, inserts: u64, updates: u64) -> u64 {
        inserts
            .saturating_sub(self.min_size_to_sample)
            .saturating_sub(updates)
    }

    /// Whether the learner may run one more update.
    pub fn may_sample(&self, inserts: u64, updates: u64) -> bool {
        self.owed(inserts, updates) > 0
    }

    /// Whether one more insert keeps the learner within its error buffer.
    pub fn may_insert(&self, inserts: u64, updates: u64) -> bool {
        self.owed(inserts + 1, updates) <= self.error_buffer
    }

    /// Whether the learner owes nothing (an actor that waits only between
    /// episodes starts the next one then).
    pub fn caught_up(&self, inserts: u64, updates: u64) -> bool {
        self.owed(inserts, updates) == 0
    }
}

/// What the learner has received of one actor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("autopractice::ActorReceipt")]
#[repr(C)]
pub struct ActorReceipt {
    /// The actor's id.
    pub actor_id: u32,
    /// 1 when this row is in use.
    pub used: u32,
    /// The sequence number the learner expects next from this actor (its
    /// newest received one plus one).
    pub next_seq: u64,
    /// Every transition of this actor's publisher below this sequence
    /// number is durable at the learner.
    pub durable_seq: u64,
    /// The publisher these numbers are of (its iceoryx2 id, high and low
    /// halves): a restarted actor has a new one, numbered from 0 again.
    pub origin: [u64; 2],
}

/// A publisher id as the two halves a receipt stores.
pub fn origin_halves(origin: u128) -> [u64; 2] {
    [(origin >> 64) as u64, origin as u64]
}

/// The learner's progress, published after every update and receive.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("autopractice::LearnerProgress")]
#[repr(C)]
pub struct LearnerProgress {
    /// Must equal [`SCHEMA_VERSION`].
    pub schema_version: u32,
    /// Critic steps per update (the configured UTD), for readers.
    pub utd: u32,
    /// Updates done.
    pub updates: u64,
    /// Transitions stored (inserts).
    pub inserts: u64,
    /// The limiter's warm-up ([`SampleToInsertRatio::min_size_to_sample`]).
    pub warmup: u64,
    /// The limiter's [`SampleToInsertRatio::error_buffer`].
    pub slack: u64,
    /// Host monotonic time at publish.
    pub published_ns: u64,
    /// Which run of the learner this is (its start time, host monotonic
    /// ns): a new value means a restarted learner, which has only what was
    /// durable.
    pub epoch: u64,
    /// The newest policy version the learner has published (its update
    /// count then; published before this message goes out). An actor that
    /// starts an episode once the learner is caught up acts with exactly
    /// this version, whatever the timing: the playpen's runs repeat.
    pub weights_version: u64,
    /// The run's budget of inserts (0: none): an actor paced per step sends
    /// no transition past it, so a run stores exactly its first `budget`.
    pub budget: u64,
    /// Receipts, one row per actor seen (the first [`MAX_RECEIPTS`]).
    pub receipts: [ActorReceipt; MAX_RECEIPTS],
}

impl Default for LearnerProgress {
    fn default() -> Self {
        Self {
            schema_version: SCHEMA_VERSION,
            utd: 1,
            updates: 0,
            inserts: 0,
            warmup: 0,
            slack: 0,
            published_ns: 0,
            epoch: 0,
            weights_version: 0,
            budget: 0,
            receipts: [ActorReceipt::default(); MAX_RECEIPTS],
        }
    }
}

impl LearnerProgress {
    /// The limiter the learner runs.
    pub fn limiter(&self) -> SampleToInsertRatio {
        SampleToInsertRatio {
            min_size_to_sample: self.warmup,
            error_buffer: self.slack,
        }
    }

    /// `actor_id`'s receipt row, or a free one.
    fn row_of(&self, actor_id: u32) -> Option<usize> {
        let free = self.receipts.iter().position(|r| r.used == 0);
        self.receipts
            .iter()
            .position(|r| r.used == 1 && r.actor_id == actor_id)
            .or(free)
    }

    /// Records that the learner received `seq` from `actor_id`; `false`
    /// when every receipt row is taken by other actors (that actor's
    /// transitions in flight are then not seen, and it may run up to its
    /// in-flight count ahead).
    pub fn receipt(&mut self, actor_id: u32, seq: u64) -> bool {
        let Some(k) = self.row_of(actor_id) else {
            return false;
        };
        let r = &mut self.receipts[k];
        r.used = 1;
        r.actor_id = actor_id;
        r.next_seq = r.next_seq.max(seq + 1);
        true
    }

    /// Sets `actor_id`'s row to its publisher `origin`'s numbers: received
    /// up to `next_seq`, durable up to `durable_seq` (a new origin replaces
    /// the old one's numbers). `false` when every row is taken.
    pub fn set_receipt(
        &mut self,
        actor_id: u32,
        origin: u128,
        next_seq: u64,
        durable_seq: u64,
    ) -> bool {
        let Some(k) = self.row_of(actor_id) else {
            return false;
        };
        self.receipts[k] = ActorReceipt {
            actor_id,
            used: 1,
            next_seq,
            durable_seq,
            origin: origin_halves(origin),
        };
        true
    }

    /// How far the learner has made publisher `origin` of `actor_id`
    /// durable; `None` when its row is of another publisher or absent.
    pub fn durable_of(&self, actor_id: u32, origin: u128) -> Option<u64> {
        self.receipts
            .iter()
            .find(|r| r.used == 1 && r.actor_id == actor_id && r.origin == origin_halves(origin))
            .map(|r| r.durable_seq)
    }

    /// The next sequence number the learner expects from `actor_id`, if it
    /// has received anything from it.
    pub fn next_seq_of(&self, actor_id: u32) -> Option<u64> {
        self.receipts
            .iter()
            .find(|r| r.used == 1 && r.actor_id == actor_id)
            .map(|r| r.next_seq)
    }

    /// The run's inserts as actor `actor_id` counts them: the learner's
    /// stored ones plus its own sent (`next_seq` is the sequence number its
    /// next transition gets) and not yet received.
    pub fn inserts_seen_by(&self, actor_id: u32, next_seq: u64) -> u64 {
        let received = self.next_seq_of(actor_id).unwrap_or(next_seq);
        self.inserts + next_seq.saturating_sub(received)
    }

    /// Whether actor `actor_id` may send its next transition.
    pub fn may_insert(&self, actor_id: u32, next_seq: u64) -> bool {
        self.limiter()
            .may_insert(self.inserts_seen_by(actor_id, next_seq), self.updates)
    }

    /// Whether the learner owes nothing, counting actor `actor_id`'s
    /// transitions in flight.
    pub fn caught_up(&self, actor_id: u32, next_seq: u64) -> bool {
        self.limiter()
            .caught_up(self.inserts_seen_by(actor_id, next_seq), self.updates)
    }

    /// Whether actor `actor_id`'s next transition is still within the run's
    /// budget (always, without one).
    pub fn within_budget(&self, actor_id: u32, next_seq: u64) -> bool {
        self.budget == 0 || self.inserts_seen_by(actor_id, next_seq) < self.budget
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_is_stable() {
        assert_eq!(size_of::<ActorReceipt>(), 40);
        assert_eq!(size_of::<LearnerProgress>(), 72 + 40 * MAX_RECEIPTS);
    }

    #[test]
    fn the_ratio_allows_one_update_per_insert_after_the_warm_up() {
        let r = SampleToInsertRatio {
            min_size_to_sample: 3,
            error_buffer: 1,
        };
        assert!(!r.may_sample(3, 0), "no update before the warm-up is past");
        assert!(r.may_sample(4, 0));
        assert!(!r.may_sample(4, 1), "one update per insert");
        // Inserts: free during the warm-up, then at most one update owed.
        assert!(r.may_insert(0, 0) && r.may_insert(3, 0));
        assert!(!r.may_insert(4, 0), "a second owed update");
        assert!(r.may_insert(4, 1));
        assert!(r.caught_up(4, 1) && !r.caught_up(5, 1));
    }

    #[test]
    fn a_run_paced_by_the_limiter_holds_the_ratio() {
        // An actor inserting whenever allowed and a learner updating
        // whenever allowed, interleaved at any speeds: the learner never
        // owes more than the slack, never runs ahead of the data.
        let r = SampleToInsertRatio {
            min_size_to_sample: 10,
            error_buffer: 2,
        };
        let (mut inserts, mut updates) = (0u64, 0u64);
        let mut rng = 12345u64;
        for _ in 0..100_000 {
            rng = rng
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            if rng >> 63 == 0 {
                if r.may_insert(inserts, updates) {
                    inserts += 1;
                }
            } else if r.may_sample(inserts, updates) {
                updates += 1;
            }
            assert!(updates <= inserts.saturating_sub(10));
            assert!(r.owed(inserts, updates) <= 2);
        }
        assert!(inserts > 1000);
    }

    #[test]
    fn in_flight_transitions_count_once() {
        let mut p = LearnerProgress {
            inserts: 100,
            updates: 90,
            warmup: 10,
            slack: 1,
            ..LearnerProgress::default()
        };
        // Nothing received from actor 7 yet: its sends are not counted
        // twice (it may run its in-flight count ahead).
        assert_eq!(p.inserts_seen_by(7, 5), 100);
        assert!(p.receipt(7, 4));
        assert_eq!(p.next_seq_of(7), Some(5));
        // Everything up to seq 4 received; seq 5 and 6 sent, in flight.
        assert_eq!(p.inserts_seen_by(7, 7), 102);
        assert!(!p.may_insert(7, 7));
        assert!(p.may_insert(7, 5), "owed 0 + 1 after the insert");
        assert!(p.caught_up(7, 5) && !p.caught_up(7, 6));
        // Receipts never go back (a late, out-of-order report).
        p.receipt(7, 2);
        assert_eq!(p.next_seq_of(7), Some(5));
    }

    #[test]
    fn the_budget_counts_transitions_in_flight() {
        let mut p = LearnerProgress {
            inserts: 8,
            ..LearnerProgress::default()
        };
        assert!(p.within_budget(1, 1_000), "no budget: always");
        p.budget = 10;
        assert!(p.receipt(1, 7));
        // Received 0..=7; 8 in flight: the next (9) is the tenth insert.
        assert!(p.within_budget(1, 9));
        assert!(!p.within_budget(1, 10));
    }

    #[test]
    fn receipts_fill_up_and_say_so() {
        let mut p = LearnerProgress::default();
        for a in 0..MAX_RECEIPTS as u32 {
            assert!(p.receipt(a, 0));
        }
        assert!(!p.receipt(999, 0));
        assert!(p.receipt(3, 8), "a known actor keeps its row");
        assert_eq!(p.next_seq_of(3), Some(9));
    }
}
