//! Run ids, service names, and [`Transport`]: the one iceoryx2 node of a
//! process, from which every typed port of a run is opened.

use std::fmt;
use std::time::Duration;

use iceoryx2::node::NodeWaitFailure;
use iceoryx2::prelude::*;
use iceoryx2::service::attribute::{AttributeKey, AttributeValue};
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeCreateError, PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};

use crate::config::TransportConfig;
use crate::{SCHEMA_VERSION, cycle_port, progress_port, transition, transition_port, weights_port};

const SCHEMA_KEY: &str = "autopractice.schema_version";

/// Identifies one run; every service name carries it, so two runs on one
/// host never mix.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct RunId(String);

/// A run id that cannot name a service.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid run id {value:?}: {reason}")]
pub struct RunIdError {
    /// The rejected id.
    pub value: String,
    /// What is allowed.
    pub reason: &'static str,
}

impl RunId {
    /// Longest run id accepted.
    pub const MAX_LEN: usize = 64;

    /// A run id of ASCII letters, digits, `-`, `_` and `.`, starting with a
    /// letter or digit.
    pub fn new(value: &str) -> Result<Self, RunIdError> {
        let error = |reason| RunIdError {
            value: value.to_owned(),
            reason,
        };
        if value.is_empty() || value.len() > Self::MAX_LEN {
            return Err(error("must be 1 to 64 characters"));
        }
        if !value.starts_with(|c: char| c.is_ascii_alphanumeric()) {
            return Err(error("must start with a letter or digit"));
        }
        if !value
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
        {
            return Err(error("may hold only letters, digits, '-', '_' and '.'"));
        }
        Ok(Self(value.to_owned()))
    }

    /// The id as text.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for RunId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// The services of one run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ServiceKind {
    /// Actors -> learner.
    Transitions,
    /// Learner -> actors.
    Weights,
    /// Learning robot <-> resetting robot.
    Cycle,
    /// Wake-ups of the learner when transitions arrive (an event service).
    TransitionsReady,
    /// Learner -> actors: updates done and transitions received, which pace
    /// the actors (the update-to-data ratio's limiter).
    Progress,
}

impl ServiceKind {
    /// The last part of the service name.
    pub const fn suffix(self) -> &'static str {
        match self {
            Self::Transitions => "transitions",
            Self::Weights => "weights",
            Self::Cycle => "cycle",
            Self::TransitionsReady => "transitions-ready",
            Self::Progress => "progress",
        }
    }

    /// The full iceoryx2 service name for `run`.
    pub fn service_name(self, run: &RunId) -> String {
        format!("autopractice/{run}/{}", self.suffix())
    }
}

/// Why a port could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum ServiceOpenError {
    /// The iceoryx2 node could not be created.
    #[error("cannot create iceoryx2 node {node:?}: {cause}")]
    Node {
        /// Node name.
        node: String,
        /// iceoryx2's failure.
        cause: String,
    },
    /// The service exists with another schema version.
    #[error(
        "service {service} was created with schema version {theirs}, this build speaks schema version {ours}; \
         stop the processes of the other build or use another run id"
    )]
    SchemaMismatch {
        /// The service.
        service: String,
        /// [`SCHEMA_VERSION`] of this build.
        ours: u32,
        /// The version recorded in the existing service (0 if none).
        theirs: u32,
    },
    /// The service exists with other sizes or limits (another transport config).
    #[error(
        "service {service} exists with settings this process cannot use ({cause}); \
         every process of a run must use the same [transport] section"
    )]
    IncompatibleSettings {
        /// The service.
        service: String,
        /// iceoryx2's failure.
        cause: String,
    },
    /// Opening or creating the service failed otherwise.
    #[error("cannot open service {service}: {cause}")]
    Service {
        /// The service.
        service: String,
        /// iceoryx2's failure.
        cause: String,
    },
    /// The port on an open service could not be created.
    #[error("cannot create {port} on service {service}: {cause}")]
    Port {
        /// Which port.
        port: &'static str,
        /// The service.
        service: String,
        /// iceoryx2's failure.
        cause: String,
    },
}

/// An open publish-subscribe service with a `[u8]` payload behind `Header`.
pub(crate) type PubSubFactory<Header> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, [u8], Header>;

/// Sizing of one publish-subscribe service.
#[derive(Debug, Clone, Copy)]
pub(crate) struct PubSubSettings {
    pub max_publishers: usize,
    pub max_subscribers: usize,
    pub buffer: usize,
    pub history: usize,
    pub safe_overflow: bool,
}

/// The one iceoryx2 node of a process within one run.
#[derive(Debug)]
pub struct Transport {
    node: Node<ipc::Service>,
    run_id: RunId,
    config: TransportConfig,
    schema_version: u32,
}

impl Transport {
    /// Creates this process's node for `run_id`, first cleaning up what dead
    /// processes left behind (a killed actor's ports and segments).
    pub fn new(
        run_id: RunId,
        node_name: &str,
        config: TransportConfig,
    ) -> Result<Self, ServiceOpenError> {
        Self::with_schema_version(run_id, node_name, config, SCHEMA_VERSION)
    }

    /// Like [`Transport::new`], but creating and requiring services of
    /// `schema_version`: for compatibility tests and for tools that talk to
    /// a run of another build.
    pub fn with_schema_version(
        run_id: RunId,
        node_name: &str,
        config: TransportConfig,
        schema_version: u32,
    ) -> Result<Self, ServiceOpenError> {
        let node_error = |cause: String| ServiceOpenError::Node {
            node: node_name.to_owned(),
            cause,
        };
        let name = NodeName::new(node_name).map_err(|e| node_error(format!("{e:?}")))?;
        let node = NodeBuilder::new()
            .name(&name)
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<ipc::Service>()
            .map_err(|e| node_error(format!("{e:?}")))?;
        let cleanup = node.try_cleanup_dead_nodes();
        if cleanup.cleanups > 0 || cleanup.failed_cleanups > 0 {
            tracing::info!(
                cleaned = cleanup.cleanups,
                failed = cleanup.failed_cleanups,
                "removed the shared-memory resources of dead processes"
            );
        }
        Ok(Self {
            node,
            run_id,
            config,
            schema_version,
        })
    }

    /// The run this transport belongs to.
    pub fn run_id(&self) -> &RunId {
        &self.run_id
    }

    /// The transport settings every port is sized by.
    pub fn config(&self) -> &TransportConfig {
        &self.config
    }

    /// Sleeps for `period`; returns `false` once SIGINT or SIGTERM arrived,
    /// so a process loop reads `while transport.wait(dt) { ... }`. A sleep
    /// cut short by any other signal (SIGCONT after a SIGSTOP, SIGCHLD,
    /// SIGWINCH) is not a request to stop: the process carries on.
    pub fn wait(&self, period: Duration) -> bool {
        if crate::signal::termination_requested() {
            return false;
        }
        match self.node.wait(period) {
            Ok(()) | Err(NodeWaitFailure::Interrupt) => !crate::signal::termination_requested(),
            Err(NodeWaitFailure::TerminationRequest) => {
                crate::signal::note_termination();
                false
            }
        }
    }

    /// Opens or creates an event service of this run (wake-ups only; no
    /// payload, so no schema to check).
    pub(crate) fn open_event(
        &self,
        kind: ServiceKind,
        max_notifiers: usize,
        max_listeners: usize,
    ) -> Result<
        (
            String,
            iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
        ),
        ServiceOpenError,
    > {
        let service = kind.service_name(&self.run_id);
        let name = ServiceName::new(&service).map_err(|e| ServiceOpenError::Service {
            service: service.clone(),
            cause: format!("{e:?}"),
        })?;
        let factory = self
            .node
            .service_builder(&name)
            .event()
            .max_notifiers(max_notifiers)
            .max_listeners(max_listeners)
            .max_nodes(max_notifiers + max_listeners + 2)
            .open_or_create()
            .map_err(|e| ServiceOpenError::Service {
                service: service.clone(),
                cause: format!("{e:?}"),
            })?;
        Ok((service, factory))
    }

    /// Removes the resources of processes that died without cleaning up;
    /// returns how many dead nodes were removed.
    pub fn cleanup_dead_nodes(&self) -> u64 {
        self.node.try_cleanup_dead_nodes().cleanups
    }

    /// A publisher of transitions for actor `actor_id`, carrying frames
    /// described by `layout`.
    pub fn transition_publisher(
        &self,
        actor_id: u32,
        layout: transition::FrameLayout,
    ) -> Result<transition_port::TransitionPublisher, ServiceOpenError> {
        transition_port::TransitionPublisher::open(self, actor_id, layout)
    }

    /// The learner's subscriber of every actor's transitions; transitions
    /// whose layout differs from `expected_layout` (when given) are refused.
    pub fn transition_subscriber(
        &self,
        expected_layout: Option<transition::FrameLayout>,
    ) -> Result<transition_port::TransitionSubscriber, ServiceOpenError> {
        transition_port::TransitionSubscriber::open(self, expected_layout)
    }

    /// The learner's publisher of actor weights.
    pub fn weights_publisher(&self) -> Result<weights_port::WeightsPublisher, ServiceOpenError> {
        weights_port::WeightsPublisher::open(self)
    }

    /// An actor's subscriber of weights; it receives the newest weights at
    /// once when the learner has published before.
    pub fn weights_subscriber(&self) -> Result<weights_port::WeightsSubscriber, ServiceOpenError> {
        weights_port::WeightsSubscriber::open(self)
    }

    /// The learner's publisher of its progress.
    pub fn progress_publisher(&self) -> Result<progress_port::ProgressPublisher, ServiceOpenError> {
        progress_port::ProgressPublisher::open(self)
    }

    /// An actor's reader of the learner's progress.
    pub fn progress_subscriber(
        &self,
    ) -> Result<progress_port::ProgressSubscriber, ServiceOpenError> {
        progress_port::ProgressSubscriber::open(self)
    }

    /// The goal-cycle channel, speaking as actor `sender_id`.
    pub fn cycle_channel(
        &self,
        sender_id: u32,
    ) -> Result<cycle_port::CycleChannel, ServiceOpenError> {
        cycle_port::CycleChannel::open(self, sender_id)
    }

    /// Opens or creates a publish-subscribe service of this run, refusing
    /// one made by another schema version.
    pub(crate) fn open_pubsub<Header>(
        &self,
        kind: ServiceKind,
        settings: PubSubSettings,
    ) -> Result<(String, PubSubFactory<Header>), ServiceOpenError>
    where
        Header: std::fmt::Debug + ZeroCopySend,
    {
        let service = kind.service_name(&self.run_id);
        let name = ServiceName::new(&service).map_err(|e| ServiceOpenError::Service {
            service: service.clone(),
            cause: format!("{e:?}"),
        })?;
        let verifier =
            schema_verifier(self.schema_version).map_err(|cause| ServiceOpenError::Service {
                service: service.clone(),
                cause,
            })?;
        let result = self
            .node
            .service_builder(&name)
            .publish_subscribe::<[u8]>()
            .user_header::<Header>()
            .max_publishers(settings.max_publishers)
            .max_subscribers(settings.max_subscribers)
            .max_nodes(settings.max_publishers + settings.max_subscribers + 2)
            .subscriber_max_buffer_size(settings.buffer)
            .history_size(settings.history)
            .subscriber_max_borrowed_samples(2)
            .enable_safe_overflow(settings.safe_overflow)
            .open_or_create_with_attributes(&verifier);
        match result {
            Ok(factory) => Ok((service, factory)),
            Err(e) => Err(self.describe_open_failure(&service, &name, e)),
        }
    }

    fn describe_open_failure(
        &self,
        service: &str,
        name: &ServiceName,
        error: PublishSubscribeOpenOrCreateError,
    ) -> ServiceOpenError {
        use PublishSubscribeOpenError as Open;
        let open = match error {
            PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(open) => open,
            PublishSubscribeOpenOrCreateError::PublishSubscribeCreateError(
                PublishSubscribeCreateError::AlreadyExists,
            ) => Open::DoesNotExist,
            other => {
                return ServiceOpenError::Service {
                    service: service.to_owned(),
                    cause: format!("{other:?}"),
                };
            }
        };
        match open {
            Open::IncompatibleAttributes | Open::IncompatibleTypes => {
                match existing_schema_version(name) {
                    Some(theirs) if theirs != self.schema_version => {
                        ServiceOpenError::SchemaMismatch {
                            service: service.to_owned(),
                            ours: self.schema_version,
                            theirs,
                        }
                    }
                    None => ServiceOpenError::SchemaMismatch {
                        service: service.to_owned(),
                        ours: self.schema_version,
                        theirs: 0,
                    },
                    Some(_) => ServiceOpenError::IncompatibleSettings {
                        service: service.to_owned(),
                        cause: format!("{open:?}"),
                    },
                }
            }
            Open::DoesNotSupportRequestedMinBufferSize
            | Open::DoesNotSupportRequestedMinHistorySize
            | Open::DoesNotSupportRequestedMinSubscriberBorrowedSamples
            | Open::DoesNotSupportRequestedAmountOfPublishers
            | Open::DoesNotSupportRequestedAmountOfSubscribers
            | Open::DoesNotSupportRequestedAmountOfNodes
            | Open::IncompatibleOverflowBehavior => ServiceOpenError::IncompatibleSettings {
                service: service.to_owned(),
                cause: format!("{open:?}"),
            },
            other => ServiceOpenError::Service {
                service: service.to_owned(),
                cause: format!("{other:?}"),
            },
        }
    }
}

fn schema_verifier(version: u32) -> Result<AttributeVerifier, String> {
    let key = AttributeKey::try_from(SCHEMA_KEY).map_err(|e| format!("{e:?}"))?;
    let value =
        AttributeValue::try_from(version.to_string().as_str()).map_err(|e| format!("{e:?}"))?;
    AttributeVerifier::new()
        .require(&key, &value)
        .map_err(|e| format!("{e:?}"))
}

/// The schema version recorded in an existing service, if it has one.
fn existing_schema_version(name: &ServiceName) -> Option<u32> {
    let details = ipc::Service::details(
        name,
        Config::global_config(),
        MessagingPattern::PublishSubscribe,
    )
    .ok()??;
    let key = AttributeKey::try_from(SCHEMA_KEY).ok()?;
    let value = details.static_details.attributes().key_value(&key, 0)?;
    value.to_string().parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_ids_are_checked() {
        assert!(RunId::new("2026-12-13T10-00-sweep").is_ok());
        assert!(RunId::new("a.b_c-1").is_ok());
        for bad in ["", "-x", "a/b", "a b", &"x".repeat(65)] {
            let err = RunId::new(bad).expect_err("refused");
            assert_eq!(err.value, bad);
        }
    }

    #[test]
    fn service_names_carry_the_run_id() {
        let run = RunId::new("r1").expect("valid");
        assert_eq!(
            ServiceKind::Transitions.service_name(&run),
            "autopractice/r1/transitions"
        );
        assert_eq!(
            ServiceKind::Weights.service_name(&run),
            "autopractice/r1/weights"
        );
        assert_eq!(
            ServiceKind::Cycle.service_name(&run),
            "autopractice/r1/cycle"
        );
    }
}
