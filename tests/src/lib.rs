//! Helpers for the end-to-end tests: finding the workspace's release
//! binaries, running them with a deadline, and signalling them.

pub mod corpus;

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// The repository root.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_owned)
        .unwrap_or_else(|| PathBuf::from("."))
}

/// A binary of the workspace, built next to the running test (same profile).
pub fn workspace_bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap_or_default();
    // target/<profile>/deps/<test> -> target/<profile>/<name>; a binary
    // of this crate (target/<profile>/faults) sits beside it already.
    let mut profile_dir = exe.parent().map(Path::to_owned).unwrap_or_default();
    if profile_dir.file_name().is_some_and(|n| n == "deps") {
        profile_dir.pop();
    }
    let bin = profile_dir.join(name);
    assert!(
        bin.is_file(),
        "{} is missing: build the workspace first (deploy/setup, or cargo build --release --workspace)",
        bin.display()
    );
    bin
}

/// Sends `sig` to `child`.
pub use shm_schemas::signal::send as signal;

/// Waits for `child` to exit, killing it after `timeout`; `None` if it had
/// to be killed.
pub fn wait_with_timeout(child: &mut Child, timeout: Duration) -> Option<ExitStatus> {
    let started = Instant::now();
    while started.elapsed() < timeout {
        if let Ok(Some(status)) = child.try_wait() {
            return Some(status);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = child.kill();
    let _ = child.wait();
    None
}

/// A fresh, empty scratch folder for one test.
pub fn scratch_dir(test: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("autopractice-{test}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap_or_default();
    dir
}

/// A server started for a test: the binary prints `<name>: listening on
/// ADDR` as its first stdout line (port 0 picks a free port). Stopped
/// with a signal and its exit status returned; killed if dropped first.
#[derive(Debug)]
pub struct ServerProcess {
    child: Child,
    addr: String,
    name: String,
}

/// How long a server has to stop after its signal.
const STOP_TIMEOUT: Duration = Duration::from_secs(10);

impl ServerProcess {
    /// Spawns `command` (its stdout is taken for the address line) and
    /// waits for `<name>: listening on ADDR`. A server that does not say
    /// so fails the test.
    #[allow(clippy::expect_used)] // a harness fails its test by panicking
    pub fn start(mut command: std::process::Command, name: &str) -> Self {
        let mut child = command
            .stdout(std::process::Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
        let mut line = String::new();
        let stdout = child.stdout.take().expect("stdout was piped");
        std::io::BufRead::read_line(&mut std::io::BufReader::new(stdout), &mut line)
            .unwrap_or_else(|e| panic!("{name}: cannot read its first line: {e}"));
        let prefix = format!("{name}: listening on ");
        let addr = line
            .trim()
            .strip_prefix(&prefix)
            .unwrap_or_else(|| panic!("{name}: unexpected first line {line:?}"))
            .to_owned();
        Self {
            child,
            addr,
            name: name.to_owned(),
        }
    }

    /// The address it listens on, `host:port`.
    pub fn addr(&self) -> &str {
        &self.addr
    }

    /// Its process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Sends `sig` and waits for the exit; a server still running after
    /// 10 s fails the test.
    pub fn stop(mut self, sig: libc::c_int) -> ExitStatus {
        signal(&self.child, sig);
        let started = Instant::now();
        loop {
            if let Ok(Some(status)) = self.child.try_wait() {
                return status;
            }
            assert!(
                started.elapsed() < STOP_TIMEOUT,
                "{} did not stop on signal {sig}",
                self.name
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for ServerProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The pid of a running `binary` whose command line names `arg`.
pub fn pid_of(binary: &str, arg: &std::path::Path) -> Option<i32> {
    let arg = arg.to_string_lossy();
    pid_where(|parts| {
        parts
            .first()
            .is_some_and(|exe| exe.ends_with(&format!("/{binary}")))
            && parts.iter().any(|p| *p == arg)
    })
}

/// The pid of a running process whose command line (its words) `ours`
/// accepts.
pub fn pid_where(ours: impl Fn(&[String]) -> bool) -> Option<i32> {
    std::fs::read_dir("/proc")
        .ok()?
        .flatten()
        .find_map(|entry| {
            let pid: i32 = entry.file_name().to_str()?.parse().ok()?;
            let cmdline = std::fs::read(entry.path().join("cmdline")).ok()?;
            let parts: Vec<String> = cmdline
                .split(|b| *b == 0)
                .map(|p| String::from_utf8_lossy(p).into_owned())
                .collect();
            ours(&parts).then_some(pid)
        })
}

/// The addresses a server's log says it listened on, in order.
pub fn listened_on(log: &std::path::Path) -> Vec<String> {
    std::fs::read_to_string(log)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| {
            l.split_once("listening on ")
                .map(|(_, a)| a.trim().to_owned())
        })
        .collect()
}

/// Starts workspace binary `bin` with `args` from the repository root, its
/// output in `log`.
#[allow(clippy::expect_used)] // a harness fails its test by panicking
pub fn spawn_logged<S: AsRef<std::ffi::OsStr>>(
    bin: &str,
    args: impl IntoIterator<Item = S>,
    log: &std::path::Path,
) -> Child {
    let log = std::fs::File::create(log).expect("log");
    // A process group of its own, so a test can signal the group as a
    // terminal's Ctrl-C does.
    Command::new(workspace_bin(bin))
        .process_group(0)
        .args(args)
        .current_dir(repo_root())
        .stdin(Stdio::null())
        .stdout(log.try_clone().expect("log"))
        .stderr(log)
        .spawn()
        .expect("spawn")
}

/// Starts `launch TASK --run-dir DIR ARGS...` with its output in
/// DIR/launch.log.
#[allow(clippy::expect_used)] // a harness fails its test by panicking
pub fn spawn_launch(task: &std::path::Path, dir: &std::path::Path, args: &[&str]) -> Child {
    std::fs::create_dir_all(dir).expect("dir");
    let bin_dir = workspace_bin("launch")
        .parent()
        .expect("bin dir")
        .to_owned();
    let mut all: Vec<std::ffi::OsString> = vec![
        task.into(),
        "--run-dir".into(),
        dir.into(),
        "--bin-dir".into(),
        bin_dir.into(),
    ];
    all.extend(args.iter().map(Into::into));
    spawn_logged("launch", all, &dir.join("launch.log"))
}

/// SIGINT to a launch run in `dir`: it exits 0 within `within` and says
/// each of `names` stopped cleanly; its log.
#[allow(clippy::expect_used)] // a harness fails its test by panicking
pub fn interrupt_launch(
    child: &mut Child,
    dir: &std::path::Path,
    within: Duration,
    names: &[&str],
) -> String {
    signal(child, libc::SIGINT);
    let status = wait_with_timeout(child, within).expect("launch stops");
    let log = std::fs::read_to_string(dir.join("launch.log")).unwrap_or_default();
    assert!(status.success(), "launch exited {status}:\n{log}");
    for name in names {
        assert!(
            log.contains(&format!("{name} stopped cleanly")),
            "{name} did not stop cleanly:\n{log}"
        );
    }
    log
}

/// A JSON file, parsed (a test fails naming the file when it cannot be).
#[allow(clippy::expect_used)] // a harness fails its test by panicking
pub fn json(path: &std::path::Path) -> serde_json::Value {
    let text =
        std::fs::read_to_string(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    serde_json::from_str(&text).expect("json")
}

/// Trains with `launch TASK ARGS` into DIR/train, which must end by itself
/// and cleanly and save a policy; returns the run folder and launch's
/// output.
pub fn train_until_done(
    dir: &std::path::Path,
    task: &std::path::Path,
    args: &[&str],
) -> (std::path::PathBuf, String) {
    let train = dir.join("train");
    let (status, log) = launch_to_end(&train, task, args);
    assert!(status.success(), "training exited {status}:\n{log}");
    assert!(
        train.join(runfiles::POLICY_FILE).is_file(),
        "no saved policy"
    );
    (train, log)
}

/// Successes of `episodes` evaluation episodes of `mode` on `task` from
/// the protocol's starts (evaluation seed 1000), with `weights` if given.
#[allow(clippy::expect_used)] // a harness fails its test by panicking
pub fn evaluated_successes(
    test: &str,
    task: &std::path::Path,
    mode: &str,
    weights: Option<&str>,
    episodes: u64,
) -> u64 {
    let dir = scratch_dir(test);
    let episodes = episodes.to_string();
    let mut args = vec![
        "--mode",
        mode,
        "--eval-episodes",
        &episodes,
        "--seed",
        "1000",
    ];
    if let Some(w) = weights {
        args.extend(["--weights", w]);
    }
    let (status, log) = launch_to_end(&dir, task, &args);
    assert!(status.success(), "evaluation exited {status}:\n{log}");
    let summary = json(&dir.join(runfiles::eval_summary_file("spot-1")));
    summary["successes"].as_u64().expect("successes")
}

/// Runs `launch TASK ARGS...` to its end; (exit status, launch's output).
#[allow(clippy::expect_used)] // a harness fails its test by panicking
pub fn launch_to_end(
    dir: &std::path::Path,
    task: &std::path::Path,
    args: &[&str],
) -> (std::process::ExitStatus, String) {
    let log_path = dir.join("launch.log");
    let mut child = spawn_launch(task, dir, args);
    let status = wait_with_timeout(&mut child, Duration::from_secs(400)).expect("launch ends");
    (
        status,
        std::fs::read_to_string(&log_path).unwrap_or_default(),
    )
}

/// A task file of the project (`deploy/tasks/<task>.toml`).
pub fn task_file(task: &str) -> PathBuf {
    repo_root()
        .join("deploy/tasks")
        .join(format!("{task}.toml"))
}

/// deploy/tasks/TASK.toml with the fixture's small learner.
#[allow(clippy::expect_used)] // a harness fails its test by panicking
pub fn with_small_learner(task: &str, dir: &std::path::Path) -> std::path::PathBuf {
    let real = std::fs::read_to_string(repo_root().join(format!("deploy/tasks/{task}.toml")))
        .expect("task file");
    let small = std::fs::read_to_string(repo_root().join("tests/fixtures/sweep-small.toml"))
        .expect("fixture");
    let section = |text: &str| {
        let start = text.find("\n[learner]").expect("[learner]");
        let end = text[start + 1..]
            .find("\n[")
            .map_or(text.len(), |e| start + 1 + e);
        (start, end)
    };
    let (rs, re) = section(&real);
    let (ss, se) = section(&small);
    let text = format!("{}{}{}", &real[..rs], &small[ss..se], &real[re..]);
    let path = dir.join(format!("{task}-e2e.toml"));
    std::fs::write(&path, text).expect("write task");
    path
}

/// Runs launch on `task` to its end in `dir` (a fresh folder) and returns
/// `dir`; a launch that fails fails the test with its log.
pub fn launched(dir: PathBuf, task: &Path, args: &[&str]) -> PathBuf {
    let (status, log) = launch_to_end(&dir, task, args);
    assert!(status.success(), "launch exited {status}:\n{log}");
    dir
}

/// A `/proc/<pid>/status` figure in bytes (`VmRSS`: resident now,
/// `VmHWM`: the peak resident so far); `None` where it cannot be read.
pub fn memory_of(pid: u32, field: &str) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with(field))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// Runs `script` with `args` on the project's Python (the torch venv,
/// first on PATH after `source deploy/env`); its stdout. A failure fails
/// the test with the script's stderr.
#[allow(clippy::expect_used)] // a harness fails its test by panicking
pub fn python(script: &Path, args: &[&std::ffi::OsStr]) -> Vec<u8> {
    let out = Command::new("python")
        .arg(script)
        .args(args)
        .output()
        .expect("python (deploy/env)");
    assert!(
        out.status.success(),
        "{}: {}",
        script.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    out.stdout
}
