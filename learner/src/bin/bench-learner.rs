//! `bench-learner [--out FILE]`: RLPD updates per second on this machine's
//! CPU for the state configuration (batched ensemble against a loop of 10
//! modules, fp32 and bf16) and for one 64x64 image source, with a table and
//! JSON.
//!
//! `bench-learner --task FILE [--profile P]`: the learner a task file
//! describes, exactly as the learner binary builds it (its `[learner]` and
//! `[observation]`, replay sampling included), on a replay filled with
//! random episodes: its standalone updates per second, the baseline of
//! `deploy/bench practice`.

use std::time::Instant;

use clap::Parser;
use learner::nets::Precision;
use learner::nets::encoder::{EncoderSpec, ImageSpec, ObsBatch};
use learner::rlpd::{Batch, Rlpd, RlpdConfig};
use tch::{Device, Kind, Tensor};

#[derive(Debug, Parser)]
#[command(
    name = "bench-learner",
    after_help = "Examples:\n  deploy/bench learner\n  bench-learner --task deploy/tasks/chair-tablecorner.toml --profile pixels"
)]
struct Args {
    /// Where the JSON goes.
    #[arg(long, default_value = "target/bench/learner.json")]
    out: std::path::PathBuf,
    /// Timed updates per state configuration and round.
    #[arg(long, default_value_t = 30)]
    state_updates: usize,
    /// Rounds per state configuration (the median is reported).
    #[arg(long, default_value_t = 5)]
    rounds: usize,
    /// libtorch intra-op threads (default: every core).
    #[arg(long)]
    threads: Option<i32>,
    /// Timed updates per pixel configuration and round.
    #[arg(long, default_value_t = 3)]
    pixel_updates: usize,
    /// Rounds per pixel configuration (the median is reported).
    #[arg(long, default_value_t = 3)]
    pixel_rounds: usize,
    /// Time the learner this task file describes instead.
    #[arg(long)]
    task: Option<std::path::PathBuf>,
    /// With --task: the observation profile (default: the file's).
    #[arg(long, value_enum)]
    profile: Option<shm_schemas::observation::ObservationProfile>,
    /// With --task: timed updates per round.
    #[arg(long, default_value_t = 20)]
    task_updates: usize,
}

/// The task's learner on random episodes: `--task`.
fn task_learner(args: &Args, file: &std::path::Path) -> anyhow::Result<()> {
    use learner::session::{Session, SessionSpec};
    use rand::{Rng, SeedableRng};
    use shm_schemas::{TransitionFlags, TransitionHeader};
    let tf = taskfile::TaskFile::load(file)?;
    let lc = learner::config::LearnerConfig::from_task(&tf)?;
    let obs = tf.observation().clone().with_profile(args.profile);
    let horizon = tf.task().horizon.max(1);
    let mut session = Session::new(SessionSpec::from_config(&lc, &obs), Device::Cpu)?;
    let layout = obs.frame_layout();
    let geometry = learner::frames::FrameGeometry::new(&layout);
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    let mut random = |n: usize| {
        (0..n)
            .map(|_| rng.random::<f32>() * 2.0 - 1.0)
            .collect::<Vec<_>>()
    };
    let needed = lc.warmup as usize + (args.rounds + 1) * args.task_updates + 1;
    for i in 0..needed {
        let step = (i % horizon as usize) as u32;
        let mut header = TransitionHeader {
            episode: (i / horizon as usize) as u64,
            step,
            layout,
            reward: random(1)[0],
            ..TransitionHeader::default()
        };
        let mut payload = Vec::new();
        if step == 0 {
            header.flags = TransitionFlags::FIRST;
            if !layout.sources().is_empty() {
                header.flags = header.flags | TransitionFlags::INITIAL_FRAMES;
                payload.resize(geometry.step_bytes, 127);
                if geometry.goal_bytes > 0 {
                    header.flags = header.flags | TransitionFlags::GOAL_FRAMES;
                    payload.resize(geometry.step_bytes + geometry.goal_bytes, 64);
                }
            }
        }
        if step + 1 == horizon {
            header.flags = header.flags | TransitionFlags::TRUNCATED;
        }
        payload.extend((0..geometry.step_bytes).map(|k| (k + i) as u8));
        let (o, a) = (obs.vector_dim, obs.action_dim);
        header
            .set_vectors(&random(o), &random(o), &random(a), &random(a))
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        session
            .ingest(&header, &payload)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    let mut update = |n: usize| -> anyhow::Result<f64> {
        let started = Instant::now();
        for _ in 0..n {
            anyhow::ensure!(session.maybe_update()?.is_some(), "no update was owed");
        }
        Ok(n as f64 / started.elapsed().as_secs_f64())
    };
    update(args.task_updates)?;
    let mut rounds = Vec::new();
    for _ in 0..args.rounds.max(1) {
        rounds.push(update(args.task_updates)?);
    }
    let (ups, slowest, fastest) = spread(rounds);
    println!(
        "| task learner | profile | precision | threads | updates/s | rounds |\n|---|---|---|---:|---:|---:|"
    );
    println!(
        "| {} | {:?} | {:?} | {} | {ups:.1} | {slowest:.1}..{fastest:.1} |",
        file.display(),
        obs.profile,
        lc.precision,
        tch::get_num_threads()
    );
    let json = serde_json::json!({
        "benchmark": "learner-task",
        "task": file.display().to_string(),
        "profile": format!("{:?}", obs.profile).to_lowercase(),
        "precision": format!("{:?}", lc.precision).to_lowercase(),
        "threads": tch::get_num_threads(),
        "updates_per_s": ups,
        "slowest": slowest,
        "fastest": fastest,
    });
    if let Some(dir) = args.out.parent() {
        std::fs::create_dir_all(dir)?;
    }
    std::fs::write(&args.out, serde_json::to_string_pretty(&json)?)?;
    Ok(())
}

#[derive(Debug, Clone, serde::Serialize)]
struct Row {
    name: &'static str,
    critics: &'static str,
    precision: &'static str,
    updates_per_s: f64,
    slowest: f64,
    fastest: f64,
    ms_per_update: f64,
}

fn batch(rows: i64, vector_dim: i64, action_dim: i64, image: Option<ImageSpec>) -> Batch {
    let opts = (Kind::Float, Device::Cpu);
    let obs = || ObsBatch {
        vectors: Tensor::randn([rows, vector_dim], opts),
        images: image
            .map(|s| {
                vec![Tensor::randint(
                    256,
                    [rows, s.channels, s.size, s.size],
                    (Kind::Uint8, Device::Cpu),
                )]
            })
            .unwrap_or_default(),
    };
    Batch {
        obs: obs(),
        actions: Tensor::rand([rows, action_dim], opts) * 2.0 - 1.0,
        rewards: Tensor::randn([rows], opts),
        masks: Tensor::ones([rows], opts),
        next_obs: obs(),
    }
}

/// One agent and its batch, ready to time.
struct Timed {
    agent: Rlpd,
    data: Batch,
}

impl Timed {
    fn new(
        spec: &EncoderSpec,
        config: RlpdConfig,
        image: Option<ImageSpec>,
    ) -> anyhow::Result<Self> {
        let rows = config.batch_size * config.utd;
        let mut agent = Rlpd::new(spec, 5, config, Device::Cpu, 0)?;
        let data = batch(rows, spec.vector_dim, 5, image);
        for _ in 0..3 {
            agent.update(&data)?;
        }
        Ok(Self { agent, data })
    }

    /// Updates per second over `updates` updates.
    fn round(&mut self, updates: usize) -> anyhow::Result<f64> {
        let started = Instant::now();
        for _ in 0..updates {
            self.agent.update(&self.data)?;
        }
        Ok(updates as f64 / started.elapsed().as_secs_f64())
    }
}

/// Median, minimum and maximum.
fn spread(mut xs: Vec<f64>) -> (f64, f64, f64) {
    xs.sort_by(f64::total_cmp);
    (xs[xs.len() / 2], xs[0], xs[xs.len() - 1])
}

/// Configurations timed in turns, round after round, so a slow spell of
/// this shared machine hits them alike; each reports its median round (and
/// the slowest and fastest).
fn in_turns(
    runs: Vec<(&'static str, &'static str, &'static str, Timed)>,
    rounds: usize,
    updates: usize,
) -> anyhow::Result<Vec<Row>> {
    anyhow::ensure!(
        rounds > 0 && updates > 0,
        "need at least one round of one update, got {rounds} rounds of {updates}"
    );
    let mut runs: Vec<_> = runs.into_iter().map(|r| (r, Vec::new())).collect();
    for _ in 0..rounds {
        for ((_, _, _, timed), samples) in &mut runs {
            samples.push(timed.round(updates)?);
        }
    }
    Ok(runs
        .into_iter()
        .map(|((name, critics, precision, _), samples)| {
            let (ups, slowest, fastest) = spread(samples);
            eprintln!(
                "{name} {critics} {precision}: {ups:.1} updates/s (rounds {slowest:.1}..{fastest:.1})"
            );
            Row {
                name,
                critics,
                precision,
                updates_per_s: ups,
                slowest,
                fastest,
                ms_per_update: 1e3 / ups,
            }
        })
        .collect())
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    // As the learner binary does.
    learner::tune_allocator();
    tch::set_num_threads(
        args.threads
            .unwrap_or(std::thread::available_parallelism().map_or(1, |n| n.get()) as i32),
    );
    if let Some(file) = &args.task {
        return task_learner(&args, file);
    }
    let state = EncoderSpec {
        vector_dim: 30,
        vector_latent: 64,
        images: vec![],
        conv_channels: 32,
        image_latent: 50,
    };
    let base = RlpdConfig {
        batch_size: 256,
        utd: 4,
        critics: 10,
        min_q: 2,
        ..RlpdConfig::default()
    };
    let mut state_runs = Vec::new();
    for (critics, batched) in [("batched", true), ("loop of 10", false)] {
        for (precision_name, precision) in [("fp32", Precision::Fp32), ("bf16", Precision::Bf16)] {
            let config = RlpdConfig {
                batched_critics: batched,
                precision,
                ..base.clone()
            };
            let timed = Timed::new(&state, config, None)?;
            state_runs.push(("state", critics, precision_name, timed));
        }
    }
    let mut rows = in_turns(state_runs, args.rounds, args.state_updates)?;
    let image = ImageSpec {
        channels: 9,
        size: 64,
    };
    let pixels = EncoderSpec {
        images: vec![image],
        ..state.clone()
    };
    let mut pixel_runs = Vec::new();
    for (precision_name, precision) in [("fp32", Precision::Fp32), ("bf16", Precision::Bf16)] {
        let config = RlpdConfig {
            precision,
            ..base.clone()
        };
        let timed = Timed::new(&pixels, config, Some(image))?;
        pixel_runs.push(("pixel64", "batched", precision_name, timed));
    }
    rows.extend(in_turns(pixel_runs, args.pixel_rounds, args.pixel_updates)?);

    println!();
    println!(
        "obs 30-D (+ one 64x64 RGB source x 3 frames for pixel64), action 5-D, batch 256, 10 critics, #MinQ 2, UTD 4; one update = 4 critic steps + actor + temperature"
    );
    println!(
        "median of rounds (slowest..fastest round): state {} rounds of {} updates, pixel64 {} rounds of {}",
        args.rounds, args.state_updates, args.pixel_rounds, args.pixel_updates
    );
    println!("| config | critics | precision | updates/s | rounds | ms/update |");
    println!("|---|---|---|---:|---:|---:|");
    for r in &rows {
        println!(
            "| {} | {} | {} | {:.1} | {:.1}..{:.1} | {:.1} |",
            r.name, r.critics, r.precision, r.updates_per_s, r.slowest, r.fastest, r.ms_per_update
        );
    }
    // Replay memory for the paper's image set: ego front-left, ego
    // front-right and third person at 128x128 with 3-frame stacks, plus the
    // goal image; episodes of 16 steps.
    let layout = shm_schemas::FrameLayout::new(&[
        shm_schemas::FrameSourceDesc::new(shm_schemas::FrameSource::EgoFrontLeft, 128, 128, 3),
        shm_schemas::FrameSourceDesc::new(shm_schemas::FrameSource::EgoFrontRight, 128, 128, 3),
        shm_schemas::FrameSourceDesc::new(shm_schemas::FrameSource::ThirdPerson, 128, 128, 3),
        shm_schemas::FrameSourceDesc::new(shm_schemas::FrameSource::ThirdPersonGoal, 128, 128, 3),
    ])?;
    let replay = learner::replay::Replay::new(learner::replay::ReplaySpec {
        capacity: 100_000,
        obs_dim: 18,
        action_dim: 5,
        layout,
        frame_stack: 3,
        min_episode_len: 16,
    });
    let replay_bytes = replay.bytes_per_transition();
    let unique_bytes = replay.unique_frame_bytes_per_transition();
    // What storing every stacked observation and next observation would take.
    let naive_bytes = 2.0 * (3.0 * 3.0 + 1.0) * (128.0 * 128.0 * 3.0);
    println!();
    println!("| replay, paper image set at 128 px | bytes/transition |");
    println!("|---|---:|");
    println!("| stored (frames once + ids + vectors) | {replay_bytes:.0} |");
    println!("| unique frame bytes | {unique_bytes:.0} |");
    println!("| naive (stacked obs + next obs) | {naive_bytes:.0} |");
    let get = |name: &str, critics: &str, precision: &str| {
        rows.iter()
            .find(|r| r.name == name && r.critics == critics && r.precision == precision)
            .map_or(f64::NAN, |r| r.updates_per_s)
    };
    let json = serde_json::json!({
        "benchmark": "learner",
        "threads": tch::get_num_threads(),
        "rows": rows,
        "state_updates_per_s": get("state", "batched", "fp32"),
        "state_naive_updates_per_s": get("state", "loop of 10", "fp32"),
        "state_bf16_updates_per_s": get("state", "batched", "bf16"),
        "pixel64_updates_per_s": get("pixel64", "batched", "fp32"),
        "pixel64_bf16_updates_per_s": get("pixel64", "batched", "bf16"),
        "replay_bytes_per_transition": replay_bytes,
        "replay_unique_frame_bytes_per_transition": unique_bytes,
        "replay_naive_bytes_per_transition": naive_bytes,
        "targets": { "state_updates_per_s_min": 17.5, "replay_bytes_over_unique_max": 1.05 },
    });
    if let Some(dir) = args.out.parent() {
        std::fs::create_dir_all(dir)?;
    }
    std::fs::write(&args.out, serde_json::to_string_pretty(&json)?)?;
    eprintln!("wrote {}", args.out.display());
    Ok(())
}
