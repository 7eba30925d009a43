//! Typed ports of the weights service.

use std::mem::MaybeUninit;

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;

use crate::SCHEMA_VERSION;
use crate::clock::monotonic_ns;
use crate::service::{PubSubSettings, ServiceKind, ServiceOpenError, Transport};
use crate::weights::{WeightsHeader, weights_checksum};

fn settings(transport: &Transport) -> PubSubSettings {
    PubSubSettings {
        // The learner, plus room for a restarted learner while the dead one
        // is being cleaned up.
        max_publishers: 2,
        max_subscribers: transport.config().max_weights_subscribers,
        // Only the newest weights matter: overflow replaces older samples.
        buffer: 2,
        history: 1,
        safe_overflow: true,
    }
}

/// Why weights could not be published.
#[derive(Debug, thiserror::Error)]
#[error("publishing weights version {version} ({bytes} bytes) on {service} failed: {cause}")]
pub struct WeightsPublishError {
    /// The service.
    pub service: String,
    /// The version being published.
    pub version: u64,
    /// Its size.
    pub bytes: usize,
    /// iceoryx2's failure.
    pub cause: String,
}

/// The learner's publisher of actor weights.
#[derive(Debug)]
pub struct WeightsPublisher {
    service: String,
    publisher: Publisher<ipc::Service, [u8], WeightsHeader>,
}

impl WeightsPublisher {
    pub(crate) fn open(transport: &Transport) -> Result<Self, ServiceOpenError> {
        let (service, factory) =
            transport.open_pubsub::<WeightsHeader>(ServiceKind::Weights, settings(transport))?;
        let publisher = factory
            .publisher_builder()
            .initial_max_slice_len(transport.config().weights_initial_bytes)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|e| ServiceOpenError::Port {
                port: "weights publisher",
                service: service.clone(),
                cause: format!("{e:?}"),
            })?;
        Ok(Self { service, publisher })
    }

    /// Publishes `bytes` (safetensors of the actor network) as `version`.
    pub fn publish(&self, version: u64, bytes: &[u8]) -> Result<(), WeightsPublishError> {
        let error = |cause: String| WeightsPublishError {
            service: self.service.clone(),
            version,
            bytes: bytes.len(),
            cause,
        };
        let mut sample = self
            .publisher
            .loan_slice_uninit(bytes.len())
            .map_err(|e| error(format!("{e:?}")))?;
        let dst: &mut [MaybeUninit<u8>] = sample.payload_mut();
        dst.write_copy_of_slice(bytes);
        // SAFETY: every byte of the payload was written just above.
        let mut sample = unsafe { sample.assume_init() };
        *sample.user_header_mut() = WeightsHeader::for_payload(version, bytes, monotonic_ns());
        sample.send().map_err(|e| error(format!("{e:?}")))?;
        Ok(())
    }

    /// Connects subscribers that appeared since the last publish and hands
    /// them the newest weights; call it from the learner's loop.
    pub fn update_connections(&self) {
        if let Err(e) = self.publisher.update_connections() {
            tracing::warn!(service = %self.service, "weights connection update failed: {e:?}");
        }
    }
}

/// Weights that passed the length and checksum checks.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WeightsUpdate {
    /// Policy version.
    pub version: u64,
    /// The safetensors bytes.
    pub bytes: Vec<u8>,
}

/// Why a received weights sample was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WeightsReceiveError {
    /// Written by another schema.
    #[error(
        "weights version {version} carry schema version {received}, this build speaks {expected}"
    )]
    SchemaVersion {
        /// Policy version of the sample.
        version: u64,
        /// This build's.
        expected: u32,
        /// The header's.
        received: u32,
    },
    /// The payload length differs from the header's.
    #[error("weights version {version}: header says {declared} bytes, payload has {actual}")]
    Length {
        /// Policy version of the sample.
        version: u64,
        /// `byte_len` of the header.
        declared: u64,
        /// Bytes that arrived.
        actual: usize,
    },
    /// The payload's checksum differs from the header's.
    #[error(
        "weights version {version}: checksum {actual:#010x} does not match the header's {declared:#010x}"
    )]
    Checksum {
        /// Policy version of the sample.
        version: u64,
        /// Checksum in the header.
        declared: u32,
        /// Checksum of the payload.
        actual: u32,
    },
    /// The port failed.
    #[error("receiving weights failed: {0}")]
    Port(String),
}

/// An actor's subscriber of weights.
#[derive(Debug)]
pub struct WeightsSubscriber {
    subscriber: Subscriber<ipc::Service, [u8], WeightsHeader>,
    rejected: u64,
}

impl WeightsSubscriber {
    pub(crate) fn open(transport: &Transport) -> Result<Self, ServiceOpenError> {
        let (service, factory) =
            transport.open_pubsub::<WeightsHeader>(ServiceKind::Weights, settings(transport))?;
        let subscriber =
            factory
                .subscriber_builder()
                .create()
                .map_err(|e| ServiceOpenError::Port {
                    port: "weights subscriber",
                    service,
                    cause: format!("{e:?}"),
                })?;
        Ok(Self {
            subscriber,
            rejected: 0,
        })
    }

    /// Samples refused so far (bad checksum, length or schema).
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    /// The next waiting sample, checked; `None` when none is waiting.
    pub fn receive(&mut self) -> Result<Option<WeightsUpdate>, WeightsReceiveError> {
        let Some(sample) = self
            .subscriber
            .receive()
            .map_err(|e| WeightsReceiveError::Port(format!("{e:?}")))?
        else {
            return Ok(None);
        };
        let header = *sample.user_header();
        let bytes = sample.payload();
        let checked = check(&header, bytes);
        if checked.is_err() {
            self.rejected += 1;
        }
        checked.map(|()| {
            Some(WeightsUpdate {
                version: header.version,
                bytes: bytes.to_vec(),
            })
        })
    }

    /// Drains what is waiting and returns the newest good weights; refused
    /// samples are counted and logged, never returned.
    pub fn latest(&mut self) -> Result<Option<WeightsUpdate>, WeightsReceiveError> {
        let mut newest: Option<WeightsUpdate> = None;
        loop {
            match self.receive() {
                Ok(Some(update)) => {
                    if newest.as_ref().is_none_or(|n| update.version >= n.version) {
                        newest = Some(update);
                    }
                }
                Ok(None) => return Ok(newest),
                Err(WeightsReceiveError::Port(cause)) => {
                    return Err(WeightsReceiveError::Port(cause));
                }
                Err(refused) => tracing::warn!("refusing weights: {refused}"),
            }
        }
    }
}

fn check(header: &WeightsHeader, bytes: &[u8]) -> Result<(), WeightsReceiveError> {
    if header.schema_version != SCHEMA_VERSION {
        return Err(WeightsReceiveError::SchemaVersion {
            version: header.version,
            expected: SCHEMA_VERSION,
            received: header.schema_version,
        });
    }
    if header.byte_len != bytes.len() as u64 {
        return Err(WeightsReceiveError::Length {
            version: header.version,
            declared: header.byte_len,
            actual: bytes.len(),
        });
    }
    let actual = weights_checksum(bytes);
    if actual != header.checksum {
        return Err(WeightsReceiveError::Checksum {
            version: header.version,
            declared: header.checksum,
            actual,
        });
    }
    Ok(())
}
