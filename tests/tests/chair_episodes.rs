//! Chair practice over real processes, as the paper's Algorithm 1 runs it:
//! an episode that reaches its goal runs its whole horizon, and only then
//! does the goal cycle move on to the other goal. Stopping at the first
//! success would end the learner's episode on a terminal with the success
//! reward alone, and teach the critic to stay just short of the goal; the
//! second test is that lesson as a learning result.

// A failed expectation is a failed test: panicking is the point here.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use autopractice_tests::{
    evaluated_successes, launch_to_end, repo_root, scratch_dir, train_until_done,
};
use runfiles::record::{EndReason, TdEnd, read_records};

fn tablecorner() -> PathBuf {
    repo_root().join("deploy/tasks/chair-tablecorner.toml")
}

#[test]
fn a_chair_episode_that_reaches_its_goal_runs_its_horizon_then_the_goal_switches() {
    let dir = scratch_dir("chair-episodes");
    let task = tablecorner();
    // The prior alone reaches this task's goals from most starts; 160
    // samples are ten whole episodes.
    let (status, log) = launch_to_end(
        &dir,
        &task,
        &["--mode", "only-prior", "--samples", "160", "--seed", "0"],
    );
    assert!(status.success(), "practice exited {status}:\n{log}");
    let records = read_records(&dir.join(runfiles::episode_records_file("spot-1")))
        .unwrap_or_else(|e| panic!("{e}"));
    // Episodes that reached their end (not skipped, cut by a lost
    // detection or stopped by the budget mid-episode).
    let ended: Vec<_> = records
        .iter()
        .filter(|r| {
            matches!(
                r.end,
                Some(EndReason::Success | EndReason::TimeLimit | EndReason::EarlyStop)
            )
        })
        .collect();
    let successes = ended.iter().filter(|r| r.success).count();
    assert!(
        successes >= 3,
        "{successes} of {} episodes reached the goal: {records:?}",
        ended.len()
    );
    for r in &ended {
        assert_eq!(
            r.rewards.len(),
            16,
            "episode {} ({:?}) stopped before its horizon",
            r.episode,
            r.end
        );
        assert_eq!(r.td_end, Some(TdEnd::Terminal), "{r:?}");
        assert_eq!(r.end == Some(EndReason::Success), r.success, "{r:?}");
    }
    for pair in records.windows(2) {
        if pair[0].success {
            assert_ne!(
                pair[0].goal, pair[1].goal,
                "episode {} reached its goal, yet episode {} practised the same goal",
                pair[0].episode, pair[1].episode
            );
        }
    }
}

/// RL alone, no prior, 1,200 samples (about two minutes here): on this
/// machine, seeds 0 to 2 evaluate 20, 20 and 20 of 20 with episodes run
/// to their horizon, and 3, 0 and 7 of 20 when they stopped at the first
/// success. The margin is for another CPU's rounding.
#[test]
fn rl_alone_learns_to_bring_the_chair_to_its_goal() {
    let (train, _) = train_until_done(
        &scratch_dir("chair-episodes-train"),
        &tablecorner(),
        &["--mode", "only-rl", "--samples", "1200", "--seed", "0"],
    );
    let policy = train.join(runfiles::POLICY_FILE).display().to_string();
    let n = 20;
    let rl = evaluated_successes(
        "chair-episodes-eval",
        &tablecorner(),
        "only-rl",
        Some(&policy),
        n,
    );
    assert!(rl >= 14, "only RL {rl}/{n} on chair-tablecorner");
}
