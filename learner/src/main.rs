//! `learner --config TASK --run-dir DIR (--gpu N | --cpu) --run-id ID`

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use shm_schemas::{ObservationConfig, RunId, Transport, TransportConfig};

/// The RLPD learner process.
#[derive(Debug, Parser)]
#[command(name = "learner", version)]
struct Args {
    /// Task file (deploy/tasks/<task>.toml).
    #[arg(long)]
    config: PathBuf,
    /// Where metrics (and later checkpoints) go.
    #[arg(long)]
    run_dir: PathBuf,
    /// Train on CUDA device N.
    #[arg(long, conflicts_with = "cpu")]
    gpu: Option<usize>,
    /// Train on the CPU.
    #[arg(long)]
    cpu: bool,
    /// Run id shared by every process of this run.
    #[arg(long, default_value = "local")]
    run_id: String,
    /// Seconds between metrics rows.
    #[arg(long, default_value_t = 1.0)]
    metrics_interval_s: f64,
}

/// Everything `run` needs, validated.
#[derive(Debug)]
struct Config {
    run_dir: PathBuf,
    device: tch::Device,
    run_id: RunId,
    transport: TransportConfig,
    observation: ObservationConfig,
    learner: learner::config::LearnerConfig,
    metrics_interval: Duration,
}

fn parse(args: Args) -> anyhow::Result<Config> {
    if args.gpu.is_none() && !args.cpu {
        anyhow::bail!("say where to train: --gpu N or --cpu");
    }
    if !(args.metrics_interval_s > 0.0 && args.metrics_interval_s.is_finite()) {
        anyhow::bail!(
            "--metrics-interval-s {}: must be a positive number of seconds",
            args.metrics_interval_s
        );
    }
    let device = learner::device::select_device(args.gpu)?;
    Ok(Config {
        run_dir: args.run_dir,
        device,
        run_id: RunId::new(&args.run_id)?,
        transport: TransportConfig::load(&args.config)?,
        observation: ObservationConfig::load(&args.config)?,
        learner: learner::config::LearnerConfig::load(&args.config)?,
        metrics_interval: Duration::from_secs_f64(args.metrics_interval_s),
    })
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    shm_schemas::quiet_iceoryx2_logs();
    learner::tune_allocator();
    match parse(Args::parse()).and_then(run) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("learner: error: {e:#}");
            std::process::ExitCode::from(2)
        }
    }
}

fn run(config: Config) -> anyhow::Result<()> {
    std::fs::create_dir_all(&config.run_dir)
        .with_context(|| format!("creating run dir {}", config.run_dir.display()))?;
    tracing::warn!(
        "transport-only learner: RLPD training is not built yet; this learner ingests, \
         validates and counts transitions from every actor and writes metrics.csv"
    );
    tracing::info!(device = ?config.device, run_id = %config.run_id, "learner starting");
    tracing::info!(learner = ?config.learner.rlpd(), "[learner] section (validated; not trained on yet)");
    // The node also installs the SIGINT/SIGTERM handlers the loop checks.
    let transport = Transport::new(config.run_id.clone(), "learner", config.transport.clone())?;
    let mut subscriber =
        transport.transition_subscriber(Some(config.observation.frame_layout()))?;
    let mut meter = learner::ingest::IngestMeter::create(&config.run_dir)?;
    tracing::info!("ready: subscribed to transitions");

    while !shm_schemas::signal::termination_requested() {
        if meter.drain(&mut subscriber)? == 0 {
            subscriber.wait(Duration::from_millis(1));
        }
        if meter.row_due(config.metrics_interval) {
            let row = meter.write_row(subscriber.stats())?;
            tracing::info!(
                transitions = row.transitions,
                episodes = row.episodes,
                rejected = row.rejected,
                lost = row.lost,
                per_s = format_args!("{:.0}", row.transitions_per_s),
                mb_s = format_args!("{:.2}", row.mb_per_s),
                "ingest"
            );
        }
    }
    meter.drain(&mut subscriber)?;
    let row = meter.write_row(subscriber.stats())?;
    let stats = subscriber.stats();
    for (actor, s) in &stats.per_actor {
        tracing::info!(
            actor,
            received = s.received,
            rejected = s.rejected,
            lost = s.lost,
            "per-actor ingest"
        );
    }
    tracing::info!(
        transitions = row.transitions,
        rejected = row.rejected,
        lost = row.lost,
        "learner stopped cleanly"
    );
    Ok(())
}
