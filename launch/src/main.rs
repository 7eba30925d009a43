//! `launch TASK [--duration S] [--run-dir DIR] [--mode M] [--gpu N] ...`:
//! parses the command line, sets up logging and the Ctrl-C / SIGTERM flag,
//! and runs the task (see the library's map). Exit status: 0 when every
//! process stopped cleanly, 1 when one failed, 2 when the run could not
//! start (and clap's 2 for a bad command line).

use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::Parser;
use launch::Args;

/// Set by SIGINT / SIGTERM; the supervisor then stops every process.
static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::SeqCst);
}

fn install_signal_handlers() {
    let handler = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, handler);
        libc::signal(libc::SIGTERM, handler);
    }
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    install_signal_handlers();
    match launch::run(Args::parse(), &STOP) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            eprintln!("launch: error: {e:#}");
            ExitCode::from(2)
        }
    }
}
