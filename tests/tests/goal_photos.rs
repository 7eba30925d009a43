//! Goals from photographs: the chair's goals photographed by the fixed
//! camera (here the playpen's, written in the recorded-frames format),
//! named by `[task] goal_photos`, give the actor the same goal states as
//! the goal images it renders otherwise; and `robot-bridge camera`
//! records a camera service and replays the recording as one.

// A failed expectation is a failed test: panicking is the point here.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::BufRead;
use std::process::{Command, Stdio};
use std::time::Duration;

use autopractice_tests::{
    launch_to_end, scratch_dir, signal, task_file, wait_with_timeout, workspace_bin,
};

/// Starts `robot-bridge ARGS...` and returns it with the address it
/// announced after `prefix`.
fn serving(args: &[&str], prefix: &str) -> (std::process::Child, String) {
    let mut child = Command::new(workspace_bin("robot-bridge"))
        .args(args)
        .stdout(Stdio::piped())
        .spawn()
        .expect("robot-bridge starts");
    let stdout = child.stdout.take().expect("piped");
    let mut lines = std::io::BufReader::new(stdout).lines();
    let addr = loop {
        let line = lines.next().expect("a line").expect("text");
        if let Some(a) = line.strip_prefix(prefix) {
            break a.to_owned();
        }
    };
    std::thread::spawn(move || for _ in lines {});
    (child, addr)
}

/// `robot-bridge sim` on `task`, and its address.
fn playpen(task: &std::path::Path) -> (std::process::Child, String) {
    serving(
        &[
            "sim",
            "--config",
            task.to_str().unwrap(),
            "--listen",
            "127.0.0.1:0",
        ],
        "robot-bridge: listening on ",
    )
}

fn stop(mut child: std::process::Child) {
    signal(&child, libc::SIGINT);
    let status = wait_with_timeout(&mut child, Duration::from_secs(10)).expect("it stops");
    assert!(status.success(), "{status}");
}

/// The goal of each episode of an evaluation's records.
fn goals_of(dir: &std::path::Path) -> Vec<[f64; 3]> {
    std::fs::read_to_string(dir.join("episodes-spot-1.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            let g = &v["goal"];
            [0, 1, 2].map(|k| g[k].as_f64().unwrap())
        })
        .collect()
}

fn evaluate(test: &str, task: &std::path::Path) -> std::path::PathBuf {
    let dir = scratch_dir(test);
    let args = [
        "--mode",
        "only-prior",
        "--eval-episodes",
        "2",
        "--seed",
        "7",
        "--no-record",
    ];
    let (status, log) = launch_to_end(&dir, task, &args);
    assert!(status.success(), "launch exited {status}:\n{log}");
    dir
}

#[test]
fn photographed_goals_give_the_goals_the_rendered_goal_images_give() {
    let dir = scratch_dir("goal-photos");
    let task = task_file("chair-tablecorner");
    let file = taskfile::TaskFile::load(&task).unwrap();
    let goals = file.task().goals.clone();
    assert!(goals.len() >= 2);
    // Photograph each goal with the playpen's fixed camera.
    let (sim, addr) = playpen(&task);
    let photos = dir.join("photos");
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let mut pen = protocol::robot::Playpen::connect(&addr).await.unwrap();
        for (k, [x, y, yaw]) in goals.iter().enumerate() {
            let image = pen
                .goal_image("chair", protocol::Pose2::new(*x, *y, *yaw), 0)
                .await
                .unwrap();
            protocol::recorded::write_frame(&photos, &format!("goal-{k}"), &image).unwrap();
        }
    });
    stop(sim);
    let text = std::fs::read_to_string(&task).unwrap().replacen(
        "[task]\n",
        &format!("[task]\ngoal_photos = {:?}\n", photos.display().to_string()),
        1,
    );
    let photo_task = dir.join("chair-tablecorner-photos.toml");
    std::fs::write(&photo_task, text).unwrap();

    let rendered = evaluate("goal-photos-rendered", &task);
    let photographed = evaluate("goal-photos-photographed", &photo_task);
    let actor_log = std::fs::read_to_string(photographed.join("actor-spot-1.log")).unwrap();
    assert!(
        actor_log.contains(&format!("goals from {} photographs", goals.len())),
        "{actor_log}"
    );
    let (a, b) = (goals_of(&rendered), goals_of(&photographed));
    assert_eq!(a.len(), b.len());
    for (r, p) in a.iter().zip(&b) {
        assert!(
            (r[0] - p[0]).abs() < 0.05 && (r[1] - p[1]).abs() < 0.05 && (r[2] - p[2]).abs() < 0.05,
            "rendered {r:?}, photographed {p:?}"
        );
    }

    // A photograph missing is an error naming the file.
    std::fs::remove_file(photos.join("goal-1-color.png")).unwrap();
    let broken = scratch_dir("goal-photos-missing");
    let (status, _) = launch_to_end(
        &broken,
        &photo_task,
        &[
            "--mode",
            "only-prior",
            "--eval-episodes",
            "1",
            "--no-record",
        ],
    );
    assert!(!status.success());
    let actor_log = std::fs::read_to_string(broken.join("actor-spot-1.log")).unwrap_or_default();
    assert!(actor_log.contains("goal-1-color.png"), "{actor_log}");
    for d in [dir, rendered, photographed, broken] {
        std::fs::remove_dir_all(d).ok();
    }
}

#[test]
fn a_recorded_camera_replays_what_it_recorded() {
    let dir = scratch_dir("camera-record");
    let task = task_file("sweep");
    let (sim, addr) = playpen(&task);
    let out = dir.join("recording");
    let status = Command::new(workspace_bin("robot-bridge"))
        .args([
            "camera",
            "record",
            "--from",
            &addr,
            "--frames",
            "3",
            "--every-ms",
            "10",
            "--image-px",
            "64",
            "--out",
        ])
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    let rt = tokio::runtime::Runtime::new().unwrap();
    let live = rt.block_on(async {
        let mut pen = protocol::robot::Playpen::connect(&addr).await.unwrap();
        pen.third_person(64).await.unwrap()
    });
    stop(sim);
    assert_eq!(protocol::recorded::frame_names(&out).unwrap().len(), 3);
    let (camera, addr) = serving(
        &[
            "camera",
            "serve",
            "--recorded",
            out.to_str().unwrap(),
            "--listen",
            "127.0.0.1:0",
        ],
        "robot-bridge camera: listening on ",
    );
    rt.block_on(async {
        let mut pen = protocol::robot::Playpen::connect(&addr).await.unwrap();
        let replayed = pen.third_person(0).await.unwrap();
        assert_eq!((replayed.width, replayed.height), (64, 64));
        // The playpen stood still: the recording is the live frame.
        assert_eq!(replayed.rgb, live.rgb);
        assert_eq!(replayed.extrinsics, live.extrinsics);
        let half = pen.third_person(32).await.unwrap();
        assert_eq!(half.rgb.len(), 32 * 32 * 3);
        let k = half.intrinsics.unwrap();
        assert!((k.fx - live.intrinsics.unwrap().fx / 2.0).abs() < 1e-9);
        let err = pen
            .cameras()
            .get_image(protocol::pb::robot::ImageRequest {
                camera: "front_left".into(),
                image_px: 0,
            })
            .await
            .unwrap_err();
        assert_eq!(err.code(), tonic::Code::NotFound, "{err:?}");
    });
    stop(camera);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_realsense_that_is_not_attached_is_an_error_before_anything_listens() {
    // This machine has librealsense (deploy/setup installs its wheel) and
    // no camera on USB.
    let run = |extra: &[&str]| {
        let out = Command::new(workspace_bin("robot-bridge"))
            .args([
                "camera",
                "serve",
                "--realsense",
                "--pose",
                "3,-0.5,2.2,1,0,0,0",
            ])
            .args(["--listen", "127.0.0.1:0"])
            .args(extra)
            .current_dir(autopractice_tests::repo_root())
            .output()
            .unwrap();
        assert!(!out.status.success());
        assert!(
            !String::from_utf8_lossy(&out.stdout).contains("listening"),
            "nothing listens"
        );
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let err = run(&[]);
    assert!(err.contains("no RealSense camera attached"), "{err}");
    let err = run(&["--serial", "123456"]);
    assert!(err.contains("no RealSense camera"), "{err}");
    let err = run(&["--python", "/nonexistent/python"]);
    assert!(
        err.contains("/nonexistent/python") && err.contains("deploy/setup"),
        "{err}"
    );
}
