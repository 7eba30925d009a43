//! `robot-bridge spot` as a process in front of `robot-bridge
//! spot-emulator`, both real processes on loopback: the robots' protocol
//! carried through the Spot API over TLS. Poses come out in the playpen's
//! frame through GraphNav with a map whose frame is not the playpen's;
//! commands, navigation and grasps move the playpen's robots; SIGTERM
//! leaves every robot sat down, powered off and its lease free. Then one
//! test per fault knob of the emulator, each a clear error naming the
//! Spot service, a robot that does not move, and a bridge that goes on
//! answering.

// A failed expectation is a failed test: panicking is the point here.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::BufRead;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use autopractice_tests::{scratch_dir, signal, task_file, wait_with_timeout, workspace_bin};
use protocol::auth::ClientAccess;
use protocol::pb::robot as pb;
use protocol::robot::{Playpen, Robot};
use robot_bridge::spot_emulator::identity::{CA_FILE, PASSWORD_FILE, USERNAME_FILE};
use robot_bridge::spot_emulator::{ADDRESSES_FILE, Addresses, READY_LINE};

/// Where the playpen lies on the emulated map (as launch sets it).
const PLAYPEN_IN_MAP: &str = "1.5,-0.5,0.3";

/// Kills a process when dropped (a failed test leaves nothing running).
struct Process(Child);

impl Drop for Process {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Runs `child` until its stdout has a line starting with `prefix`; the
/// rest of that line.
fn wait_for_line(child: &mut Child, prefix: &str) -> String {
    let stdout = child.stdout.take().expect("piped");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stdout)
            .lines()
            .map_while(Result::ok)
        {
            let _ = tx.send(line);
        }
    });
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let line = rx
            .recv_timeout(deadline.saturating_duration_since(Instant::now()))
            .unwrap_or_else(|_| panic!("no line starting {prefix:?}"));
        if let Some(rest) = line.strip_prefix(prefix) {
            return rest.to_owned();
        }
    }
}

/// The emulator, the bridge in front of it, and clients of both.
struct Stack {
    bridge: Process,
    emulator: Process,
    dir: PathBuf,
    addr: String,
    access: ClientAccess,
    rt: tokio::runtime::Runtime,
}

impl Stack {
    /// The emulator on `task`'s playpen with `knobs`, then the bridge
    /// with `bridge_args`.
    fn start(test: &str, task: &str, knobs: &[&str], bridge_args: &[&str]) -> Self {
        let dir = scratch_dir(test);
        let mut emulator = Command::new(workspace_bin("robot-bridge"))
            .args(["spot-emulator", "--config"])
            .arg(task_file(task))
            .arg("--dir")
            .arg(dir.join("emulator"))
            .args(["--playpen-in-map", PLAYPEN_IN_MAP, "--seed", "3"])
            .args(knobs)
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(dir.join("emulator.log")).unwrap())
            .spawn()
            .expect("the emulator starts");
        assert_eq!(wait_for_line(&mut emulator, READY_LINE), "");
        let emulator = Process(emulator);
        let token = dir.join("bridge.token");
        std::fs::write(&token, "a-token-for-the-test").unwrap();
        let mut bridge = Command::new(workspace_bin("robot-bridge"))
            .args(["spot", "--config"])
            .arg(task_file(task))
            .arg("--emulator")
            .arg(dir.join("emulator"))
            .args([
                "--playpen-in-map",
                PLAYPEN_IN_MAP,
                "--listen",
                "127.0.0.1:0",
            ])
            .arg("--token-file")
            .arg(&token)
            .args(bridge_args)
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(dir.join("bridge.log")).unwrap())
            .spawn()
            .expect("the bridge starts");
        let addr = wait_for_line(&mut bridge, "robot-bridge: listening on ");
        let access = ClientAccess::from_files(Some(&token), None).unwrap();
        Self {
            bridge: Process(bridge),
            emulator,
            dir,
            addr,
            access,
            rt: tokio::runtime::Runtime::new().unwrap(),
        }
    }

    /// What a process of the stack logged (`emulator`, `bridge`).
    fn log(&self, name: &str) -> String {
        std::fs::read_to_string(self.dir.join(format!("{name}.log"))).unwrap_or_default()
    }

    fn robot(&self, name: &str) -> Robot {
        self.rt
            .block_on(Robot::connect_with(&self.addr, name, &self.access))
            .unwrap()
    }

    fn playpen(&self) -> Playpen {
        self.rt
            .block_on(Playpen::connect_with(&self.addr, &self.access))
            .unwrap()
    }

    /// The emulator's playpen itself, not through the bridge.
    fn playpen_direct(&self) -> Playpen {
        let dir = self.dir.join("emulator");
        let addresses: Addresses =
            serde_json::from_slice(&std::fs::read(dir.join(ADDRESSES_FILE)).unwrap()).unwrap();
        let access = ClientAccess::from_files(
            Some(&dir.join(robot_bridge::spot_emulator::PLAYPEN_TOKEN_FILE)),
            None,
        )
        .unwrap();
        self.rt
            .block_on(Playpen::connect_with(&addresses.playpen, &access))
            .unwrap()
    }

    /// The playpen's ground truth.
    fn ground_truth(&self) -> pb::GroundTruthReply {
        let mut pen = self.playpen_direct();
        self.rt
            .block_on(pen.world().ground_truth(pb::Empty {}))
            .unwrap()
            .into_inner()
    }

    /// Where the bag truly is.
    fn bag(&self) -> pb::Pose2 {
        self.ground_truth()
            .objects
            .iter()
            .find(|o| o.object == "bag")
            .and_then(|o| o.pose)
            .expect("the bag")
    }

    /// Where the playpen says `robot` truly is.
    fn truth(&self, robot: &str) -> protocol::Pose2 {
        let p = self
            .ground_truth()
            .robots
            .iter()
            .find(|r| r.robot == robot)
            .and_then(|r| r.pose)
            .expect("the robot");
        protocol::Pose2::new(p.x, p.y, p.yaw)
    }

    /// A Spot API client of the emulator's `robot`, logged in.
    fn spot(&self, robot: &str, client: &str) -> spot_api::client::Spot {
        let dir = self.dir.join("emulator");
        let addresses: Addresses =
            serde_json::from_slice(&std::fs::read(dir.join(ADDRESSES_FILE)).unwrap()).unwrap();
        let addr = &addresses.robots.iter().find(|(n, _)| n == robot).unwrap().1;
        let read = |f: &str| std::fs::read_to_string(dir.join(f)).unwrap();
        let mut spot = spot_api::client::Spot::new(addr, read(CA_FILE).into_bytes(), client);
        self.rt.block_on(async {
            spot.authenticate(&read(USERNAME_FILE), &read(PASSWORD_FILE))
                .await
                .unwrap();
            spot.list_services().await.unwrap();
            spot.sync_time(spot_api::client::TIME_SYNC_ROUNDS)
                .await
                .unwrap();
        });
        spot
    }

    /// SIGTERM to the bridge: it exits 0 within `within`.
    fn stop_bridge(&mut self, within: Duration) {
        signal(&self.bridge.0, libc::SIGTERM);
        let status = wait_with_timeout(&mut self.bridge.0, within).expect("the bridge stops");
        assert!(status.success(), "the bridge exited {status}");
    }

    fn finish(mut self) {
        signal(&self.emulator.0, libc::SIGINT);
        let status =
            wait_with_timeout(&mut self.emulator.0, Duration::from_secs(10)).expect("it stops");
        assert!(status.success(), "the emulator exited {status}");
        std::fs::remove_dir_all(&self.dir).ok();
    }
}

fn step(dx: f64, hand: [f64; 4]) -> protocol::Command {
    protocol::Command {
        base_dx_m: dx,
        hand: protocol::HandPose {
            x: hand[0],
            y: hand[1],
            z: hand[2],
            yaw: hand[3],
        },
        ..Default::default()
    }
}

fn distance(a: protocol::Pose2, b: protocol::Pose2) -> f64 {
    (a.x - b.x).hypot(a.y - b.y)
}

fn body(obs: &pb::Observation) -> protocol::Pose2 {
    let b = obs.body.unwrap();
    protocol::Pose2::new(b.x, b.y, b.yaw)
}

#[test]
fn the_protocol_runs_through_the_spot_api_in_the_playpen_frame_and_sigterm_sits_every_robot() {
    let mut stack = Stack::start("spot-bridge", "sweep", &[], &[]);
    let mut robot = stack.robot("spot-1");

    // The pose comes through GraphNav, from a map whose frame is not the
    // playpen's, and is the playpen's truth.
    let obs = stack.rt.block_on(robot.observe(false)).unwrap();
    let truth = stack.truth("spot-1");
    assert!(
        distance(body(&obs), truth) < 1e-3,
        "{:?} vs {truth:?}",
        obs.body
    );
    assert!(protocol::wrap_angle(body(&obs).yaw - truth.yaw).abs() < 1e-3);

    // The front pair at the size asked for, placed where the playpen
    // places that camera.
    let obs = stack.rt.block_on(robot.observe_at(64)).unwrap();
    assert_eq!(obs.images.len(), 2);
    let mut pen = stack.playpen();
    let direct = stack
        .rt
        .block_on(pen.cameras().get_image(pb::ImageRequest {
            camera: "spot-1/front_left".into(),
            image_px: 64,
        }))
        .unwrap()
        .into_inner();
    let (a, b) = (&obs.images[0], &direct);
    assert_eq!(
        (a.camera.as_str(), a.width, a.height),
        ("front_left", 64, 64)
    );
    assert_eq!(a.rgb.len(), 64 * 64 * 3);
    let (ta, tb) = (a.extrinsics.unwrap(), b.extrinsics.unwrap());
    let gap = ((ta.x - tb.x).powi(2) + (ta.y - tb.y).powi(2) + (ta.z - tb.z).powi(2)).sqrt();
    assert!(gap < 1e-3, "camera {ta:?} vs the playpen's {tb:?}");
    let (ka, kb) = (a.intrinsics.unwrap(), b.intrinsics.unwrap());
    assert!(
        (ka.fx - kb.fx).abs() < 1e-6 && (ka.cx - kb.cx).abs() < 1e-6,
        "{ka:?} vs {kb:?}"
    );

    // One step: the base forward 0.1 m, the hand to its target.
    let before = stack.truth("spot-1");
    let hand = [0.7, 0.1, 0.6, 0.2];
    let reply = stack.rt.block_on(robot.command(&step(0.1, hand))).unwrap();
    assert_eq!(reply.allowed_fraction, 1.0);
    std::thread::sleep(Duration::from_millis(200));
    let after = stack.truth("spot-1");
    let moved = distance(before, after);
    assert!((0.05..0.15).contains(&moved), "moved {moved} m");
    let obs = stack.rt.block_on(robot.observe(false)).unwrap();
    let h = obs.hand.unwrap();
    assert!(
        (h.x - hand[0]).abs() < 0.02
            && (h.y - hand[1]).abs() < 0.02
            && (h.z - hand[2]).abs() < 0.02,
        "hand {h:?}, target {hand:?}"
    );
    // A step beyond the limits is refused by name, and nothing moves.
    let err = stack
        .rt
        .block_on(robot.command(&step(5.0, hand)))
        .unwrap_err()
        .to_string();
    assert!(err.contains("base_dx_m = 5"), "{err}");

    // The bridge clips a step at the railings itself (the robot would
    // not): facing the east railing 0.2 m away, a full step is cut short.
    let mut pen = stack.playpen();
    let near = pb::RobotPose {
        robot: "spot-1".into(),
        pose: Some(pb::Pose2 {
            x: 6.0 - 0.55 - 0.2,
            y: 2.5,
            yaw: 0.0,
        }),
    };
    stack.rt.block_on(pen.world().set_robot_pose(near)).unwrap();
    let reply = stack.rt.block_on(robot.command(&step(0.29, hand))).unwrap();
    assert!(reply.clipped && reply.allowed_fraction < 1.0, "{reply:?}");
    let after = stack.truth("spot-1");

    // Navigation: the robot's own controller to a pose in the playpen,
    // halfway to its middle.
    let goal = protocol::Pose2::new(
        (after.x + 3.0) / 2.0,
        (after.y + 2.5) / 2.0,
        after.yaw + 0.5,
    );
    let nav = stack.rt.block_on(robot.navigate_to(&[goal], 30.0)).unwrap();
    assert_eq!(nav.status, pb::NavStatus::NavArrived as i32, "{nav:?}");
    assert!(distance(stack.truth("spot-1"), goal) < 0.15);

    // The reset robot grasps the bag by a playpen point, as the reset
    // loop does, and lets go of it.
    let mut resetter = stack.robot("spot-2");
    let bag = stack.bag();
    let stand = pb::RobotPose {
        robot: "spot-2".into(),
        pose: Some(pb::Pose2 {
            x: bag.x - 0.85,
            y: bag.y,
            yaw: 0.0,
        }),
    };
    stack
        .rt
        .block_on(pen.world().set_robot_pose(stand))
        .unwrap();
    let grasp = stack
        .rt
        .block_on(resetter.grasp_point([bag.x, bag.y, 0.2]))
        .unwrap();
    assert!(grasp.success, "{grasp:?}");
    assert_eq!(grasp.object, "bag");
    // Found in a front camera's frame, so grasped by pixel.
    assert!(
        stack.log("emulator").contains("spot-2: grasp by pixel"),
        "{}",
        stack.log("emulator")
    );
    let obs = stack.rt.block_on(resetter.observe(false)).unwrap();
    assert_eq!(obs.grasped_object, "bag");
    let released = stack.rt.block_on(resetter.release()).unwrap();
    assert_eq!(released.object, "bag");

    // A pixel hint of the bridge's own front-left frame: the bag where
    // that frame's pinhole model and pose put it.
    let obs = stack.rt.block_on(resetter.observe_at(64)).unwrap();
    let left = obs
        .images
        .iter()
        .find(|i| i.camera == "front_left")
        .unwrap();
    let (k, e) = (left.intrinsics.unwrap(), left.extrinsics.unwrap());
    let camera = nalgebra::Isometry3::from_parts(
        nalgebra::Translation3::new(e.x, e.y, e.z),
        nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            e.qw, e.qx, e.qy, e.qz,
        )),
    );
    let c = camera.inverse() * nalgebra::Point3::new(bag.x, bag.y, 0.1);
    let (u, v) = (k.fx * c.x / c.z + k.cx, k.fy * c.y / c.z + k.cy);
    assert!(
        c.z > 0.0 && (0.0..64.0).contains(&u) && (0.0..64.0).contains(&v),
        "({u}, {v})"
    );
    let grasp = stack
        .rt
        .block_on(resetter.grasp_pixel("front_left", u as u32, v as u32))
        .unwrap();
    assert!(grasp.success, "pixel ({u:.1}, {v:.1}): {grasp:?}");
    stack.rt.block_on(resetter.release()).unwrap();

    // SIGTERM: every robot sits down, powers off, and its lease is free.
    stack.stop_bridge(Duration::from_secs(20));
    let emulator_log = stack.log("emulator");
    for name in ["spot-1", "spot-2"] {
        assert!(
            emulator_log.contains(&format!("{name}: safe power-off")),
            "{name} sat down before its power was cut: {emulator_log}"
        );
    }
    for name in ["spot-1", "spot-2"] {
        let spot = stack.spot(name, "watcher");
        let state = stack
            .rt
            .block_on(spot_api::power::robot_state(&spot))
            .unwrap();
        assert!(!spot_api::power::motors(&state).0, "{name} powered off");
        assert_eq!(
            stack.rt.block_on(spot_api::lease::holder(&spot)).unwrap(),
            None,
            "{name}'s lease is free"
        );
    }
    stack.finish();
}

#[test]
fn a_lease_taken_mid_run_refuses_commands_naming_the_new_owner() {
    let stack = Stack::start("spot-bridge-lease", "sweep", &[], &[]);
    let mut robot = stack.robot("spot-1");
    let tablet = stack.spot("spot-1", "tablet");
    stack
        .rt
        .block_on(spot_api::lease::acquire(&tablet, true))
        .unwrap();
    let before = stack.truth("spot-1");
    let err = stack
        .rt
        .block_on(robot.command(&step(0.1, [0.7, 0.0, 0.6, 0.0])))
        .unwrap_err()
        .to_string();
    assert!(err.contains("tablet"), "{err}");
    assert!(err.contains("spot-1"), "{err}");
    std::thread::sleep(Duration::from_millis(600));
    assert!(
        distance(before, stack.truth("spot-1")) < 1e-3,
        "the robot did not move"
    );
    // Still answering, and still refusing once the keeper noticed.
    std::thread::sleep(Duration::from_millis(2500));
    stack.rt.block_on(robot.observe(false)).unwrap();
    let err = stack
        .rt
        .block_on(robot.command(&step(0.1, [0.7, 0.0, 0.6, 0.0])))
        .unwrap_err();
    assert!(err.to_string().contains("tablet"), "{err}");
    stack.finish();
}

#[test]
fn dropped_estop_check_ins_cut_the_motors_and_commands_fail_by_name() {
    let stack = Stack::start(
        "spot-bridge-estop",
        "sweep",
        &["--drop-estop-checkins-after-s", "3"],
        &["--estop-timeout-s", "1.5"],
    );
    let mut robot = stack.robot("spot-1");
    std::thread::sleep(Duration::from_millis(6000));
    let before = stack.truth("spot-1");
    let err = stack
        .rt
        .block_on(robot.command(&step(0.1, [0.7, 0.0, 0.6, 0.0])))
        .unwrap_err()
        .to_string();
    assert!(err.contains("RobotCommandService"), "{err}");
    assert!(err.contains("STATUS_NOT_POWERED_ON"), "{err}");
    std::thread::sleep(Duration::from_millis(600));
    assert!(
        distance(before, stack.truth("spot-1")) < 1e-3,
        "the robot did not move"
    );
    stack.rt.block_on(robot.observe(false)).unwrap();
    stack.finish();
}

#[test]
fn a_skewed_robot_clock_is_absorbed_by_time_sync() {
    let stack = Stack::start("spot-bridge-skew", "sweep", &["--clock-skew-s", "-30"], &[]);
    let mut robot = stack.robot("spot-1");
    let before = stack.truth("spot-1");
    stack
        .rt
        .block_on(robot.command(&step(0.1, [0.7, 0.0, 0.6, 0.0])))
        .unwrap();
    std::thread::sleep(Duration::from_millis(200));
    let moved = distance(before, stack.truth("spot-1"));
    assert!((0.05..0.15).contains(&moved), "moved {moved} m");
    stack.finish();
}

#[test]
fn stale_and_slow_frames_are_refused_by_their_age() {
    for (test, knob, value) in [
        ("spot-bridge-stale", "--image-lag-s", "5"),
        ("spot-bridge-slow", "--image-delay-ms", "1500"),
    ] {
        let stack = Stack::start(test, "sweep", &[knob, value], &["--max-image-age-s", "1"]);
        let mut robot = stack.robot("spot-1");
        let err = stack
            .rt
            .block_on(robot.observe_at(64))
            .unwrap_err()
            .to_string();
        assert!(err.contains("ImageService"), "{knob}: {err}");
        assert!(err.contains("stale frame"), "{knob}: {err}");
        // The robot's state still comes, without frames.
        stack.rt.block_on(robot.observe(false)).unwrap();
        stack.finish();
    }
}

#[test]
fn a_refused_grasp_is_a_failed_grasp_with_the_robots_words() {
    let stack = Stack::start("spot-bridge-grasp", "sweep", &["--refuse-grasps"], &[]);
    let mut resetter = stack.robot("spot-2");
    let bag = stack.bag();
    let grasp = stack
        .rt
        .block_on(resetter.grasp_point([bag.x, bag.y, 0.2]))
        .unwrap();
    assert!(!grasp.success);
    assert!(
        grasp.reason.contains("MANIP_STATE_GRASP_FAILED"),
        "{grasp:?}"
    );
    let obs = stack.rt.block_on(resetter.observe(false)).unwrap();
    assert_eq!(obs.grasped_object, "", "nothing held");
    stack.finish();
}

#[test]
fn a_cut_connection_is_an_unavailable_robot_and_the_bridge_still_stops() {
    let mut stack = Stack::start("spot-bridge-cut", "sweep", &[], &[]);
    let mut robot = stack.robot("spot-1");
    stack.rt.block_on(robot.observe(false)).unwrap();
    let _ = stack.emulator.0.kill();
    let _ = stack.emulator.0.wait();
    let err = stack.rt.block_on(robot.observe(false)).unwrap_err();
    let text = err.to_string();
    assert!(text.contains("spot-1"), "{text}");
    assert!(text.contains("RobotStateService"), "{text}");
    // It stops, and says it could not sit its robots down.
    signal(&stack.bridge.0, libc::SIGTERM);
    let status =
        wait_with_timeout(&mut stack.bridge.0, Duration::from_secs(60)).expect("the bridge stops");
    assert!(!status.success(), "the robots were not sat down: {status}");
    let log = stack.log("bridge");
    assert!(log.contains("not every robot sat down"), "{log}");
    std::fs::remove_dir_all(&stack.dir).ok();
}

#[test]
fn sigterm_during_a_navigation_stops_the_robot_and_sits_it() {
    let mut stack = Stack::start("spot-bridge-sigterm", "sweep", &[], &[]);
    let start = stack.truth("spot-1");
    // Far, slow: the walk is still under way when the signal comes.
    let goal = protocol::Pose2::new(3.0 + (3.0 - start.x).signum() * 1.5, 2.5, start.yaw);
    let (addr, access) = (stack.addr.clone(), stack.access.clone());
    let walker = std::thread::spawn(move || {
        let rt = tokio::runtime::Runtime::new().unwrap();
        rt.block_on(async {
            let mut robot = Robot::connect_with(&addr, "spot-1", &access).await.unwrap();
            robot.navigate_to(&[goal], 60.0).await
        })
    });
    std::thread::sleep(Duration::from_millis(1500));
    let walking = stack.truth("spot-1");
    assert!(
        distance(start, walking) > 0.05,
        "it walks: {start:?} -> {walking:?}"
    );
    let signalled = Instant::now();
    stack.stop_bridge(Duration::from_secs(20));
    assert!(
        signalled.elapsed() < Duration::from_secs(10),
        "the walk did not hold the bridge up: {:?}",
        signalled.elapsed()
    );
    let nav = walker.join().unwrap();
    if let Ok(reply) = nav {
        assert_ne!(reply.status, pb::NavStatus::NavArrived as i32, "{reply:?}");
    }
    let stopped = stack.truth("spot-1");
    std::thread::sleep(Duration::from_millis(800));
    assert!(
        distance(stopped, stack.truth("spot-1")) < 0.01,
        "it stands still"
    );
    let spot = stack.spot("spot-1", "watcher");
    let state = stack
        .rt
        .block_on(spot_api::power::robot_state(&spot))
        .unwrap();
    assert!(!spot_api::power::motors(&state).0, "powered off");
    assert!(stack.log("emulator").contains("spot-1: safe power-off"));
    stack.finish();
}
