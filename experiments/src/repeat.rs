//! `--eval-only`: whether an evaluation repeats the earlier one of the
//! same cell, step for step on the same machine, by its success count
//! within rounding on another.

use crate::table::Row;

/// How an `--eval-only` evaluation repeated the earlier one.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Repeat {
    /// The same cell and the same per-step records.
    Exactly,
    /// A policy's evaluation on a machine other than the earlier one's
    /// (said how): libtorch picks its kernels by CPU (AVX2, AVX-512,
    /// AMX) and each rounds its sums in its own order, so the policy's
    /// actions differ in their last bits and the episodes drift apart.
    /// Only the success count is compared, within [`count_tolerance`].
    CountOnAnotherMachine(String),
}

/// Episodes a policy's success count may move by on another machine:
/// a tenth of the episodes, at least 2. The prior alone computes
/// nothing in libtorch and must repeat exactly anywhere.
fn count_tolerance(episodes: u64) -> u64 {
    (episodes / 10).max(2)
}

/// Whether `now` repeats the `earlier` evaluation (see [`Repeat`]); why
/// not, otherwise.
pub(crate) fn same_evaluation(earlier: &Row, now: &Row) -> Result<Repeat, String> {
    let machine = |r: &Row| r.provenance.as_ref().map(|p| p.machine.clone());
    let (was, is) = (machine(earlier), machine(now));
    let elsewhere = now.mode != "only-prior" && was.is_some() && was != is;
    let counts = format!(
        "{}/{} now, {}/{} before",
        now.eval_successes, now.eval_attempts, earlier.eval_successes, earlier.eval_attempts
    );
    if elsewhere {
        let tolerance = count_tolerance(earlier.eval_attempts);
        let moved = now.eval_successes.abs_diff(earlier.eval_successes);
        let how = format!(
            "{counts} (within {tolerance}; this machine {}, the earlier one {})",
            is.unwrap_or_default(),
            was.unwrap_or_default()
        );
        return if now.eval_attempts == earlier.eval_attempts && moved <= tolerance {
            Ok(Repeat::CountOnAnotherMachine(how))
        } else {
            Err(format!("on another machine, beyond rounding: {how}"))
        };
    }
    if (earlier.eval_successes, earlier.eval_attempts) != (now.eval_successes, now.eval_attempts) {
        return Err(counts);
    }
    match (&earlier.eval_records_sha256, &now.eval_records_sha256) {
        (Some(a), Some(b)) if a != b => Err(format!(
            "the same cell, but other steps (records {b}, before {a})"
        )),
        (Some(_), None) => Err("no records this time".to_owned()),
        _ => Ok(Repeat::Exactly),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::table::Provenance;

    fn evaluated(mode: &str, successes: u64, machine: &str, records: &str) -> Row {
        Row {
            task: "sweep".to_owned(),
            mode: mode.to_owned(),
            seed: 0,
            samples_budget: 1200,
            eval_budget: 20,
            samples: 1200,
            train_s: 1.0,
            eval_attempts: 20,
            eval_successes: successes,
            success_pct: Some(successes as f64 * 5.0),
            error: None,
            provenance: Some(Provenance {
                commit: "c".to_owned(),
                modified: Vec::new(),
                train_commit: None,
                task_file: "deploy/tasks/sweep.toml".to_owned(),
                task_file_sha256: "t".to_owned(),
                train_seed: Some(0),
                eval_seed: Some(1000),
                clock: "fast".to_owned(),
                weights_sha256: None,
                machine: machine.to_owned(),
            }),
            eval_records_sha256: Some(records.to_owned()),
            videos: Vec::new(),
            train_fifths: None,
            train_all: None,
        }
    }

    #[test]
    fn a_repeat_is_exact_on_the_same_machine_and_within_rounding_elsewhere() {
        let before = evaluated("ours", 12, "Intel", "aaa");
        let same = |mode, n, m, r| same_evaluation(&before, &evaluated(mode, n, m, r));
        // The same machine: every step, or it is not a repeat.
        assert_eq!(same("ours", 12, "Intel", "aaa"), Ok(Repeat::Exactly));
        assert!(same("ours", 12, "Intel", "bbb").is_err());
        assert!(same("ours", 11, "Intel", "aaa").is_err());
        // Another machine: the count, within 2 of 20 episodes.
        let moved = same("ours", 10, "AMD", "bbb").expect("within rounding");
        assert!(matches!(moved, Repeat::CountOnAnotherMachine(ref how) if how.contains("AMD")));
        let far = same("ours", 9, "AMD", "bbb").expect_err("3 of 20 apart");
        assert!(far.contains("beyond rounding"), "{far}");
        assert_eq!(count_tolerance(20), 2);
        assert_eq!(count_tolerance(50), 5);
    }

    #[test]
    fn the_prior_alone_repeats_exactly_on_any_machine() {
        let before = evaluated("only-prior", 3, "Intel", "aaa");
        let now = |r| same_evaluation(&before, &evaluated("only-prior", 3, "AMD", r));
        assert_eq!(now("aaa"), Ok(Repeat::Exactly));
        assert!(now("bbb").is_err());
    }
}
