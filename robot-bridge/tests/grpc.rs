//! The `robot-bridge sim` process over real gRPC on loopback.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;
use std::process::{Command as Process, Stdio};
use std::time::{Duration, Instant};

use autopractice_tests::ServerProcess;
use protocol::camera::RgbdFrame;
use protocol::pb::robot as pb;
use protocol::pb::robot::robot_service_client::RobotServiceClient;
use protocol::robot::{Playpen, Robot};
use robot_bridge::world::{Command, Gripper, HandPose, Pose2};
use tonic::Code;

fn task(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(format!("../deploy/tasks/{name}.toml"))
}

/// A running bridge; `stop` sends SIGINT and returns the exit status.
struct Bridge {
    process: ServerProcess,
    addr: String,
}

impl Bridge {
    fn start(task_name: &str, extra: &[&str]) -> Self {
        let mut command = Process::new(env!("CARGO_BIN_EXE_robot-bridge"));
        command
            .args(["sim", "--config"])
            .arg(task(task_name))
            .args(["--listen", "127.0.0.1:0"])
            .args(extra)
            .stderr(Stdio::inherit());
        let process = ServerProcess::start(command, "robot-bridge");
        let addr = process.addr().to_owned();
        Self { process, addr }
    }

    fn stop(self) -> std::process::ExitStatus {
        self.process.stop(libc::SIGINT)
    }
}

async fn raw(addr: &str) -> RobotServiceClient<tonic::transport::Channel> {
    RobotServiceClient::connect(format!("http://{addr}"))
        .await
        .unwrap()
        .max_decoding_message_size(16 << 20)
}

fn expect_err<T: std::fmt::Debug>(
    r: Result<tonic::Response<T>, tonic::Status>,
    code: Code,
    names: &str,
) {
    let status = r.expect_err("the request should be refused");
    assert_eq!(status.code(), code, "{status:?}");
    assert!(
        status.message().contains(names),
        "{:?} does not name {names:?}",
        status.message()
    );
}

fn command(robot: &str, dx: f64, hand: HandPose) -> pb::CommandRequest {
    pb::CommandRequest {
        robot: robot.into(),
        base_dx_m: dx,
        base_dy_m: 0.0,
        base_dyaw_rad: 0.0,
        hand: Some(pb::HandPose {
            x: hand.x,
            y: hand.y,
            z: hand.z,
            yaw: hand.yaw,
        }),
        gripper: pb::Gripper::Keep as i32,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_requests_are_refused_naming_the_field() {
    let bridge = Bridge::start("sweep", &["--mode", "lockstep"]);
    let mut robots = raw(&bridge.addr).await;
    let mut pen = Playpen::connect(&bridge.addr).await.unwrap();
    let obs = |robot: &str, px| pb::ObservationRequest {
        robot: robot.into(),
        with_images: true,
        image_px: px,
    };
    expect_err(
        robots.get_observation(obs("spot-9", 0)).await,
        Code::NotFound,
        "spot-9",
    );
    expect_err(
        robots.get_observation(obs("spot-1", 4000)).await,
        Code::InvalidArgument,
        "image_px = 4000",
    );
    expect_err(
        robots.get_observation(obs("spot-1", 3)).await,
        Code::InvalidArgument,
        "image_px = 3",
    );
    let hand = HandPose::default();
    expect_err(
        robots.command(command("spot-1", f64::NAN, hand)).await,
        Code::InvalidArgument,
        "base_dx_m = NaN",
    );
    expect_err(
        robots.command(command("spot-1", 5.0, hand)).await,
        Code::InvalidArgument,
        "base_dx_m = 5",
    );
    let high = HandPose { z: 9.0, ..hand };
    expect_err(
        robots.command(command("spot-1", 0.0, high)).await,
        Code::InvalidArgument,
        "hand_z_m = 9",
    );
    let inf = HandPose {
        yaw: f64::INFINITY,
        ..hand
    };
    expect_err(
        robots.command(command("spot-1", 0.0, inf)).await,
        Code::InvalidArgument,
        "hand_yaw_rad = inf",
    );
    let mut no_hand = command("spot-1", 0.0, hand);
    no_hand.hand = None;
    expect_err(robots.command(no_hand).await, Code::InvalidArgument, "hand");
    let mut bad_gripper = command("spot-1", 0.0, hand);
    bad_gripper.gripper = 17;
    expect_err(
        robots.command(bad_gripper).await,
        Code::InvalidArgument,
        "gripper = 17",
    );
    expect_err(
        robots.command(command("nobody", 0.0, hand)).await,
        Code::NotFound,
        "nobody",
    );
    let pixel = |u, v, camera: &str| pb::GraspRequest {
        robot: "spot-2".into(),
        target: Some(pb::grasp_request::Target::Pixel(pb::PixelHint {
            camera: camera.into(),
            u,
            v,
            image_px: 0,
        })),
    };
    expect_err(
        robots.grasp(pixel(64, 0, "front_left")).await,
        Code::InvalidArgument,
        "pixel.u = 64",
    );
    expect_err(
        robots.grasp(pixel(0, 0, "back")).await,
        Code::NotFound,
        "back",
    );
    let nan_point = pb::GraspRequest {
        robot: "spot-2".into(),
        target: Some(pb::grasp_request::Target::Point(pb::Point3 {
            x: f64::NAN,
            y: 0.0,
            z: 0.0,
        })),
    };
    expect_err(
        robots.grasp(nan_point).await,
        Code::InvalidArgument,
        "point.x = NaN",
    );
    let no_target = pb::GraspRequest {
        robot: "spot-2".into(),
        target: None,
    };
    expect_err(
        robots.grasp(no_target).await,
        Code::InvalidArgument,
        "target",
    );
    let nav = |waypoints: Vec<pb::Pose2>, timeout_s| pb::NavigateRequest {
        robot: "spot-1".into(),
        waypoints,
        timeout_s,
    };
    let wp = |x, y| pb::Pose2 { x, y, yaw: 0.0 };
    expect_err(
        robots.navigate_to(nav(vec![], 10.0)).await,
        Code::InvalidArgument,
        "waypoints",
    );
    expect_err(
        robots.navigate_to(nav(vec![wp(1.0, f64::NAN)], 10.0)).await,
        Code::InvalidArgument,
        "waypoints[0].y = NaN",
    );
    expect_err(
        robots
            .navigate_to(nav(vec![wp(2.0, 2.0), wp(0.1, 2.0)], 10.0))
            .await,
        Code::InvalidArgument,
        "waypoints[1]",
    );
    expect_err(
        robots.navigate_to(nav(vec![wp(2.0, 2.0)], -1.0)).await,
        Code::InvalidArgument,
        "timeout_s = -1",
    );
    let world = pen.world();
    let object = |name: &str, x| pb::ObjectPose {
        object: name.into(),
        pose: Some(pb::Pose2 {
            x,
            y: 1.0,
            yaw: 0.0,
        }),
    };
    expect_err(
        world.set_object_pose(object("chair", 1.0)).await,
        Code::NotFound,
        "chair",
    );
    expect_err(
        world.set_object_pose(object("bag", f64::NAN)).await,
        Code::InvalidArgument,
        "pose.x = NaN",
    );
    expect_err(
        world.set_object_pose(object("bag", 40.0)).await,
        Code::InvalidArgument,
        "pose",
    );
    let robot_pose = pb::RobotPose {
        robot: "spot-1".into(),
        pose: Some(wp(0.1, 0.1)),
    };
    expect_err(
        world.set_robot_pose(robot_pose).await,
        Code::InvalidArgument,
        "railings",
    );
    expect_err(
        world
            .reset(pb::ResetRequest {
                scene: "kitchen".into(),
                seed: 1,
            })
            .await,
        Code::NotFound,
        "kitchen",
    );
    expect_err(
        world.step(pb::StepRequest { steps: 0 }).await,
        Code::InvalidArgument,
        "steps = 0",
    );
    let timing = pb::TimingRequest {
        mode: 0,
        speedup: -3.0,
    };
    expect_err(
        world.set_timing(timing).await,
        Code::InvalidArgument,
        "speedup = -3",
    );
    let render = pb::RenderRequest {
        overrides: vec![pb::ObjectPose {
            object: "sofa".into(),
            pose: Some(wp(1.0, 1.0)),
        }],
        camera: String::new(),
        image_px: 0,
    };
    expect_err(world.render(render).await, Code::NotFound, "sofa");
    let image = pb::ImageRequest {
        camera: "ceiling".into(),
        image_px: 0,
    };
    expect_err(
        pen_cameras(&bridge.addr).await.get_image(image).await,
        Code::NotFound,
        "ceiling",
    );
    // After all of that the world still serves.
    let mut robot = Robot::connect(&bridge.addr, "spot-1").await.unwrap();
    let o = robot.observe(true).await.unwrap();
    assert_eq!(o.images.len(), 2);
    assert_eq!(o.grasped_object, "broom");
    assert!(bridge.stop().success());
}

async fn pen_cameras(
    addr: &str,
) -> pb::camera_service_client::CameraServiceClient<tonic::transport::Channel> {
    pb::camera_service_client::CameraServiceClient::connect(format!("http://{addr}"))
        .await
        .unwrap()
}

/// Reset with `seed`, run a fixed sequence of commands in lockstep, and
/// return everything observed.
async fn scripted_run(addr: &str, seed: u64) -> Vec<pb::Observation> {
    let mut pen = Playpen::connect(addr).await.unwrap();
    pen.world()
        .reset(pb::ResetRequest {
            scene: String::new(),
            seed,
        })
        .await
        .unwrap();
    let mut sweeper = Robot::connect(addr, "spot-1").await.unwrap();
    let mut resetter = Robot::connect(addr, "spot-2").await.unwrap();
    let mut seen = Vec::new();
    for k in 0..6 {
        let hand = HandPose {
            x: 0.8,
            y: 0.05 * k as f64,
            z: 0.3,
            yaw: 0.1,
        };
        sweeper
            .command(&Command {
                base_dx_m: 0.2,
                base_dy_m: 0.05,
                base_dyaw_rad: 0.1,
                hand,
                gripper: Gripper::Keep,
            })
            .await
            .unwrap();
        resetter
            .command(&Command {
                base_dx_m: 0.1,
                base_dyaw_rad: -0.2,
                ..Command::default()
            })
            .await
            .unwrap();
        pen.world()
            .step(pb::StepRequest { steps: 30 })
            .await
            .unwrap();
        seen.push(sweeper.observe(true).await.unwrap());
        seen.push(resetter.observe(false).await.unwrap());
    }
    seen
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lockstep_runs_are_deterministic() {
    let bridge = Bridge::start("sweep", &["--mode", "lockstep"]);
    let a = scripted_run(&bridge.addr, 11).await;
    let b = scripted_run(&bridge.addr, 11).await;
    assert_eq!(a, b);
    let c = scripted_run(&bridge.addr, 12).await;
    assert_ne!(a, c);
    // In lockstep, time moves only on Step.
    let mut robot = Robot::connect(&bridge.addr, "spot-1").await.unwrap();
    let t0 = robot.observe(false).await.unwrap().sim_time_s;
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert_eq!(robot.observe(false).await.unwrap().sim_time_s, t0);
    assert!(bridge.stop().success());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn wire_depth_back_projects_to_the_table_top() {
    let bridge = Bridge::start("chair-tablemiddle", &["--mode", "lockstep"]);
    let mut pen = Playpen::connect(&bridge.addr).await.unwrap();
    for px in [64, 128, 256] {
        let frame = RgbdFrame::decode(pen.third_person(px).await.unwrap()).unwrap();
        assert_eq!((frame.width, frame.height), (px, px));
        let protocol::camera::Intrinsics { fx, fy, cx, cy } = frame.intrinsics;
        // Project the table top's centre (3.0, 2.5, 0.765) into the image.
        let cam = frame.camera_in_world.inverse() * nalgebra::Point3::new(3.0, 2.5, 0.765);
        let (u, v) = (
            (fx * cam.x / cam.z + cx).floor(),
            (fy * cam.y / cam.z + cy).floor(),
        );
        let z = frame.depth_m[(v as u32 * px + u as u32) as usize] as f64;
        let (uc, vc) = (u + 0.5, v + 0.5);
        let p = frame.camera_in_world
            * nalgebra::Point3::new((uc - cx) * z / fx, (vc - cy) * z / fy, z);
        assert!(
            (p.z - 0.765).abs() < 0.01,
            "{px} px: the table top at height {:.4}",
            p.z
        );
        assert!((p.x - 3.0).abs() < 0.1 && (p.y - 2.5).abs() < 0.1, "{p:?}");
    }
    assert!(bridge.stop().success());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn real_time_commands_and_navigation_run_their_course() {
    let bridge = Bridge::start("chair-tablecorner", &["--speedup", "20"]);
    let mut robot = Robot::connect(&bridge.addr, "spot-1").await.unwrap();
    let t0 = robot.observe(false).await.unwrap().sim_time_s;
    let start = Instant::now();
    let hand = HandPose::default();
    let reply = robot
        .command(&Command {
            base_dx_m: 0.2,
            hand,
            ..Command::default()
        })
        .await
        .unwrap();
    let wall = start.elapsed();
    assert!(
        reply.sim_time_s - t0 >= 0.5 - 1e-6,
        "{} -> {}",
        t0,
        reply.sim_time_s
    );
    assert!(
        wall < Duration::from_secs(2),
        "one 0.5 s step at 20x took {wall:?}"
    );
    let body = reply.body.unwrap();
    let goal = Pose2::new(body.x + 0.8, body.y + 0.6, 0.5);
    let nav = robot.navigate_to(&[goal], 30.0).await.unwrap();
    assert_eq!(nav.status, pb::NavStatus::NavArrived as i32, "{nav:?}");
    let end = nav.body.unwrap();
    assert!(
        (end.x - goal.x).abs() < 0.05 && (end.y - goal.y).abs() < 0.05,
        "{end:?}"
    );
    let mut pen = Playpen::connect(&bridge.addr).await.unwrap();
    let truth = pen
        .world()
        .ground_truth(pb::Empty {})
        .await
        .unwrap()
        .into_inner();
    assert_eq!(truth.objects[0].object, "chair");
    assert_eq!(truth.robots[0].robot, "spot-1");
    assert!(bridge.stop().success(), "exit 0 on SIGINT");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_pixel_hint_grasps_what_the_camera_sees() {
    let bridge = Bridge::start("chair-tablecorner", &["--mode", "lockstep"]);
    let mut robot = Robot::connect(&bridge.addr, "spot-1").await.unwrap();
    let mut pen = Playpen::connect(&bridge.addr).await.unwrap();
    let truth = pen
        .world()
        .ground_truth(pb::Empty {})
        .await
        .unwrap()
        .into_inner();
    let chair = truth.objects[0].pose.unwrap();
    // Where the seat appears in the front-left camera.
    let obs = robot.observe(true).await.unwrap();
    let frame = RgbdFrame::decode(obs.images[0].clone()).unwrap();
    let cam = frame.camera_in_world.inverse() * nalgebra::Point3::new(chair.x, chair.y, 0.47);
    let protocol::camera::Intrinsics { fx, fy, cx, cy } = frame.intrinsics;
    let (u, v) = (fx * cam.x / cam.z + cx, fy * cam.y / cam.z + cy);
    assert!(
        cam.z > 0.0 && (0.0..64.0).contains(&u) && (0.0..64.0).contains(&v),
        "{u} {v}"
    );
    let reply = robot
        .grasp_pixel("front_left", u as u32, v as u32)
        .await
        .unwrap();
    assert!(reply.success, "{reply:?}");
    assert_eq!(reply.object, "chair");
    let obs = robot.observe(false).await.unwrap();
    assert_eq!(obs.grasped_object, "chair");
    assert!(!obs.gripper_open);
    let released = robot.release().await.unwrap();
    assert_eq!(released.object, "chair");
    assert!(bridge.stop().success());
}

#[test]
fn snapshot_writes_every_camera_and_a_map() {
    let dir = std::env::temp_dir().join(format!("robot-bridge-snapshot-{}", std::process::id()));
    let out = dir.join("sweep.png");
    let status = Process::new(env!("CARGO_BIN_EXE_robot-bridge"))
        .args(["sim", "snapshot", "--config"])
        .arg(task("sweep"))
        .arg("--out")
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    for name in [
        "sweep.png",
        "sweep-third_person.png",
        "sweep-third_person-depth.png",
        "sweep-spot-1-front_left.png",
        "sweep-spot-2-front_right.png",
    ] {
        let bytes = std::fs::read(dir.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(&bytes[1..4], b"PNG", "{name}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
    // A bad config is refused naming the key.
    let bad = std::env::temp_dir().join(format!("robot-bridge-bad-{}.toml", std::process::id()));
    std::fs::write(&bad, "[bridge]\nscene = \"sweep\"\nspeedup = -1.0\n").unwrap();
    let out = Process::new(env!("CARGO_BIN_EXE_robot-bridge"))
        .args(["sim", "--config"])
        .arg(&bad)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("speedup") && err.contains(&*bad.to_string_lossy()),
        "{err}"
    );
    std::fs::write(&bad, "[bridge]\nscene = \"sweep\"\nspeed_up = 2.0\n").unwrap();
    let out = Process::new(env!("CARGO_BIN_EXE_robot-bridge"))
        .args(["sim", "--config"])
        .arg(&bad)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("speed_up"));
    std::fs::remove_file(&bad).unwrap();
}
