//! The update-to-data ratio held against a deliberately slow learner, over
//! real processes started by `launch` (a learner far slower than the
//! synthetic actor), when the actor waits per step and per episode.

// A failed expectation is a failed test: panicking is the point here.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::Mutex;

use autopractice_tests::{json, launch_to_end, repo_root, scratch_dir};

/// One slow learner at a time: two side by side on two cores halve each
/// other's speed, and the ratio at the stop is what they measure.
static TURN: Mutex<()> = Mutex::new(());

/// The sweep fixture with a deliberately slow learner (wide networks, big
/// batches: far slower than the synthetic actor's 200 steps a second) and
/// the actor waiting for it as `wait_for_learner` says.
fn with_slow_learner(dir: &std::path::Path, wait_for_learner: &str) -> std::path::PathBuf {
    let small = std::fs::read_to_string(repo_root().join("tests/fixtures/sweep-small.toml"))
        .expect("fixture");
    let start = small.find("\n[learner]").expect("[learner]");
    let text = format!(
        "{}\n[learner]\nbatch_size = 256\nutd = 2\ncritics = 10\nhidden = [384, 384]\n\
         min_q = 2\nwarmup = 32\ninsert_slack = 4\npublish_every = 2\nreplay_capacity = 10000\n\n\
         [actor]\nwait_for_learner = \"{wait_for_learner}\"\n",
        &small[..start]
    );
    let path = dir.join("sweep-slow-learner.toml");
    std::fs::write(&path, text).expect("write task");
    path
}

/// Runs the slow-learner fixture to `samples` and checks the ratio: every
/// metrics row owes at most `most_owed` updates, the run ends at the
/// configured 2 critic steps per transition (within 1 %), and the actor
/// waited. Returns the learning robot's summary.
fn slow_learner_run(test: &str, wait_for_learner: &str, most_owed: f64) -> serde_json::Value {
    let _turn = TURN
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let dir = scratch_dir(test);
    let task = with_slow_learner(&dir, wait_for_learner);
    let (status, log) = launch_to_end(&dir, &task, &["--synthetic", "--samples", "120"]);
    assert!(status.success(), "launch exited {status}:\n{log}");
    let m = runfiles::metrics::Metrics::read(&dir.join(runfiles::METRICS_FILE)).expect("metrics");
    let (n, u) = (
        m.series("transitions").expect("transitions"),
        m.series("updates").expect("updates"),
    );
    for (k, (n, u)) in n.iter().zip(u).enumerate() {
        let owed = (n - 32.0).max(0.0) - u;
        assert!(
            owed <= most_owed && owed >= 0.0,
            "row {k}: {n} transitions, {u} updates: {owed} owed (at most {most_owed})"
        );
    }
    let utd = m.last("achieved_utd").expect("achieved_utd");
    assert!(
        (utd - 2.0).abs() <= 0.02,
        "achieved UTD {utd} against the configured 2"
    );
    let sweeper = json(&dir.join(runfiles::actor_summary_file("spot-1")));
    assert!(
        sweeper["learner_waits"].as_u64().expect("learner_waits") > 0,
        "the actor never waited for the slow learner: {sweeper}"
    );
    sweeper
}

#[test]
fn a_slow_learner_holds_the_update_to_data_ratio_at_every_step() {
    // Waiting before each transition: the learner never owes more than
    // the slack (4), at any moment of the run.
    slow_learner_run("utd-step", "step", 4.0);
}

#[test]
fn a_slow_learner_holds_the_update_to_data_ratio_between_episodes() {
    // A real robot waits only between episodes: the learner may owe up to
    // the slack plus one episode (16 steps) within an episode, and the
    // actor waits at most once per episode.
    let sweeper = slow_learner_run("utd-episode", "episode", 4.0 + 16.0);
    let (waits, episodes) = (
        sweeper["learner_waits"].as_u64().expect("learner_waits"),
        sweeper["episodes"].as_u64().expect("episodes"),
    );
    assert!(
        waits <= episodes + 1,
        "{waits} waits in {episodes} episodes: an actor waited within an episode"
    );
}
