//! The zero-copy transport between actors and the learner.
//!
//! This crate owns every message that crosses iceoryx2 shared memory, the
//! names of the services that carry them, and small typed ports around them,
//! so actors and the learner never touch iceoryx2 builders directly:
//!
//! - [`transition`]: [`TransitionHeader`] (a `#[repr(C)]` user header) plus
//!   the new observation's uint8 frames as a `[u8]` payload, described by a
//!   [`FrameLayout`]. Ports: [`TransitionPublisher`] (one per actor) and
//!   [`TransitionSubscriber`] (the learner).
//! - [`weights`]: [`WeightsHeader`] plus the actor network's safetensors
//!   bytes. Ports: [`WeightsPublisher`] (the learner), [`WeightsSubscriber`]
//!   (every actor).
//! - [`cycle`]: [`CycleMessage`] for goal-cycle coordination between the
//!   learning robot and the resetting robot, over one [`CycleChannel`].
//! - [`progress`]: [`LearnerProgress`], which the learner publishes and the
//!   actors pace themselves by ([`SampleToInsertRatio`], the update-to-data
//!   ratio as a limiter). Ports: [`ProgressPublisher`], [`ProgressSubscriber`].
//!
//! Start reading at [`Transport`], which opens every port for one run id.
//!
//! # Delivery guarantees
//!
//! Transitions are never dropped silently. The transitions service is created
//! without safe overflow, so a full learner buffer applies backpressure: a
//! publisher waits for the learner to make room, for at most
//! [`TransportConfig::send_timeout_ms`]. If the learner has not made room by
//! then, the send fails with [`TransitionSendError::Backpressure`], the drop
//! is counted in [`PublisherStats::dropped`], and the caller still owns the
//! transition (it can keep it and retry). Every transition carries a
//! per-publisher sequence number; the subscriber counts gaps, so a loss that
//! happened anywhere is visible in [`IngestStats::lost`].
//!
//! A subscriber that starts late receives nothing that was published before
//! it connected: a publisher with no connected subscriber refuses to send
//! ([`TransitionSendError::NoSubscriber`], after waiting up to
//! [`TransportConfig::connect_timeout_ms`]) instead of publishing into the
//! void. Weights are different: the weights service keeps the newest sample
//! in its history, so an actor that starts late still gets the current
//! policy at once.
//!
//! # Versioning
//!
//! Every service is created with a `schema_version` attribute equal to
//! [`SCHEMA_VERSION`], and every message header repeats it. Opening a service
//! made by a different schema fails with [`ServiceOpenError::SchemaMismatch`]
//! naming both versions; a message whose header disagrees is refused and
//! counted by the receiving port.

pub mod clock;
pub mod config;
pub mod cycle;
mod cycle_port;
mod loaned;
pub mod logging;
pub mod observation;
pub mod progress;
mod progress_port;
pub mod redelivery;
pub mod robots;
pub mod service;
pub mod signal;
pub mod transition;
mod transition_port;
pub mod weights;
mod weights_port;

pub use config::{ConfigError, TransportConfig};
pub use cycle::{CycleKind, CycleMessage};
pub use cycle_port::{CycleChannel, CycleError};
pub use loaned::{LoanedPayload, PayloadOverflow};
pub use observation::{ObservationConfig, ObservationProfile};
pub use progress::{LearnerProgress, SampleToInsertRatio};
pub use progress_port::{ProgressError, ProgressPublisher, ProgressSubscriber};
pub use redelivery::Redelivery;
pub use service::{RunId, RunIdError, ServiceKind, ServiceOpenError, Transport};
pub use transition::{
    Controller, FrameLayout, FrameSource, FrameSourceDesc, LayoutMismatch, TransitionFlags,
    TransitionHeader, TransitionInvalid,
};
pub use transition_port::{
    IngestStats, PublisherStats, ReceivedTransition, TransitionPublisher, TransitionReceiveError,
    TransitionSendError, TransitionSubscriber,
};
pub use weights::{WeightsHeader, weights_checksum};
pub use weights_port::{
    WeightsPublishError, WeightsPublisher, WeightsReceiveError, WeightsSubscriber, WeightsUpdate,
};

/// Version of every message layout in this crate; bump on any change.
pub const SCHEMA_VERSION: u32 = 5;

/// Largest vector observation a transition carries.
pub const MAX_OBS_DIM: usize = 48;

/// Largest action a transition carries (the paper's actions are 5-D or 3-D).
pub const MAX_ACTION_DIM: usize = 8;

/// Largest number of image sources in one [`FrameLayout`].
pub const MAX_FRAME_SOURCES: usize = 6;
