//! `run`: the host side of a launch. Resolves the task file, run id, run
//! folder and binaries' folder, reads the task's robots, has the plan
//! checked and built, says what it runs and hands the plan to the
//! supervisor. The only place (with `main`) that speaks `anyhow`.

use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::Context;

use crate::cli::Args;
use crate::plan::{self, Facts};
use crate::supervise;

/// Runs `args` end to end; `Ok(true)` when every process stopped cleanly,
/// `Ok(false)` when one failed or did not stop cleanly, `Err` when the run
/// could not start (or supervision broke). Ends early once `shutdown` is
/// set (Ctrl-C / SIGTERM).
pub fn run(args: Args, shutdown: supervise::StopRequested) -> anyhow::Result<bool> {
    let config = plan::task_file(&args.task);
    if !config.is_file() {
        anyhow::bail!(
            "task {:?}: no task file {} (tasks live in deploy/tasks/)",
            args.task,
            config.display()
        );
    }
    // Before the task file is read, as always (plan checks it again).
    plan::check_duration(args.duration)?;
    let file = taskfile::TaskFile::load(&config)?;
    let robots = file.robots().clone();
    let task_name = runfiles::runs::task_name(&config);
    let stamp = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    // The pid makes two launches of one task in the same second distinct
    // (the run id names their shared memory).
    let run_id = format!("{stamp}-{task_name}-{}", std::process::id());
    let run_dir = match &args.run_dir {
        Some(dir) => {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("creating run dir {}", dir.display()))?;
            dir.clone()
        }
        // A folder of its own under runs/ (runs/latest points at it once
        // its manifest and tokens are written).
        None => runfiles::runs::start_run(Path::new(runfiles::runs::RUNS_DIR), &task_name, stamp)?,
    };
    let bin_dir = match &args.bin_dir {
        Some(dir) => dir.clone(),
        None => std::env::current_exe()?
            .parent()
            .map(Path::to_owned)
            .context("locating the binaries next to launch")?,
    };

    let config_arg = config.display().to_string();
    let facts = Facts {
        config: &config_arg,
        robots: robots.entries(),
        run_dir: &run_dir,
        run_id: &run_id,
        weights_found: args.weights.as_deref().is_some_and(Path::is_file),
        cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    let plan = plan::plan(&args, &facts)?;
    manifest(&args, &config, &file, &run_id, &plan, &bin_dir, stamp)
        .write(&run_dir)
        .context("writing the run's manifest")?;
    if !args.synthetic {
        for server in [runfiles::runs::ROBOT_BRIDGE, runfiles::runs::REWARD_SERVER] {
            write_token(&runfiles::runs::token_file(&run_dir, server))?;
        }
    }
    if args.run_dir.is_none() {
        // Its manifest and tokens written, the run is the newest to join.
        runfiles::runs::point_latest(Path::new(runfiles::runs::RUNS_DIR), &run_dir)?;
    }
    if args.synthetic {
        eprintln!(
            "launch: {task_name}: --synthetic: {} actor(s) stream synthetic episodes (random \
             vectors and rewards, no robot) through the real transport into the learner",
            robots.entries().len()
        );
    }
    eprintln!(
        "launch: run {run_id}, folder {}, {} observations",
        run_dir.display(),
        plan.profile
    );
    Ok(supervise::supervise(&plan, &bin_dir, &run_dir, shutdown)?)
}

/// What this run is (`RUN/manifest.json`): the source, the task file and
/// its hash, the seeds, the clock, the method and budget, the machine.
fn manifest(
    args: &Args,
    config: &Path,
    file: &taskfile::TaskFile,
    run_id: &str,
    plan: &plan::Plan,
    bin_dir: &Path,
    started_unix_s: u64,
) -> runfiles::manifest::Manifest {
    use runfiles::manifest::{Machine, Manifest, Source, sha256_file};
    let hash = |p: &Path| sha256_file(p).unwrap_or_else(|e| format!("unreadable: {e}"));
    // Every `seed` key of the task file, by section.
    let task_file_seeds = std::fs::read_to_string(config)
        .ok()
        .and_then(|t| t.parse::<toml::Table>().ok())
        .map(|t| {
            t.iter()
                .filter_map(|(section, v)| {
                    let seed = v.get("seed")?.as_integer()?;
                    Some((section.clone(), u64::try_from(seed).ok()?))
                })
                .collect()
        })
        .unwrap_or_default();
    let clock = match (args.clock, file.bridge()) {
        (Some(c), _) => c.as_str().to_owned(),
        (None, Ok(b)) => format!("{:?}", b.mode).to_lowercase(),
        (None, Err(_)) => "unknown".to_owned(),
    };
    Manifest {
        source: Source::of(bin_dir),
        run_id: run_id.to_owned(),
        task: runfiles::runs::task_name(config),
        task_file: config.display().to_string(),
        task_file_sha256: hash(config),
        mode: args.mode.as_str().to_owned(),
        seed: args.seed,
        task_file_seeds,
        clock: if args.synthetic {
            "none (synthetic actors)".to_owned()
        } else {
            clock
        },
        profile: plan.profile.to_string(),
        samples: args.samples,
        eval_episodes: args.eval_episodes,
        weights: args
            .weights
            .as_deref()
            .map(|w| (w.display().to_string(), hash(w))),
        command: std::env::args().collect(),
        started_unix_s,
        machine: Machine::this(),
    }
}

/// Writes a fresh random bearer token to `path`, readable by this user
/// only (a token of an earlier launch of the same folder is replaced).
fn write_token(path: &Path) -> anyhow::Result<()> {
    use std::io::{Read, Write};
    use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o700))
            .with_context(|| format!("making {} private", dir.display()))?;
    }
    let mut bytes = [0u8; 32];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut bytes))
        .context("reading /dev/urandom for the run's tokens")?;
    let token: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(0o600)
        .open(path)
        .with_context(|| format!("writing the token file {}", path.display()))?;
    file.write_all(token.as_bytes())
        .with_context(|| format!("writing the token file {}", path.display()))?;
    Ok(())
}
