//! End-to-end tests over real processes: the transport under SIGKILL, and
//! whole runs started by `launch`.

// A failed expectation is a failed test: panicking is the point here.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{BufRead, BufReader};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use autopractice_tests::{
    interrupt_launch, json, launch_to_end, listened_on, pid_of, repo_root, scratch_dir, signal,
    spawn_launch, spawn_logged, train_until_done, wait_with_timeout, with_small_learner,
    workspace_bin,
};
use shm_schemas::{RunId, Transport, TransportConfig};

fn probe(args: &[&str]) -> (Child, mpsc::Receiver<String>) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_transport-probe"))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("start transport-probe");
    let lines = forward_lines(child.stdout.take().expect("stdout"));
    (child, lines)
}

fn forward_lines(stdout: ChildStdout) -> mpsc::Receiver<String> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    rx
}

fn wait_for(lines: &mpsc::Receiver<String>, prefix: &str) -> String {
    let deadline = Instant::now() + Duration::from_secs(30);
    while let Some(left) = deadline.checked_duration_since(Instant::now()) {
        match lines.recv_timeout(left) {
            Ok(line) if line.starts_with(prefix) => return line,
            Ok(_) => {}
            Err(_) => break,
        }
    }
    panic!("no line starting with {prefix:?} within 30 s");
}

fn receive_from(
    sub: &mut shm_schemas::TransitionSubscriber,
    transport: &Transport,
    actor: u32,
    at_least: u64,
) {
    let deadline = Instant::now() + Duration::from_secs(30);
    while Instant::now() < deadline {
        while sub.receive().expect("receive").is_some() {}
        let got = sub.stats().per_actor.get(&actor).map_or(0, |a| a.received);
        if got >= at_least {
            return;
        }
        transport.wait(Duration::from_millis(1));
    }
    panic!(
        "actor {actor}: fewer than {at_least} transitions within 30 s: {:?}",
        sub.stats()
    );
}

#[test]
fn a_killed_publisher_neither_wedges_the_learner_nor_leaks_its_port() {
    let run = format!("e2e-kill-{}", std::process::id());
    // Same sizing as the probe: two publisher slots.
    let config = TransportConfig {
        subscriber_buffer: 16,
        max_actors: 2,
        ..TransportConfig::default()
    };
    let transport =
        Transport::new(RunId::new(&run).expect("run id"), "learner", config).expect("transport");
    let mut sub = transport.transition_subscriber(None).expect("subscriber");

    let (mut victim, victim_lines) = probe(&["publish", "--run-id", &run, "--actor", "1"]);
    wait_for(&victim_lines, "ready");
    receive_from(&mut sub, &transport, 1, 50);
    let (mut survivor, survivor_lines) = probe(&["publish", "--run-id", &run, "--actor", "2"]);
    wait_for(&survivor_lines, "ready");
    receive_from(&mut sub, &transport, 2, 20);

    // Killed mid-stream, possibly holding a loaned sample.
    signal(&victim, libc::SIGKILL);
    let status = wait_with_timeout(&mut victim, Duration::from_secs(10)).expect("reaped");
    assert!(!status.success());

    // The learner keeps receiving from the survivor.
    let before = sub.stats().per_actor[&2].received;
    receive_from(&mut sub, &transport, 2, before + 100);

    // Both publisher slots were taken (one by the dead process); a new
    // actor can only start if the dead node's port was cleaned up.
    let (mut newcomer, newcomer_lines) = probe(&[
        "publish", "--run-id", &run, "--actor", "3", "--count", "300",
    ]);
    wait_for(&newcomer_lines, "ready");
    receive_from(&mut sub, &transport, 3, 300);
    let status = wait_with_timeout(&mut newcomer, Duration::from_secs(30)).expect("exits");
    assert!(status.success(), "newcomer failed: {status}");
    assert_eq!(sub.stats().per_actor[&3].lost, 0);
    assert_eq!(sub.stats().rejected, 0);

    signal(&survivor, libc::SIGINT);
    let status = wait_with_timeout(&mut survivor, Duration::from_secs(10)).expect("stops");
    assert!(
        status.success(),
        "SIGINT should stop the publisher cleanly: {status}"
    );
}

#[test]
fn a_subscriber_killed_mid_run_does_not_wedge_publishers() {
    let run = format!("e2e-kill-sub-{}", std::process::id());
    let (mut learner, learner_lines) =
        probe(&["subscribe", "--run-id", &run, "--expect", "1000000"]);
    wait_for(&learner_lines, "ready");
    let (mut actor, actor_lines) = probe(&["publish", "--run-id", &run, "--actor", "1"]);
    wait_for(&actor_lines, "sent 100");
    signal(&learner, libc::SIGKILL);
    wait_with_timeout(&mut learner, Duration::from_secs(10)).expect("reaped");

    // A new learner attaches and the same publisher goes on delivering.
    let (mut learner2, learner2_lines) = probe(&["subscribe", "--run-id", &run, "--expect", "200"]);
    wait_for(&learner2_lines, "ready");
    let line = wait_for(&learner2_lines, "received");
    assert_eq!(line, "received 200");
    assert!(wait_with_timeout(&mut learner2, Duration::from_secs(10)).is_some_and(|s| s.success()));
    signal(&actor, libc::SIGINT);
    let status = wait_with_timeout(&mut actor, Duration::from_secs(10)).expect("stops");
    assert!(status.success(), "{status}");
}

struct Run {
    child: Child,
    dir: std::path::PathBuf,
}

fn launch(test: &str, extra: &[&str]) -> Run {
    let dir = scratch_dir(test);
    let mut args = vec!["--synthetic"];
    args.extend_from_slice(extra);
    let child = spawn_launch(
        std::path::Path::new("tests/fixtures/sweep-small.toml"),
        &dir,
        &args,
    );
    Run { child, dir }
}

/// A column of the last row of the learner's metrics.csv.
fn learner_total(dir: &std::path::Path, column: &str) -> f64 {
    runfiles::metrics::last_value(&dir.join(runfiles::METRICS_FILE), column)
        .unwrap_or_else(|e| panic!("{e}"))
}

/// The run folder's scalars as TensorBoard reads them (the PyPI
/// `tensorboard` package's event reader, in the project's venv).
fn tensorboard_scalars(dir: &std::path::Path) -> serde_json::Value {
    let out = autopractice_tests::python(
        &repo_root().join("tests/scripts/read_tensorboard.py"),
        &[dir.as_os_str()],
    );
    serde_json::from_slice(&out).expect("json")
}

fn check_run(run: &Run) {
    let launch_log = std::fs::read_to_string(run.dir.join("launch.log")).unwrap_or_default();
    assert!(
        launch_log.contains("synthetic episodes"),
        "launch must say what it runs"
    );
    let sweeper = json(&run.dir.join(runfiles::actor_summary_file("spot-1")));
    let resetter = json(&run.dir.join(runfiles::actor_summary_file("spot-2")));
    let sent = sweeper["sent"].as_u64().expect("sent");
    let received = learner_total(&run.dir, "transitions") as u64;
    let rejected = learner_total(&run.dir, "rejected") as u64;
    let lost = learner_total(&run.dir, "lost") as u64;
    assert!(sent > 100, "too few transitions: {sent}");
    assert_eq!(sweeper["dropped"].as_u64(), Some(0));
    assert_eq!((received, rejected, lost), (sent, 0, 0), "sent = received");
    assert!(
        learner_total(&run.dir, "updates") > 0.0,
        "the learner trained"
    );
    // One update (utd critic steps) per transition past the warm-up, never more.
    let utd = learner_total(&run.dir, "achieved_utd");
    assert!(
        utd > 0.0 && utd <= 2.0 + 1e-9,
        "achieved UTD {utd} against the fixture's 2"
    );
    assert!(
        run.dir.join(runfiles::LEARNING_CURVE_FILE).is_file(),
        "no learning curve"
    );
    // TensorBoard's own reader finds every metrics column and the
    // episodes' columns, ending where metrics.csv ends.
    let tb = tensorboard_scalars(&run.dir);
    assert_eq!(
        tb["metrics/transitions"]["value"].as_f64(),
        Some(received as f64),
        "{tb}"
    );
    for tag in [
        "metrics/critic_loss",
        "metrics/achieved_utd",
        "metrics/lost",
        "episodes/return",
        "episodes/q_first",
    ] {
        assert!(tb[tag]["points"].as_u64() > Some(0), "no {tag}: {tb}");
    }
    let applied = sweeper["weights_version"]
        .as_u64()
        .expect("weights_version");
    assert!(
        applied > 0,
        "the actor applied no weights newer than the initial ones"
    );
    assert!(
        resetter["resets"].as_u64().expect("resets") >= 1,
        "the reset robot answered no reset: {resetter}"
    );
}

#[test]
fn a_launched_run_stops_cleanly_on_sigint_and_loses_nothing() {
    let mut run = launch("launch-sigint", &[]);
    // Until the learner holds more transitions than `check_run` asks of
    // the actor (a fixed wait fell short beside other work on two cores).
    transitions_reaching(&run.dir, 121.0, Duration::from_secs(90));
    interrupt_launch(
        &mut run.child,
        &run.dir,
        Duration::from_secs(60),
        &["learner", "actor-spot-1", "actor-spot-2"],
    );
    check_run(&run);

    // The learner left a checkpoint; a new learner refuses to overwrite it,
    // resumes it with --resume, and refuses it once it is damaged.
    let checkpoint = run.dir.join(runfiles::CHECKPOINT_FILE);
    assert!(checkpoint.is_file(), "no checkpoint at shutdown");
    let updates = learner_total(&run.dir, "updates") as u64;
    let (status, log) = learner_on(&run.dir, &[]);
    assert!(
        status.is_some_and(|s| !s.success()),
        "overwrote a checkpoint:\n{log}"
    );
    assert!(log.contains("pass --resume"), "{log}");
    let (status, log) = learner_on(&run.dir, &["--resume"]);
    assert!(status.is_some_and(|s| s.success()), "resume failed:\n{log}");
    assert!(
        log.contains(&format!("updates={updates}")) && log.contains("resumed from"),
        "did not resume at update {updates}:\n{log}"
    );
    let mut bytes = std::fs::read(&checkpoint).expect("checkpoint");
    let middle = bytes.len() / 2;
    bytes[middle] ^= 0xff;
    std::fs::write(&checkpoint, &bytes).expect("write");
    let (status, log) = learner_on(&run.dir, &["--resume", "--metrics-interval-s", "1"]);
    assert!(
        status.is_some_and(|s| !s.success()),
        "resumed a corrupt checkpoint:\n{log}"
    );
    assert!(
        log.contains(runfiles::CHECKPOINT_FILE) && log.contains("corrupt"),
        "{log}"
    );
}

/// The small sweep learner on `dir` under a run id of its own (`name`
/// and this test process's pid), its output into `log_path`.
fn learner_command(dir: &std::path::Path, name: &str, log_path: &std::path::Path) -> Command {
    let log = std::fs::File::create(log_path).expect("log");
    let mut command = Command::new(workspace_bin("learner"));
    command
        .args([
            "--config",
            "tests/fixtures/sweep-small.toml",
            "--cpu",
            "--run-dir",
        ])
        .arg(dir)
        .args(["--run-id", &format!("{name}-{}", std::process::id())])
        .current_dir(repo_root())
        .stdout(log.try_clone().expect("log"))
        .stderr(log);
    command
}

/// Runs the learner on `dir` for a moment (or until it exits), then SIGINT.
fn learner_on(dir: &std::path::Path, extra: &[&str]) -> (Option<std::process::ExitStatus>, String) {
    let log_path = dir.join(format!("learner-again-{}.log", extra.len()));
    let mut child = learner_command(dir, "resume", &log_path)
        .args(extra)
        .spawn()
        .expect("start learner");
    std::thread::sleep(Duration::from_secs(3));
    signal(&child, libc::SIGINT);
    let status = wait_with_timeout(&mut child, Duration::from_secs(30));
    (
        status,
        std::fs::read_to_string(&log_path).unwrap_or_default(),
    )
}

#[test]
fn a_stop_sent_while_a_process_starts_waits_for_its_handlers_and_is_clean() {
    // How launch and experiments start every process of the workspace.
    let dir = scratch_dir("e2e-early-stop");
    let log_path = dir.join("learner.log");
    let mut command = learner_command(&dir, "early-stop", &log_path);
    shm_schemas::signal::hold_until_installed(&mut command);
    let mut child = command.spawn().expect("start learner");
    // At once: the learner is still loading libtorch, long before its
    // main installs the handlers. Unheld, SIGTERM kills it outright.
    signal(&child, libc::SIGTERM);
    let status = wait_with_timeout(&mut child, Duration::from_secs(60)).expect("it stops");
    let log = std::fs::read_to_string(&log_path).unwrap_or_default();
    assert!(status.success(), "{status}:\n{log}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn two_runs_on_one_host_stay_apart() {
    let mut a = launch("two-runs-a", &["--samples", "150"]);
    let mut b = launch("two-runs-b", &["--samples", "150"]);
    for run in [&mut a, &mut b] {
        let status = wait_with_timeout(&mut run.child, Duration::from_secs(90)).expect("ends");
        let log = std::fs::read_to_string(run.dir.join("launch.log")).unwrap_or_default();
        assert!(status.success(), "launch exited {status}:\n{log}");
    }
    // Each learner counted exactly its own actor's transitions.
    check_run(&a);
    check_run(&b);
}

/// The sweep task file with the small learner of the fixture, so the
/// learner keeps up on a loaded 2-core machine.
fn sweep_with_small_learner(dir: &std::path::Path) -> std::path::PathBuf {
    with_small_learner("sweep", dir)
}

/// The learner's `transitions` once it reaches `at_least`, or where it
/// stands after `timeout` (0 before the learner's first row).
fn transitions_reaching(dir: &std::path::Path, at_least: f64, timeout: Duration) -> f64 {
    let now = || {
        runfiles::metrics::last_value(&dir.join(runfiles::METRICS_FILE), "transitions")
            .unwrap_or(0.0)
    };
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline && now() < at_least {
        std::thread::sleep(Duration::from_millis(250));
    }
    now()
}

#[test]
fn a_killed_reward_server_comes_back_on_its_address_and_the_run_goes_on() {
    let dir = scratch_dir("e2e-restart-reward");
    let task = sweep_with_small_learner(&dir);
    let mut child = spawn_launch(&task, &dir, &["--duration", "90"]);
    let log = dir.join("reward-server.log");
    let before = transitions_reaching(&dir, 20.0, Duration::from_secs(60));
    assert!(before >= 20.0, "the run produced {before} transitions");
    let pid = pid_of("reward-server", &task).expect("the reward server runs");
    // SAFETY: kill(2) on a process this test's launch started.
    unsafe { libc::kill(pid, libc::SIGKILL) };
    let deadline = Instant::now() + Duration::from_secs(30);
    while Instant::now() < deadline && listened_on(&log).len() < 2 {
        std::thread::sleep(Duration::from_millis(250));
    }
    let addresses = listened_on(&log);
    assert_eq!(addresses.len(), 2, "restarted once: {addresses:?}");
    assert_eq!(addresses[0], addresses[1], "on the address the actors know");
    // Rewards again, so transitions again.
    let after = transitions_reaching(&dir, before + 20.0, Duration::from_secs(45));
    signal(&child, libc::SIGINT);
    let status = wait_with_timeout(&mut child, Duration::from_secs(90)).expect("launch stops");
    let launch_log = std::fs::read_to_string(dir.join("launch.log")).unwrap_or_default();
    assert!(
        after >= before + 20.0,
        "no practice after the restart: {before} -> {after}\n{launch_log}"
    );
    assert!(status.success(), "launch exited {status}:\n{launch_log}");
}

#[test]
fn ctrl_c_to_the_whole_process_group_is_a_clean_stop_in_order() {
    let dir = scratch_dir("e2e-group-sigint");
    let task = sweep_with_small_learner(&dir);
    let mut child = spawn_launch(&task, &dir, &["--duration", "90"]);
    transitions_reaching(&dir, 10.0, Duration::from_secs(60));
    // What a terminal does on Ctrl-C: SIGINT to launch's process group.
    let group = libc::pid_t::try_from(child.id()).expect("pid");
    // SAFETY: kill(2) on the process group of a child this test started.
    unsafe { libc::kill(-group, libc::SIGINT) };
    let status = wait_with_timeout(&mut child, Duration::from_secs(90)).expect("launch stops");
    let launch_log = std::fs::read_to_string(dir.join("launch.log")).unwrap_or_default();
    assert!(status.success(), "launch exited {status}:\n{launch_log}");
    assert!(!launch_log.contains("exited early"), "{launch_log}");
    let stopped: Vec<usize> = ["actor-spot-1", "learner", "robot-bridge"]
        .iter()
        .map(|name| {
            launch_log
                .find(&format!("{name} stopped cleanly"))
                .unwrap_or_else(|| panic!("{name} did not stop cleanly:\n{launch_log}"))
        })
        .collect();
    assert!(
        stopped.windows(2).all(|w| w[0] < w[1]),
        "actors first, servers last:\n{launch_log}"
    );
}

#[test]
fn experiments_stopped_by_sigterm_stops_its_run_and_keeps_the_finished_cells() {
    let out = scratch_dir("e2e-experiments-stop");
    // Both tables at one budget (a row is kept across invocations only at
    // its own), far beyond the test; the first caps each run's time.
    let table2 = |modes: &str, max_minutes: &str| {
        [
            "table2",
            "--tasks",
            "sweep",
            "--modes",
            modes,
            "--samples",
            "100000",
            "--eval-episodes",
            "1",
            "--max-minutes",
            max_minutes,
            "--out",
            &out.display().to_string(),
        ]
        .map(str::to_owned)
    };
    let rows = || -> Vec<(String, String)> {
        json(&out.join("table2.json"))["rows"]
            .as_array()
            .expect("rows")
            .iter()
            .map(|r| (r["task"].to_string(), r["mode"].to_string()))
            .collect()
    };
    let sweep = |mode: &str| ("\"sweep\"".to_owned(), format!("\"{mode}\""));
    // A first table: ours trains for 15 s.
    let mut first = spawn_logged(
        "experiments",
        table2("only-prior,ours", "0.25"),
        &out.join("experiments-first.log"),
    );
    let status = wait_with_timeout(&mut first, Duration::from_secs(120)).expect("it ends");
    let first_log = std::fs::read_to_string(out.join("experiments-first.log")).unwrap_or_default();
    assert!(status.success(), "{status}:\n{first_log}");
    assert_eq!(rows(), [sweep("only-prior"), sweep("ours")]);
    assert_eq!(json(&out.join("table2.json"))["profile"], "state");
    // One table holds one profile: the ablation without the object is
    // refused into it, naming both, before anything runs.
    let mixed = Command::new(workspace_bin("experiments"))
        .args(table2("ours", "0.25"))
        .args(["--profile", "proprio"])
        .output()
        .expect("experiments runs");
    let err = String::from_utf8_lossy(&mixed.stderr);
    assert_eq!(mixed.status.code(), Some(2), "{err}");
    assert!(
        err.contains("--profile proprio") && err.contains("rows of the state profile"),
        "{err}"
    );
    assert_eq!(rows(), [sweep("only-prior"), sweep("ours")]);
    // Ours again into the same table, uncapped (its row would be replaced
    // when it finished): its training is under way when the signal comes.
    let mut child = spawn_logged(
        "experiments",
        table2("ours", "60"),
        &out.join("experiments.log"),
    );
    let second = out.join("runs/sweep/ours-seed0/train");
    // Its launch runs once the first table's folders were cleared.
    let deadline = Instant::now() + Duration::from_secs(60);
    while Instant::now() < deadline && pid_of("launch", &second).is_none() {
        std::thread::sleep(Duration::from_millis(50));
    }
    // Practising: past every process's start-up.
    let reached = transitions_reaching(&second, 1.0, Duration::from_secs(180));
    let log = || std::fs::read_to_string(out.join("experiments.log")).unwrap_or_default();
    assert!(
        reached >= 1.0,
        "the second cell never practised:\n{}",
        log()
    );
    let launch = pid_of("launch", &second).expect("its launch runs");
    // To experiments alone, as `kill PID` or a scheduler does: launch does
    // not see it unless experiments passes it on.
    signal(&child, libc::SIGTERM);
    let status = wait_with_timeout(&mut child, Duration::from_secs(90)).expect("experiments stops");
    assert_eq!(status.code(), Some(130), "{}", log());
    assert!(log().contains("sweep ours seed 0 was stopped"), "{}", log());
    assert!(log().contains("its earlier row went"), "{}", log());
    for (name, pid) in [
        ("launch", Some(launch)),
        ("actor", pid_of("actor", &second)),
    ] {
        assert!(
            pid.is_none_or(|p| std::fs::metadata(format!("/proc/{p}")).is_err()),
            "{name} still runs"
        );
    }
    let launch_log = std::fs::read_to_string(second.join("launch.log")).unwrap_or_default();
    assert!(
        ["actor-spot-1", "learner"]
            .iter()
            .all(|name| launch_log.contains(&format!("{name} stopped cleanly")))
            && !launch_log.contains("killed"),
        "{launch_log}"
    );
    // The finished cell of the first table is kept; the stopped one is
    // gone, its earlier row with it (its run folders were cleared).
    assert_eq!(rows(), [sweep("only-prior")]);
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn the_sweep_task_learns_end_to_end_in_the_playpen() {
    let dir = scratch_dir("e2e-playpen");
    let task = sweep_with_small_learner(&dir);
    let mut child = spawn_launch(&task, &dir, &[]);
    // Run until the resetting robot has done a reset cycle (the sweeper
    // asks for one after each success and each goal cycle), then SIGINT.
    let deadline = Instant::now() + Duration::from_secs(150);
    let resets_done = |dir: &std::path::Path| {
        std::fs::read_to_string(dir.join("actor-spot-2.log"))
            .map(|l| l.matches("reset done").count() + l.matches("bag put back").count())
            .unwrap_or(0)
    };
    while Instant::now() < deadline && resets_done(&dir) == 0 {
        std::thread::sleep(Duration::from_millis(500));
    }
    std::thread::sleep(Duration::from_secs(5));
    interrupt_launch(
        &mut child,
        &dir,
        Duration::from_secs(90),
        &[
            "robot-bridge",
            "reward-server",
            "learner",
            "actor-spot-1",
            "actor-spot-2",
        ],
    );
    let sweeper = json(&dir.join(runfiles::actor_summary_file("spot-1")));
    let resetter = json(&dir.join(runfiles::actor_summary_file("spot-2")));
    // Transitions: sent = received, nothing dropped, rejected or lost.
    let sent = sweeper["sent"].as_u64().expect("sent");
    let received = learner_total(&dir, "transitions") as u64;
    assert!(sent > 50, "too few transitions: {sent}\n{sweeper}");
    assert_eq!(sweeper["dropped"].as_u64(), Some(0));
    assert_eq!(
        (
            received,
            learner_total(&dir, "rejected") as u64,
            learner_total(&dir, "lost") as u64
        ),
        (sent, 0, 0),
        "sent = received + drops, drops = 0"
    );
    // Rewards came from the reward server: episodes were scored, and the
    // actor never scored a step it could not get a reward for.
    assert!(
        sweeper["episodes"].as_u64().expect("episodes") >= 3,
        "{sweeper}"
    );
    let reward_log = std::fs::read_to_string(dir.join("reward-server.log")).unwrap_or_default();
    assert!(reward_log.contains("listening on"), "{reward_log}");
    assert!(learner_total(&dir, "episodes") >= 3.0);
    // Weights went out and the actor acts with a newer version.
    assert!(learner_total(&dir, "updates") > 0.0, "the learner trained");
    assert!(
        sweeper["weights_version"]
            .as_u64()
            .expect("weights_version")
            > 0,
        "the actor applied no weights newer than the initial ones: {sweeper}"
    );
    // The resetting robot completed a reset cycle in the shared world.
    assert!(
        resetter["resets"].as_u64().expect("resets") >= 1,
        "the reset robot completed no reset: {resetter}"
    );
    let rows = runfiles::metrics::Metrics::read(&dir.join(runfiles::METRICS_FILE))
        .unwrap_or_else(|e| panic!("{e}"))
        .rows();
    assert!(rows > 2, "metrics.csv has {rows} rows");
    let text = check_diagnosis(&dir, sweeper["episodes"].as_u64().expect("episodes"));
    // diagnose counts the resets the actors' summaries hold.
    let count = |v: &serde_json::Value, k: &str| v[k].as_u64().expect(k);
    let tried = count(&resetter, "resets") + count(&resetter, "reset_failures");
    assert!(
        text.contains(&format!("spot-2 (reset): resets {tried}, failed ")),
        "{text}"
    );
    assert!(text.contains("spot-1 (learn): resets "), "{text}");
}

/// The run's episode records agree with the actor's counts, every episode
/// that ran to its end is terminal for the learner (only one cut short
/// bootstraps), and `diagnose` draws its figures; what it printed.
fn check_diagnosis(dir: &std::path::Path, episodes: u64) -> String {
    use runfiles::record::{EndReason, TdEnd};
    let records =
        runfiles::record::read_records(&dir.join(runfiles::episode_records_file("spot-1")))
            .unwrap_or_else(|e| panic!("{e}"));
    let ended = |r: &&runfiles::record::EpisodeRecord| {
        matches!(
            r.end,
            Some(EndReason::Success | EndReason::TimeLimit | EndReason::EarlyStop)
        )
    };
    assert_eq!(records.iter().filter(ended).count() as u64, episodes);
    for r in records.iter().filter(ended) {
        assert_eq!(r.td_end, Some(TdEnd::Terminal), "{r:?}");
        assert_eq!(r.controllers.len(), r.rewards.len());
        assert_eq!(r.distance_m.len(), r.rewards.len());
    }
    for r in records
        .iter()
        .filter(|r| r.end == Some(EndReason::LostDetection))
    {
        assert_ne!(r.td_end, Some(TdEnd::Terminal), "{r:?}");
    }
    let learner_episodes = runfiles::metrics::Metrics::read(&dir.join(runfiles::EPISODES_FILE))
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(learner_episodes.rows() as u64 >= episodes.min(1));
    // Every record is a point of the robot's TensorBoard scalars too.
    let tb = tensorboard_scalars(dir);
    for tag in ["spot-1/return", "spot-1/success", "spot-1/prior_share"] {
        assert_eq!(
            tb[tag]["points"].as_u64(),
            Some(records.len() as u64),
            "{tag}: {tb}"
        );
    }
    let out = Command::new(workspace_bin("diagnose"))
        .arg(dir)
        .output()
        .expect("diagnose runs");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "diagnose failed: {text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.contains("per 100 episodes"), "{text}");
    for f in ["ends-spot-1.png", "distance-spot-1.png", "q_vs_return.png"] {
        assert!(
            dir.join(runfiles::DIAGNOSE_DIR).join(f).is_file(),
            "diagnose drew no {f}:\n{text}"
        );
    }
    text.into_owned()
}

#[test]
fn an_actor_against_a_stopped_reward_server_sends_no_transition() {
    let dir = scratch_dir("e2e-no-reward");
    let task = sweep_with_small_learner(&dir);
    let run_id = format!("no-reward-{}", std::process::id());
    let spawn = |bin: &str, args: &[&str], log: &str| spawn_logged(bin, args, &dir.join(log));
    let task_arg = task.to_str().expect("utf-8 path");
    let dir_arg = dir.to_str().expect("utf-8 path");
    let mut bridge = Command::new(workspace_bin("robot-bridge"))
        .args(["sim", "--config", task_arg, "--listen", "127.0.0.1:0"])
        .stdout(Stdio::piped())
        .spawn()
        .expect("bridge");
    let lines = forward_lines(bridge.stdout.take().expect("stdout"));
    let addr = wait_for(&lines, "robot-bridge: listening on ")
        .trim_start_matches("robot-bridge: listening on ")
        .to_owned();
    // A port nobody listens on: the reward server is down.
    let dead = std::net::TcpListener::bind("127.0.0.1:0").expect("port");
    let dead_addr = dead.local_addr().expect("addr").to_string();
    drop(dead);
    let mut learner = spawn(
        "learner",
        &[
            "--config",
            task_arg,
            "--cpu",
            "--run-dir",
            dir_arg,
            "--run-id",
            &run_id,
        ],
        "learner.log",
    );
    let mut actor = spawn(
        "actor",
        &[
            "--config",
            task_arg,
            "--robot",
            "spot-1",
            "--role",
            "learn",
            "--run-id",
            &run_id,
            "--run-dir",
            dir_arg,
            "--bridge",
            &addr,
            "--reward",
            &dead_addr,
        ],
        "actor.log",
    );
    std::thread::sleep(Duration::from_secs(12));
    for child in [&actor, &learner, &bridge] {
        signal(child, libc::SIGINT);
    }
    for child in [&mut actor, &mut learner, &mut bridge] {
        let status = wait_with_timeout(child, Duration::from_secs(30)).expect("stops");
        assert!(status.success(), "exit {status}");
    }
    let summary = json(&dir.join(runfiles::actor_summary_file("spot-1")));
    assert_eq!(summary["sent"].as_u64(), Some(0), "{summary}");
    assert_eq!(learner_total(&dir, "transitions"), 0.0);
    let log = std::fs::read_to_string(dir.join("actor.log")).unwrap_or_default();
    assert!(
        log.contains(&format!("reward server at {dead_addr} unavailable")),
        "the outage is not reported by address:\n{log}"
    );
    assert!(
        summary["skipped"].as_u64().expect("skipped") >= 1,
        "{summary}"
    );
}

/// Evaluates the policy TRAIN/policy.safetensors for `episodes` episodes
/// in DIR/eval; returns the learning robot's eval summary.
fn evaluate_saved_policy(
    dir: &std::path::Path,
    task: &std::path::Path,
    train: &std::path::Path,
    episodes: u32,
    extra: &[&str],
) -> serde_json::Value {
    let eval = dir.join("eval");
    let weights = train.join(runfiles::POLICY_FILE).display().to_string();
    let episodes = episodes.to_string();
    let mut args = vec!["--eval-episodes", &episodes, "--weights", &weights];
    args.extend_from_slice(extra);
    let (status, log) = launch_to_end(&eval, task, &args);
    assert!(status.success(), "eval exited {status}:\n{log}");
    assert!(!eval.join("learner.log").exists(), "eval starts no learner");
    let actor_log = std::fs::read_to_string(eval.join("actor-spot-1.log")).unwrap_or_default();
    assert!(actor_log.contains("loaded from file"), "{actor_log}");
    let summary = json(&eval.join(runfiles::eval_summary_file("spot-1")));
    assert_eq!(summary["sent"].as_u64(), Some(0), "eval sends nothing");
    assert!(summary["eval_success_rate"].as_f64().is_some(), "{summary}");
    summary
}

#[test]
fn offline_rl_trains_on_prior_data_alone_and_its_saved_policy_is_evaluated() {
    let dir = scratch_dir("e2e-offline");
    let task = with_small_learner("chair-tablecorner", &dir);
    // Training: the prior collects, every transition lands in the prior
    // buffer, the run stops by itself at the sample budget.
    let (train, log) = train_until_done(
        &dir,
        &task,
        &[
            "--mode",
            "offline-rl",
            "--samples",
            "80",
            "--duration",
            "120",
        ],
    );
    assert!(log.contains("80 samples reached"), "{log}");
    assert!(learner_total(&train, "transitions") >= 80.0);
    assert_eq!(
        learner_total(&train, "online_buffer"),
        0.0,
        "no online data"
    );
    assert!(learner_total(&train, "prior_buffer") >= 80.0);
    assert!(
        learner_total(&train, "updates") > 0.0,
        "the learner trained offline"
    );
    let version = json(&train.join(runfiles::POLICY_JSON_FILE))["version"]
        .as_u64()
        .expect("version");
    assert_eq!(version as f64, learner_total(&train, "updates"));
    // Evaluation of that policy: no learner, nothing sent, K attempts.
    let summary = evaluate_saved_policy(&dir, &task, &train, 2, &["--mode", "offline-rl"]);
    let attempts = ["episodes", "skipped", "truncated_no_reward"]
        .iter()
        .map(|k| summary[*k].as_u64().expect("count"))
        .sum::<u64>();
    assert_eq!(attempts, 2, "{summary}");
    assert_eq!(
        summary["weights_version"].as_u64(),
        Some(version),
        "{summary}"
    );
    // A policy method without weights to evaluate is refused up front.
    let (status, log) = launch_to_end(
        &dir.join("refused"),
        &task,
        &["--mode", "ours", "--eval-episodes", "2"],
    );
    assert!(!status.success());
    assert!(log.contains("--weights"), "{log}");
    // A missing weights file and an unknown profile are named before
    // anything starts.
    let (status, log) = launch_to_end(
        &dir.join("refused-file"),
        &task,
        &[
            "--eval-episodes",
            "2",
            "--weights",
            "/nonexistent/policy.safetensors",
        ],
    );
    assert!(!status.success());
    assert!(
        log.contains("/nonexistent/policy.safetensors: no such file"),
        "{log}"
    );
    let (status, log) = launch_to_end(&dir.join("refused-profile"), &task, &["--profile", "rgbd"]);
    assert!(!status.success());
    assert!(log.contains("--profile \"rgbd\""), "{log}");
    assert!(
        !dir.join("refused-profile/learner.log").exists(),
        "nothing started"
    );
}

#[test]
fn the_pixel_profile_carries_the_image_set_from_the_playpen_to_the_learner_and_back() {
    let dir = scratch_dir("e2e-pixels");
    let task = with_small_learner("chair-tablecorner", &dir);
    // Small images keep the conv encoders cheap on a CPU.
    let text = std::fs::read_to_string(&task).expect("task");
    let text = text
        .replace("image_px = 64", "image_px = 32")
        .replace("third_person_px = 64", "third_person_px = 32");
    std::fs::write(&task, text).expect("task");
    let (train, log) = train_until_done(
        &dir,
        &task,
        &[
            "--profile",
            "pixels",
            "--samples",
            "90",
            "--duration",
            "140",
        ],
    );
    assert!(log.contains("pixels observations"), "{log}");
    assert!(!log.contains("restarting"), "a process crashed:\n{log}");
    // Every transition's frames were accepted: none refused by replay,
    // rejected by the transport or lost.
    assert!(learner_total(&train, "transitions") >= 90.0);
    for column in ["refused", "rejected", "lost"] {
        assert_eq!(learner_total(&train, column), 0.0, "{column}");
    }
    assert!(
        learner_total(&train, "updates") > 0.0,
        "the learner trained on images"
    );
    let learner_log = std::fs::read_to_string(train.join("learner.log")).unwrap_or_default();
    assert!(
        learner_log.contains("ego_front_left 32x32"),
        "{learner_log}"
    );
    // The actor acted with published weights through its image encoders.
    let actor = json(&train.join(runfiles::actor_summary_file("spot-1")));
    assert!(
        actor["weights_version"].as_u64().expect("version") > 0,
        "{actor}"
    );
    evaluate_saved_policy(&dir, &task, &train, 1, &["--profile", "pixels"]);
}
