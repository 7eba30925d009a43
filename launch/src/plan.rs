//! The process graph of one run, as a pure function of the parsed command
//! line and what `run` read from the host (the task file's robots, whether
//! the weights file exists): which binaries start, with which arguments, in
//! which order, what each must print before the next starts, how a crash is
//! handled and in which order they stop. No I/O and no spawning here, so
//! every flag's effect is unit-tested without a process.

use std::path::{Path, PathBuf};
use std::time::Duration;

use shm_schemas::robots::{RobotEntry, Role};

use crate::cli::{Args, Mode, Profile};

/// Restarts of one crashed process before the run gives up.
pub const MAX_RESTARTS: u32 = 3;

/// The address every server is told to listen on: port 0, so the kernel
/// picks a free port and two launches can share a host.
const ANY_LOCAL_PORT: &str = "127.0.0.1:0";

/// Why the command line cannot be planned; each names the flag and value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// `--duration` is not a positive, finite number.
    #[error("--duration {0}: must be a positive number of seconds")]
    Duration(f64),
    /// `--eval-episodes 0`.
    #[error("--eval-episodes 0: must be positive")]
    NoEvalEpisodes,
    /// `--eval-episodes` with `--synthetic`: an evaluation needs the playpen.
    #[error("--eval-episodes needs the playpen, not --synthetic")]
    EvalSynthetic,
    /// `--weights FILE` names no file.
    #[error("--weights {}: no such file", .0.display())]
    NoWeightsFile(PathBuf),
    /// `--weights` with `--mode only-prior`, where no policy acts.
    #[error("--weights with --mode only-prior: the prior alone acts, without a policy")]
    WeightsWithoutPolicy,
    /// An evaluation of a policy mode without `--weights`.
    #[error(
        "--mode {0} evaluates a policy: say which with --weights FILE (a run's policy.safetensors)"
    )]
    EvalWithoutWeights(Mode),
}

/// What `run` found out on the host before planning, passed in as data.
#[derive(Debug, Clone, Copy)]
pub struct Facts<'a> {
    /// The task file, as every child's `--config` gets it.
    pub config: &'a str,
    /// The task file's robots, in file order (one actor each).
    pub robots: &'a [RobotEntry],
    /// The run folder (logs, metrics.csv, checkpoints).
    pub run_dir: &'a Path,
    /// The run id every child shares (names its shared memory).
    pub run_id: &'a str,
    /// Whether `--weights` names an existing file.
    pub weights_found: bool,
    /// CPU cores of this host.
    pub cores: usize,
}

/// Every process of a run and how the run ends.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// The observation profile (`--profile`, or the device's default).
    pub profile: Profile,
    /// The processes in start order: each is ready before the next starts.
    pub processes: Vec<ProcessSpec>,
    /// Indices into `processes`, in the order they are stopped.
    pub stop_order: Vec<usize>,
    /// When the run ends by itself.
    pub stop: StopRule,
}

/// One process to start.
#[derive(Debug, Clone, PartialEq)]
pub struct ProcessSpec {
    /// Its name in launch's output and its log's (`RUN_DIR/<name>.log`).
    pub name: String,
    /// The binary, in the binaries' folder.
    pub binary: &'static str,
    /// Its command line.
    pub args: Vec<Arg>,
    /// Variables set on top of launch's environment.
    pub env: Vec<(String, String)>,
    /// What it must print before the next process starts.
    pub ready: Readiness,
    /// What happens when it exits before the run ends.
    pub restart: RestartPolicy,
}

/// One argument of a command line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Arg {
    /// Given as is.
    Text(String),
    /// The address the named (earlier) process announced; servers listen
    /// on a port the kernel picks, so it is only known once they run.
    AddressOf(String),
}

/// What a process prints once it can serve the processes started after it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Readiness {
    /// Nothing: started is enough.
    Started,
    /// A `... listening on ADDR` line; ADDR is then its [`Arg::AddressOf`].
    Listening {
        /// How long to wait for it.
        timeout: Duration,
    },
    /// A line containing `needle`.
    Line {
        /// The text to find.
        needle: &'static str,
        /// How long to wait for it.
        timeout: Duration,
    },
}

/// How a crashed process is started again.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RestartPolicy {
    /// Restarts before the run gives up (with a doubling back-off).
    pub max_restarts: u32,
    /// A flag added on restart once a file exists (the learner resumes from
    /// its checkpoint instead of starting over).
    pub resume: Option<Resume>,
}

/// `flag` is added to a restart's command line once `when_exists` exists.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Resume {
    /// The flag, e.g. `--resume`.
    pub flag: &'static str,
    /// The file whose existence makes resuming possible.
    pub when_exists: PathBuf,
}

/// When the run ends without Ctrl-C.
#[derive(Debug, Clone, PartialEq)]
pub struct StopRule {
    /// After this long (`--duration`).
    pub duration: Option<Duration>,
    /// Once the learner has received this many transitions (`--samples`).
    pub samples: Option<u64>,
    /// Once this process (index into `processes`, the evaluating actor)
    /// exits; it failed if it exited non-zero.
    pub when_exits: Option<usize>,
}

/// The task file of `TASK`: a path if it ends in `.toml`, else
/// `deploy/tasks/TASK.toml`.
pub fn task_file(task: &str) -> PathBuf {
    let as_path = Path::new(task);
    if as_path.extension().is_some_and(|e| e == "toml") {
        as_path.to_owned()
    } else {
        Path::new("deploy/tasks").join(format!("{task}.toml"))
    }
}

/// Checks `--duration`. Public so that `run` can refuse a bad one before
/// it reads the task file, as launch always has.
pub fn check_duration(duration: Option<f64>) -> Result<Option<Duration>, PlanError> {
    match duration {
        Some(d) if !(d > 0.0 && d.is_finite()) => Err(PlanError::Duration(d)),
        Some(d) => Ok(Some(Duration::from_secs_f64(d))),
        None => Ok(None),
    }
}

/// The profile a run uses: `--profile`, else pixels on a GPU, state on the
/// CPU (image encoders are too slow to train on a CPU).
pub fn profile(args: &Args) -> Profile {
    args.profile.unwrap_or(if args.gpu.is_some() {
        Profile::Pixels
    } else {
        Profile::State
    })
}

/// Plans the run `args` asks for. The checks run in the order launch has
/// always made them, so a command line with several faults is refused for
/// the same one as before.
pub fn plan(args: &Args, facts: &Facts<'_>) -> Result<Plan, PlanError> {
    let duration = check_duration(args.duration)?;
    let profile = profile(args);
    let eval = args.eval_episodes.is_some();
    if args.eval_episodes == Some(0) {
        return Err(PlanError::NoEvalEpisodes);
    }
    if eval && args.synthetic {
        return Err(PlanError::EvalSynthetic);
    }
    if let Some(w) = &args.weights
        && !facts.weights_found
    {
        return Err(PlanError::NoWeightsFile(w.clone()));
    }
    if args.weights.is_some() && args.mode == Mode::OnlyPrior {
        return Err(PlanError::WeightsWithoutPolicy);
    }
    if eval && args.mode != Mode::OnlyPrior && args.weights.is_none() {
        return Err(PlanError::EvalWithoutWeights(args.mode));
    }

    let mut processes = Vec::new();
    if args.spot_emulator {
        processes.extend(spot_path(args, facts));
        processes.push(server("reward-server", &[], args, facts));
    } else if !args.synthetic {
        processes.push(server("robot-bridge", &["sim"], args, facts));
        processes.push(server("reward-server", &[], args, facts));
    }
    // An evaluation acts with fixed weights: nothing to learn.
    if !eval {
        processes.push(learner(args, facts, profile));
    }
    let mut when_exits = None;
    for entry in facts.robots {
        // An evaluation runs the learning robot alone, from the opposite
        // start, so no robot resets the scene for it.
        if eval && entry.role != Role::Learn {
            continue;
        }
        if eval {
            when_exits = Some(processes.len());
        }
        processes.push(actor(entry, args, facts, profile));
    }
    // Reverse start order: the actors first (their last transitions reach
    // the learner while the servers they talk to are still up), then the
    // learner, then the servers.
    let stop_order = (0..processes.len()).rev().collect();
    Ok(Plan {
        profile,
        processes,
        stop_order,
        stop: StopRule {
            duration,
            samples: args.samples,
            when_exits,
        },
    })
}

fn text<const N: usize>(items: [&str; N]) -> impl Iterator<Item = Arg> {
    items.into_iter().map(|s| Arg::Text(s.to_owned()))
}

fn restart_only() -> RestartPolicy {
    RestartPolicy {
        max_restarts: MAX_RESTARTS,
        resume: None,
    }
}

/// The playpen (`robot-bridge sim`) or the reward server: both announce
/// the port they listen on, and both require the run's token.
fn server(binary: &'static str, first: &[&str], args: &Args, facts: &Facts<'_>) -> ProcessSpec {
    let mut a: Vec<Arg> = first.iter().map(|s| Arg::Text((*s).to_owned())).collect();
    let token = runfiles::runs::token_file(facts.run_dir, binary)
        .display()
        .to_string();
    a.extend(text([
        "--config",
        facts.config,
        "--listen",
        ANY_LOCAL_PORT,
        "--token-file",
        &token,
    ]));
    // The reward server has no randomness of its own to seed.
    if let (Some(seed), "robot-bridge") = (args.seed, binary) {
        a.extend(text(["--seed", &seed.to_string()]));
    }
    if let (Some(clock), "robot-bridge") = (args.clock, binary) {
        a.extend(text(["--mode", clock.as_str()]));
    }
    ProcessSpec {
        name: binary.to_owned(),
        binary,
        args: a,
        env: Vec::new(),
        ready: Readiness::Listening {
            timeout: Duration::from_secs(30),
        },
        restart: restart_only(),
    }
}

/// Where the playpen's frame lies on the emulated Spots' map: not the
/// identity, so that the Spot path's calibration is exercised.
pub const EMULATED_PLAYPEN_IN_MAP: &str = "1.5,-0.5,0.3";

/// The Spot path: the emulator (the playpen and its robots as Spots),
/// then `robot-bridge spot` over it, named `robot-bridge` as the playpen's
/// bridge is (the actors' `--bridge`, its token file).
fn spot_path(args: &Args, facts: &Facts<'_>) -> [ProcessSpec; 2] {
    let dir = facts.run_dir.join("spot-emulator").display().to_string();
    let mut emulator: Vec<Arg> = text([
        "spot-emulator",
        "--config",
        facts.config,
        "--dir",
        &dir,
        "--playpen-in-map",
        EMULATED_PLAYPEN_IN_MAP,
    ])
    .collect();
    if let Some(seed) = args.seed {
        emulator.extend(text(["--seed", &seed.to_string()]));
    }
    // The playpen's seed is the emulator's; the bridge has none.
    let unseeded = Args {
        seed: None,
        ..args.clone()
    };
    let mut bridge = server(
        "robot-bridge",
        &["spot", "--emulator", &dir],
        &unseeded,
        facts,
    );
    bridge
        .args
        .extend(text(["--playpen-in-map", EMULATED_PLAYPEN_IN_MAP]));
    // Logging in, syncing clocks, powering on and localising each robot.
    bridge.ready = Readiness::Listening {
        timeout: Duration::from_secs(120),
    };
    [
        ProcessSpec {
            name: "spot-emulator".to_owned(),
            binary: "robot-bridge",
            args: emulator,
            env: Vec::new(),
            ready: Readiness::Line {
                needle: "spot-emulator: ready",
                timeout: Duration::from_secs(30),
            },
            restart: restart_only(),
        },
        bridge,
    ]
}

fn learner(args: &Args, facts: &Facts<'_>, profile: Profile) -> ProcessSpec {
    let run_dir = facts.run_dir.display().to_string();
    let mut a: Vec<Arg> = text([
        "--config",
        facts.config,
        "--run-dir",
        &run_dir,
        "--run-id",
        facts.run_id,
    ])
    .collect();
    match args.gpu {
        Some(n) => a.extend(text(["--gpu", &n.to_string()])),
        None => a.extend(text(["--cpu"])),
    }
    // Training on the CPU beside the playpen: the learner's threads leave a
    // core to the bridge, the reward server and the actors, so neither side
    // preempts the other (libtorch's threads wait for each other, and one
    // preempted thread stalls the whole update).
    if let (None, false) = (args.gpu, args.synthetic) {
        let threads = facts.cores.saturating_sub(1).max(1);
        a.extend(text(["--threads", &threads.to_string()]));
    }
    a.extend(text(["--profile", profile.as_str()]));
    if let Some(seed) = args.seed {
        a.extend(text(["--seed", &seed.to_string()]));
    }
    // The actors are told the budget and send no more: the run stores
    // exactly its first N transitions.
    if let Some(n) = args.samples {
        a.extend(text(["--samples", &n.to_string()]));
    }
    ProcessSpec {
        name: "learner".to_owned(),
        binary: "learner",
        args: a,
        env: Vec::new(),
        // Its shared memory exists once it says so; actors attach to it.
        ready: Readiness::Line {
            needle: "ready",
            timeout: Duration::from_secs(60),
        },
        restart: RestartPolicy {
            max_restarts: MAX_RESTARTS,
            // The journal exists from the learner's first moment (and
            // the checkpoint only after a while): a learner that died at
            // any point comes back with what it had.
            resume: Some(Resume {
                flag: "--resume",
                when_exists: facts.run_dir.join(runfiles::JOURNAL_FILE),
            }),
        },
    }
}

fn actor(entry: &RobotEntry, args: &Args, facts: &Facts<'_>, profile: Profile) -> ProcessSpec {
    let run_dir = facts.run_dir.display().to_string();
    let mut a: Vec<Arg> = text([
        "--config",
        facts.config,
        "--robot",
        &entry.name,
        "--role",
        entry.role.name(),
        "--run-id",
        facts.run_id,
        "--run-dir",
        &run_dir,
    ])
    .collect();
    if args.synthetic {
        a.extend(text(["--synthetic"]));
    } else {
        a.push(Arg::Text("--bridge".to_owned()));
        a.push(Arg::AddressOf("robot-bridge".to_owned()));
        a.push(Arg::Text("--reward".to_owned()));
        a.push(Arg::AddressOf("reward-server".to_owned()));
        let bridge_token = runfiles::runs::token_file(facts.run_dir, runfiles::runs::ROBOT_BRIDGE);
        let reward_token = runfiles::runs::token_file(facts.run_dir, runfiles::runs::REWARD_SERVER);
        a.extend(text([
            "--bridge-token-file",
            &bridge_token.display().to_string(),
            "--reward-token-file",
            &reward_token.display().to_string(),
        ]));
        a.extend(text(["--mode", args.mode.as_str()]));
    }
    if let Some(seed) = args.seed {
        a.extend(text(["--seed", &seed.to_string()]));
    }
    a.extend(text(["--profile", profile.as_str()]));
    if let Some(k) = args.eval_episodes {
        a.extend(text(["--eval", "--episodes", &k.to_string()]));
        if let Some(w) = &args.weights {
            a.extend(text(["--weights", &w.display().to_string()]));
        }
        if args.no_record {
            a.extend(text(["--no-record", "--no-videos"]));
        }
    } else if args.record_every > 0 && !args.synthetic && entry.role == Role::Learn {
        a.extend(text(["--record-every", &args.record_every.to_string()]));
    }
    ProcessSpec {
        name: format!("actor-{}", entry.name),
        binary: "actor",
        args: a,
        env: Vec::new(),
        ready: Readiness::Started,
        restart: restart_only(),
    }
}

#[cfg(test)]
mod tests;
