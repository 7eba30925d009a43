//! The goal-cycle channel: every robot of a run publishes and subscribes on
//! one small service and ignores its own messages.

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::PortFactory as _;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;

use crate::SCHEMA_VERSION;
use crate::clock::monotonic_ns;
use crate::cycle::CycleMessage;
use crate::service::{PubSubSettings, ServiceKind, ServiceOpenError, Transport};

fn settings(transport: &Transport) -> PubSubSettings {
    let robots = transport.config().max_actors;
    PubSubSettings {
        max_publishers: robots,
        max_subscribers: robots,
        buffer: 64,
        // A robot that (re)starts late still sees the recent requests; the
        // cycle counter in each message tells it which are stale.
        history: 8,
        safe_overflow: true,
    }
}

/// Why a cycle message could not be sent or received.
#[derive(Debug, thiserror::Error)]
#[error("goal-cycle channel {service}: {cause}")]
pub struct CycleError {
    /// The service.
    pub service: String,
    /// What failed.
    pub cause: String,
}

/// One robot's end of the goal-cycle channel.
#[derive(Debug)]
pub struct CycleChannel {
    service: String,
    sender_id: u32,
    factory: PortFactory<ipc::Service, [u8], CycleMessage>,
    publisher: Publisher<ipc::Service, [u8], CycleMessage>,
    subscriber: Subscriber<ipc::Service, [u8], CycleMessage>,
}

impl CycleChannel {
    pub(crate) fn open(transport: &Transport, sender_id: u32) -> Result<Self, ServiceOpenError> {
        let (service, factory) =
            transport.open_pubsub::<CycleMessage>(ServiceKind::Cycle, settings(transport))?;
        let port_error = |port, cause| ServiceOpenError::Port {
            port,
            service: service.clone(),
            cause,
        };
        let publisher = factory
            .publisher_builder()
            .initial_max_slice_len(1)
            .create()
            .map_err(|e| port_error("cycle publisher", format!("{e:?}")))?;
        let subscriber = factory
            .subscriber_builder()
            .create()
            .map_err(|e| port_error("cycle subscriber", format!("{e:?}")))?;
        Ok(Self {
            service,
            sender_id,
            factory,
            publisher,
            subscriber,
        })
    }

    /// How many robots (including this one) are on the channel.
    pub fn peer_count(&self) -> usize {
        self.factory.dynamic_config().number_of_subscribers()
    }

    /// Sends `message` as this robot; stamps it and sets the sender.
    pub fn send(&self, message: CycleMessage) -> Result<(), CycleError> {
        let mut message = message;
        message.schema_version = SCHEMA_VERSION;
        message.sender_id = self.sender_id;
        message.sent_ns = monotonic_ns();
        let mut sample = self.publisher.loan_slice(0).map_err(|e| CycleError {
            service: self.service.clone(),
            cause: format!("loan failed: {e:?}"),
        })?;
        *sample.user_header_mut() = message;
        sample.send().map_err(|e| CycleError {
            service: self.service.clone(),
            cause: format!("send failed: {e:?}"),
        })?;
        Ok(())
    }

    /// The next message from another robot, or `None`. Own messages and
    /// messages of another schema are skipped.
    pub fn try_recv(&mut self) -> Result<Option<CycleMessage>, CycleError> {
        let _ = self.publisher.update_connections();
        loop {
            let Some(sample) = self.subscriber.receive().map_err(|e| CycleError {
                service: self.service.clone(),
                cause: format!("receive failed: {e:?}"),
            })?
            else {
                return Ok(None);
            };
            let message = *sample.user_header();
            if message.sender_id == self.sender_id {
                continue;
            }
            if message.schema_version != SCHEMA_VERSION {
                tracing::warn!(
                    received = message.schema_version,
                    expected = SCHEMA_VERSION,
                    "ignoring a cycle message of another schema version"
                );
                continue;
            }
            return Ok(Some(message));
        }
    }
}
