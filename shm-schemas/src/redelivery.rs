//! An actor's hold on the transitions it sent until the learner has made
//! them durable, and their second delivery to a learner that restarted.
//!
//! The learner journals every transition it takes in and fsyncs the
//! journal in small batches; its progress message says, per publisher,
//! below which sequence number everything is durable, and which run of the
//! learner (`epoch`) says so. An actor keeps each transition it sent until
//! the receipt passes it. A learner killed at any moment comes back with
//! what was durable (checkpoint plus journal) and a new epoch; on seeing
//! the new epoch the actor sends again what it still holds, with the
//! sequence numbers it had, and the learner takes each number once.
//! Nothing an actor sent is lost unless the actor dies too before the
//! learner is back (the learner then counts the gap as lost).

use std::collections::VecDeque;

use crate::progress::LearnerProgress;
use crate::{
    ProgressSubscriber, ServiceOpenError, TransitionHeader, TransitionPublisher,
    TransitionSendError, Transport,
};

/// The most transitions an actor holds; beyond it the oldest are given up
/// (and said so): a learner that makes nothing durable for this long is
/// not coming back soon.
pub const MAX_HELD: usize = 65_536;

/// Sent transitions not yet durable at the learner.
#[derive(Debug)]
pub struct Redelivery {
    actor_id: u32,
    progress: ProgressSubscriber,
    held: VecDeque<(TransitionHeader, Vec<Vec<u8>>)>,
    epoch: Option<u64>,
    /// Transitions sent again to a restarted learner.
    pub resent: u64,
    /// Transitions given up because more than [`MAX_HELD`] were held.
    pub given_up: u64,
}

impl Redelivery {
    /// The hold of actor `actor_id` on `transport`.
    pub fn new(transport: &Transport, actor_id: u32) -> Result<Self, ServiceOpenError> {
        Ok(Self {
            actor_id,
            progress: transport.progress_subscriber()?,
            held: VecDeque::new(),
            epoch: None,
            resent: 0,
            given_up: 0,
        })
    }

    /// Transitions held now.
    pub fn held(&self) -> usize {
        self.held.len()
    }

    /// Keeps a transition that went out with sequence number `seq`.
    pub fn hold(&mut self, header: &TransitionHeader, seq: u64, frames: &[&[u8]]) {
        self.keep(header, seq, frames.iter().map(|f| f.to_vec()).collect());
    }

    /// [`Redelivery::hold`] of frames the caller copied already (out of a
    /// loaned sample before it went out).
    pub fn keep(&mut self, header: &TransitionHeader, seq: u64, frames: Vec<Vec<u8>>) {
        let mut header = *header;
        header.publisher_seq = seq;
        self.held.push_back((header, frames));
        if self.held.len() > MAX_HELD {
            self.held.pop_front();
            self.given_up += 1;
            if self.given_up.is_power_of_two() {
                tracing::warn!(
                    given_up = self.given_up,
                    "the learner has made nothing durable for {MAX_HELD} transitions; the \
                     oldest held ones are given up (a learner restarted now counts them lost)"
                );
            }
        }
    }

    /// Reads the learner's newest progress: lets go of what it made
    /// durable, and when it is a new run of the learner sends again
    /// everything still held. Returns how many went out again.
    pub fn sync(
        &mut self,
        publisher: &mut TransitionPublisher,
    ) -> Result<usize, TransitionSendError> {
        let progress = match self.progress.latest() {
            Ok(Some(p)) => p,
            Ok(None) => return Ok(0),
            Err(e) => {
                tracing::warn!("{e}; cannot see what the learner made durable");
                return Ok(0);
            }
        };
        self.release(&progress, publisher.origin());
        let restarted = self.epoch.is_some_and(|e| e != progress.epoch);
        self.epoch = Some(progress.epoch);
        if !restarted || self.held.is_empty() {
            return Ok(0);
        }
        tracing::info!(
            held = self.held.len(),
            "the learner restarted; sending again what it had not made durable"
        );
        let mut n = 0;
        for (header, frames) in &self.held {
            let parts: Vec<&[u8]> = frames.iter().map(Vec::as_slice).collect();
            publisher.resend(header, &parts)?;
            n += 1;
        }
        self.resent += n as u64;
        Ok(n)
    }

    /// At the actor's stop: waits up to `timeout` for the learner to make
    /// everything held durable (sending it again to a learner that
    /// restarted meanwhile). Returns what is still held: sent, and not
    /// known to be kept.
    pub fn settle(
        &mut self,
        publisher: &mut TransitionPublisher,
        timeout: std::time::Duration,
    ) -> usize {
        let started = std::time::Instant::now();
        loop {
            if let Err(e) = self.sync(publisher) {
                tracing::warn!("{e}; cannot send again what the learner lost");
            }
            if self.held.is_empty() || started.elapsed() >= timeout {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        if !self.held.is_empty() {
            tracing::warn!(
                held = self.held.len(),
                "stopping with transitions the learner has not confirmed as durable"
            );
        }
        self.held.len()
    }

    fn release(&mut self, progress: &LearnerProgress, origin: u128) {
        let Some(durable) = progress.durable_of(self.actor_id, origin) else {
            return;
        };
        while self
            .held
            .front()
            .is_some_and(|(h, _)| h.publisher_seq < durable)
        {
            self.held.pop_front();
        }
    }
}
