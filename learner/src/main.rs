//! `learner (--gpu N | --cpu) [--config TASK] [--run-dir DIR] [--run-id ID]`:
//! with a task file and no folder it starts a run in `runs/` (and points
//! `runs/latest` at it); with no task file it joins a run, `--run-dir` or
//! `runs/latest`, and trains on the task its manifest names.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Parser;
use learner::metrics::MetricsCsv;
use learner::session::{MetricsRow, Session, SessionSpec};
use shm_schemas::{ObservationConfig, RunId, Transport, TransportConfig};

/// The RLPD learner process.
#[derive(Debug, Parser)]
#[command(
    name = "learner",
    version,
    after_help = "Examples:\n  \
      learner --config deploy/tasks/sweep.toml --gpu 0   start a run in runs/ (runs/latest points at it)\n  \
      learner --gpu 0                                    join runs/latest (a run launch or a learner started)\n  \
      learner --gpu 0 --resume                           continue runs/latest from its checkpoint\n  \
      learner --config deploy/tasks/sweep.toml --run-dir runs/R --cpu\n\n\
      The actors join the same run: actor --robot spot-1 --role learn; actor --robot spot-2 --role reset"
)]
struct Args {
    /// Task file (deploy/tasks/<task>.toml). Default: the one the run's
    /// manifest names. Given without --run-dir (and --resume): a fresh run
    /// in runs/.
    #[arg(long)]
    config: Option<PathBuf>,
    /// The run folder: metrics, policy, checkpoint. Default: a fresh
    /// runs/<time>-<task> with --config, else runs/latest.
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Train on CUDA device N.
    #[arg(long, conflicts_with = "cpu")]
    gpu: Option<usize>,
    /// Train on the CPU.
    #[arg(long)]
    cpu: bool,
    /// Run id shared by every process of this run (default: the
    /// manifest's, else the run folder's name).
    #[arg(long)]
    run_id: Option<String>,
    /// Continue from DIR/checkpoint.bin.
    #[arg(long)]
    resume: bool,
    /// Seconds between metrics rows.
    #[arg(long, default_value_t = 1.0)]
    metrics_interval_s: f64,
    /// Observation profile, overriding [observation] profile.
    #[arg(long, value_enum)]
    profile: Option<shm_schemas::observation::ObservationProfile>,
    /// Override [learner] seed.
    #[arg(long)]
    seed: Option<u64>,
    /// libtorch intra-op threads (default: every core).
    #[arg(long)]
    threads: Option<i32>,
    /// The run's budget of transitions: actors paced per step send no more
    /// (they are told in the learner's progress), so the run stores exactly
    /// its first N.
    #[arg(long)]
    samples: Option<u64>,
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
    resume: bool,
    samples: Option<u64>,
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
    if args.samples == Some(0) {
        anyhow::bail!("--samples 0: a run's budget must be at least one transition");
    }
    if let Some(n) = args.threads {
        if !(1..=1024).contains(&n) {
            anyhow::bail!("--threads {n}: must be within 1..=1024");
        }
        tch::set_num_threads(n);
    }
    let device = learner::device::select_device(args.gpu)?;
    let runs = Path::new(runfiles::runs::RUNS_DIR);
    let mut fresh = false;
    let run = match (args.run_dir, args.config) {
        // --resume continues the newest run (on this task file).
        (None, Some(config)) if !args.resume => {
            fresh = true;
            // The task file is read before a folder is made for it.
            taskfile::TaskFile::load(&config)?;
            let task = runfiles::runs::task_name(&config);
            let dir = runfiles::runs::start_run(runs, &task, unix_now())?;
            runfiles::runs::join(runs, Some(dir), Some(config), args.run_id)?
        }
        (run_dir, config) => runfiles::runs::join(runs, run_dir, config, args.run_id)?,
    };
    let file = taskfile::TaskFile::load(&run.task_file)?;
    let run_id = RunId::new(&run.run_id)?;
    write_manifest_if_none(&run, &file, args.seed, args.samples)?;
    if fresh {
        runfiles::runs::point_latest(runs, &run.run_dir)?;
    }
    Ok(Config {
        run_dir: run.run_dir,
        device,
        run_id,
        transport: file.transport().clone(),
        observation: file.observation().clone().with_profile(args.profile),
        learner: {
            let mut lc = learner::config::LearnerConfig::from_task(&file)?;
            if let Some(seed) = args.seed {
                lc.seed = seed;
            }
            lc
        },
        metrics_interval: Duration::from_secs_f64(args.metrics_interval_s),
        resume: args.resume,
        samples: args.samples,
    })
}

fn unix_now() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
}

/// A run folder that no launch prepared gets a manifest of what the
/// learner knows (the task file and its hash, the run id, the seed, the
/// budget, the source and the machine), so that actors can join it and
/// its result can be traced; a launch's manifest is left as it is.
fn write_manifest_if_none(
    run: &runfiles::runs::Joined,
    file: &taskfile::TaskFile,
    seed: Option<u64>,
    samples: Option<u64>,
) -> anyhow::Result<()> {
    use runfiles::manifest::{MANIFEST_FILE, Machine, Manifest, Source, sha256_file};
    if run.run_dir.join(MANIFEST_FILE).exists() {
        return Ok(());
    }
    std::fs::create_dir_all(&run.run_dir)
        .with_context(|| format!("creating run dir {}", run.run_dir.display()))?;
    let bin_dir = std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(Path::to_owned))
        .unwrap_or_default();
    Manifest {
        source: Source::of(&bin_dir),
        run_id: run.run_id.clone(),
        task: file.task().name.clone(),
        task_file: run.task_file.display().to_string(),
        task_file_sha256: sha256_file(&run.task_file)?,
        seed,
        samples,
        command: std::env::args().collect(),
        started_unix_s: unix_now(),
        machine: Machine::this(),
        ..Manifest::default()
    }
    .write(&run.run_dir)?;
    tracing::info!(
        run_dir = %run.run_dir.display(),
        run_id = %run.run_id,
        "a run of {}: actors join it with `actor --robot NAME --role learn|reset --run-dir {}` \
         (the newest run in runs/ needs no --run-dir)",
        run.task_file.display(),
        run.run_dir.display()
    );
    Ok(())
}

fn main() -> std::process::ExitCode {
    shm_schemas::logging::init();
    shm_schemas::signal::install();
    learner::tune_allocator();
    match parse(Args::parse()).and_then(run) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("learner: error: {e:#}");
            std::process::ExitCode::from(2)
        }
    }
}

/// Updates owed to the data past which the learner says it is behind.
const BEHIND_WARNING_UPDATES: u64 = 500;

/// Owed updates the learner still runs when told to stop (more are left:
/// a learner far behind stops promptly).
const DRAIN_AT_STOP_UPDATES: u64 = 64;

/// Wall time the learner spends on them at most, well inside launch's 15 s
/// stop limit with an update in flight and the checkpoint (a slow learner,
/// the pixel profile on a CPU at 0.2 updates/s, stops with some still owed).
const DRAIN_AT_STOP_BUDGET: Duration = Duration::from_secs(8);

fn run(config: Config) -> anyhow::Result<()> {
    std::fs::create_dir_all(&config.run_dir)
        .with_context(|| format!("creating run dir {}", config.run_dir.display()))?;
    tracing::info!(device = ?config.device, run_id = %config.run_id, "learner starting");
    let lc = &config.learner;
    let obs = &config.observation;
    let spec = SessionSpec::from_config(lc, obs);
    if spec.rlpd.precision == learner::nets::Precision::Bf16
        && config.device == tch::Device::Cpu
        && !learner::nets::cpu_multiplies_bf16()
    {
        tracing::warn!(
            "[learner] precision = \"bf16\" on a CPU without bf16 units (no amx_bf16 or \
             avx512_bf16 among its flags): libtorch converts every product, which is far slower \
             than fp32 (27x on an AVX2 CPU); precision = \"fp32\" is the setting for this machine"
        );
    }
    let checkpoint = config.run_dir.join(runfiles::CHECKPOINT_FILE);
    let journal_path = config.run_dir.join(learner::journal::JOURNAL_FILE);
    let journaled = std::fs::metadata(&journal_path).is_ok_and(|m| m.len() > 0);
    let mut session = if config.resume {
        if checkpoint.is_dir() {
            anyhow::bail!(
                "--resume: {} is a folder, not a checkpoint file",
                checkpoint.display()
            );
        }
        if checkpoint.is_file() {
            let s = Session::resume(spec, config.device, &checkpoint)?;
            tracing::info!(
                updates = s.agent().updates(),
                transitions = s.transitions(),
                "resumed from {}",
                checkpoint.display()
            );
            s
        } else if journal_path.is_file() {
            // Killed before its first checkpoint: everything is in the
            // journal.
            Session::new(spec, config.device)?
        } else {
            anyhow::bail!(
                "--resume: there is no checkpoint {} and no journal {}",
                checkpoint.display(),
                journal_path.display()
            );
        }
    } else {
        if checkpoint.exists() || journaled {
            anyhow::bail!(
                "{} already holds a run (a checkpoint or a journal); pass --resume to continue it \
                 or choose another --run-dir",
                config.run_dir.display()
            );
        }
        Session::new(spec, config.device)?
    };
    let replayed = replay_journal(&mut session, &journal_path, obs.frame_layout())?;
    if replayed > 0 {
        tracing::info!(
            replayed,
            transitions = session.transitions(),
            "took in the journal's transitions the checkpoint did not hold"
        );
    }
    let mut journal = learner::journal::Journal::open(&journal_path)?;
    tracing::info!(
        capacity = lc.replay_capacity,
        mib_per_buffer_when_full = session.buffers().0.bytes_per_transition()
            * lc.replay_capacity as f64
            / (1 << 20) as f64,
        "replay: online and prior buffers"
    );
    tracing::info!(rlpd = ?lc.rlpd(), "RLPD configuration");
    let images: Vec<String> = obs
        .frame_layout()
        .sources()
        .iter()
        .filter_map(|d| {
            shm_schemas::FrameSource::try_from(d.source)
                .ok()
                .map(|s| (s, d))
        })
        .map(|(s, d)| format!("{} {}x{}", s.name(), d.width_px, d.height_px))
        .collect();
    tracing::info!(
        profile = ?obs.profile,
        vector_dim = obs.vector_dim,
        frame_stack = obs.frame_stack,
        images = %images.join(", "),
        "observations"
    );

    // The node also installs the SIGINT/SIGTERM handlers the loop checks.
    let transport = Transport::new(config.run_id.clone(), "learner", config.transport.clone())?;
    let mut subscriber = transport.transition_subscriber(Some(obs.frame_layout()))?;
    let weights = transport.weights_publisher()?;
    let pacer = transport.progress_publisher()?;
    let mut progress = shm_schemas::LearnerProgress {
        utd: config.learner.utd as u32,
        warmup: config.learner.warmup,
        slack: config.learner.insert_slack,
        budget: config.samples.unwrap_or(0),
        epoch: shm_schemas::clock::monotonic_ns(),
        ..shm_schemas::LearnerProgress::default()
    };
    // Everything taken in so far is durable: in the checkpoint or the
    // journal it was replayed from.
    let mut receipts = Receipts::default();
    receipts.synced(&session);
    let mut metrics = MetricsCsv::open(&config.run_dir)?;
    let mut episodes = MetricsCsv::open_episodes(&config.run_dir)?;
    let mut published = publish(&weights, &session)?;
    progress.weights_version = published;
    tell(&pacer, &mut progress, &session, &receipts)?;
    tracing::info!("ready: subscribed to transitions, publishing weights and progress");

    let mut last_row = Instant::now();
    let mut last_connect = Instant::now();
    let mut refusals = 0u64;
    let mut rows = 0u64;
    let mut last_behind_warning: Option<Instant> = None;
    let mut receipts_full = false;
    while !shm_schemas::signal::termination_requested() {
        let mut received = false;
        while let Some(t) = subscriber.receive()? {
            received = true;
            let header = t.header();
            let origin = t.origin();
            if !session.admit(origin, header) {
                receipts.duplicates += 1;
                continue;
            }
            receipts.seen(header.actor_id, origin);
            journal.append(origin, header, t.payload())?;
            if let Err(e) = session.ingest(header, t.payload()) {
                refusals += 1;
                if refusals <= 10 || refusals.is_power_of_two() {
                    tracing::warn!(refusals, "replay refused a transition: {e}");
                }
            }
        }
        if journal.sync_if_due()? {
            receipts.synced(&session);
            received = true;
        }
        if received {
            if !tell(&pacer, &mut progress, &session, &receipts)? && !receipts_full {
                receipts_full = true;
                tracing::warn!(
                    "more than {} actors: the rate limiter does not see the transitions in \
                     flight of the others, and they are not told what is durable",
                    shm_schemas::progress::MAX_RECEIPTS
                );
            }
            for e in session.take_finished() {
                episodes.write_episode(&e)?;
            }
        }
        match session.maybe_update()? {
            Some(_) => {
                // The weights before the progress that names them: an actor
                // told the learner is caught up finds them waiting.
                let updates = session.agent().updates();
                if updates >= published + config.learner.publish_every {
                    published = publish(&weights, &session)?;
                    progress.weights_version = published;
                }
                tell(&pacer, &mut progress, &session, &receipts)?;
                if updates.is_multiple_of(config.learner.checkpoint_every) {
                    save(&mut session, &checkpoint, &mut journal)?;
                    receipts.synced(&session);
                }
            }
            None => {
                subscriber.wait(Duration::from_millis(1));
            }
        }
        let owed = session.updates_owed();
        if owed > BEHIND_WARNING_UPDATES
            && last_behind_warning.is_none_or(|t| t.elapsed() >= Duration::from_secs(30))
        {
            tracing::warn!(
                owed,
                utd = config.learner.utd,
                "the learner is behind the data: updates run slower than transitions arrive; \
                 achieved UTD is in metrics.csv (a GPU, bf16, or fewer or slower actors close the gap)"
            );
            last_behind_warning = Some(Instant::now());
        }
        if last_connect.elapsed() >= Duration::from_millis(100) {
            weights.update_connections();
            pacer.update_connections();
            last_connect = Instant::now();
        }
        if last_row.elapsed() >= config.metrics_interval {
            write_row(&mut metrics, &mut session, &subscriber)?;
            rows += 1;
            if rows.is_multiple_of(5) {
                plot(&config.run_dir);
            }
            last_row = Instant::now();
        }
    }
    // Take what the actors sent before they stopped, and run the updates
    // it has earned (at most the limiter's slack, plus one episode where
    // actors wait only between episodes): the run ends at the configured
    // update-to-data ratio.
    while let Some(t) = subscriber.receive()? {
        if session.admit(t.origin(), t.header()) {
            journal.append(t.origin(), t.header(), t.payload())?;
            let _ = session.ingest(t.header(), t.payload());
        }
    }
    journal.sync()?;
    for e in session.take_finished() {
        episodes.write_episode(&e)?;
    }
    // Within a budget of wall time: the supervisor kills a learner that
    // does not stop within 15 s, and the checkpoint below must be written.
    let owed = session.updates_owed();
    if owed > 0 && owed <= DRAIN_AT_STOP_UPDATES {
        let started = Instant::now();
        let mut ran = 0u64;
        // An update is started only when one more (as long as the last
        // one) still fits the budget.
        let mut last = Duration::ZERO;
        while started.elapsed() + last < DRAIN_AT_STOP_BUDGET {
            let t = Instant::now();
            if session.maybe_update()?.is_none() {
                break;
            }
            last = t.elapsed();
            ran += 1;
        }
        tracing::info!(
            updates = ran,
            owed,
            "ran the updates the last transitions earned (within {} s)",
            DRAIN_AT_STOP_BUDGET.as_secs()
        );
    }
    publish(&weights, &session)?;
    save(&mut session, &checkpoint, &mut journal)?;
    let row = write_row(&mut metrics, &mut session, &subscriber)?;
    plot(&config.run_dir);
    for (actor, s) in &subscriber.stats().per_actor {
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
        updates = row.updates,
        rejected = row.rejected,
        lost = row.lost,
        duplicates = receipts.duplicates,
        "learner stopped cleanly"
    );
    Ok(())
}

/// Redraws the learning curve; a failure is logged, never fatal.
fn plot(run_dir: &std::path::Path) {
    let png = run_dir.join(runfiles::LEARNING_CURVE_FILE);
    if let Err(e) = runfiles::plot::draw_learning_curve(&run_dir.join(runfiles::METRICS_FILE), &png)
    {
        tracing::warn!("{e}");
    }
}

/// Writes a checkpoint, after which the journal starts empty (a kill
/// between the two leaves records the checkpoint holds: a resume takes
/// each sequence number once, so they are skipped).
fn save(
    session: &mut Session,
    path: &std::path::Path,
    journal: &mut learner::journal::Journal,
) -> anyhow::Result<()> {
    let started = Instant::now();
    session.save_checkpoint(path)?;
    journal.restart()?;
    // The policy on its own, for evaluation and deployment (`actor --weights`).
    if let Some(dir) = path.parent() {
        let agent = session.agent();
        agent.policy().save_file(dir, agent.updates())?;
    }
    tracing::info!(
        updates = session.agent().updates(),
        ms = started.elapsed().as_millis() as u64,
        "checkpoint written to {}",
        path.display()
    );
    Ok(())
}

/// Tells the actors how far the learner is (the rate limiter's input).
fn tell(
    pacer: &shm_schemas::ProgressPublisher,
    progress: &mut shm_schemas::LearnerProgress,
    session: &Session,
    receipts: &Receipts,
) -> anyhow::Result<bool> {
    progress.updates = session.agent().updates();
    progress.inserts = session.transitions();
    let mut all_fit = true;
    for (&actor, &origin) in &receipts.origin_of {
        let Some(l) = session.ledgers().0.get(&origin) else {
            continue;
        };
        let durable = receipts.durable.get(&origin).copied().unwrap_or(0);
        all_fit &= progress.set_receipt(actor, origin, l.next, durable);
    }
    pacer.publish(progress)?;
    Ok(all_fit)
}

/// What the progress message tells each actor: its newest publisher, and
/// how far each publisher's transitions are durable.
#[derive(Debug, Default)]
struct Receipts {
    /// Each actor's newest publisher.
    origin_of: std::collections::BTreeMap<u32, u128>,
    /// Per publisher: every sequence number below this one is durable.
    durable: std::collections::BTreeMap<u128, u64>,
    /// Second deliveries of transitions already taken in.
    duplicates: u64,
}

impl Receipts {
    fn seen(&mut self, actor: u32, origin: u128) {
        self.origin_of.insert(actor, origin);
    }

    /// Everything the session took in is durable now.
    fn synced(&mut self, session: &Session) {
        for (&origin, l) in &session.ledgers().0 {
            self.durable.insert(origin, l.low_water());
            self.origin_of.entry(l.actor_id).or_insert(origin);
        }
    }
}

/// Takes in the journal's records the session does not hold yet; how many.
fn replay_journal(
    session: &mut Session,
    path: &std::path::Path,
    layout: shm_schemas::FrameLayout,
) -> anyhow::Result<u64> {
    let mut n = 0;
    for r in learner::journal::read(path, layout)? {
        if session.admit(r.origin, &r.header) {
            // A transition the replay refuses was refused the first time too.
            let _ = session.ingest(&r.header, &r.payload);
            n += 1;
        }
    }
    Ok(n)
}

/// Publishes the current policy; returns its version (the update count).
fn publish(weights: &shm_schemas::WeightsPublisher, session: &Session) -> anyhow::Result<u64> {
    let version = session.agent().updates();
    let bytes = session.agent().policy().weights()?;
    weights.publish(version, &bytes)?;
    tracing::debug!(version, bytes = bytes.len(), "published weights");
    Ok(version)
}

fn write_row(
    metrics: &mut MetricsCsv,
    session: &mut Session,
    subscriber: &shm_schemas::TransitionSubscriber,
) -> anyhow::Result<MetricsRow> {
    let mut row = session.metrics_row();
    row.rejected = subscriber.stats().rejected;
    // Sequence numbers never taken in: lost in transport, or held by an
    // actor that died before a restarted learner could take them again.
    row.lost = session.ledgers().missing();
    metrics.write(&row)?;
    tracing::info!(
        updates = row.updates,
        transitions = row.transitions,
        episodes = row.episodes,
        ups = format_args!("{:.1}", row.updates_per_s),
        utd = format_args!("{:.2}", row.achieved_utd),
        critic_loss = format_args!("{:.4}", row.critic_loss),
        temperature = format_args!("{:.4}", row.temperature),
        "progress"
    );
    Ok(row)
}
