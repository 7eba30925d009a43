//! `launch TASK [--duration S] [--run-dir DIR] [--mode M] [--gpu N]`:
//! starts the simulated playpen (`robot-bridge sim`), the reward server,
//! the learner and one actor per robot of the task, each on its own port
//! and run id (so two launches share a host), waits for each to be ready,
//! restarts a crashed process with back-off (at most `MAX_RESTARTS`
//! times), shows a progress line, and stops them all cleanly on Ctrl-C /
//! SIGTERM or when the duration is up. `--synthetic` runs synthetic actors
//! (no playpen, no reward server) instead.

use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::Context;
use clap::Parser;
use shm_schemas::robots::Robots;

/// Runs one task end to end on this host.
#[derive(Debug, Parser)]
#[command(name = "launch", version)]
struct Args {
    /// Task name (deploy/tasks/<TASK>.toml) or a path to a task file.
    task: String,
    /// Stop after this many seconds (default: run until Ctrl-C).
    #[arg(long)]
    duration: Option<f64>,
    /// Run folder (default: runs/<timestamp>-<task>).
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Train on CUDA device N instead of the CPU.
    #[arg(long)]
    gpu: Option<usize>,
    /// Observation profile: state (vectors; the default on the CPU) or
    /// pixels (the paper's image set plus vectors; the default with --gpu).
    #[arg(long)]
    profile: Option<String>,
    /// Folder holding the learner and actor binaries (default: this binary's folder).
    #[arg(long)]
    bin_dir: Option<PathBuf>,
    /// Which controllers act: ours, only-rl, only-prior, offline-rl
    /// (offline RL: the prior acts, the learner trains on that data alone).
    #[arg(long, default_value = "ours")]
    mode: String,
    /// Stop once the learner has received this many transitions.
    #[arg(long)]
    samples: Option<u64>,
    /// Seed of the playpen, the learner and the actors (default: the task file's).
    #[arg(long)]
    seed: Option<u64>,
    /// Evaluate instead of training: the learning robot runs this many
    /// deterministic episodes from the opposite start (no learner, no
    /// resetting robot) and its success rate goes to DIR/eval-<robot>.json.
    #[arg(long)]
    eval_episodes: Option<u64>,
    /// Eval: the policy file to act with (a run's policy.safetensors).
    #[arg(long, requires = "eval_episodes")]
    weights: Option<PathBuf>,
    /// Synthetic actors: no playpen and no reward server.
    #[arg(long)]
    synthetic: bool,
}

/// The actor's `--mode` names (the paper's comparison).
const MODES: [&str; 4] = ["ours", "only-rl", "only-prior", "offline-rl"];

/// Restarts of one crashed process before the run gives up.
const MAX_RESTARTS: u32 = 3;

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::SeqCst);
}

fn install_signal_handlers() {
    let handler = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, handler);
        libc::signal(libc::SIGTERM, handler);
    }
}

/// One supervised child process.
#[derive(Debug)]
struct Proc {
    name: String,
    binary: String,
    args: Vec<String>,
    child: Child,
    log: PathBuf,
    restarts: u32,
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
    install_signal_handlers();
    match run(Args::parse()) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            eprintln!("launch: error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn task_file(task: &str) -> PathBuf {
    let as_path = Path::new(task);
    if as_path.extension().is_some_and(|e| e == "toml") {
        as_path.to_owned()
    } else {
        Path::new("deploy/tasks").join(format!("{task}.toml"))
    }
}

fn run(args: Args) -> anyhow::Result<bool> {
    let config = task_file(&args.task);
    if !config.is_file() {
        anyhow::bail!(
            "task {:?}: no task file {} (tasks live in deploy/tasks/)",
            args.task,
            config.display()
        );
    }
    if let Some(d) = args.duration
        && !(d > 0.0 && d.is_finite())
    {
        anyhow::bail!("--duration {d}: must be a positive number of seconds");
    }
    let robots = Robots::load(&config)?;
    let task_name = config
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "task".to_owned());
    let stamp = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let run_id = format!("{stamp}-{task_name}-{}", std::process::id());
    let run_dir = args
        .run_dir
        .unwrap_or_else(|| PathBuf::from("runs").join(format!("{stamp}-{task_name}")));
    std::fs::create_dir_all(&run_dir)
        .with_context(|| format!("creating run dir {}", run_dir.display()))?;
    let bin_dir = match args.bin_dir {
        Some(dir) => dir,
        None => std::env::current_exe()?
            .parent()
            .map(Path::to_owned)
            .context("locating the binaries next to launch")?,
    };

    let profile = args.profile.clone().unwrap_or_else(|| {
        if args.gpu.is_some() {
            "pixels"
        } else {
            "state"
        }
        .to_owned()
    });
    if !["state", "pixels"].contains(&profile.as_str()) {
        anyhow::bail!("--profile {profile:?}: expected state or pixels");
    }
    if !MODES.contains(&args.mode.as_str()) {
        anyhow::bail!(
            "--mode {:?}: expected one of {}",
            args.mode,
            MODES.join(", ")
        );
    }
    let eval = args.eval_episodes.is_some();
    if args.eval_episodes == Some(0) {
        anyhow::bail!("--eval-episodes 0: must be positive");
    }
    if eval && args.synthetic {
        anyhow::bail!("--eval-episodes needs the playpen, not --synthetic");
    }
    if let Some(w) = &args.weights
        && !w.is_file()
    {
        anyhow::bail!("--weights {}: no such file", w.display());
    }
    if args.weights.is_some() && args.mode == "only-prior" {
        anyhow::bail!("--weights with --mode only-prior: the prior alone acts, without a policy");
    }
    if eval && args.mode != "only-prior" && args.weights.is_none() {
        anyhow::bail!(
            "--mode {} evaluates a policy: say which with --weights FILE (a run's policy.safetensors)",
            args.mode
        );
    }
    if args.synthetic {
        eprintln!(
            "launch: {task_name}: --synthetic: {} actor(s) stream synthetic episodes (random \
             vectors and rewards, no robot) through the real transport into the learner",
            robots.entries().len()
        );
    }
    eprintln!(
        "launch: run {run_id}, folder {}, {profile} observations",
        run_dir.display()
    );

    let mut procs = Vec::new();
    let config_arg = config.display().to_string();
    let mut endpoints = Vec::new();
    if !args.synthetic {
        for (binary, name) in [
            ("robot-bridge", "robot-bridge"),
            ("reward-server", "reward-server"),
        ] {
            let mut a = Vec::new();
            if binary == "robot-bridge" {
                a.push("sim".to_owned());
            }
            a.extend([
                "--config".to_owned(),
                config_arg.clone(),
                "--listen".to_owned(),
                "127.0.0.1:0".to_owned(),
            ]);
            if let (Some(seed), "robot-bridge") = (args.seed, binary) {
                a.extend(["--seed".to_owned(), seed.to_string()]);
            }
            procs.push(spawn(&bin_dir, binary, name, &a, &run_dir)?);
            let Some(addr) = wait_for_address(
                procs.last().context("just pushed")?,
                Duration::from_secs(30),
            )?
            else {
                stop_all(&mut procs);
                anyhow::bail!(
                    "{name} did not start listening; see {}",
                    run_dir.join(format!("{name}.log")).display()
                );
            };
            eprintln!("launch: {name} listening on {addr}");
            endpoints.push(addr);
        }
    }
    let device_args = match args.gpu {
        Some(n) => vec!["--gpu".to_owned(), n.to_string()],
        None => vec!["--cpu".to_owned()],
    };
    let mut learner_args = vec![
        "--config".to_owned(),
        config_arg.clone(),
        "--run-dir".to_owned(),
        run_dir.display().to_string(),
        "--run-id".to_owned(),
        run_id.clone(),
    ];
    learner_args.extend(device_args);
    learner_args.extend(["--profile".to_owned(), profile.clone()]);
    if let Some(seed) = args.seed {
        learner_args.extend(["--seed".to_owned(), seed.to_string()]);
    }
    if !eval {
        procs.push(spawn(
            &bin_dir,
            "learner",
            "learner",
            &learner_args,
            &run_dir,
        )?);
        let learner = procs.len() - 1;
        if !wait_for_line(&procs[learner], "ready", Duration::from_secs(60))? {
            stop_all(&mut procs);
            anyhow::bail!(
                "the learner did not get ready; see {}",
                procs[learner].log.display()
            );
        }
    }
    let mut eval_actor = None;
    for entry in robots.entries() {
        if eval && entry.role.name() != "learn" {
            continue;
        }
        let name = format!("actor-{}", entry.name);
        let mut actor_args = vec![
            "--config".to_owned(),
            config_arg.clone(),
            "--robot".to_owned(),
            entry.name.clone(),
            "--role".to_owned(),
            entry.role.name().to_owned(),
            "--run-id".to_owned(),
            run_id.clone(),
            "--run-dir".to_owned(),
            run_dir.display().to_string(),
        ];
        if args.synthetic {
            actor_args.push("--synthetic".to_owned());
        } else {
            actor_args.extend([
                "--bridge".to_owned(),
                endpoints[0].clone(),
                "--reward".to_owned(),
                endpoints[1].clone(),
                "--mode".to_owned(),
                args.mode.clone(),
            ]);
        }
        if let Some(seed) = args.seed {
            actor_args.extend(["--seed".to_owned(), seed.to_string()]);
        }
        actor_args.extend(["--profile".to_owned(), profile.clone()]);
        if let Some(k) = args.eval_episodes {
            actor_args.extend(["--eval".to_owned(), "--episodes".to_owned(), k.to_string()]);
            if let Some(w) = &args.weights {
                actor_args.extend(["--weights".to_owned(), w.display().to_string()]);
            }
            eval_actor = Some(procs.len());
        }
        procs.push(spawn(&bin_dir, "actor", &name, &actor_args, &run_dir)?);
    }

    let started = Instant::now();
    let deadline = args.duration.map(Duration::from_secs_f64);
    let mut failed = None;
    while !STOP.load(Ordering::SeqCst) && deadline.is_none_or(|d| started.elapsed() < d) {
        std::thread::sleep(Duration::from_millis(500));
        if let Some(i) = eval_actor
            && let Some(status) = procs[i].child.try_wait()?
        {
            // The evaluation is over (or failed: its log says why).
            if !status.success() {
                failed = Some(format!(
                    "{} exited with {status}; see {}",
                    procs[i].name,
                    procs[i].log.display()
                ));
            }
            break;
        }
        if let Some(n) = args.samples
            && transitions_so_far(&run_dir) >= n
        {
            eprintln!("\nlaunch: {n} samples reached");
            break;
        }
        for p in &mut procs {
            if let Some(status) = p.child.try_wait()? {
                if p.restarts >= MAX_RESTARTS || STOP.load(Ordering::SeqCst) {
                    failed = Some(format!(
                        "{} exited early ({status}) after {} restart(s); see {}",
                        p.name,
                        p.restarts,
                        p.log.display()
                    ));
                    break;
                }
                let backoff = Duration::from_secs(1 << p.restarts);
                eprintln!(
                    "\nlaunch: {} exited ({status}); restarting in {} s ({} of {MAX_RESTARTS}); see {}",
                    p.name,
                    backoff.as_secs(),
                    p.restarts + 1,
                    p.log.display()
                );
                std::thread::sleep(backoff);
                restart(&bin_dir, p, &run_dir)?;
            }
        }
        if failed.is_some() {
            break;
        }
        print_progress(&run_dir, started.elapsed());
    }
    eprintln!();
    if let Some(why) = &failed {
        eprintln!("launch: {why}");
    }
    eprintln!("launch: stopping every process");
    let clean = stop_all(&mut procs);
    print_progress(&run_dir, started.elapsed());
    eprintln!();
    eprintln!(
        "launch: done; logs and metrics.csv in {}",
        run_dir.display()
    );
    Ok(clean && failed.is_none())
}

/// Starts a crashed process again with its arguments (the learner resumes
/// from its checkpoint); its log is appended to.
fn restart(bin_dir: &Path, p: &mut Proc, run_dir: &Path) -> anyhow::Result<()> {
    let mut args = p.args.clone();
    if p.binary == "learner"
        && run_dir.join("checkpoint.bin").is_file()
        && !args.iter().any(|a| a == "--resume")
    {
        args.push("--resume".to_owned());
    }
    let fresh = spawn_with(bin_dir, &p.binary, &p.name, &args, run_dir, true)?;
    p.child = fresh.child;
    p.args = args;
    p.restarts += 1;
    Ok(())
}

fn spawn(
    bin_dir: &Path,
    binary: &str,
    name: &str,
    args: &[String],
    run_dir: &Path,
) -> anyhow::Result<Proc> {
    spawn_with(bin_dir, binary, name, args, run_dir, false)
}

fn spawn_with(
    bin_dir: &Path,
    binary: &str,
    name: &str,
    args: &[String],
    run_dir: &Path,
    append: bool,
) -> anyhow::Result<Proc> {
    let log = run_dir.join(format!("{name}.log"));
    let out = std::fs::OpenOptions::new()
        .create(true)
        .append(append)
        .write(true)
        .truncate(!append)
        .open(&log)
        .with_context(|| format!("creating {}", log.display()))?;
    let err = out.try_clone()?;
    let exe = bin_dir.join(binary);
    let child = Command::new(&exe)
        .args(args)
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(err)
        .spawn()
        .with_context(|| format!("starting {}", exe.display()))?;
    eprintln!(
        "launch: started {name} (pid {}), log {}",
        child.id(),
        log.display()
    );
    Ok(Proc {
        name: name.to_owned(),
        binary: binary.to_owned(),
        args: args.to_vec(),
        child,
        log,
        restarts: 0,
    })
}

/// Waits for the `... listening on ADDR` line of a server's log.
fn wait_for_address(p: &Proc, timeout: Duration) -> anyhow::Result<Option<String>> {
    let started = Instant::now();
    while started.elapsed() < timeout && !STOP.load(Ordering::SeqCst) {
        let file = std::fs::File::open(&p.log)?;
        let found = std::io::BufReader::new(file)
            .lines()
            .map_while(Result::ok)
            .find_map(|l| {
                l.split_once("listening on ")
                    .map(|(_, a)| a.trim().to_owned())
            });
        if found.is_some() {
            return Ok(found);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(None)
}

/// Waits until the process's log holds a line containing `needle`.
fn wait_for_line(p: &Proc, needle: &str, timeout: Duration) -> anyhow::Result<bool> {
    let started = Instant::now();
    while started.elapsed() < timeout && !STOP.load(Ordering::SeqCst) {
        let file = std::fs::File::open(&p.log)?;
        if std::io::BufReader::new(file)
            .lines()
            .map_while(Result::ok)
            .any(|l| l.contains(needle))
        {
            return Ok(true);
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    Ok(false)
}

/// SIGINT to each child in turn and wait for it; SIGKILL whoever is still
/// there after 15 s. Returns whether every child exited 0.
fn stop_all(procs: &mut [Proc]) -> bool {
    // In reverse start order, each waited for before the next: actors
    // first (their last transitions reach the learner, and the servers they
    // talk to are still up), then the learner, then the servers.
    let mut clean = true;
    for p in procs.iter_mut().rev() {
        signal(&p.child, libc::SIGINT);
        let started = Instant::now();
        let status = loop {
            match p.child.try_wait() {
                Ok(Some(status)) => break Some(status),
                Ok(None) if started.elapsed() < Duration::from_secs(15) => {
                    std::thread::sleep(Duration::from_millis(20));
                }
                Ok(None) | Err(_) => break None,
            }
        };
        match status {
            Some(s) if s.success() => eprintln!("launch: {} stopped cleanly", p.name),
            Some(s) => {
                clean = false;
                eprintln!(
                    "launch: {} exited with {s}; see {}",
                    p.name,
                    p.log.display()
                );
            }
            None => {
                clean = false;
                let _ = p.child.kill();
                let _ = p.child.wait();
                eprintln!("launch: {} did not stop within 15 s and was killed", p.name);
            }
        }
    }
    clean
}

fn signal(child: &Child, sig: libc::c_int) {
    if let Ok(pid) = libc::pid_t::try_from(child.id()) {
        // SAFETY: kill(2) on our own child's pid has no memory-safety concerns.
        unsafe {
            libc::kill(pid, sig);
        }
    }
}

/// The learner's newest `transitions` count in DIR/metrics.csv (0 before
/// the first row).
fn transitions_so_far(run_dir: &Path) -> u64 {
    let Ok(text) = std::fs::read_to_string(run_dir.join("metrics.csv")) else {
        return 0;
    };
    let mut lines = text.lines();
    let column = lines
        .next()
        .and_then(|h| h.split(',').position(|n| n == "transitions"));
    match (column, lines.last()) {
        (Some(c), Some(last)) => last
            .split(',')
            .nth(c)
            .and_then(|v| v.parse().ok())
            .unwrap_or(0),
        _ => 0,
    }
}

/// One status line from the learner's newest metrics row.
fn print_progress(run_dir: &Path, elapsed: Duration) {
    let Ok(text) = std::fs::read_to_string(run_dir.join("metrics.csv")) else {
        return;
    };
    let mut lines = text.lines();
    let Some(header) = lines.next() else {
        return;
    };
    let Some(last) = lines.last() else {
        return;
    };
    let names: Vec<&str> = header.split(',').collect();
    let values: Vec<&str> = last.split(',').collect();
    let get = |name: &str| {
        names
            .iter()
            .position(|n| *n == name)
            .and_then(|i| values.get(i).copied())
            .unwrap_or("-")
    };
    eprint!(
        "\r[{:>6.0}s] samples {:>8}  episodes {:>6}  updates {:>7}  {:>5} upd/s  utd {:>5}  return {:>8}  success {:>6}  lost {}   ",
        elapsed.as_secs_f64(),
        get("transitions"),
        get("episodes"),
        get("updates"),
        get("updates_per_s"),
        get("achieved_utd"),
        get("mean_return"),
        get("success_rate"),
        get("lost"),
    );
    let _ = std::io::stderr().flush();
}
