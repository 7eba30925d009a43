//! SIGINT / SIGTERM, seen the same way by every port and loop.
//!
//! iceoryx2 records a termination signal in a flag that each query also
//! clears, so two places asking would disagree. Every check in this crate
//! goes through [`termination_requested`], which makes the answer sticky:
//! once a termination signal was seen, it stays requested.

use std::sync::atomic::{AtomicBool, Ordering};

static REQUESTED: AtomicBool = AtomicBool::new(false);

/// Whether SIGINT or SIGTERM has arrived since the process started (needs
/// a [`crate::Transport`], whose node installs the handlers).
pub fn termination_requested() -> bool {
    if REQUESTED.load(Ordering::Relaxed) {
        return true;
    }
    if iceoryx2_bb_posix::signal::SignalHandler::termination_requested() {
        note_termination();
        return true;
    }
    false
}

/// Records that a termination signal arrived (seen by another query).
pub(crate) fn note_termination() {
    REQUESTED.store(true, Ordering::Relaxed);
}
