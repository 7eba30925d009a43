//! Typed ports of the progress service: the learner publishes, every actor
//! reads the newest.

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;

use crate::SCHEMA_VERSION;
use crate::clock::monotonic_ns;
use crate::progress::LearnerProgress;
use crate::service::{PubSubSettings, ServiceKind, ServiceOpenError, Transport};

fn settings(transport: &Transport) -> PubSubSettings {
    PubSubSettings {
        // The learner, plus room for a restarted one while the dead one is
        // being cleaned up.
        max_publishers: 2,
        max_subscribers: transport.config().max_actors + 2,
        // Only the newest matters.
        buffer: 2,
        history: 1,
        safe_overflow: true,
    }
}

/// Why progress could not be published or read.
#[derive(Debug, thiserror::Error)]
#[error("progress service {service}: {cause}")]
pub struct ProgressError {
    /// The service.
    pub service: String,
    /// What failed.
    pub cause: String,
}

/// The learner's publisher of its progress.
#[derive(Debug)]
pub struct ProgressPublisher {
    service: String,
    publisher: Publisher<ipc::Service, [u8], LearnerProgress>,
}

impl ProgressPublisher {
    pub(crate) fn open(transport: &Transport) -> Result<Self, ServiceOpenError> {
        let (service, factory) =
            transport.open_pubsub::<LearnerProgress>(ServiceKind::Progress, settings(transport))?;
        let publisher = factory
            .publisher_builder()
            .initial_max_slice_len(1)
            .create()
            .map_err(|e| ServiceOpenError::Port {
                port: "progress publisher",
                service: service.clone(),
                cause: format!("{e:?}"),
            })?;
        Ok(Self { service, publisher })
    }

    /// Publishes `progress` (stamped with the schema and the time).
    pub fn publish(&self, progress: &LearnerProgress) -> Result<(), ProgressError> {
        let error = |cause: String| ProgressError {
            service: self.service.clone(),
            cause,
        };
        let mut sample = self
            .publisher
            .loan_slice(0)
            .map_err(|e| error(format!("loan failed: {e:?}")))?;
        let header = sample.user_header_mut();
        *header = *progress;
        header.schema_version = SCHEMA_VERSION;
        header.published_ns = monotonic_ns();
        sample
            .send()
            .map_err(|e| error(format!("send failed: {e:?}")))?;
        Ok(())
    }

    /// Connects actors that appeared since the last publish (they get the
    /// newest progress from the history).
    pub fn update_connections(&self) {
        if let Err(e) = self.publisher.update_connections() {
            tracing::warn!(service = %self.service, "progress connection update failed: {e:?}");
        }
    }
}

/// An actor's reader of the learner's progress.
#[derive(Debug)]
pub struct ProgressSubscriber {
    service: String,
    subscriber: Subscriber<ipc::Service, [u8], LearnerProgress>,
    newest: Option<LearnerProgress>,
}

impl ProgressSubscriber {
    pub(crate) fn open(transport: &Transport) -> Result<Self, ServiceOpenError> {
        let (service, factory) =
            transport.open_pubsub::<LearnerProgress>(ServiceKind::Progress, settings(transport))?;
        let subscriber =
            factory
                .subscriber_builder()
                .create()
                .map_err(|e| ServiceOpenError::Port {
                    port: "progress subscriber",
                    service: service.clone(),
                    cause: format!("{e:?}"),
                })?;
        Ok(Self {
            service,
            subscriber,
            newest: None,
        })
    }

    /// The newest progress the learner published (kept from earlier
    /// calls when nothing new came); `None` before the first. Messages of
    /// another schema are skipped.
    pub fn latest(&mut self) -> Result<Option<LearnerProgress>, ProgressError> {
        loop {
            let sample = self.subscriber.receive().map_err(|e| ProgressError {
                service: self.service.clone(),
                cause: format!("receive failed: {e:?}"),
            })?;
            let Some(sample) = sample else {
                return Ok(self.newest);
            };
            let p = *sample.user_header();
            if p.schema_version != SCHEMA_VERSION {
                continue;
            }
            // A restarted learner starts its own count: the newest wins.
            self.newest = Some(p);
        }
    }
}
