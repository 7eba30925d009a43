//! A minimal transport peer for multi-process tests:
//! `transport-probe publish --run-id R --actor A [--count N]` publishes
//! (forever without --count) and prints `sent N` lines;
//! `transport-probe subscribe --run-id R --expect N` prints `received N`.

use std::process::ExitCode;
use std::time::{Duration, Instant};

use clap::{Parser, Subcommand};
use shm_schemas::{
    FrameLayout, RunId, TransitionFlags, TransitionHeader, Transport, TransportConfig,
};

#[derive(Debug, Parser)]
#[command(
    name = "transport-probe",
    after_help = "Examples:\n  transport-probe publish --run-id R --actor 1 --count 100\n  transport-probe subscribe --run-id R --expect 100"
)]
struct Args {
    #[command(subcommand)]
    command: Cmd,
    #[arg(long, global = true, default_value = "probe")]
    run_id: String,
    #[arg(long, global = true, default_value_t = 2)]
    max_actors: usize,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    Publish {
        #[arg(long)]
        actor: u32,
        #[arg(long)]
        count: Option<u64>,
    },
    Subscribe {
        #[arg(long)]
        expect: u64,
        #[arg(long, default_value_t = 30)]
        timeout_s: u64,
    },
}

fn config(max_actors: usize) -> TransportConfig {
    TransportConfig {
        subscriber_buffer: 16,
        max_actors,
        ..TransportConfig::default()
    }
}

fn main() -> ExitCode {
    shm_schemas::logging::quiet_iceoryx2();
    let args = Args::parse();
    match run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("transport-probe: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run(args: Args) -> anyhow::Result<()> {
    let run_id = RunId::new(&args.run_id)?;
    match args.command {
        Cmd::Publish { actor, count } => {
            let t = Transport::new(
                run_id,
                &format!("probe-pub-{actor}"),
                config(args.max_actors),
            )?;
            let mut publisher = t.transition_publisher(actor, FrameLayout::empty())?;
            println!("ready");
            let mut sent = 0u64;
            while count.is_none_or(|n| sent < n) {
                let mut h = TransitionHeader {
                    step: sent as u32,
                    flags: TransitionFlags::empty(),
                    ..TransitionHeader::default()
                };
                h.set_vectors(&[sent as f32], &[sent as f32], &[0.0], &[0.0])?;
                // Like an actor: keep the transition until it is delivered.
                loop {
                    match publisher.send(&h, &[]) {
                        Ok(_) => break,
                        Err(shm_schemas::TransitionSendError::Interrupted { .. }) => {
                            println!("sent {sent}");
                            return Ok(());
                        }
                        Err(e @ shm_schemas::TransitionSendError::Invalid(_)) => {
                            return Err(e.into());
                        }
                        Err(e) => eprintln!("transport-probe: {e}; retrying"),
                    }
                }
                sent += 1;
                if sent.is_multiple_of(100) {
                    println!("sent {sent}");
                }
                if !t.wait(Duration::from_micros(200)) {
                    break;
                }
            }
            println!("sent {sent}");
        }
        Cmd::Subscribe { expect, timeout_s } => {
            let t = Transport::new(run_id, "probe-sub", config(args.max_actors))?;
            let mut sub = t.transition_subscriber(None)?;
            println!("ready");
            let started = Instant::now();
            while sub.stats().received < expect
                && started.elapsed() < Duration::from_secs(timeout_s)
            {
                if sub.receive()?.is_none() && !t.wait(Duration::from_micros(200)) {
                    break;
                }
            }
            println!("received {}", sub.stats().received);
        }
    }
    Ok(())
}
