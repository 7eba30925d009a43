//! `experiments table2 [--tasks T,...] [--samples N] [--seeds S]
//! [--first-seed F] [--eval-episodes K] [--max-minutes M] [--out DIR]`:
//! the paper's Table 2 and Figure 4 in the simulated playpen. For each
//! task and seed (F, F+1, ..., S of them) it trains
//! ours, only RL and offline RL for N samples (`launch --samples`), then
//! evaluates every final policy, and the prior alone, for K deterministic
//! episodes started near the opposite goal (`launch --eval-episodes`).
//! Writes DIR/table2.md, DIR/table2.json and DIR/figure4-<task>.png (success
//! rate against samples during training; for offline RL that is the
//! prior collecting its data); each run's folder (logs, metrics,
//! checkpoint, policy) stays under DIR/runs/.
//!
//! - this file: the arguments, the loop over tasks, seeds and methods, one
//!   method's training and evaluation through `launch` (found next to this
//!   binary), the samples reached and the evaluation summary read back,
//!   Figure 4.
//! - [`table`]: Table 2 as `table2.json` and `table2.md`.
//! - [`repeat`]: whether an `--eval-only` evaluation repeats the earlier
//!   one.
//!
//! It starts `launch` and never links the learner (nor libtorch): the run
//! folder's file names, the `metrics.csv` reader and the plots come from
//! the `runfiles` crate.
//!
//! SIGINT or SIGTERM stops it cleanly: the run under way is passed the
//! stop (`launch` stops everything it started), the cells finished before
//! it stay in the table, the stopped one is left out (its folders were
//! cleared when it began, so an earlier row of it goes too), and it exits
//! 130.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Parser;
use repeat::{Repeat, same_evaluation};
use runfiles::manifest::{Manifest, sha256_file};
use runfiles::plot::{Curve, draw_success_curves};
use table::{Provenance, Row, mode_title, task_title};

mod progress;
mod repeat;
mod table;

const TASKS: [&str; 4] = [
    "chair-tablecorner",
    "chair-tablemiddle",
    "dustpan-standup",
    "sweep",
];
const MODES: [&str; 4] = ["ours", "only-rl", "only-prior", "offline-rl"];

#[derive(Debug, Parser)]
#[command(
    name = "experiments",
    version,
    after_help = "Example (the paper's Table 2 on two tasks, three seeds):\n  experiments table2 --tasks sweep,chair-tablecorner --seeds 3 --samples 3000"
)]
struct Args {
    /// Which experiment (only `table2`).
    experiment: String,
    /// Tasks, comma separated (default: all four).
    #[arg(long, value_delimiter = ',')]
    tasks: Option<Vec<String>>,
    /// Methods, comma separated (default: ours, only-rl, only-prior, offline-rl).
    #[arg(long, value_delimiter = ',')]
    modes: Option<Vec<String>>,
    /// Training samples (transitions) per run.
    #[arg(long, default_value_t = 3000)]
    samples: u64,
    /// Seeds per task and method (F, F+1, ...; F is --first-seed).
    #[arg(long, default_value_t = 1)]
    seeds: u64,
    /// The first seed. The table keeps the rows of earlier invocations
    /// with the same budget, so a long table can be made a seed at a
    /// time: `--seeds 1 --first-seed 2` adds seed 2 to seeds 0 and 1.
    #[arg(long, default_value_t = 0)]
    first_seed: u64,
    /// Evaluation episodes per final policy.
    #[arg(long, default_value_t = 10)]
    eval_episodes: u64,
    /// Wall-clock cap per training run, minutes (a run that hits it is
    /// reported with the samples it had).
    #[arg(long, default_value_t = 20.0)]
    max_minutes: f64,
    /// Where the table, the figures and the run folders go.
    #[arg(long, default_value = "results")]
    out: PathBuf,
    /// Evaluate the policies an earlier invocation trained (its run folders
    /// under OUT/runs) again, without training.
    #[arg(long)]
    eval_only: bool,
    /// Run nothing: write OUT/table2.md, table2.json and the figures again
    /// from the earlier table and its run folders (the rows with this
    /// --samples and --eval-episodes), for a change in what they report.
    #[arg(long, conflicts_with = "eval_only")]
    report_only: bool,
    /// The observation profile of every run (launch's `--profile`):
    /// `state` (the default) or `proprio`, the ablation whose policies are
    /// not given the object's estimated state. One table holds one
    /// profile; `--eval-only` and `--report-only` keep the earlier table's.
    #[arg(long, value_parser = PROFILES)]
    profile: Option<String>,
}

/// The observation profiles a table can be made in on the CPU (the pixel
/// profile's learner is too slow there).
const PROFILES: [&str; 2] = ["state", "proprio"];

impl Args {
    /// The profile of this table's runs.
    fn profile(&self) -> &str {
        self.profile.as_deref().unwrap_or(PROFILES[0])
    }
}

fn main() -> std::process::ExitCode {
    shm_schemas::signal::install();
    match run(Args::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) if e.is::<Stopped>() => {
            eprintln!("experiments: {e:#}");
            std::process::ExitCode::from(130)
        }
        Err(e) => {
            eprintln!("experiments: error: {e:#}");
            std::process::ExitCode::from(2)
        }
    }
}

/// SIGINT or SIGTERM arrived: what was under way has been stopped.
#[derive(Debug)]
struct Stopped;

impl std::fmt::Display for Stopped {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("stopped by SIGINT or SIGTERM")
    }
}

impl std::error::Error for Stopped {}

fn run(mut args: Args) -> anyhow::Result<()> {
    if args.experiment != "table2" {
        anyhow::bail!("experiment {:?}: the only one is table2", args.experiment);
    }
    let tasks = args
        .tasks
        .clone()
        .unwrap_or_else(|| TASKS.iter().map(|t| (*t).to_owned()).collect());
    for t in &tasks {
        if !TASKS.contains(&t.as_str()) {
            anyhow::bail!("--tasks {t:?}: expected some of {}", TASKS.join(", "));
        }
    }
    let modes = args
        .modes
        .clone()
        .unwrap_or_else(|| MODES.iter().map(|m| (*m).to_owned()).collect());
    for m in &modes {
        if !MODES.contains(&m.as_str()) {
            anyhow::bail!("--modes {m:?}: expected some of {}", MODES.join(", "));
        }
    }
    if args.samples == 0 || args.seeds == 0 || args.eval_episodes == 0 {
        anyhow::bail!("--samples, --seeds and --eval-episodes must be positive");
    }
    if args.first_seed.checked_add(args.seeds).is_none() {
        anyhow::bail!(
            "--first-seed {} with --seeds {}: the last seed is beyond {}",
            args.first_seed,
            args.seeds,
            u64::MAX
        );
    }
    if !(args.max_minutes > 0.0 && args.max_minutes.is_finite()) {
        anyhow::bail!("--max-minutes {}: must be positive", args.max_minutes);
    }
    let launch = std::env::current_exe()?
        .parent()
        .context("locating launch next to experiments")?
        .join("launch");
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let started = Instant::now();
    let mut differ = Vec::new();
    // Rows of an earlier invocation with the same budget are kept (a rerun
    // of some tasks or methods replaces just those), so the table can grow
    // task by task.
    let earlier_table = std::fs::read_to_string(args.out.join("table2.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok());
    let mut rows: Vec<Row> = earlier_table
        .as_ref()
        .and_then(|v| serde_json::from_value(v.get("rows")?.clone()).ok())
        .unwrap_or_default();
    rows.retain(|r| r.samples_budget == args.samples && r.eval_budget == args.eval_episodes);
    // A table made before profiles were recorded holds state rows. The
    // rows kept fix the profile: a --profile that differs is refused, none
    // takes theirs.
    let earlier_profile = earlier_table.as_ref().map(|v| {
        v.get("profile")
            .and_then(|p| p.as_str())
            .unwrap_or(PROFILES[0])
    });
    match (&args.profile, earlier_profile) {
        (Some(p), Some(e)) if p != e && !rows.is_empty() => anyhow::bail!(
            "--profile {p}: {} holds rows of the {e} profile; one table holds one profile \
             (give another --out)",
            args.out.join("table2.json").display()
        ),
        (None, Some(e)) if !rows.is_empty() => args.profile = Some(e.to_owned()),
        _ => {}
    }
    // Nothing is trained again: the header (and each evaluation's time
    // cap) repeats the earlier invocation's cap, not this one's.
    if (args.report_only || args.eval_only)
        && let Some(m) = earlier_table
            .as_ref()
            .and_then(|v| v.get("max_minutes_per_run")?.as_f64())
    {
        args.max_minutes = m;
    }
    if args.report_only {
        if rows.is_empty() {
            anyhow::bail!(
                "--report-only: {} has no rows with --samples {} and --eval-episodes {}",
                args.out.join("table2.json").display(),
                args.samples,
                args.eval_episodes
            );
        }
        return report(&args, &mut rows);
    }
    let all_tasks: Vec<String> = TASKS
        .iter()
        .map(|t| (*t).to_owned())
        .filter(|t| tasks.contains(t) || rows.iter().any(|r| &r.task == t))
        .collect();
    let all_modes: Vec<String> = MODES
        .iter()
        .map(|m| (*m).to_owned())
        .filter(|m| modes.contains(m) || rows.iter().any(|r| &r.mode == m))
        .collect();
    let seeds = args.first_seed..args.first_seed + args.seeds;
    let mut bar = progress::Bar::new(tasks.len() * args.seeds as usize * modes.len());
    for task in &tasks {
        for seed in seeds.clone() {
            for mode in &modes {
                if shm_schemas::signal::termination_requested() {
                    return Err(anyhow::Error::new(Stopped).context(format!(
                        "{task} {mode} seed {seed} was not begun; the cells finished \
                         before it are in {}",
                        args.out.join("table2.md").display()
                    )));
                }
                let earlier = rows.iter().find(|r| r.is_cell(task, mode, seed)).cloned();
                if args.eval_only && earlier.is_none() {
                    // A table made a seed at a time may lack this cell.
                    eprintln!(
                        "experiments: {task} {mode} seed {seed}: not in the earlier table; \
                         nothing to evaluate again"
                    );
                    bar.cell_done();
                    continue;
                }
                let row = match one(&launch, &args, task, mode, seed, earlier.clone(), &mut bar) {
                    Ok(row) => row,
                    Err(e) if e.is::<Stopped>() => {
                        bar.cell_done();
                        // Its run folders were cleared when it began.
                        let dropped = earlier.is_some();
                        if dropped {
                            rows.retain(|r| !r.is_cell(task, mode, seed));
                            write_results(&args, &all_tasks, &all_modes, &rows)?;
                        }
                        return Err(e.context(format!(
                            "{task} {mode} seed {seed} was stopped and is left out of the \
                             table{}; the cells finished before it are in {}",
                            if dropped {
                                " (its earlier row went with its cleared run folders)"
                            } else {
                                ""
                            },
                            args.out.join("table2.md").display()
                        )));
                    }
                    Err(e) => return Err(e),
                };
                bar.cell_done();
                if args.eval_only {
                    match earlier.as_ref().map(|e| same_evaluation(e, &row)) {
                        Some(Ok(Repeat::Exactly)) => eprintln!(
                            "experiments: {task} {mode} seed {seed}: the evaluation repeats \
                             the earlier one exactly (every step's record)"
                        ),
                        Some(Ok(Repeat::CountOnAnotherMachine(how))) => eprintln!(
                            "experiments: {task} {mode} seed {seed}: the evaluation repeats \
                             the earlier count within rounding: {how}"
                        ),
                        Some(Err(why)) => {
                            eprintln!("experiments: {task} {mode} seed {seed}: {why}");
                            differ.push(format!("{task} {mode} seed {seed}: {why}"));
                        }
                        None => {}
                    }
                }
                eprintln!(
                    "experiments: [{:>5.0} min] {task} {mode} seed {seed}: {} samples, {}",
                    started.elapsed().as_secs_f64() / 60.0,
                    row.samples,
                    match (&row.success_pct, &row.error) {
                        (Some(p), _) => format!(
                            "eval {}/{} = {p:.0}%",
                            row.eval_successes, row.eval_attempts
                        ),
                        (None, Some(e)) => format!("failed: {e}"),
                        (None, None) => "no result".to_owned(),
                    }
                );
                rows.retain(|r| !r.is_cell(task, mode, seed));
                rows.push(row);
                write_results(&args, &all_tasks, &all_modes, &rows)?;
            }
        }
        draw_figure(&args, task, &all_modes)?;
    }
    eprintln!(
        "experiments: done in {:.0} min; {} and its figures",
        started.elapsed().as_secs_f64() / 60.0,
        args.out.join("table2.md").display()
    );
    if !differ.is_empty() {
        anyhow::bail!(
            "--eval-only: {} evaluation(s) did not repeat the earlier ones:\n  {}",
            differ.len(),
            differ.join("\n  ")
        );
    }
    Ok(())
}

/// `--report-only`: the table, its figures and each row's training fifths
/// again from the run folders, for the tasks and methods the rows have.
fn report(args: &Args, rows: &mut [Row]) -> anyhow::Result<()> {
    for r in rows.iter_mut() {
        let train = run_dir(args, &r.task, &r.mode, r.seed).join("train");
        note_training(r, &train);
    }
    let tasks: Vec<String> = TASKS
        .iter()
        .filter(|t| rows.iter().any(|r| r.task == **t))
        .map(|t| (*t).to_owned())
        .collect();
    let modes: Vec<String> = MODES
        .iter()
        .filter(|m| rows.iter().any(|r| r.mode == **m))
        .map(|m| (*m).to_owned())
        .collect();
    write_results(args, &tasks, &modes, rows)?;
    for task in &tasks {
        draw_figure(args, task, &modes)?;
    }
    eprintln!(
        "experiments: {} written again from {} rows",
        args.out.join("table2.md").display(),
        rows.len()
    );
    Ok(())
}

/// Puts into `row` the training success over the first and the last fifth
/// of the training episodes in `train` that took a step, and over all of
/// them (none without its records).
fn note_training(row: &mut Row, train: &Path) {
    use runfiles::record::{first_and_last_fifth, read_records, stepped, successes};
    let records = records_in(train).and_then(|f| read_records(&f).ok());
    row.train_fifths = records.as_ref().map(|r| {
        let [first, last] = first_and_last_fifth(r);
        [successes(&first), successes(&last)]
    });
    row.train_all = records.as_ref().map(|r| successes(&stepped(r)));
}

fn run_dir(args: &Args, task: &str, mode: &str, seed: u64) -> PathBuf {
    args.out
        .join("runs")
        .join(task)
        .join(format!("{mode}-seed{seed}"))
}

/// Trains (unless the method is the prior alone, or `--eval-only` reuses
/// the `earlier` run) and evaluates one method.
fn one(
    launch: &Path,
    args: &Args,
    task: &str,
    mode: &str,
    seed: u64,
    earlier: Option<Row>,
    bar: &mut progress::Bar,
) -> anyhow::Result<Row> {
    let dir = run_dir(args, task, mode, seed);
    let cell = format!("{task} {mode} seed {seed}");
    let trains = mode != "only-prior" && !args.eval_only;
    let eval_base = if trains {
        progress::TRAINING_SHARE
    } else {
        0.0
    };
    let train = dir.join("train");
    let eval = dir.join("eval");
    let mut row = Row {
        task: task.to_owned(),
        mode: mode.to_owned(),
        seed,
        samples_budget: args.samples,
        eval_budget: args.eval_episodes,
        samples: 0,
        train_s: 0.0,
        eval_attempts: 0,
        eval_successes: 0,
        success_pct: None,
        error: None,
        provenance: None,
        eval_records_sha256: None,
        videos: Vec::new(),
        train_fifths: None,
        train_all: None,
    };
    let mut weights = None;
    if mode != "only-prior" && args.eval_only {
        let policy = train.join(runfiles::POLICY_FILE);
        if !policy.is_file() {
            anyhow::bail!(
                "--eval-only: {} has no trained policy {}",
                train.display(),
                policy.display()
            );
        }
        row.samples = last_transitions(&train.join(runfiles::METRICS_FILE));
        row.train_s = earlier.map_or(0.0, |r| r.train_s);
        note_training(&mut row, &train);
        weights = Some(policy);
    } else if mode != "only-prior" {
        // A fresh folder: the learner refuses to overwrite a checkpoint.
        if train.exists() {
            std::fs::remove_dir_all(&train)
                .with_context(|| format!("clearing {}", train.display()))?;
        }
        let t0 = Instant::now();
        let samples = args.samples;
        let mut watch = |dir: &Path| {
            let n = last_transitions(&dir.join(runfiles::METRICS_FILE));
            let share = (n as f64 / samples as f64).min(1.0);
            let what = format!("{cell}: training, {n} of {samples} samples");
            bar.show(progress::TRAINING_SHARE * share, &what);
        };
        let ok = launch_run(
            launch,
            task,
            &train,
            &mut watch,
            &[
                "--mode".to_owned(),
                mode.to_owned(),
                "--samples".to_owned(),
                args.samples.to_string(),
                "--duration".to_owned(),
                (args.max_minutes * 60.0).to_string(),
                "--seed".to_owned(),
                seed.to_string(),
                "--profile".to_owned(),
                args.profile().to_owned(),
            ],
        )?;
        row.train_s = t0.elapsed().as_secs_f64();
        row.samples = last_transitions(&train.join(runfiles::METRICS_FILE));
        note_training(&mut row, &train);
        let policy = train.join(runfiles::POLICY_FILE);
        if !ok || !policy.is_file() {
            row.error = Some(format!(
                "training did not finish cleanly; see {}",
                train.join("launch.log").display()
            ));
            return Ok(row);
        }
        weights = Some(policy);
    }
    if eval.exists() {
        std::fs::remove_dir_all(&eval).with_context(|| format!("clearing {}", eval.display()))?;
    }
    let mut eval_args = vec![
        "--mode".to_owned(),
        mode.to_owned(),
        "--eval-episodes".to_owned(),
        args.eval_episodes.to_string(),
        // Other starts than training's.
        "--seed".to_owned(),
        (1000 + seed).to_string(),
        // A stuck evaluation still ends.
        "--duration".to_owned(),
        (args.max_minutes * 60.0).to_string(),
        "--profile".to_owned(),
        args.profile().to_owned(),
    ];
    if let Some(w) = &weights {
        eval_args.extend(["--weights".to_owned(), w.display().to_string()]);
    }
    let episodes = args.eval_episodes;
    let mut watch = |dir: &Path| {
        let n = records_in(dir).map_or(0, |p| lines_in(&p));
        let share = (n as f64 / episodes as f64).min(1.0);
        let what = format!("{cell}: evaluating, {n} of {episodes} episodes");
        bar.show(eval_base + (1.0 - eval_base) * share, &what);
    };
    let ok = launch_run(launch, task, &eval, &mut watch, &eval_args)?;
    row.provenance = provenance(&train, &eval);
    row.eval_records_sha256 = records_in(&eval).and_then(|p| sha256_file(&p).ok());
    row.videos = videos_of(&args.out, &eval);
    match read_eval(&eval) {
        Some((attempts, _)) if ok && attempts != args.eval_episodes => {
            row.error = Some(format!(
                "evaluation stopped after {attempts} of {} episodes (the --max-minutes cap?); see {}",
                args.eval_episodes,
                eval.join("launch.log").display()
            ));
        }
        Some((attempts, successes)) if ok && attempts > 0 => {
            row.eval_attempts = attempts;
            row.eval_successes = successes;
            row.success_pct = Some(100.0 * successes as f64 / attempts as f64);
        }
        _ => {
            row.error = Some(format!(
                "evaluation did not finish cleanly; see {}",
                eval.join("launch.log").display()
            ));
        }
    }
    Ok(row)
}

/// Where a row came from, from its runs' manifests (`None` without an
/// evaluation manifest).
fn provenance(train: &Path, eval: &Path) -> Option<Provenance> {
    let e = Manifest::read(eval).ok()?;
    let t = Manifest::read(train).ok();
    Some(Provenance {
        train_commit: t
            .as_ref()
            .map(|t| t.source.commit.clone())
            .filter(|c| *c != e.source.commit),
        commit: e.source.commit,
        modified: e.source.modified,
        task_file: e.task_file,
        task_file_sha256: e.task_file_sha256,
        train_seed: t.and_then(|t| t.seed),
        eval_seed: e.seed,
        clock: e.clock,
        weights_sha256: e.weights.map(|(_, sha)| sha),
        machine: format!("{} ({} cores)", e.machine.cpu, e.machine.cores),
    })
}

/// The per-step records file of a run folder (training or evaluation),
/// if it wrote one.
fn records_in(dir: &Path) -> Option<PathBuf> {
    file_in(dir, runfiles::is_episode_records_file)
}

/// The first file in `dir` whose name `wanted` accepts.
fn file_in(dir: &Path, wanted: fn(&str) -> bool) -> Option<PathBuf> {
    std::fs::read_dir(dir).ok()?.find_map(|e| {
        let e = e.ok()?;
        wanted(&e.file_name().to_string_lossy()).then(|| e.path())
    })
}

/// Runs `launch TASK --run-dir DIR EXTRA...` to its end, its output in
/// DIR/launch.log, calling `watch` with DIR every second meanwhile (the
/// progress bar); whether it ended well. On SIGINT or SIGTERM it passes
/// the stop on to `launch`, waits for it (launch stops what it started,
/// each within its grace) and fails with [`Stopped`].
fn launch_run(
    launch: &Path,
    task: &str,
    dir: &Path,
    watch: &mut dyn FnMut(&Path),
    extra: &[String],
) -> anyhow::Result<bool> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let log_path = dir.join("launch.log");
    let log = std::fs::File::create(&log_path)
        .with_context(|| format!("creating {}", log_path.display()))?;
    let mut command = Command::new(launch);
    shm_schemas::signal::hold_until_installed(&mut command);
    let mut child = command
        .arg(task)
        .arg("--run-dir")
        .arg(dir)
        .args(extra)
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()
        .with_context(|| format!("starting {}", launch.display()))?;
    let mut stopping = false;
    let mut watched = Instant::now();
    watch(dir);
    loop {
        if watched.elapsed() >= Duration::from_secs(1) {
            watch(dir);
            watched = Instant::now();
        }
        if let Some(status) = child.try_wait()? {
            watch(dir);
            if stopping {
                return Err(Stopped.into());
            }
            return Ok(status.success());
        }
        if !stopping && shm_schemas::signal::termination_requested() {
            // Ctrl-C reaches launch too (one process group); a signal
            // for this process alone does not.
            shm_schemas::signal::send(&child, libc::SIGINT);
            stopping = true;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// The evaluation videos in `eval`/videos, in order, as paths under `out`.
fn videos_of(out: &Path, eval: &Path) -> Vec<String> {
    let Ok(entries) = std::fs::read_dir(eval.join(runfiles::VIDEOS_DIR)) else {
        return Vec::new();
    };
    let mut videos: Vec<String> = entries
        .filter_map(|e| {
            e.ok()?
                .path()
                .strip_prefix(out)
                .ok()
                .map(|p| p.display().to_string())
        })
        .filter(|p| p.ends_with(".gif"))
        .collect();
    videos.sort();
    videos
}

/// Lines in a file (0 without it).
fn lines_in(path: &Path) -> u64 {
    std::fs::read_to_string(path).map_or(0, |t| t.lines().count() as u64)
}

/// The last `transitions` value of a metrics CSV (0 without one).
fn last_transitions(csv: &Path) -> u64 {
    runfiles::metrics::last_value(csv, "transitions").map_or(0, |v| v as u64)
}

/// (attempts, successes) from the learning robot's eval-<robot>.json.
/// Writes `table2.json`, then `table2.md`, under OUT.
fn write_results(
    args: &Args,
    tasks: &[String],
    modes: &[String],
    rows: &[Row],
) -> anyhow::Result<()> {
    let json = table::table2_json(args, rows);
    std::fs::write(
        args.out.join("table2.json"),
        serde_json::to_string_pretty(&json)?,
    )?;
    std::fs::write(
        args.out.join("table2.md"),
        table::table2_md(args, tasks, modes, rows),
    )?;
    Ok(())
}

fn read_eval(dir: &Path) -> Option<(u64, u64)> {
    let entry = file_in(dir, runfiles::is_eval_summary_file)?;
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(entry).ok()?).ok()?;
    let get = |k: &str| v.get(k).and_then(serde_json::Value::as_u64).unwrap_or(0);
    let attempts = get("episodes") + get("skipped") + get("truncated_no_reward");
    Some((attempts, get("successes")))
}

/// Figure 4 for one task: each trained method's training success rate
/// against samples (seed 0), and the prior alone as a flat line at its
/// evaluated success.
fn draw_figure(args: &Args, task: &str, modes: &[String]) -> anyhow::Result<()> {
    let mut curves = Vec::new();
    let mut x_max: f64 = 1.0;
    for mode in modes.iter().filter(|m| m.as_str() != "only-prior") {
        let csv = run_dir(args, task, mode, 0)
            .join("train")
            .join(runfiles::METRICS_FILE);
        // Offline RL's training episodes are the prior's (it collects the
        // data); its policy is only seen in the evaluation.
        let name = if mode == "offline-rl" {
            "Offline RL data (prior acting)"
        } else {
            mode_title(mode)
        };
        // No metrics (the run failed before its first row): an empty line.
        let curve = Curve::from_metrics(name, &csv).unwrap_or_else(|_| Curve::empty(name));
        x_max = curve.points.iter().map(|p| p.0).fold(x_max, f64::max);
        curves.push(curve);
    }
    if modes.iter().any(|m| m == "only-prior")
        && let Some((attempts, successes)) =
            read_eval(&run_dir(args, task, "only-prior", 0).join("eval"))
        && attempts > 0
    {
        let pct = 100.0 * successes as f64 / attempts as f64;
        curves.push(Curve {
            name: "Only Prior (eval)".to_owned(),
            points: vec![(0.0, pct), (x_max, pct)],
        });
    }
    let png = args.out.join(format!("figure4-{task}.png"));
    draw_success_curves(
        &png,
        &format!("{}: success rate vs samples", task_title(task)),
        &curves,
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_started_evaluation_episode_is_an_attempt() {
        let dir = std::env::temp_dir().join(format!("table2-eval-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        assert_eq!(read_eval(&dir), None);
        std::fs::write(
            dir.join(runfiles::eval_summary_file("spot-1")),
            r#"{"episodes": 7, "successes": 3, "skipped": 2, "truncated_no_reward": 1}"#,
        )
        .expect("write");
        assert_eq!(read_eval(&dir), Some((10, 3)));
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_seed_range_past_the_last_seed_and_a_report_of_nothing_are_refused() {
        let dir = std::env::temp_dir().join(format!("table2-refusals-{}", std::process::id()));
        let out = dir.display().to_string();
        let args = |extra: &[&str]| {
            let mut v = vec!["experiments", "table2", "--out", &out];
            v.extend_from_slice(extra);
            Args::parse_from(v)
        };
        let e = run(args(&[
            "--first-seed",
            &u64::MAX.to_string(),
            "--seeds",
            "2",
        ]))
        .expect_err("past the last seed");
        assert!(
            e.to_string().contains("--first-seed 18446744073709551615"),
            "{e}"
        );
        // No table there yet: nothing to report, and nothing is written.
        let e = run(args(&["--report-only", "--samples", "100"])).expect_err("no rows");
        let msg = e.to_string();
        assert!(
            msg.contains("--report-only") && msg.contains("table2.json"),
            "{msg}"
        );
        assert!(msg.contains("--samples 100"), "{msg}");
        assert!(!dir.join("table2.md").exists());
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn the_samples_reached_come_from_the_last_metrics_row() {
        let dir = std::env::temp_dir().join(format!("table2-csv-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let csv = dir.join(runfiles::METRICS_FILE);
        assert_eq!(last_transitions(&csv), 0);
        std::fs::write(&csv, "elapsed_s,updates,transitions\n1,0,10\n2,5,250\n").expect("csv");
        assert_eq!(last_transitions(&csv), 250);
        std::fs::remove_dir_all(&dir).ok();
    }
}
