//! How every binary of the workspace logs: `tracing` events to stderr at
//! `info` (or what `RUST_LOG` says), colour only on a terminal, and
//! iceoryx2's own logger quieted to errors. One call at start-up.

/// Sets up logging for a binary; call once, first thing in `main`.
pub fn init() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    // A second call (a test harness, a library user that set up its own
    // subscriber) keeps the subscriber already there.
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .try_init();
    quiet_iceoryx2();
}

/// Quiets iceoryx2's own stderr logging to errors only (the workspace's
/// logs go through `tracing`); [`init`] does this too.
pub fn quiet_iceoryx2() {
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
}
