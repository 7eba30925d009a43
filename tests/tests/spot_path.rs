//! Whole runs through the Spot path, started by `launch TASK
//! --spot-emulator`: actor → `robot-bridge spot` → the Spot API over TLS
//! → `robot-bridge spot-emulator` → the playpen. Two robots train on
//! sweep, with rewards scored and weights applied; the prior alone
//! evaluates on chair-tablecorner as often successfully as on the direct
//! playpen path, over the same seed.

// A failed expectation is a failed test: panicking is the point here.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::{Duration, Instant};

use autopractice_tests::{
    interrupt_launch, json, launch_to_end, scratch_dir, spawn_launch, task_file, with_small_learner,
};

fn learner_total(dir: &std::path::Path, column: &str) -> f64 {
    runfiles::metrics::last_value(&dir.join(runfiles::METRICS_FILE), column).unwrap_or(0.0)
}

fn log(dir: &std::path::Path, name: &str) -> String {
    std::fs::read_to_string(dir.join(format!("{name}.log"))).unwrap_or_default()
}

#[test]
fn two_robots_train_on_sweep_through_the_spot_path() {
    let dir = scratch_dir("spot-path-sweep");
    let task = with_small_learner("sweep", &dir);
    let mut child = spawn_launch(&task, &dir, &["--spot-emulator"]);
    // Until the learner trained, the sweeper acted with its weights and
    // the resetting robot was asked for a reset (real time: about two
    // minutes; weights are taken at an episode's start, and a reset's
    // walks hold the next start back).
    let deadline = Instant::now() + Duration::from_secs(300);
    while Instant::now() < deadline
        && !(learner_total(&dir, "updates") > 0.0
            && log(&dir, "actor-spot-1").contains("first policy weights applied")
            && log(&dir, "actor-spot-2").contains("resetting the bag"))
    {
        std::thread::sleep(Duration::from_millis(500));
    }
    std::thread::sleep(Duration::from_secs(10));
    interrupt_launch(
        &mut child,
        &dir,
        Duration::from_secs(90),
        &[
            "spot-emulator",
            "robot-bridge",
            "reward-server",
            "learner",
            "actor-spot-1",
            "actor-spot-2",
        ],
    );
    // Each robot was readied through the Spot API and sat down at the end.
    let bridge = log(&dir, "robot-bridge");
    for robot in ["spot-1", "spot-2"] {
        for said in [
            "powered, standing, localised",
            "sat down, powered off, lease returned",
        ] {
            assert!(
                bridge.contains(&format!("{robot}: {said}")),
                "{robot}: {said}?\n{bridge}"
            );
        }
    }
    let emulator = log(&dir, "spot-emulator");
    for robot in ["spot-1", "spot-2"] {
        assert!(
            emulator.contains(&format!("{robot}: safe power-off")),
            "{robot} was not sat down before its power was cut:\n{emulator}"
        );
    }
    let sweeper = json(&dir.join(runfiles::actor_summary_file("spot-1")));
    let sent = sweeper["sent"].as_u64().expect("sent");
    assert!(sent > 50, "too few transitions: {sent}\n{sweeper}");
    assert_eq!(sweeper["dropped"].as_u64(), Some(0));
    assert_eq!(
        (
            learner_total(&dir, "transitions") as u64,
            learner_total(&dir, "rejected") as u64,
            learner_total(&dir, "lost") as u64
        ),
        (sent, 0, 0),
        "sent = received, nothing rejected or lost"
    );
    // Rewards were scored on the emulated cameras' frames.
    assert!(
        sweeper["episodes"].as_u64().expect("episodes") >= 3,
        "{sweeper}"
    );
    assert_eq!(
        sweeper["truncated_no_reward"].as_u64(),
        Some(0),
        "{sweeper}"
    );
    // The learner trained and the sweeper acts with its weights.
    assert!(learner_total(&dir, "updates") > 0.0, "the learner trained");
    assert!(
        sweeper["weights_version"]
            .as_u64()
            .expect("weights_version")
            > 0,
        "no weights applied: {sweeper}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// The prior alone's evaluation of chair-tablecorner: its success rate.
fn prior_success(test: &str, extra: &[&str], episodes: u32) -> f64 {
    let dir = scratch_dir(test);
    let episodes = episodes.to_string();
    let mut args = vec![
        "--mode",
        "only-prior",
        "--eval-episodes",
        &episodes,
        "--seed",
        "7",
        "--no-record",
    ];
    args.extend_from_slice(extra);
    let (status, launch_log) = launch_to_end(&dir, &task_file("chair-tablecorner"), &args);
    assert!(status.success(), "launch exited {status}:\n{launch_log}");
    let summary = json(&dir.join("eval-spot-1.json"));
    let rate = summary["eval_success_rate"].as_f64().expect("rate");
    std::fs::remove_dir_all(&dir).ok();
    rate
}

#[test]
fn the_prior_succeeds_through_the_spot_path_as_often_as_in_the_playpen() {
    // Ten episodes each, from the protocol's starts of one seed. The
    // playpen's fast clock makes its run repeatable; the Spot path runs
    // in real time, its commands at the wall's pace, so its episodes
    // differ from run to run. At the prior's ~0.85, ten episodes give a
    // standard error of about 0.11: 0.3 is more than 2.5 of them.
    let direct = prior_success("spot-path-eval-direct", &[], 10);
    let spot = prior_success("spot-path-eval-spot", &["--spot-emulator"], 10);
    assert!(direct >= 0.5, "the prior alone in the playpen: {direct}");
    assert!(
        (spot - direct).abs() <= 0.3,
        "through the Spot path {spot}, in the playpen {direct}"
    );
}
