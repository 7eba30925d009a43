//! What a run leaves to be looked at, over real processes: a training run
//! with `--record-every 2` records exactly its even-numbered episodes (a
//! reward row per scored step of those, and no other), an evaluation
//! records every episode and writes one video per episode, and
//! `--no-record` leaves neither. The recordings are read back with the
//! rerun crate (`recording-still --list`).

// A failed expectation is a failed test: panicking is the point here.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::Command;

use autopractice_tests::{launched, scratch_dir, task_file, workspace_bin};

/// Each entity's rows, read back by `recording-still --list`.
fn rows_of(recording: &Path) -> serde_json::Value {
    let out = Command::new(workspace_bin("recording-still"))
        .arg(recording)
        .arg("--list")
        .output()
        .expect("recording-still runs");
    assert!(
        out.status.success(),
        "recording-still --list {}: {}",
        recording.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON")
}

fn rows(contents: &serde_json::Value, entity: &str) -> u64 {
    contents[entity]["rows"].as_u64().unwrap_or(0)
}

#[test]
fn training_records_one_episode_in_n_and_evaluation_every_episode_with_videos() {
    let chair = task_file("chair-tablecorner");
    let train = launched(
        scratch_dir("views-train"),
        &chair,
        &[
            "--mode",
            "only-prior",
            "--samples",
            "120",
            "--seed",
            "3",
            "--record-every",
            "2",
        ],
    );
    let records =
        runfiles::record::read_records(&train.join(runfiles::episode_records_file("spot-1")))
            .expect("records");
    let steps = |even: bool| -> usize {
        records
            .iter()
            .filter(|r| r.episode.is_multiple_of(2) == even)
            .map(|r| r.rewards.len())
            .sum()
    };
    assert!(
        steps(true) > 0 && steps(false) > 0,
        "episodes of both kinds"
    );
    let contents = rows_of(&train.join("recording-spot-1.rrd"));
    assert_eq!(
        rows(&contents, "/reward/total") as usize,
        steps(true),
        "a reward row per scored step of the recorded episodes: {contents}"
    );
    assert!(rows(&contents, "/cameras/third_person/rgb") as usize >= steps(true));
    assert!(rows(&contents, "/map/collision") >= 1, "{contents}");
    assert!(!train.join("videos").exists(), "training makes no videos");

    let eval = launched(
        scratch_dir("views-eval"),
        &chair,
        &[
            "--mode",
            "only-prior",
            "--eval-episodes",
            "2",
            "--seed",
            "1003",
        ],
    );
    let records =
        runfiles::record::read_records(&eval.join(runfiles::episode_records_file("spot-1")))
            .expect("records");
    let contents = rows_of(&eval.join("eval-recording-spot-1.rrd"));
    let scored: usize = records.iter().map(|r| r.rewards.len()).sum();
    assert_eq!(
        rows(&contents, "/reward/total") as usize,
        scored,
        "{contents}"
    );
    // One video per episode that started (an attempt cut short keeps its
    // number for the next: that one's video goes beside it).
    let skipped = Some(runfiles::record::EndReason::Skipped);
    let started: Vec<_> = records.iter().filter(|r| r.end != skipped).collect();
    assert!(!started.is_empty());
    for r in &started {
        let video = eval
            .join("videos")
            .join(format!("eval-spot-1-{:03}.gif", r.episode));
        let bytes = std::fs::read(&video).unwrap_or_else(|e| panic!("{}: {e}", video.display()));
        assert_eq!(&bytes[..6], b"GIF89a", "{}", video.display());
    }
    assert_eq!(
        std::fs::read_dir(eval.join("videos"))
            .expect("videos")
            .count(),
        started.len()
    );

    let quiet = launched(
        scratch_dir("views-quiet"),
        &chair,
        &[
            "--mode",
            "only-prior",
            "--eval-episodes",
            "1",
            "--seed",
            "1003",
            "--no-record",
        ],
    );
    assert!(!quiet.join("eval-recording-spot-1.rrd").exists());
    assert!(!quiet.join("videos").exists());
}
