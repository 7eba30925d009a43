//! `faults [--task T] [--rounds N] [--seed S] [--out FILE]`: runs the whole
//! stack with `launch` and injects faults into it at random points: each
//! process (robot bridge, reward server, learner, each actor) killed with
//! SIGKILL, then frozen with SIGSTOP for a few seconds and let go with
//! SIGCONT, `rounds` times over. After each fault it waits for practice to
//! go on (the learner's transitions growing again) and times it. Prints a
//! table and writes it as JSON: fault, recovery time, the learner's
//! transitions before and after, lost, restarts, and launch's exit code.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use autopractice_tests::{pid_of, pid_where, repo_root, signal, spawn_launch, wait_with_timeout};
use clap::Parser;

#[derive(Parser, Debug)]
#[command(
    name = "faults",
    about = "Fault injection into a running stack",
    after_help = "Examples:\n  deploy/faults\n  faults --task sweep --rounds 2 --seed 1"
)]
struct Args {
    /// Task (deploy/tasks/TASK.toml).
    #[arg(long, default_value = "sweep")]
    task: String,
    /// Times each fault is injected into each process.
    #[arg(long, default_value_t = 1)]
    rounds: u32,
    /// Seed of the random fault times.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Where the JSON table goes.
    #[arg(long, default_value = "target/faults/faults.json")]
    out: PathBuf,
    /// Seconds a fault may take to heal before it counts as not recovered.
    #[arg(long, default_value_t = 90)]
    recover_s: u64,
}

/// One injected fault and what followed.
#[derive(Debug, serde::Serialize)]
struct Outcome {
    fault: String,
    process: String,
    recovered: bool,
    recovery_s: f64,
    transitions_before: u64,
    transitions_after: u64,
    lost_after: u64,
    /// Restarts launch made from the fault until practice went on (of any
    /// process: a killed bridge takes its actors' connections with it).
    restarts: usize,
}

/// New transitions that show practice goes on after a fault (a sweep
/// episode is 16 steps).
const HEALED_AFTER_TRANSITIONS: u64 = 20;

/// Restarts launch has logged so far.
fn restarts_so_far(dir: &Path) -> usize {
    std::fs::read_to_string(dir.join("launch.log"))
        .unwrap_or_default()
        .matches("); restarting in ")
        .count()
}

fn metric(dir: &Path, column: &str) -> u64 {
    runfiles::metrics::last_value(&dir.join(runfiles::METRICS_FILE), column).unwrap_or(0.0) as u64
}

/// Waits until the learner's transitions pass `above`; the seconds it took.
fn practice_again(dir: &Path, above: u64, timeout: Duration) -> Option<f64> {
    let started = Instant::now();
    while started.elapsed() < timeout {
        if metric(dir, "transitions") > above {
            return Some(started.elapsed().as_secs_f64());
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    None
}

/// A small deterministic stream of random delays.
struct Delays(u64);

impl Delays {
    fn next_ms(&mut self, lo: u64, hi: u64) -> u64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        lo + (self.0 >> 33) % (hi - lo).max(1)
    }
}

fn run(args: &Args) -> anyhow::Result<bool> {
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)?
        .as_secs();
    let dir = repo_root().join("runs").join(format!("faults-{stamp}"));
    std::fs::create_dir_all(&dir)?;
    // The task under a name of this run's own, so that the processes found
    // are this run's.
    let task = dir.join(format!("{}.toml", args.task));
    std::fs::copy(
        repo_root().join(format!("deploy/tasks/{}.toml", args.task)),
        &task,
    )?;
    let file = taskfile::TaskFile::load(&task)?;
    let mut processes = vec![
        "robot-bridge".to_owned(),
        "reward-server".to_owned(),
        "learner".to_owned(),
    ];
    processes.extend(
        file.robots()
            .entries()
            .iter()
            .map(|r| format!("actor-{}", r.name)),
    );
    eprintln!("faults: run folder {}", dir.display());
    let mut launch = spawn_launch(&task, &dir, &[]);
    // Launch is stopped and waited for whatever the faults did.
    let injected = inject(args, &dir, &task, &processes);
    signal(&launch, libc::SIGINT);
    let status = wait_with_timeout(&mut launch, Duration::from_secs(90));
    let code = status.and_then(|s| s.code());
    let outcomes = injected?;
    let sent: u64 = file
        .robots()
        .entries()
        .iter()
        .filter_map(|r| {
            let path = dir.join(runfiles::actor_summary_file(&r.name));
            let v: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()?;
            v["sent"].as_u64()
        })
        .sum();
    let (received, lost) = (metric(&dir, "transitions"), metric(&dir, "lost"));
    println!(
        "| fault | process | recovered | recovery s | transitions before | after | lost after | restarts |"
    );
    println!("|---|---|---|---:|---:|---:|---:|---:|");
    for o in &outcomes {
        println!(
            "| {} | {} | {} | {:.1} | {} | {} | {} | {} |",
            o.fault,
            o.process,
            if o.recovered { "yes" } else { "no" },
            o.recovery_s,
            o.transitions_before,
            o.transitions_after,
            o.lost_after,
            o.restarts
        );
    }
    println!();
    println!(
        "launch exit code {code:?}; the learner holds {received} transitions, lost {lost}; the \
         actors' last summaries say {sent} sent (an actor killed mid-run starts its count over)"
    );
    if code != Some(0) {
        let log = std::fs::read_to_string(dir.join("launch.log")).unwrap_or_default();
        for line in log.lines().filter(|l| l.contains("exited early")) {
            println!("{}", line.trim());
        }
    }
    if let Some(parent) = args.out.parent() {
        std::fs::create_dir_all(parent)?;
    }
    let table = serde_json::json!({
        "task": args.task,
        "run_dir": dir,
        "faults": outcomes,
        "launch_exit_code": code,
        "transitions": received,
        "lost": lost,
    });
    std::fs::write(&args.out, serde_json::to_string_pretty(&table)?)?;
    eprintln!("faults: wrote {}", args.out.display());
    Ok(code == Some(0) && lost == 0 && outcomes.iter().all(|o| o.recovered))
}

/// Injects every fault into every process `args.rounds` times, once the
/// run has started practising.
fn inject(
    args: &Args,
    dir: &Path,
    task: &Path,
    processes: &[String],
) -> anyhow::Result<Vec<Outcome>> {
    if practice_again(dir, 20, Duration::from_secs(120)).is_none() {
        anyhow::bail!("the run made no practice in 120 s; see {}", dir.display());
    }
    let mut delays = Delays(args.seed ^ 0x9e37_79b9_7f4a_7c15);
    let mut outcomes = Vec::new();
    for _ in 0..args.rounds {
        for process in processes {
            for fault in ["SIGKILL", "SIGSTOP 3 s"] {
                // A random point of the process's work; past launch's
                // healthy period, so restarts do not add up to a give-up.
                std::thread::sleep(Duration::from_millis(delays.next_ms(10_500, 14_000)));
                let (binary, marker) = match process.strip_prefix("actor-") {
                    Some(robot) => ("actor", robot.to_owned()),
                    None => (process.as_str(), task.display().to_string()),
                };
                let Some(pid) = pid_of_with(binary, task, &marker) else {
                    anyhow::bail!("{process} is not running; see {}", dir.display());
                };
                let before = metric(dir, "transitions");
                let restarts_before = restarts_so_far(dir);
                let injected = Instant::now();
                if fault == "SIGKILL" {
                    // SAFETY: kill(2) on a process this run's launch started.
                    unsafe { libc::kill(pid, libc::SIGKILL) };
                } else {
                    // SAFETY: as above.
                    unsafe { libc::kill(pid, libc::SIGSTOP) };
                    std::thread::sleep(Duration::from_secs(3));
                    // SAFETY: as above.
                    unsafe { libc::kill(pid, libc::SIGCONT) };
                }
                // Healed once more than an episode's worth of new
                // transitions arrived: what was in flight at the fault does
                // not count as recovery.
                let healed = practice_again(
                    dir,
                    before + HEALED_AFTER_TRANSITIONS,
                    Duration::from_secs(args.recover_s),
                )
                .is_some();
                let o = Outcome {
                    fault: fault.to_owned(),
                    process: process.clone(),
                    recovered: healed,
                    recovery_s: injected.elapsed().as_secs_f64(),
                    transitions_before: before,
                    transitions_after: metric(dir, "transitions"),
                    lost_after: metric(dir, "lost"),
                    restarts: restarts_so_far(dir) - restarts_before,
                };
                eprintln!(
                    "faults: {} {}: {} in {:.1} s",
                    o.fault,
                    o.process,
                    if o.recovered {
                        "recovered"
                    } else {
                        "NOT recovered"
                    },
                    o.recovery_s
                );
                outcomes.push(o);
            }
        }
    }
    Ok(outcomes)
}

/// The pid of this run's `binary` (its command line names the task file,
/// and for an actor the robot).
fn pid_of_with(binary: &str, task: &Path, marker: &str) -> Option<i32> {
    if binary != "actor" {
        return pid_of(binary, task);
    }
    let task = task.to_string_lossy();
    pid_where(|parts| {
        parts.first().is_some_and(|e| e.ends_with("/actor"))
            && parts.iter().any(|p| *p == task)
            && parts
                .windows(2)
                .any(|w| w[0] == "--robot" && w[1] == marker)
    })
}

fn main() -> ExitCode {
    let args = Args::parse();
    match run(&args) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => {
            eprintln!("faults: a fault did not heal, data was lost, or launch failed");
            ExitCode::FAILURE
        }
        Err(e) => {
            eprintln!("faults: {e:#}");
            ExitCode::FAILURE
        }
    }
}
