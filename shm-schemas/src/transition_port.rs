//! Typed ports of the transitions service.

use std::collections::BTreeMap;
use std::mem::MaybeUninit;
use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::{BackpressureAction, BackpressureInfo, SendError};
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::port_factory::PortFactory as _;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;

use crate::SCHEMA_VERSION;
use crate::clock::monotonic_ns;
use crate::loaned::LoanedPayload;
use crate::service::{PubSubSettings, ServiceKind, ServiceOpenError, Transport};
use crate::signal::termination_requested;
use crate::transition::{FrameLayout, TransitionFlags, TransitionHeader, TransitionInvalid};

type Factory = PortFactory<ipc::Service, [u8], TransitionHeader>;

fn open_wakeup(
    transport: &Transport,
) -> Result<
    (
        String,
        iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
    ),
    ServiceOpenError,
> {
    let config = transport.config();
    transport.open_event(ServiceKind::TransitionsReady, config.max_actors, 2)
}

/// The transitions service is sized identically by every opener.
fn settings(transport: &Transport) -> PubSubSettings {
    let config = transport.config();
    PubSubSettings {
        max_publishers: config.max_actors,
        // The learner, plus one observer (a monitoring or recording tool).
        max_subscribers: 2,
        buffer: config.subscriber_buffer,
        history: 0,
        safe_overflow: false,
    }
}

/// Why a transition was not sent. The caller still owns the transition.
#[derive(Debug, thiserror::Error)]
pub enum TransitionSendError {
    /// The transition is invalid and would be refused by the learner.
    #[error("refusing to send an invalid transition: {0}")]
    Invalid(#[from] TransitionInvalid),
    /// No learner connected within the connect timeout.
    #[error("no learner is subscribed to {service} (waited {waited_ms} ms)")]
    NoSubscriber {
        /// The service.
        service: String,
        /// How long the publisher waited.
        waited_ms: u64,
    },
    /// The learner's queue stayed full for the whole send timeout; counted
    /// in [`PublisherStats::dropped`].
    #[error(
        "learner queue on {service} stayed full for {waited_ms} ms; transition {seq} not delivered"
    )]
    Backpressure {
        /// The service.
        service: String,
        /// How long the publisher waited.
        waited_ms: u64,
        /// The sequence number the transition would have had.
        seq: u64,
    },
    /// A learner is subscribed but did not poll within the send timeout, so
    /// it never attached to this publisher; counted in
    /// [`PublisherStats::dropped`].
    #[error(
        "learner on {service} did not attach to this publisher within {waited_ms} ms; transition {seq} not delivered"
    )]
    NotAttached {
        /// The service.
        service: String,
        /// How long the publisher waited.
        waited_ms: u64,
        /// The sequence number the transition would have had.
        seq: u64,
    },
    /// SIGINT or SIGTERM arrived while waiting; nothing was delivered and
    /// the sequence number was not used.
    #[error("interrupted by a termination request while sending on {service}")]
    Interrupted {
        /// The service.
        service: String,
    },
    /// Shared memory could not be loaned or the send failed.
    #[error("shared-memory send on {service} failed: {cause}")]
    Transport {
        /// The service.
        service: String,
        /// iceoryx2's failure.
        cause: String,
    },
}

/// Counters of one publisher.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PublisherStats {
    /// Transitions delivered to the learner.
    pub sent: u64,
    /// Transitions that could not be delivered within the send timeout.
    pub dropped: u64,
    /// Sends that waited on a full learner queue (whether or not they then
    /// got through).
    pub waited: u64,
    /// Payload bytes delivered.
    pub sent_bytes: u64,
    /// Transitions sent again to a restarted learner.
    pub resent: u64,
}

/// An actor's publisher of transitions.
#[derive(Debug)]
pub struct TransitionPublisher {
    service: String,
    factory: Factory,
    publisher: Publisher<ipc::Service, [u8], TransitionHeader>,
    actor_id: u32,
    layout: FrameLayout,
    next_seq: u64,
    connect_timeout: Duration,
    send_timeout: Duration,
    stats: PublisherStats,
    waited_flag: std::sync::Arc<std::sync::atomic::AtomicBool>,
    wakeup: Notifier<ipc::Service>,
    /// The last send reached a learner's queue, and no learner has gone
    /// away since: a loaned sample goes out as it is. Otherwise it goes
    /// through the copying send, which waits for a learner to attach.
    attached: bool,
}

impl TransitionPublisher {
    pub(crate) fn open(
        transport: &Transport,
        actor_id: u32,
        layout: FrameLayout,
    ) -> Result<Self, ServiceOpenError> {
        let (service, factory) = transport
            .open_pubsub::<TransitionHeader>(ServiceKind::Transitions, settings(transport))?;
        let config = transport.config();
        let send_timeout = Duration::from_millis(config.send_timeout_ms);
        let waited_flag = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let flag = waited_flag.clone();
        let publisher = factory
            .publisher_builder()
            .initial_max_slice_len(layout.max_payload_bytes().max(1))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            // An actor's pending transition and the next one's, both
            // loaned, while a send or a redelivery loans another.
            .max_loaned_samples(4)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(move |info: &BackpressureInfo| {
                flag.store(true, std::sync::atomic::Ordering::Relaxed);
                if info.elapsed_time < send_timeout && !termination_requested() {
                    BackpressureAction::Retry
                } else {
                    BackpressureAction::DiscardDataAndFail
                }
            })
            .create()
            .map_err(|e| ServiceOpenError::Port {
                port: "transition publisher",
                service: service.clone(),
                cause: format!("{e:?}"),
            })?;
        let (event_service, events) = open_wakeup(transport)?;
        let wakeup = events
            .notifier_builder()
            .create()
            .map_err(|e| ServiceOpenError::Port {
                port: "transition wake-up notifier",
                service: event_service,
                cause: format!("{e:?}"),
            })?;
        Ok(Self {
            service,
            factory,
            publisher,
            actor_id,
            layout,
            next_seq: 0,
            connect_timeout: Duration::from_millis(config.connect_timeout_ms),
            send_timeout,
            stats: PublisherStats::default(),
            waited_flag,
            wakeup,
            attached: false,
        })
    }

    /// The frame layout every transition of this publisher carries.
    pub fn layout(&self) -> &FrameLayout {
        &self.layout
    }

    /// This publisher's counters.
    pub fn stats(&self) -> PublisherStats {
        self.stats
    }

    /// The actor id every transition of this publisher carries.
    pub fn actor_id(&self) -> u32 {
        self.actor_id
    }

    /// The sequence number the next send will use.
    pub fn next_seq(&self) -> u64 {
        self.next_seq
    }

    /// How many learners (subscribers) are connected now.
    pub fn subscriber_count(&self) -> usize {
        self.factory.dynamic_config().number_of_subscribers()
    }

    /// Waits up to the connect timeout for a learner to subscribe.
    pub fn wait_for_subscriber(&mut self) -> Result<(), TransitionSendError> {
        self.wait_for_subscriber_within(self.connect_timeout)
    }

    fn wait_for_subscriber_within(&mut self, timeout: Duration) -> Result<(), TransitionSendError> {
        let start = Instant::now();
        while self.subscriber_count() == 0 {
            self.attached = false;
            if termination_requested() {
                return Err(TransitionSendError::Interrupted {
                    service: self.service.clone(),
                });
            }
            if start.elapsed() >= timeout {
                return Err(TransitionSendError::NoSubscriber {
                    service: self.service.clone(),
                    waited_ms: start.elapsed().as_millis() as u64,
                });
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        Ok(())
    }

    /// Sends one transition. `header` supplies the episode, step, vectors,
    /// reward and provenance; the publisher fills in schema version, actor
    /// id, layout, sequence number and send time. `frames` are written one
    /// after another into shared memory and must add up to the payload the
    /// layout and flags need (see the [`crate::transition`] docs).
    ///
    /// Returns the sequence number the transition was sent with.
    pub fn send(
        &mut self,
        header: &TransitionHeader,
        frames: &[&[u8]],
    ) -> Result<u64, TransitionSendError> {
        let payload_len: usize = frames.iter().map(|f| f.len()).sum();
        let mut header = self.addressed(header, payload_len)?;
        let seq = self.next_seq;
        self.next_seq += 1;
        header.publisher_seq = seq;
        let result = self.deliver(&mut header, frames, payload_len);
        match result {
            Ok(_) => self.stats.sent += 1,
            // It reached nobody: the number is handed back.
            Err(TransitionSendError::Interrupted { .. }) => self.next_seq = seq,
            Err(_) => {}
        }
        result
    }

    /// `header` as this publisher sends it (schema version, actor id,
    /// layout), checked against a payload of `payload_len` bytes, once a
    /// learner is there to take it.
    fn addressed(
        &mut self,
        header: &TransitionHeader,
        payload_len: usize,
    ) -> Result<TransitionHeader, TransitionSendError> {
        let mut header = *header;
        header.schema_version = SCHEMA_VERSION;
        header.actor_id = self.actor_id;
        header.layout = self.layout;
        header.validate(payload_len, None)?;
        self.wait_for_subscriber()?;
        Ok(header)
    }

    /// Sends again a transition this publisher sent before, with the
    /// sequence number it had (`header.publisher_seq`): to a restarted
    /// learner that has not made it durable ([`crate::Redelivery`]).
    pub fn resend(
        &mut self,
        header: &TransitionHeader,
        frames: &[&[u8]],
    ) -> Result<u64, TransitionSendError> {
        let mut header = *header;
        let payload_len: usize = frames.iter().map(|f| f.len()).sum();
        header.validate(payload_len, None)?;
        self.wait_for_subscriber()?;
        let result = self.deliver(&mut header, frames, payload_len);
        if result.is_ok() {
            self.stats.resent += 1;
        }
        result
    }

    /// Loans room in shared memory for a transition with `flags`, for its
    /// frames to be written straight into the sample that goes out
    /// ([`LoanedPayload::push`]); [`TransitionPublisher::send_loaned`]
    /// sends it. One loan may be held (an actor's pending transition)
    /// while another transition is sent.
    pub fn loan(&self, flags: TransitionFlags) -> Result<LoanedPayload, TransitionSendError> {
        let len = self.layout.payload_bytes(flags);
        let sample =
            self.publisher
                .loan_slice_uninit(len)
                .map_err(|e| TransitionSendError::Transport {
                    service: self.service.clone(),
                    cause: format!("loaning {len} bytes: {e:?}"),
                })?;
        Ok(LoanedPayload::new(sample))
    }

    /// Sends a transition whose frames were written into `payload`, like
    /// [`TransitionPublisher::send`] but without copying them: the sample
    /// the frames were written into is the one the learner reads.
    ///
    /// A loaned sample goes out once. If that fails the transition is
    /// gone: a caller that must not lose it copies [`LoanedPayload::bytes`]
    /// first, as an actor's redelivery hold does. A learner that has not
    /// polled since this publisher's last sends may not have attached its
    /// end yet, and a sample sent then reaches nobody:
    /// [`TransitionSendError::NotAttached`], with the sequence number
    /// handed back; the next send goes through [`TransitionPublisher::send`]'s
    /// copy, which waits for the learner to attach (so does the first send
    /// of a publisher, and the first after a learner went away).
    pub fn send_loaned(
        &mut self,
        header: &TransitionHeader,
        payload: LoanedPayload,
    ) -> Result<u64, TransitionSendError> {
        let (payload_len, written) = (payload.len(), payload.written());
        let Some(mut sample) = payload.into_sample() else {
            return Err(TransitionSendError::Invalid(
                TransitionInvalid::PayloadLength {
                    expected: payload_len,
                    received: written,
                },
            ));
        };
        let mut header = self.addressed(header, payload_len)?;
        if !self.attached {
            let copy = sample.payload().to_vec();
            drop(sample);
            return self.send(&header, &[&copy]);
        }
        let seq = self.next_seq;
        self.next_seq += 1;
        header.publisher_seq = seq;
        let started = Instant::now();
        header.sent_ns = monotonic_ns();
        *sample.user_header_mut() = header;
        let result = self.conclude(seq, sample.send(), started, false, payload_len);
        match result {
            Ok(_) => self.stats.sent += 1,
            // It reached nobody: the number is handed back, and the
            // caller's copy goes out with it (through `send`, which waits
            // for a learner that has not attached yet).
            Err(
                TransitionSendError::Interrupted { .. }
                | TransitionSendError::NotAttached { .. }
                | TransitionSendError::NoSubscriber { .. },
            ) => self.next_seq = seq,
            Err(_) => {}
        }
        result
    }

    /// This publisher's iceoryx2 id (what the learner's receipts name).
    pub fn origin(&self) -> u128 {
        self.publisher.id().value()
    }

    fn deliver(
        &mut self,
        header: &mut TransitionHeader,
        frames: &[&[u8]],
        payload_len: usize,
    ) -> Result<u64, TransitionSendError> {
        let started = Instant::now();
        let mut waited = false;
        let result = loop {
            let result = self.send_once(header, frames, payload_len);
            waited |= self
                .waited_flag
                .swap(false, std::sync::atomic::Ordering::Relaxed);
            // A learner that is busy (not polling) has not attached its end
            // of a new publisher's connection yet; the sample reached nobody
            // but a learner is there, so wait for it like for a full queue.
            let unattached = matches!(result, Ok(0)) && self.subscriber_count() > 0;
            if !unattached || started.elapsed() >= self.send_timeout || termination_requested() {
                break result;
            }
            waited = true;
            std::thread::sleep(Duration::from_micros(500));
        };
        self.conclude(header.publisher_seq, result, started, waited, payload_len)
    }

    /// Counts and names how a send of transition `seq` (`payload_len`
    /// bytes, begun at `started`) ended.
    fn conclude(
        &mut self,
        seq: u64,
        result: Result<usize, SendError>,
        started: Instant,
        waited: bool,
        payload_len: usize,
    ) -> Result<u64, TransitionSendError> {
        let waited = waited
            || self
                .waited_flag
                .swap(false, std::sync::atomic::Ordering::Relaxed);
        if waited {
            self.stats.waited += 1;
        }
        self.attached = matches!(result, Ok(n) if n > 0);
        // A signal interrupts iceoryx2's wait on a full queue (EINTR shows
        // as an internal error): the sample reached nobody, so hand the
        // sequence number back and say why.
        if termination_requested()
            && matches!(
                result,
                Ok(0) | Err(SendError::InternalError | SendError::UnableToDeliver)
            )
        {
            return Err(TransitionSendError::Interrupted {
                service: self.service.clone(),
            });
        }
        match result {
            Ok(0) => {
                // The learner went away between the check and the send, or
                // did not poll (attach) within the send timeout.
                self.stats.dropped += 1;
                let waited_ms = started.elapsed().as_millis() as u64;
                if self.subscriber_count() > 0 {
                    Err(TransitionSendError::NotAttached {
                        service: self.service.clone(),
                        waited_ms,
                        seq,
                    })
                } else {
                    Err(TransitionSendError::NoSubscriber {
                        service: self.service.clone(),
                        waited_ms,
                    })
                }
            }
            Ok(_) => {
                self.stats.sent_bytes += payload_len as u64;
                self.wake_learner();
                Ok(seq)
            }
            Err(SendError::UnableToDeliver) => {
                self.stats.dropped += 1;
                tracing::warn!(
                    service = %self.service,
                    seq,
                    timeout_ms = self.send_timeout.as_millis() as u64,
                    dropped = self.stats.dropped,
                    "learner queue stayed full; transition not delivered"
                );
                Err(TransitionSendError::Backpressure {
                    service: self.service.clone(),
                    waited_ms: started.elapsed().as_millis() as u64,
                    seq,
                })
            }
            Err(e) => {
                self.stats.dropped += 1;
                Err(TransitionSendError::Transport {
                    service: self.service.clone(),
                    cause: format!("{e:?}"),
                })
            }
        }
    }

    /// Wakes a learner blocked in [`TransitionSubscriber::wait`]. Every
    /// send notifies (about a microsecond): skipping some would let a
    /// learner sleep while this publisher blocks on its full queue.
    fn wake_learner(&self) {
        if let Err(e) = self.wakeup.notify() {
            tracing::debug!(service = %self.service, "wake-up notify failed: {e:?}");
        }
    }

    /// Loans a sample, writes `frames` and `header` into it, and sends it;
    /// returns the number of subscribers reached.
    fn send_once(
        &self,
        header: &mut TransitionHeader,
        frames: &[&[u8]],
        payload_len: usize,
    ) -> Result<usize, SendError> {
        let mut sample = self
            .publisher
            .loan_slice_uninit(payload_len)
            .map_err(SendError::LoanError)?;
        let mut offset = 0;
        {
            let dst: &mut [MaybeUninit<u8>] = sample.payload_mut();
            for frame in frames {
                dst[offset..offset + frame.len()].write_copy_of_slice(frame);
                offset += frame.len();
            }
        }
        // SAFETY: the loop above wrote every one of the `payload_len` bytes.
        let mut sample = unsafe { sample.assume_init() };
        header.sent_ns = monotonic_ns();
        *sample.user_header_mut() = *header;
        sample.send()
    }
}

/// Ingest counters of one actor, as seen by the learner.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ActorIngest {
    /// Valid transitions received.
    pub received: u64,
    /// Transitions refused (invalid, wrong schema or layout).
    pub rejected: u64,
    /// Sequence numbers never seen: transitions the actor attempted that
    /// did not arrive.
    pub lost: u64,
    /// Why the most recent refusal happened.
    pub last_rejection: Option<String>,
}

/// The learner's ingest counters.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct IngestStats {
    /// Valid transitions received, all actors.
    pub received: u64,
    /// Transitions refused, all actors.
    pub rejected: u64,
    /// Transitions lost in transport, all actors.
    pub lost: u64,
    /// Payload bytes of valid transitions.
    pub received_bytes: u64,
    /// Per actor id.
    pub per_actor: BTreeMap<u32, ActorIngest>,
}

/// One received, validated transition, still in shared memory.
#[derive(Debug)]
pub struct ReceivedTransition {
    sample: Sample<ipc::Service, [u8], TransitionHeader>,
}

impl ReceivedTransition {
    /// The header (already validated).
    pub fn header(&self) -> &TransitionHeader {
        self.sample.user_header()
    }

    /// The publisher that sent it (its iceoryx2 id): an actor's sequence
    /// numbers count per publisher.
    pub fn origin(&self) -> u128 {
        self.sample.origin().value()
    }

    /// The frames, in the order the [`crate::transition`] docs give.
    pub fn payload(&self) -> &[u8] {
        self.sample.payload()
    }
}

/// Why receiving failed (the port itself, not one bad transition).
#[derive(Debug, thiserror::Error)]
#[error("receiving from {service} failed: {cause}")]
pub struct TransitionReceiveError {
    /// The service.
    pub service: String,
    /// iceoryx2's failure.
    pub cause: String,
}

/// The learner's subscriber of every actor's transitions.
#[derive(Debug)]
pub struct TransitionSubscriber {
    service: String,
    subscriber: Subscriber<ipc::Service, [u8], TransitionHeader>,
    wakeup: Listener<ipc::Service>,
    expected_layout: Option<FrameLayout>,
    next_seq: BTreeMap<u128, u64>,
    stats: IngestStats,
}

impl TransitionSubscriber {
    pub(crate) fn open(
        transport: &Transport,
        expected_layout: Option<FrameLayout>,
    ) -> Result<Self, ServiceOpenError> {
        let settings = settings(transport);
        let (service, factory) =
            transport.open_pubsub::<TransitionHeader>(ServiceKind::Transitions, settings)?;
        let subscriber = factory
            .subscriber_builder()
            .buffer_size(settings.buffer)
            .create()
            .map_err(|e| ServiceOpenError::Port {
                port: "transition subscriber",
                service: service.clone(),
                cause: format!("{e:?}"),
            })?;
        // Until the subscriber attaches its end, publishers see no receiver
        // and would discard rather than wait.
        subscriber
            .update_connections()
            .map_err(|e| ServiceOpenError::Port {
                port: "transition subscriber",
                service: service.clone(),
                cause: format!("connecting: {e:?}"),
            })?;
        let (event_service, events) = open_wakeup(transport)?;
        let wakeup = events
            .listener_builder()
            .create()
            .map_err(|e| ServiceOpenError::Port {
                port: "transition wake-up listener",
                service: event_service,
                cause: format!("{e:?}"),
            })?;
        Ok(Self {
            service,
            subscriber,
            wakeup,
            expected_layout,
            next_seq: BTreeMap::new(),
            stats: IngestStats::default(),
        })
    }

    /// Blocks until a publisher signals new transitions or `timeout`
    /// passes; returns whether a wake-up arrived. Call it when
    /// [`TransitionSubscriber::receive`] returned `None`: the thread sleeps
    /// instead of polling (a wake-up costs tens of microseconds, far below
    /// a control step; a spinning reader is faster but burns a core).
    pub fn wait(&self, timeout: Duration) -> bool {
        match self.wakeup.timed_wait(|_| {}, timeout) {
            Ok(n) => n > 0,
            Err(e) => {
                tracing::debug!(service = %self.service, "wake-up wait failed: {e:?}");
                false
            }
        }
    }

    /// Ingest counters so far.
    pub fn stats(&self) -> &IngestStats {
        &self.stats
    }

    /// The next valid transition, or `None` when none is waiting. Invalid
    /// transitions are counted per actor, logged and skipped: they never
    /// reach the caller.
    pub fn receive(&mut self) -> Result<Option<ReceivedTransition>, TransitionReceiveError> {
        loop {
            let Some(sample) = self
                .subscriber
                .receive()
                .map_err(|e| TransitionReceiveError {
                    service: self.service.clone(),
                    cause: format!("{e:?}"),
                })?
            else {
                return Ok(None);
            };
            let header = *sample.user_header();
            let origin = sample.origin().value();
            self.account_sequence(origin, header.actor_id, header.publisher_seq);
            let actor = self.stats.per_actor.entry(header.actor_id).or_default();
            match header.validate(sample.payload().len(), self.expected_layout.as_ref()) {
                Ok(()) => {
                    actor.received += 1;
                    self.stats.received += 1;
                    self.stats.received_bytes += sample.payload().len() as u64;
                    return Ok(Some(ReceivedTransition { sample }));
                }
                Err(why) => {
                    actor.rejected += 1;
                    self.stats.rejected += 1;
                    if actor.rejected <= 10 || actor.rejected.is_power_of_two() {
                        tracing::warn!(
                            actor = header.actor_id,
                            episode = header.episode,
                            step = header.step,
                            rejected = actor.rejected,
                            "dropping invalid transition: {why}"
                        );
                    }
                    actor.last_rejection = Some(why.to_string());
                }
            }
        }
    }

    fn account_sequence(&mut self, origin: u128, actor_id: u32, seq: u64) {
        let expected = self.next_seq.entry(origin).or_insert(seq);
        if seq > *expected {
            let gap = seq - *expected;
            self.stats.lost += gap;
            self.stats.per_actor.entry(actor_id).or_default().lost += gap;
            tracing::warn!(actor = actor_id, gap, "transitions lost in transport");
        }
        *expected = (*expected).max(seq + 1);
    }
}
