//! The product's promise as a regression test, over real processes: with
//! practice, the policy trained with the prior ends better than the prior
//! alone, from the evaluation's starts, where the prior alone mostly fails.
//! Dustpan stand-up, a fixed seed and a small budget (1,200 samples, about
//! two minutes here); the playpen repeats a seed step for step, so the
//! numbers are this machine's exactly (see `repeat.rs`), and the margin
//! below is the test's tolerance for another CPU's rounding.

// A failed expectation is a failed test: panicking is the point here.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use autopractice_tests::{evaluated_successes, repo_root, scratch_dir, train_until_done};

fn dustpan() -> PathBuf {
    repo_root().join("deploy/tasks/dustpan-standup.toml")
}

#[test]
fn practice_with_the_prior_beats_the_prior_alone() {
    let (train, _) = train_until_done(
        &scratch_dir("improvement-train"),
        &dustpan(),
        &["--mode", "ours", "--samples", "1200", "--seed", "0"],
    );
    let policy = train.join(runfiles::POLICY_FILE).display().to_string();
    let n = 20;
    let ours = evaluated_successes("improvement-ours", &dustpan(), "ours", Some(&policy), n);
    let prior = evaluated_successes("improvement-prior", &dustpan(), "only-prior", None, n);
    // The AMD EPYC VM at 1501a3a: 16/20 against 3/20 (20/20 before the
    // dustpan was pushed clear of the railings). At least 8 episodes of 20
    // apart (40 points) and ours at least half.
    assert!(
        ours >= prior + 8 && 2 * ours >= n,
        "ours {ours}/{n} against the prior alone {prior}/{n}"
    );
}
