//! `actor --config TASK --robot NAME --role learn|reset --synthetic`

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use actor::robots::{Robots, Role};
use actor::synthetic::{ActorSummary, SyntheticLearn};
use anyhow::Context;
use clap::Parser;
use shm_schemas::{ObservationConfig, RunId, Transport, TransportConfig};

/// One robot's actor process.
#[derive(Debug, Parser)]
#[command(name = "actor", version)]
struct Args {
    /// Task file (deploy/tasks/<task>.toml).
    #[arg(long)]
    config: PathBuf,
    /// Robot name, one of the task's [[robots]].
    #[arg(long)]
    robot: String,
    /// What this robot does: learn or reset.
    #[arg(long)]
    role: String,
    /// Run id shared by every process of this run.
    #[arg(long, default_value = "local")]
    run_id: String,
    /// Where the actor's summary goes.
    #[arg(long)]
    run_dir: PathBuf,
    /// Stream synthetic episodes (the only mode until the playpen exists).
    #[arg(long)]
    synthetic: bool,
    /// Steps per second (0: as fast as the learner takes them).
    #[arg(long, default_value_t = 200.0)]
    rate_hz: f64,
    /// Stop after this many episodes.
    #[arg(long)]
    episodes: Option<u64>,
    /// Episodes per goal cycle.
    #[arg(long, default_value_t = 5)]
    episodes_per_cycle: u64,
    /// Seed of the synthetic data.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

#[derive(Debug)]
struct Config {
    robot: String,
    actor_id: u32,
    role: Role,
    has_resetter: bool,
    run_id: RunId,
    run_dir: PathBuf,
    transport: TransportConfig,
    observation: ObservationConfig,
    learner: learner::config::LearnerConfig,
    learn: SyntheticLearn,
}

fn parse(args: Args) -> anyhow::Result<Config> {
    let robots = Robots::load(&args.config)?;
    let (actor_id, entry) = robots.find(&args.robot, &args.config)?;
    let role = match args.role.as_str() {
        "learn" => Role::Learn,
        "reset" => Role::Reset,
        other => anyhow::bail!("--role {other:?}: expected learn or reset"),
    };
    if role != entry.role {
        anyhow::bail!(
            "--role {}: {} says robot {} has role {}",
            role.name(),
            args.config.display(),
            entry.name,
            entry.role.name()
        );
    }
    if !args.synthetic {
        anyhow::bail!(
            "the real episode loop needs the simulated playpen and the reward server, which are \
             not built yet; run with --synthetic to stream synthetic episodes"
        );
    }
    if !(args.rate_hz >= 0.0 && args.rate_hz.is_finite()) {
        anyhow::bail!("--rate-hz {}: must be a finite number >= 0", args.rate_hz);
    }
    if args.episodes_per_cycle == 0 {
        anyhow::bail!("--episodes-per-cycle 0: must be positive");
    }
    let task = actor::robots::TaskInfo::load(&args.config)?;
    let observation = ObservationConfig::load(&args.config)?;
    Ok(Config {
        robot: entry.name.clone(),
        actor_id,
        role,
        has_resetter: robots.has_resetter(),
        run_id: RunId::new(&args.run_id)?,
        run_dir: args.run_dir,
        transport: TransportConfig::load(&args.config)?,
        learn: SyntheticLearn {
            horizon: task.horizon,
            vector_dim: observation.vector_dim,
            action_dim: observation.action_dim,
            rate_hz: args.rate_hz,
            episodes: args.episodes,
            episodes_per_cycle: args.episodes_per_cycle,
            reset_timeout: Duration::from_secs(30),
            seed: args.seed.wrapping_add(u64::from(actor_id)),
        },
        observation,
        learner: learner::config::LearnerConfig::load(&args.config)?,
    })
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
    shm_schemas::quiet_iceoryx2_logs();
    match parse(Args::parse()).and_then(run) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("actor: error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run(config: Config) -> anyhow::Result<()> {
    tracing::warn!(
        robot = %config.robot,
        role = config.role.name(),
        "synthetic actor: no robot and no reward server yet; streaming synthetic episodes \
         (random vectors and rewards) through the real transport"
    );
    std::fs::create_dir_all(&config.run_dir)
        .with_context(|| format!("creating run dir {}", config.run_dir.display()))?;
    let node = format!("actor-{}", config.robot);
    let transport = Transport::new(config.run_id.clone(), &node, config.transport.clone())?;
    let mut summary = ActorSummary {
        robot: config.robot.clone(),
        role: config.role.name().to_owned(),
        ..ActorSummary::default()
    };
    match config.role {
        Role::Learn => {
            let mut publisher = transport
                .transition_publisher(config.actor_id, config.observation.frame_layout())?;
            let cycle = if config.has_resetter {
                Some(transport.cycle_channel(config.actor_id)?)
            } else {
                None
            };
            let policy = if config.observation.frame_layout().sources().is_empty() {
                let lc = &config.learner;
                let spec = learner::nets::encoder::EncoderSpec {
                    vector_dim: config.observation.vector_dim as i64,
                    vector_latent: lc.vector_latent,
                    images: vec![],
                    conv_channels: lc.conv_channels,
                    image_latent: lc.image_latent,
                };
                tch::set_num_threads(1);
                Some(actor::synthetic::ActingPolicy {
                    policy: learner::policy::Policy::new(
                        &spec,
                        &lc.hidden,
                        config.observation.action_dim as i64,
                        lc.rlpd().precision,
                        tch::Device::Cpu,
                    ),
                    weights: transport.weights_subscriber()?,
                    version: None,
                })
            } else {
                tracing::warn!("pixel profile: synthetic frames; actions stay random");
                None
            };
            tracing::info!("ready: publishing transitions; random actions until weights arrive");
            actor::synthetic::run_learn(
                &transport,
                &mut publisher,
                cycle,
                policy,
                &config.learn,
                &mut summary,
            )?;
        }
        Role::Reset => {
            let mut channel = transport.cycle_channel(config.actor_id)?;
            tracing::info!("ready: waiting for reset requests");
            actor::synthetic::run_reset(
                &transport,
                &mut channel,
                Duration::from_millis(300),
                &mut summary,
            );
        }
    }
    let path = config.run_dir.join(format!("actor-{}.json", config.robot));
    let json = serde_json::to_string_pretty(&summary)?;
    write_atomically(&path, json.as_bytes())
        .with_context(|| format!("writing {}", path.display()))?;
    tracing::info!(
        episodes = summary.episodes,
        sent = summary.sent,
        dropped = summary.dropped,
        resets = summary.resets,
        "actor stopped cleanly"
    );
    Ok(())
}

fn write_atomically(path: &std::path::Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    let tmp = path.with_extension("json.tmp");
    let mut file = std::fs::File::create(&tmp)?;
    file.write_all(bytes)?;
    file.sync_all()?;
    std::fs::rename(&tmp, path)
}
