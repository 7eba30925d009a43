//! The playpen's fast clock against real time: the same outcomes, over
//! real processes. A binary of its own, so nothing else runs beside it:
//! real time is only itself on a machine the test has to itself (a loaded
//! CPU makes every step's sensing and acting late in simulated time).

// A failed expectation is a failed test: panicking is the point here.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::{Duration, Instant};

use autopractice_tests::{json, launch_to_end, repo_root, scratch_dir};

/// The prior alone evaluated for `episodes` episodes under `clock`; its
/// successes and the wall time.
fn prior_alone(test: &str, clock: &str, episodes: u32) -> (u64, Duration) {
    let dir = scratch_dir(test);
    // Real time at the wall's own pace: the actor's sensing and acting
    // (tens of milliseconds a step) is then small against the 0.5 s control
    // step, as on a robot. At the task file's x8 it is not: the prior alone
    // succeeded 6/12 at x8, 9/12 at x2 and 12/12 in fast mode (which has no
    // such latency), so a faster real-time clock measures this machine.
    let text = std::fs::read_to_string(repo_root().join("deploy/tasks/chair-tablecorner.toml"))
        .expect("task file");
    let task = dir.join("chair-tablecorner-x1.toml");
    std::fs::write(&task, text.replace("speedup = 8.0", "speedup = 1.0")).expect("task copy");
    let episodes = episodes.to_string();
    let started = Instant::now();
    let args = [
        "--mode",
        "only-prior",
        "--eval-episodes",
        &episodes,
        "--clock",
        clock,
        "--seed",
        "3",
    ];
    let (status, log) = launch_to_end(&dir, &task, &args);
    let wall = started.elapsed();
    assert!(status.success(), "eval exited {status}:\n{log}");
    let summary = json(&dir.join(runfiles::eval_summary_file("spot-1")));
    let rate = summary["eval_success_rate"].as_f64().expect("rate");
    (
        (rate * summary["episodes"].as_f64().unwrap_or(0.0)).round() as u64,
        wall,
    )
}

#[test]
fn fast_simulated_time_gives_the_outcomes_of_real_time() {
    // The same seed and starts: the prior alone's successes in fast mode
    // and in real time agree within noise
    // (two binomial standard deviations of the difference at p = 0.5). How
    // much sooner is the benchmarks' business, not a test's.
    let n = 8u32;
    let (fast, fast_wall) = prior_alone("clock-fast", "fast", n);
    let (real, real_wall) = prior_alone("clock-realtime", "realtime", n);
    let noise = 2.0 * (0.25 * 2.0 / f64::from(n)).sqrt() * f64::from(n);
    assert!(
        (fast as f64 - real as f64).abs() <= noise.ceil(),
        "the prior alone succeeded {fast}/{n} in fast mode ({fast_wall:?}) and {real}/{n} in \
         real time ({real_wall:?})"
    );
}
