//! `actor --robot NAME --role learn|reset [--run-dir RUN] [--config TASK]
//! [--mode ours|only-rl|only-prior] [--eval --episodes K]`: one robot,
//! against the robot bridge and the reward server (`[actor]`), with the
//! learner over shared memory. It joins a run: `--run-dir` or else
//! `runs/latest`, on the task its manifest names, with the run's tokens.
//! `--synthetic` streams synthetic episodes instead (no robot).

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use actor::robots::Role;
use actor::synthetic::{ActorSummary, SyntheticLearn};
use anyhow::Context;
use clap::Parser;
use shm_schemas::observation::ObservationProfile;
use shm_schemas::{ObservationConfig, Redelivery, RunId, Transport, TransportConfig};

/// One robot's actor process.
#[derive(Debug, Parser)]
#[command(
    name = "actor",
    version,
    after_help = "Examples:\n  \
      actor --robot spot-2 --role reset        join runs/latest (its task, run id and tokens)\n  \
      actor --robot spot-1 --role learn --run-dir runs/R\n  \
      actor --robot spot-1 --role learn --eval --episodes 20 --weights runs/R/policy.safetensors\n  \
      actor --config deploy/tasks/sweep.toml --robot spot-2 --role reset --run-dir runs/R \\\n    \
      --bridge 127.0.0.1:50061 --reward 127.0.0.1:50062 \\\n    \
      --bridge-token-file runs/R/tokens/robot-bridge.token \\\n    \
      --reward-token-file runs/R/tokens/reward-server.token"
)]
struct Args {
    /// Task file (deploy/tasks/<task>.toml). Default: the one the run's
    /// manifest names.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Robot name, one of the task's [[robots]].
    #[arg(long)]
    robot: String,
    /// What this robot does.
    #[arg(long, value_enum)]
    role: Role,
    /// Run id shared by every process of this run (default: the
    /// manifest's, else the run folder's name).
    #[arg(long)]
    run_id: Option<String>,
    /// The run joined: summaries, records, recordings go there
    /// (default: runs/latest).
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Stream synthetic episodes (no robot, no reward server).
    #[arg(long)]
    synthetic: bool,
    /// Which controllers act (default: [actor] mode).
    #[arg(long, value_enum)]
    mode: Option<actor::config::RunMode>,
    /// Evaluate: deterministic policy, object near the opposite goal,
    /// nothing sent to the learner; writes the success rate.
    #[arg(long)]
    eval: bool,
    /// The robot bridge (default: [actor] bridge).
    #[arg(long)]
    bridge: Option<String>,
    /// The reward server (default: [actor] reward).
    #[arg(long)]
    reward: Option<String>,
    /// File holding the robot bridge's bearer token (default: [actor]
    /// bridge_token_file, else the run's tokens/robot-bridge.token).
    #[arg(long)]
    bridge_token_file: Option<PathBuf>,
    /// File holding the reward server's bearer token (default: [actor]
    /// reward_token_file, else the run's tokens/reward-server.token).
    #[arg(long)]
    reward_token_file: Option<PathBuf>,
    /// CA certificate (PEM) of the robot bridge's TLS (default: [actor]
    /// bridge_ca_file; none: plain HTTP/2).
    #[arg(long)]
    bridge_ca_file: Option<PathBuf>,
    /// CA certificate of the reward server's TLS (default: [actor]
    /// reward_ca_file).
    #[arg(long)]
    reward_ca_file: Option<PathBuf>,
    /// Steps per second (0: as fast as the learner takes them).
    #[arg(long, default_value_t = 200.0)]
    rate_hz: f64,
    /// Stop after this many episodes.
    #[arg(long)]
    episodes: Option<u64>,
    /// Episodes per goal cycle.
    #[arg(long, default_value_t = 5)]
    episodes_per_cycle: u64,
    /// Seed of the episodes' random draws (default: [actor] seed; 0 for
    /// synthetic data).
    #[arg(long)]
    seed: Option<u64>,
    /// Observation profile, overriding [observation] profile.
    #[arg(long, value_enum)]
    profile: Option<ObservationProfile>,
    /// Act with the policy weights in this file (the learner's
    /// `policy.safetensors`) instead of those the learner publishes.
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Record one training episode in N into the run's rerun recording
    /// (`RUN/recording-<robot>.rrd`; 0: none). Evaluation records every
    /// episode unless `--no-record`.
    #[arg(long, default_value_t = 0)]
    record_every: u64,
    /// No recording of the evaluation's episodes.
    #[arg(long)]
    no_record: bool,
    /// No evaluation videos (`RUN/videos/eval-<robot>-<episode>.gif`).
    #[arg(long)]
    no_videos: bool,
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
    synthetic: bool,
    eval: bool,
    actor: actor::config::ActorConfig,
    task: actor::robots::TaskInfo,
    others: Vec<String>,
    handle_threshold_m: f64,
    bridge_cfg: taskfile::bridge::BridgeConfig,
    weights_file: Option<PathBuf>,
    /// Record one episode in this many (none: no recording).
    record_every: Option<u64>,
    /// Write evaluation videos.
    videos: bool,
}

fn parse(args: Args) -> anyhow::Result<Config> {
    let run = runfiles::runs::join(
        Path::new(runfiles::runs::RUNS_DIR),
        args.run_dir,
        args.config,
        args.run_id,
    )?;
    let config_file = &run.task_file;
    let file = taskfile::TaskFile::load(config_file)?;
    let robots = file.robots();
    let (actor_id, entry) = robots.find(&args.robot, config_file)?;
    let role = args.role;
    if role != entry.role {
        anyhow::bail!(
            "--role {}: {} says robot {} has role {}",
            role.name(),
            config_file.display(),
            entry.name,
            entry.role.name()
        );
    }
    let mut actor_cfg = actor::config::ActorConfig::from_task(&file)?;
    if let Some(mode) = args.mode {
        actor_cfg.mode = mode;
    }
    if let Some(seed) = args.seed {
        actor_cfg.seed = seed;
    }
    if let Some(b) = args.bridge {
        actor_cfg.bridge = b;
    }
    if let Some(r) = args.reward {
        actor_cfg.reward = r;
    }
    if let Some(f) = args.bridge_token_file {
        actor_cfg.bridge_token_file = Some(f);
    }
    if let Some(f) = args.reward_token_file {
        actor_cfg.reward_token_file = Some(f);
    }
    if let Some(f) = args.bridge_ca_file {
        actor_cfg.bridge_ca_file = Some(f);
    }
    if let Some(f) = args.reward_ca_file {
        actor_cfg.reward_ca_file = Some(f);
    }
    use runfiles::runs::{REWARD_SERVER, ROBOT_BRIDGE, token_or_run_token};
    actor_cfg.bridge_token_file =
        token_or_run_token(actor_cfg.bridge_token_file, &run.run_dir, ROBOT_BRIDGE);
    actor_cfg.reward_token_file =
        token_or_run_token(actor_cfg.reward_token_file, &run.run_dir, REWARD_SERVER);
    if let Some(w) = &args.weights
        && !w.is_file()
    {
        anyhow::bail!("--weights {}: no such file", w.display());
    }
    if args.eval && args.synthetic {
        anyhow::bail!("--eval needs the robot bridge and the reward server, not --synthetic");
    }
    if !(args.rate_hz >= 0.0 && args.rate_hz.is_finite()) {
        anyhow::bail!("--rate-hz {}: must be a finite number >= 0", args.rate_hz);
    }
    if args.episodes_per_cycle == 0 {
        anyhow::bail!("--episodes-per-cycle 0: must be positive");
    }
    let task = file.task().clone();
    let observation = file.observation().clone().with_profile(args.profile);
    // The reward section matters only to the robot loop (the dustpan's
    // standing height); synthetic runs need no reward server.
    let handle_threshold_m = if args.synthetic {
        0.0
    } else {
        file.reward()?.handle_height_threshold_m
    };
    let bridge_cfg = file.bridge()?.clone();
    if !args.synthetic {
        if actor::episode::task_for(&task.name).is_none() {
            anyhow::bail!(
                "{}: [task] name {:?} is not a chair-*, dustpan-* or sweep task",
                config_file.display(),
                task.name
            );
        }
        if observation.vector_dim != actor::episode::STATE_DIM {
            anyhow::bail!(
                "{}: the robot loop's vector observation has {} numbers (the pixel profile \
                 adds images to the same vector); [observation] says vector_dim {}",
                config_file.display(),
                actor::episode::STATE_DIM,
                observation.vector_dim
            );
        }
    }
    let others = robots
        .entries()
        .iter()
        .filter(|e| e.name != entry.name)
        .map(|e| e.name.clone())
        .collect();
    Ok(Config {
        robot: entry.name.clone(),
        actor_id,
        role,
        has_resetter: robots.has_resetter(),
        run_id: RunId::new(&run.run_id)?,
        run_dir: run.run_dir,
        transport: file.transport().clone(),
        learn: SyntheticLearn {
            horizon: task.horizon,
            vector_dim: observation.vector_dim,
            action_dim: observation.action_dim,
            rate_hz: args.rate_hz,
            episodes: args.episodes,
            episodes_per_cycle: args.episodes_per_cycle,
            reset_timeout: Duration::from_secs(30),
            seed: args.seed.unwrap_or(0).wrapping_add(u64::from(actor_id)),
        },
        observation,
        learner: learner::config::LearnerConfig::from_task(&file)?,
        synthetic: args.synthetic,
        eval: args.eval,
        actor: actor_cfg,
        task,
        others,
        handle_threshold_m,
        bridge_cfg,
        weights_file: args.weights,
        record_every: match (args.eval, args.no_record, args.record_every) {
            (true, false, _) => Some(1),
            (false, _, n) if n > 0 => Some(n),
            _ => None,
        },
        videos: args.eval && !args.no_videos,
    })
}

fn main() -> ExitCode {
    shm_schemas::logging::init();
    shm_schemas::signal::install();
    match parse(Args::parse()).and_then(run) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("actor: error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run(config: Config) -> anyhow::Result<()> {
    if !config.synthetic {
        return run_robot(config);
    }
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
                Some(acting_policy(&config, &transport)?)
            } else {
                tracing::warn!("pixel profile: synthetic frames; actions stay random");
                None
            };
            tracing::info!("ready: publishing transitions; random actions until weights arrive");
            let pacer = match config.actor.wait_for_learner.pacing(false) {
                Some(pacing) => Some(actor::pace::Pacer::new(
                    &transport,
                    config.actor_id,
                    pacing,
                )?),
                None => None,
            };
            actor::synthetic::run_learn(
                &transport,
                &mut publisher,
                cycle,
                policy,
                pacer,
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
    let path = config
        .run_dir
        .join(runfiles::actor_summary_file(&config.robot));
    let json = serde_json::to_string_pretty(&summary)?;
    learner::atomic::write(&path, json.as_bytes())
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

/// The learner's actor network on this CPU, receiving weights.
fn acting_policy(
    config: &Config,
    transport: &Transport,
) -> anyhow::Result<actor::policy::ActingPolicy> {
    let lc = &config.learner;
    let spec = learner::nets::encoder::EncoderSpec {
        vector_dim: config.observation.vector_dim as i64,
        vector_latent: lc.vector_latent,
        images: learner::frames::FrameGeometry::new(&config.observation.frame_layout())
            .image_specs(config.observation.frame_stack),
        conv_channels: lc.conv_channels,
        image_latent: lc.image_latent,
    };
    tch::set_num_threads(1);
    let policy = learner::policy::Policy::new(
        &spec,
        &lc.hidden,
        config.observation.action_dim as i64,
        lc.rlpd().precision,
        tch::Device::Cpu,
    );
    if let Some(file) = &config.weights_file {
        let bytes =
            std::fs::read(file).with_context(|| format!("reading weights {}", file.display()))?;
        policy
            .load_weights(&bytes)
            .with_context(|| format!("weights {}", file.display()))?;
        let version = learner::policy::saved_version(&bytes).unwrap_or(0);
        tracing::info!(
            file = %file.display(),
            version,
            "policy weights loaded from file (nothing is taken from the learner)"
        );
        return Ok(actor::policy::ActingPolicy {
            policy,
            weights: None,
            version: Some(version),
        });
    }
    Ok(actor::policy::ActingPolicy {
        policy,
        weights: Some(transport.weights_subscriber()?),
        version: None,
    })
}

/// One robot against the bridge and the reward server.
fn run_robot(config: Config) -> anyhow::Result<()> {
    use actor::episode::{
        ActionScale, LearnLoop, Links, LoopError, ResetLoop, Rig, Summary, task_for,
    };
    std::fs::create_dir_all(&config.run_dir)
        .with_context(|| format!("creating run dir {}", config.run_dir.display()))?;
    let node = format!("actor-{}", config.robot);
    let transport = Transport::new(config.run_id.clone(), &node, config.transport.clone())?;
    let task = task_for(&config.task.name).context("task kind")?;
    let mut summary = Summary {
        robot: config.robot.clone(),
        role: config.role.name().to_owned(),
        mode: format!("{:?}", config.actor.mode),
        ..Summary::default()
    };
    let mut links = match Links::connect(&transport, &config.actor, &config.robot) {
        Ok(l) => l,
        Err(LoopError::Stopped) => return Ok(()),
        Err(e) => return Err(e.into()),
    };
    if let Some(dir) = &config.task.goal_photos {
        let info = protocol::recorded::CameraInfo::read(dir).context("[task] goal_photos")?;
        if info.width != info.height {
            anyhow::bail!(
                "[task] goal_photos {}: {}x{} photographs; the goal frames are square (crop them)",
                dir.display(),
                info.width,
                info.height
            );
        }
        let photos = (0..config.task.goals.len())
            .map(|k| protocol::recorded::read_frame(dir, &info, &format!("goal-{k}"), 0.0))
            .collect::<Result<Vec<_>, _>>()
            .context("[task] goal_photos")?;
        tracing::info!(
            "goals from {} photographs in {}",
            photos.len(),
            dir.display()
        );
        links.use_goal_photos(photos);
    }
    tracing::info!(
        robot = %config.robot,
        bridge = %config.actor.bridge,
        reward = %config.actor.reward,
        "connected"
    );
    let bridge = &config.bridge_cfg;
    let scale = ActionScale {
        step_m: bridge.max_speed_mps * bridge.control_dt_s,
        turn_rad: bridge.max_yaw_rate_rps * bridge.control_dt_s,
    };
    let result = match config.role {
        Role::Learn => {
            let publisher = if config.eval {
                None
            } else {
                Some(
                    transport
                        .transition_publisher(config.actor_id, config.observation.frame_layout())?,
                )
            };
            let cycle = if config.has_resetter && !config.eval {
                Some(transport.cycle_channel(config.actor_id)?)
            } else {
                None
            };
            let pacer = match config
                .actor
                .wait_for_learner
                .pacing(links.clock().is_some())
            {
                Some(pacing) if publisher.is_some() => {
                    tracing::info!(
                        ?pacing,
                        "waiting for the learner to hold the update-to-data ratio"
                    );
                    Some(actor::pace::Pacer::new(
                        &transport,
                        config.actor_id,
                        pacing,
                    )?)
                }
                _ => None,
            };
            let policy = if config.actor.mode.uses_policy(config.eval) {
                // The policy's action noise comes from libtorch's stream:
                // seeded, a run repeats.
                tch::manual_seed(config.actor.seed.wrapping_add(u64::from(config.actor_id)) as i64);
                Some(acting_policy(&config, &transport)?)
            } else {
                None
            };
            if policy.as_ref().is_some_and(|p| p.version.is_none()) {
                tracing::info!(
                    "no policy weights yet: the prior acts where the mode has one, random actions otherwise"
                );
            }
            let mut run = LearnLoop {
                task,
                rig: Rig {
                    cfg: config.actor.clone(),
                    links,
                    scale,
                    handle_threshold_m: config.handle_threshold_m,
                },
                horizon: config.task.horizon,
                action_dim: config.observation.action_dim,
                goal_poses: config.task.goals.clone(),
                transport: &transport,
                redelivery: match &publisher {
                    Some(_) => Some(Redelivery::new(&transport, config.actor_id)?),
                    None => None,
                },
                publisher,
                pacer,
                cycle,
                policy,
                eval: config.eval,
                episodes: config.learn.episodes,
                actor_id: config.actor_id,
                others: config.others.clone(),
                last_object: None,
                records: match actor::episode::record::EpisodeLog::open(
                    &config.run_dir,
                    &config.robot,
                ) {
                    Ok(log) => Some(log),
                    Err(e) => {
                        tracing::warn!("episode records: {e}; going on without them");
                        None
                    }
                },
                recorder: config
                    .record_every
                    .and_then(|every| recorder(&config, every)),
                videos: config.videos.then(|| config.run_dir.clone()),
                pixels: {
                    let layout = config.observation.frame_layout();
                    (!layout.sources().is_empty()).then_some(actor::episode::PixelObservation {
                        layout,
                        frame_stack: config.observation.frame_stack,
                    })
                },
                sees_object: config.observation.profile.sees_object(),
            };
            let result = run.run(&mut summary);
            run.close(&mut summary);
            result
        }
        Role::Reset => {
            let channel = transport.cycle_channel(config.actor_id)?;
            tracing::info!("ready: waiting for reset requests");
            let mut run = ResetLoop {
                cfg: config.actor.clone(),
                transport: &transport,
                channel,
                links,
                others: config.others.clone(),
                actor_id: config.actor_id,
            };
            run.run(&mut summary)
        }
    };
    match result {
        Ok(()) | Err(LoopError::Stopped) => {}
        Err(e) => {
            write_summary(&config, &summary)?;
            return Err(e.into());
        }
    }
    write_summary(&config, &summary)?;
    if let Some(rate) = summary.eval_success_rate {
        println!(
            "eval: {} episodes done, {} skipped, {} without reward; success rate {:.1}% of all",
            summary.episodes,
            summary.skipped,
            summary.truncated_no_reward,
            100.0 * rate
        );
    }
    tracing::info!(
        episodes = summary.episodes,
        successes = summary.successes,
        sent = summary.sent,
        resets = summary.resets,
        "actor stopped cleanly"
    );
    Ok(())
}

/// The run's recording of this robot, in a file of its own (a restarted
/// actor starts a new one beside the old); none when it cannot be made.
fn recorder(config: &Config, every: u64) -> Option<actor::recording::Recorder> {
    let name = runfiles::recording_file(&config.robot, config.eval);
    let path = runfiles::unused_path(&config.run_dir, &name);
    match actor::recording::Recorder::create(&path, config.run_id.as_str(), &config.robot, every) {
        Ok(r) => {
            tracing::info!("recording one episode in {every} into {}", path.display());
            Some(r)
        }
        Err(e) => {
            tracing::warn!("{e}; going on without a recording");
            None
        }
    }
}

fn write_summary(config: &Config, summary: &actor::episode::Summary) -> anyhow::Result<()> {
    let name = if config.eval {
        runfiles::eval_summary_file(&config.robot)
    } else {
        runfiles::actor_summary_file(&config.robot)
    };
    let path = config.run_dir.join(name);
    let json = serde_json::to_string_pretty(summary)?;
    learner::atomic::write(&path, json.as_bytes())
        .with_context(|| format!("writing {}", path.display()))
}
