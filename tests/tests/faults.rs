//! Faults during a run, over real processes started by `launch`: a learner
//! killed with SIGKILL again and again loses nothing an actor sent (its
//! journal and the actors' second delivery), and the run goes on.

// A failed expectation is a failed test: panicking is the point here.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::{Duration, Instant};

use autopractice_tests::{
    json, pid_of, repo_root, scratch_dir, signal, spawn_launch, wait_with_timeout,
};

/// launch's `supervise::HEALTHY_AFTER`: a process up this long has its
/// restart count start over.
const HEALTHY_AFTER: Duration = Duration::from_secs(10);

fn transitions(dir: &std::path::Path) -> f64 {
    runfiles::metrics::last_value(&dir.join(runfiles::METRICS_FILE), "transitions").unwrap_or(0.0)
}

/// Waits until the learner's metrics say at least `n` transitions.
fn reaching(dir: &std::path::Path, n: f64, timeout: Duration) -> f64 {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline && transitions(dir) < n {
        std::thread::sleep(Duration::from_millis(100));
    }
    transitions(dir)
}

#[test]
fn a_learner_killed_again_and_again_loses_nothing_an_actor_sent() {
    let dir = scratch_dir("faults-learner-kill");
    // A copy of the fixture under this test's own name: `pid_of` finds
    // this run's learner, not another test's. Checkpoints far apart: most
    // kills come before the next one, so the journal carries the data.
    let fixture = std::fs::read_to_string(repo_root().join("tests/fixtures/sweep-small.toml"))
        .expect("fixture");
    let task = dir.join("sweep-kill.toml");
    std::fs::write(
        &task,
        fixture.replace("[learner]\n", "[learner]\ncheckpoint_every = 100000\n"),
    )
    .expect("task");
    let mut child = spawn_launch(&task, &dir, &["--synthetic", "--duration", "400"]);
    let mut seen = reaching(&dir, 40.0, Duration::from_secs(60));
    assert!(seen >= 40.0, "the run produced {seen} transitions");
    // The target: ten kills in one run, each at another point.
    let kills = 10;
    let mut delays = [1_700u64, 400, 2_900, 900, 2_300].into_iter().cycle();
    for k in 0..kills {
        let pid = pid_of("learner", &task).expect("the learner runs");
        // SAFETY: kill(2) on a process this test's launch started.
        unsafe { libc::kill(pid, libc::SIGKILL) };
        // Back, resumed, and taking new transitions again.
        let deadline = Instant::now() + Duration::from_secs(60);
        while Instant::now() < deadline && pid_of("learner", &task).is_none_or(|p| p == pid) {
            std::thread::sleep(Duration::from_millis(100));
        }
        let now = reaching(&dir, seen + 20.0, Duration::from_secs(60));
        assert!(
            now >= seen + 20.0,
            "kill {k}: no practice after it ({seen} -> {now})"
        );
        seen = now;
        // Past launch's healthy period, then a little more, so that the
        // kill falls at a different point of the learner's work each time.
        std::thread::sleep(HEALTHY_AFTER + Duration::from_millis(delays.next().expect("cycle")));
    }
    signal(&child, libc::SIGINT);
    let status = wait_with_timeout(&mut child, Duration::from_secs(60)).expect("launch stops");
    let log = std::fs::read_to_string(dir.join("launch.log")).unwrap_or_default();
    assert!(status.success(), "launch exited {status}:\n{log}");
    let sweeper = json(&dir.join(runfiles::actor_summary_file("spot-1")));
    let sent = sweeper["sent"].as_u64().expect("sent");
    let m = |c: &str| {
        runfiles::metrics::last_value(&dir.join(runfiles::METRICS_FILE), c)
            .unwrap_or_else(|e| panic!("{e}")) as u64
    };
    let learner_log = std::fs::read_to_string(dir.join("learner.log")).unwrap_or_default();
    assert_eq!(
        learner_log
            .matches("took in the journal's transitions")
            .count()
            + 1,
        learner_log.matches("learner starting").count(),
        "every restart resumed from the journal:\n{learner_log}"
    );
    assert_eq!(sweeper["unconfirmed"].as_u64(), Some(0), "{sweeper}");
    assert_eq!(
        (m("transitions"), m("lost")),
        (sent, 0),
        "every transition sent is in the learner's buffer: {sweeper}"
    );
}
