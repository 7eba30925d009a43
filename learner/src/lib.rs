//! The learner: RLPD on libtorch.
//!
//! Today this crate holds the learner process's device selection
//! ([`device`]) and its ingest of transitions from every actor
//! ([`ingest`]): counting, validation and the metrics file. The networks,
//! replay buffers, RLPD update, checkpoints and weight publishing land here
//! next; the actor will use this crate's actor network for inference.

pub mod device;
pub mod ingest;
