//! `launch TASK [--duration S] [--run-dir DIR] [--mode M] [--gpu N] ...`:
//! parses the command line, sets up logging and the Ctrl-C / SIGTERM handler,
//! and runs the task (see the library's map). Exit status: 0 when every
//! process stopped cleanly, 1 when one failed, 2 when the run could not
//! start (and clap's 2 for a bad command line).

use std::process::ExitCode;

use clap::Parser;
use launch::Args;

fn main() -> ExitCode {
    shm_schemas::logging::init();
    shm_schemas::signal::install();
    match launch::run(Args::parse(), shm_schemas::signal::termination_requested) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            eprintln!("launch: error: {e:#}");
            ExitCode::from(2)
        }
    }
}
