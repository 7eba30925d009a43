//! The card's commands as written, over real processes: in a folder
//! where no run was started, `actor --robot spot-2 --role reset` and
//! `learner --cpu` say there is no run to join; `learner --config TASK`
//! starts one in `runs/` and points `runs/latest` at it, and the actors,
//! given nothing but their robot and role, join it (the task file and the
//! run id from its manifest) and train through the robot bridge and the
//! reward server.

// A failed expectation is a failed test: panicking is the point here.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use autopractice_tests::{
    ServerProcess, json, scratch_dir, signal, wait_with_timeout, with_small_learner, workspace_bin,
};

/// `bin ARGS` started in `dir` (where `runs/` is), its output in
/// `dir/<log>`.
fn start_in(dir: &Path, bin: &str, args: &[&str], log: &str) -> Child {
    let log = std::fs::File::create(dir.join(log)).unwrap();
    Command::new(workspace_bin(bin))
        .args(args)
        .current_dir(dir)
        .stdin(Stdio::null())
        .stdout(log.try_clone().unwrap())
        .stderr(log)
        .spawn()
        .unwrap()
}

fn server(bin: &str, first: &[&str], task: &Path) -> ServerProcess {
    let mut command = Command::new(workspace_bin(bin));
    command
        .args(first)
        .arg("--config")
        .arg(task)
        .args(["--listen", "127.0.0.1:0"]);
    ServerProcess::start(command, bin)
}

#[test]
fn the_cards_commands_start_a_run_and_the_actors_join_it_with_no_other_flags() {
    let dir = scratch_dir("card");
    for (bin, args) in [
        ("actor", &["--robot", "spot-2", "--role", "reset"][..]),
        ("learner", &["--cpu"][..]),
    ] {
        let out = Command::new(workspace_bin(bin))
            .args(args)
            .current_dir(&dir)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{bin} {args:?}: {err}");
        assert!(
            err.contains("no run to join") && err.contains("runs/latest"),
            "{bin} {args:?}: {err}"
        );
    }
    assert!(!dir.join("runs").exists(), "a failed join makes no folder");

    let base = with_small_learner("sweep", &dir);
    let bridge = server("robot-bridge", &["sim"], &base);
    let reward = server("reward-server", &[], &base);
    // The task file a lab writes: [actor] names where its servers listen.
    let text = std::fs::read_to_string(&base)
        .unwrap()
        .replace(
            "bridge = \"127.0.0.1:50061\"",
            &format!("bridge = \"{}\"", bridge.addr()),
        )
        .replace(
            "reward = \"127.0.0.1:50062\"",
            &format!("reward = \"{}\"", reward.addr()),
        );
    assert!(text.contains(bridge.addr()) && text.contains(reward.addr()));
    std::fs::write(dir.join("sweep.toml"), text).unwrap();

    let mut learner = start_in(
        &dir,
        "learner",
        &["--config", "sweep.toml", "--cpu"],
        "learner.log",
    );
    let latest = dir.join("runs/latest");
    let started = Instant::now();
    while !latest.join(runfiles::manifest::MANIFEST_FILE).is_file() {
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "the learner started no run:\n{}",
            std::fs::read_to_string(dir.join("learner.log")).unwrap_or_default()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let mut reset = start_in(
        &dir,
        "actor",
        &["--robot", "spot-2", "--role", "reset"],
        "actor-spot-2.log",
    );
    let mut learn = start_in(
        &dir,
        "actor",
        &["--robot", "spot-1", "--role", "learn", "--episodes", "2"],
        "actor-spot-1.log",
    );
    let status = wait_with_timeout(&mut learn, Duration::from_secs(240)).expect("it ends");
    assert!(
        status.success(),
        "actor spot-1 exited {status}:\n{}",
        std::fs::read_to_string(dir.join("actor-spot-1.log")).unwrap_or_default()
    );
    // Until the learner has taken in what the actor sent.
    let run = std::fs::canonicalize(&latest).unwrap();
    let sent = json(&run.join(runfiles::actor_summary_file("spot-1")))["sent"]
        .as_u64()
        .unwrap();
    assert!(sent > 0, "spot-1 sent nothing");
    let metrics = run.join(runfiles::METRICS_FILE);
    let started = Instant::now();
    while runfiles::metrics::last_value(&metrics, "transitions").unwrap_or(0.0) < sent as f64 {
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "the learner did not take in the {sent} transitions spot-1 sent (another run id?)"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    for child in [&reset, &learner] {
        signal(child, libc::SIGINT);
    }
    for (name, child) in [("actor spot-2", &mut reset), ("learner", &mut learner)] {
        let status = wait_with_timeout(child, Duration::from_secs(30)).expect("stops");
        assert!(status.success(), "{name} exited {status}");
    }
    assert!(bridge.stop(libc::SIGINT).success());
    assert!(reward.stop(libc::SIGINT).success());

    let name = run.file_name().unwrap().to_string_lossy().into_owned();
    assert!(
        name.ends_with("-sweep") && name.starts_with(|c: char| c.is_ascii_digit()),
        "{name}"
    );
    let manifest = runfiles::manifest::Manifest::read(&run).unwrap();
    assert_eq!(
        (
            manifest.run_id.as_str(),
            manifest.task.as_str(),
            manifest.task_file.as_str()
        ),
        (name.as_str(), "sweep", "sweep.toml")
    );
    assert_eq!(
        json(&run.join(runfiles::actor_summary_file("spot-1")))["episodes"].as_u64(),
        Some(2)
    );
    assert!(run.join(runfiles::actor_summary_file("spot-2")).is_file());
    std::fs::remove_dir_all(&dir).ok();
}
