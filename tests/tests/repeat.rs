//! Reproducible runs, over real processes: the same seed repeats a
//! training run and an evaluation step for step (every step's controller,
//! action, object pose and reward, and the trained weights bit for bit),
//! and the checked-in Table 2 repeats from its checked-in policies (step
//! for step on the machine it was made on; elsewhere, the policies'
//! success counts within rounding and the prior alone's step for step).

// A failed expectation is a failed test: panicking is the point here.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};

use autopractice_tests::{json, launched, repo_root, scratch_dir, task_file, workspace_bin};
use runfiles::manifest::Manifest;

/// Launch on chair-tablecorner to its end in `dir`.
fn launched_chair(dir: PathBuf, args: &[&str]) -> PathBuf {
    launched(dir, &chair_task(), args)
}

fn chair_task() -> PathBuf {
    task_file("chair-tablecorner")
}

fn bytes(dir: &Path, file: &str) -> Vec<u8> {
    std::fs::read(dir.join(file)).unwrap_or_else(|e| panic!("{}/{file}: {e}", dir.display()))
}

#[test]
fn a_seed_repeats_training_and_evaluation_step_for_step() {
    // Past the learner's warm-up (256), so the policy trains (144 updates)
    // and acts in the later episodes. Only RL: with ours the chair prior
    // reaches this task's goals within its own steps, before the policy's.
    let train = ["--mode", "only-rl", "--samples", "400", "--seed", "7"];
    let a = launched_chair(scratch_dir("repeat-train-a"), &train);
    let b = launched_chair(scratch_dir("repeat-train-b"), &train);
    let records = runfiles::episode_records_file("spot-1");
    assert_eq!(
        bytes(&a, &records),
        bytes(&b, &records),
        "the training episodes differ"
    );
    assert_eq!(
        bytes(&a, runfiles::POLICY_FILE),
        bytes(&b, runfiles::POLICY_FILE),
        "the trained weights differ"
    );
    let metrics = a.join(runfiles::METRICS_FILE);
    assert_eq!(
        runfiles::metrics::last_value(&metrics, "transitions").ok(),
        Some(400.0),
        "the run stores exactly its budget"
    );
    assert_eq!(
        runfiles::metrics::last_value(&metrics, "updates").ok(),
        Some(144.0)
    );
    let trained = runfiles::record::read_records(&a.join(&records)).expect("records");
    assert!(
        trained
            .iter()
            .any(|r| r.policy_version > 0 && r.policy_steps() > 0),
        "the trained policy acted in some episode"
    );

    let policy = a.join(runfiles::POLICY_FILE).display().to_string();
    let eval = [
        "--mode",
        "only-rl",
        "--eval-episodes",
        "4",
        "--seed",
        "1007",
        "--weights",
        &policy,
    ];
    let c = launched_chair(scratch_dir("repeat-eval-a"), &eval);
    let d = launched_chair(scratch_dir("repeat-eval-b"), &eval);
    assert_eq!(
        bytes(&c, &records),
        bytes(&d, &records),
        "the evaluations differ"
    );
    let episodes = runfiles::record::read_records(&c.join(&records)).expect("records");
    assert_eq!(episodes.len(), 4);
    for e in &episodes {
        assert!(e.start.is_some() && e.robot_start.is_some(), "{e:?}");
        assert_eq!(e.actions.len(), e.rewards.len(), "an action per step");
    }
    // The counts agree; the stages' wall times are the machine's.
    let counts = |dir: &Path| {
        let mut v = json(&dir.join(runfiles::eval_summary_file("spot-1")));
        v.as_object_mut().expect("object").remove("stage_s");
        v
    };
    assert_eq!(counts(&c), counts(&d));

    // Each run says what produced it.
    let m = Manifest::read(&c).expect("manifest");
    assert_eq!(m.task, "chair-tablecorner");
    assert_eq!(
        m.task_file_sha256,
        runfiles::manifest::sha256_file(&chair_task()).expect("hash")
    );
    assert_eq!((m.seed, m.eval_episodes), (Some(1007), Some(4)));
    assert_eq!(m.clock, "fast");
    let (file, sha) = m.weights.clone().expect("weights");
    assert_eq!(file, policy);
    assert_eq!(
        sha,
        runfiles::manifest::sha256_file(&a.join(runfiles::POLICY_FILE)).expect("hash")
    );
    assert!(m.source.commit.len() == 40, "{:?}", m.source);
    assert!(
        m.machine.cores >= 1 && !m.machine.cpu.is_empty(),
        "{:?}",
        m.machine
    );
    let t = Manifest::read(&a).expect("manifest");
    assert_eq!((t.samples, t.mode.as_str()), (Some(400), "only-rl"));
}

#[test]
fn the_checked_in_table_repeats_from_its_checked_in_policies() {
    repeats(&repo_root().join("results"), "repeat-table");
}

/// The 10,000-sample table, made a seed at a time (`--first-seed`), repeats
/// too, as far as it has been made.
#[test]
fn the_checked_in_longer_table_repeats_from_its_checked_in_policies() {
    let results = repo_root().join("results").join("10k");
    assert!(
        results.join("table2.json").is_file(),
        "{} is checked in",
        results.display()
    );
    repeats(&results, "repeat-table-10k");
}

/// The ablation without the object (`--profile proprio`, which the table
/// records and `--eval-only` keeps) repeats too.
#[test]
fn the_checked_in_table_without_the_object_repeats_from_its_checked_in_policies() {
    let results = repo_root().join("results").join("10k-proprio");
    assert_eq!(json(&results.join("table2.json"))["profile"], "proprio");
    repeats(&results, "repeat-table-proprio");
}

/// `experiments table2 --eval-only` over the table in `results` (a copy of
/// it: the evaluation folders are rewritten) repeats every row.
fn repeats(results: &Path, scratch: &str) {
    let table = json(&results.join("table2.json"));
    let rows = table["rows"].as_array().expect("rows");
    assert!(
        !rows.is_empty(),
        "{}/table2.json has rows",
        results.display()
    );
    let out = scratch_dir(scratch);
    copy_tree(results, &out);
    let list = |key: &str| {
        let mut v: Vec<String> = rows
            .iter()
            .map(|r| r[key].as_str().expect("field").to_owned())
            .collect();
        v.sort();
        v.dedup();
        v.join(",")
    };
    let number = |key: &str| table[key].as_u64().expect("number").to_string();
    let output = std::process::Command::new(workspace_bin("experiments"))
        .current_dir(repo_root())
        .args(["table2", "--eval-only", "--tasks", &list("task")])
        .args(["--modes", &list("mode")])
        .args(["--samples", &number("samples_per_run")])
        .args(["--seeds", &number("seeds")])
        .args(["--eval-episodes", &number("eval_episodes")])
        .arg("--out")
        .arg(&out)
        .output()
        .expect("experiments runs");
    let log = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{log}");
    // Exactly on the machine the table was made on; on another CPU a
    // policy's count within rounding (libtorch's kernels differ by CPU),
    // the prior alone's still exactly (experiments' `Repeat`).
    let repeated = log.matches("repeats the earlier one exactly").count()
        + log
            .matches("repeats the earlier count within rounding")
            .count();
    assert_eq!(repeated, rows.len(), "{log}");
    // Nothing was trained: the table keeps its own time cap.
    assert_eq!(
        json(&out.join("table2.json"))["max_minutes_per_run"],
        table["max_minutes_per_run"],
        "{log}"
    );
    std::fs::remove_dir_all(&out).ok();
}

fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("dir");
    for e in std::fs::read_dir(from).expect("read dir") {
        let e = e.expect("entry");
        let target = to.join(e.file_name());
        if e.file_type().expect("type").is_dir() {
            copy_tree(&e.path(), &target);
        } else {
            std::fs::copy(e.path(), &target).expect("copy");
        }
    }
}
