//! `bench-practice [--out FILE]`: the whole stack (bridge, reward server,
//! learner, actors, started by `launch`) practising for a fixed number of
//! samples on sweep and on chair-tablecorner, against the learner's own
//! standalone updates per second (`bench-learner --task`) measured in the
//! same invocation, in interleaved rounds (standalone, stack, standalone,
//! stack): samples per second, the practice ratio (samples/s over
//! standalone updates/s), the achieved and configured update-to-data
//! ratio, how busy the learner was, and where a sample's time went by
//! stage. The pixel profile's figures are reported beside the state
//! profile's (one round on sweep, fewer samples).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use clap::Parser;
use serde_json::{Value, json};

#[derive(Debug, Parser)]
#[command(
    name = "bench-practice",
    after_help = "Examples:\n  deploy/bench practice\n  bench-practice --samples 1500 --rounds 2 --out target/bench/practice.json"
)]
struct Args {
    /// Where the JSON goes.
    #[arg(long, default_value = "target/bench/practice.json")]
    out: PathBuf,
    /// Samples per state-profile run.
    #[arg(long, default_value_t = 1500)]
    samples: u64,
    /// Rounds per task (the median is reported).
    #[arg(long, default_value_t = 2)]
    rounds: usize,
    /// Samples of the pixel-profile run (0: none).
    #[arg(long, default_value_t = 150)]
    pixel_samples: u64,
    /// Tasks.
    #[arg(long, value_delimiter = ',', default_value = "sweep,chair-tablecorner")]
    tasks: Vec<String>,
    /// Where the run folders go.
    #[arg(long, default_value = "target/bench/practice-runs")]
    runs: PathBuf,
}

/// One stack run's figures.
#[derive(Debug, Clone, serde::Serialize)]
struct Practice {
    samples: u64,
    wall_s: f64,
    samples_per_s: f64,
    achieved_utd: f64,
    learner_busy_fraction: f64,
    /// Milliseconds per sample by stage (the learning robot's, the
    /// resetting robot's with a `reset_` prefix, the learner's updates).
    stage_ms_per_sample: serde_json::Map<String, Value>,
}

fn bin(name: &str) -> anyhow::Result<PathBuf> {
    let me = std::env::current_exe()?;
    let dir = me
        .parent()
        .ok_or_else(|| anyhow::anyhow!("{} has no folder", me.display()))?;
    let path = dir.join(name);
    anyhow::ensure!(
        path.is_file(),
        "{} is missing: build the workspace in release first",
        path.display()
    );
    Ok(path)
}

fn task_file(task: &str) -> PathBuf {
    PathBuf::from(format!("deploy/tasks/{task}.toml"))
}

/// The learner's standalone updates per second for `task` and `profile`.
fn standalone(task: &str, profile: &str, out: &Path) -> anyhow::Result<f64> {
    let status = Command::new(bin("bench-learner")?)
        .arg("--task")
        .arg(task_file(task))
        .args(["--profile", profile, "--rounds", "3"])
        // The threads launch gives the learner beside the playpen.
        .args(["--threads", &learner_threads().to_string()])
        .args([
            "--task-updates",
            if profile == "state" { "20" } else { "3" },
        ])
        .arg("--out")
        .arg(out)
        .status()?;
    anyhow::ensure!(
        status.success(),
        "bench-learner --task {task} failed: {status}"
    );
    let v: Value = serde_json::from_str(&std::fs::read_to_string(out)?)?;
    v["updates_per_s"]
        .as_f64()
        .ok_or_else(|| anyhow::anyhow!("{}: no updates_per_s", out.display()))
}

/// Runs the stack on `task` until `samples` and reads its figures.
fn stack(task: &str, profile: &str, samples: u64, dir: &Path) -> anyhow::Result<Practice> {
    let _ = std::fs::remove_dir_all(dir);
    let started = Instant::now();
    let status = Command::new(bin("launch")?)
        .arg(task)
        .args(["--samples", &samples.to_string(), "--profile", profile])
        .arg("--run-dir")
        .arg(dir)
        .stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(dir.with_extension("log"))?)
        .status()?;
    let wall_s = started.elapsed().as_secs_f64();
    anyhow::ensure!(status.success(), "launch {task} failed: {status}");
    let m = runfiles::metrics::Metrics::read(&dir.join(runfiles::METRICS_FILE))?;
    let (t, n, busy) = (
        m.series("elapsed_s")?,
        m.series("transitions")?,
        m.series("busy_fraction")?,
    );
    // From the warm-up's end to the last row: practice at the learner's
    // pace (the warm-up runs without it; start-up is not practice).
    let warmup = learner_value(task, "warmup")?.unwrap_or(256) as f64;
    let first = n.iter().position(|x| *x >= warmup).unwrap_or(0);
    let last = n.len().saturating_sub(1);
    anyhow::ensure!(last > first, "{}: too few metrics rows", dir.display());
    let span = t[last] - t[first];
    let got = n[last];
    let samples_per_s = (n[last] - n[first]) / span.max(1e-9);
    let mut busy_s = 0.0;
    for k in first + 1..=last {
        busy_s += busy[k] * (t[k] - t[k - 1]);
    }
    let mut stages = serde_json::Map::new();
    stages.insert(
        "learner_update".into(),
        json!(1e3 * busy_s / (n[last] - n[first]).max(1.0)),
    );
    let file = taskfile::TaskFile::load(&task_file(task))?;
    for robot in file.robots().entries() {
        let path = dir.join(runfiles::actor_summary_file(&robot.name));
        let Ok(text) = std::fs::read_to_string(&path) else {
            continue;
        };
        let summary: Value = serde_json::from_str(&text)?;
        let prefix = if robot.role.name() == "learn" {
            ""
        } else {
            "reset_"
        };
        if let Some(s) = summary["stage_s"].as_object() {
            for (k, v) in s {
                let ms = 1e3 * v.as_f64().unwrap_or(0.0) / got.max(1.0);
                if prefix.is_empty() || ms > 0.0 {
                    stages.insert(format!("{prefix}{k}"), json!(ms));
                }
            }
        }
    }
    Ok(Practice {
        samples: got as u64,
        wall_s,
        samples_per_s,
        achieved_utd: m.last("achieved_utd")?,
        learner_busy_fraction: busy_s / span.max(1e-9),
        stage_ms_per_sample: stages,
    })
}

fn median(mut xs: Vec<f64>) -> (f64, f64, f64) {
    xs.sort_by(f64::total_cmp);
    (xs[xs.len() / 2], xs[0], xs[xs.len() - 1])
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    anyhow::ensure!(args.rounds > 0, "--rounds 0: need at least one round");
    std::fs::create_dir_all(&args.runs)?;
    let mut results = serde_json::Map::new();
    let mut lines = Vec::new();
    let mut plan: Vec<(String, &str, u64, usize)> = args
        .tasks
        .iter()
        .map(|t| (t.clone(), "state", args.samples, args.rounds))
        .collect();
    if args.pixel_samples > 0
        && let Some(t) = args.tasks.first()
    {
        plan.push((t.clone(), "pixels", args.pixel_samples, 1));
    }
    for (task, profile, samples, rounds) in plan {
        let configured_utd = learner_utd(&task)?;
        let mut standalone_ups = Vec::new();
        let mut runs = Vec::new();
        for round in 0..rounds {
            let json_out = args.runs.join(format!("learner-{task}-{profile}.json"));
            standalone_ups.push(standalone(&task, profile, &json_out)?);
            let dir = args.runs.join(format!("{task}-{profile}-{round}"));
            let p = stack(&task, profile, samples, &dir)?;
            eprintln!(
                "bench-practice: {task} {profile} round {round}: {:.2} samples/s, standalone {:.2} updates/s, UTD {:.3}",
                p.samples_per_s,
                standalone_ups.last().copied().unwrap_or(f64::NAN),
                p.achieved_utd
            );
            runs.push(p);
        }
        let (ups, ups_lo, ups_hi) = median(standalone_ups.clone());
        let (sps, sps_lo, sps_hi) = median(runs.iter().map(|r| r.samples_per_s).collect());
        let ratios: Vec<f64> = runs
            .iter()
            .zip(&standalone_ups)
            .map(|(r, u)| r.samples_per_s / u)
            .collect();
        let (ratio, ratio_lo, ratio_hi) = median(ratios);
        let (utd, _, _) = median(runs.iter().map(|r| r.achieved_utd).collect());
        let (busy, _, _) = median(runs.iter().map(|r| r.learner_busy_fraction).collect());
        let mut stages = serde_json::Map::new();
        if let Some(first) = runs.first() {
            for k in first.stage_ms_per_sample.keys() {
                let v: Vec<f64> = runs
                    .iter()
                    .filter_map(|r| r.stage_ms_per_sample.get(k).and_then(Value::as_f64))
                    .collect();
                stages.insert(k.clone(), json!(median(v).0));
            }
        }
        let wall_per_10k = runs
            .iter()
            .map(|r| r.wall_s / r.samples.max(1) as f64)
            .sum::<f64>()
            / runs.len() as f64
            * 10_000.0;
        lines.push(format!(
            "| {task} | {profile} | {samples} | {sps:.2} ({sps_lo:.2}..{sps_hi:.2}) | {ups:.2} ({ups_lo:.2}..{ups_hi:.2}) | {ratio:.2} ({ratio_lo:.2}..{ratio_hi:.2}) | {utd:.3} / {configured_utd} | {busy:.2} | {:.0} |",
            wall_per_10k / 60.0
        ));
        results.insert(
            format!("{task}/{profile}"),
            json!({
                "samples_per_s": sps,
                "learner_updates_per_s_standalone": ups,
                "practice_ratio": ratio,
                "achieved_utd": utd,
                "configured_utd": configured_utd,
                "learner_busy_fraction": busy,
                "stage_ms_per_sample": stages,
                "wall_minutes_per_10k_samples": wall_per_10k / 60.0,
                "rounds": runs,
                "standalone_rounds": standalone_ups,
            }),
        );
        if profile == "state" {
            println!("{task} ({profile}), ms per sample by stage (median of rounds):");
            for (k, v) in &stages {
                println!("  {k:>20}: {:.2}", v.as_f64().unwrap_or(f64::NAN));
            }
        }
    }
    println!(
        "| task | profile | samples | samples/s (rounds) | standalone updates/s (rounds) | practice ratio (rounds) | achieved / configured UTD | learner busy | wall min per 10k samples |"
    );
    println!("|---|---|---:|---:|---:|---:|---:|---:|---:|");
    for l in &lines {
        println!("{l}");
    }
    // The headline keys: the first task's state profile.
    let mut out = serde_json::Map::new();
    out.insert("benchmark".into(), json!("practice"));
    if let Some(Value::Object(first)) = args
        .tasks
        .first()
        .and_then(|t| results.get(&format!("{t}/state")))
    {
        for k in [
            "samples_per_s",
            "learner_updates_per_s_standalone",
            "practice_ratio",
            "achieved_utd",
            "configured_utd",
            "learner_busy_fraction",
            "stage_ms_per_sample",
        ] {
            if let Some(v) = first.get(k) {
                out.insert(k.into(), v.clone());
            }
        }
    }
    out.insert(
        "targets".into(),
        json!({"practice_ratio_min": 0.8, "utd_within": 0.01}),
    );
    out.insert("tasks".into(), Value::Object(results));
    if let Some(dir) = args.out.parent() {
        std::fs::create_dir_all(dir)?;
    }
    std::fs::write(
        &args.out,
        serde_json::to_string_pretty(&Value::Object(out))?,
    )?;
    println!("wrote {}", args.out.display());
    Ok(())
}

/// As launch: every core but one, which is the playpen's.
fn learner_threads() -> usize {
    std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .saturating_sub(1)
        .max(1)
}

fn learner_utd(task: &str) -> anyhow::Result<i64> {
    Ok(learner_value(task, "utd")?.unwrap_or(4))
}

/// An integer key of the task's `[learner]`, if the file sets it.
fn learner_value(task: &str, key: &str) -> anyhow::Result<Option<i64>> {
    let file = taskfile::TaskFile::load(&task_file(task))?;
    let section: toml::Table = file.component("learner", |_, _| Ok(()))?;
    Ok(section.get(key).and_then(toml::Value::as_integer))
}
