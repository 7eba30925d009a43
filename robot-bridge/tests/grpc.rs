//! The `robot-bridge sim` process over real gRPC on loopback.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;
use std::process::{Command as Process, Stdio};
use std::time::{Duration, Instant};

use autopractice_tests::ServerProcess;
use autopractice_tests::corpus::{Corpus, GARBAGE, raw_call};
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
async fn with_a_token_every_service_needs_it_and_open_listening_needs_one() {
    let dir = std::env::temp_dir().join(format!("bridge-token-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("bridge.token");
    std::fs::write(&file, "0123abcd\n").unwrap();
    let file_arg = file.display().to_string();
    let bridge = Bridge::start("sweep", &["--mode", "lockstep", "--token-file", &file_arg]);
    // Without the token, or with another, nothing moves and nothing is seen.
    let err = Robot::connect(&bridge.addr, "spot-1").await.unwrap_err();
    assert!(err.to_string().contains("needs a bearer token"), "{err}");
    let wrong = protocol::auth::Bearer::token("0123abce").unwrap();
    let err = Robot::connect_with(&bridge.addr, "spot-1", &wrong.into())
        .await
        .unwrap_err();
    assert!(err.to_string().contains("wrong bearer token"), "{err}");
    let mut pen = Playpen::connect(&bridge.addr).await.unwrap();
    let status = pen.world().ground_truth(pb::Empty {}).await.unwrap_err();
    assert_eq!(status.code(), Code::Unauthenticated);
    assert!(pen.third_person(0).await.is_err());
    // With it, all three services answer.
    let right = protocol::auth::ClientAccess::from_files(Some(&file), None).unwrap();
    let mut robot = Robot::connect_with(&bridge.addr, "spot-1", &right)
        .await
        .unwrap();
    robot.observe(false).await.unwrap();
    let mut pen = Playpen::connect_with(&bridge.addr, &right).await.unwrap();
    pen.world().ground_truth(pb::Empty {}).await.unwrap();
    pen.third_person(0).await.unwrap();
    assert!(bridge.stop().success());
    // Beyond loopback without a token: refused before it listens.
    let out = Process::new(env!("CARGO_BIN_EXE_robot-bridge"))
        .args(["sim", "--config"])
        .arg(task("sweep"))
        .args(["--listen", "0.0.0.0:0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("refusing to listen on 0.0.0.0:0 without a token"),
        "{stderr}"
    );
    assert!(!String::from_utf8_lossy(&out.stdout).contains("listening"));
    // A key that is not a key: an error at start, before "listening".
    let (cert, key) = (dir.join("cert.pem"), dir.join("key.pem"));
    std::fs::write(&cert, "not a certificate").unwrap();
    std::fs::write(&key, "not a key").unwrap();
    let out = Process::new(env!("CARGO_BIN_EXE_robot-bridge"))
        .args(["sim", "--config"])
        .arg(task("sweep"))
        .args(["--listen", "127.0.0.1:0", "--tls-cert"])
        .arg(&cert)
        .arg("--tls-key")
        .arg(&key)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(!String::from_utf8_lossy(&out.stdout).contains("listening"));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("TLS certificate or key is unusable"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn over_tls_a_client_with_the_ca_and_the_token_is_served() {
    let dir = std::env::temp_dir().join(format!("bridge-tls-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let key = rcgen::generate_simple_self_signed(vec!["localhost".to_owned()]).unwrap();
    let (cert, pem_key, token, ca) = (
        dir.join("cert.pem"),
        dir.join("key.pem"),
        dir.join("bridge.token"),
        dir.join("ca.pem"),
    );
    std::fs::write(&cert, key.cert.pem()).unwrap();
    std::fs::write(&ca, key.cert.pem()).unwrap();
    std::fs::write(&pem_key, key.signing_key.serialize_pem()).unwrap();
    std::fs::write(&token, "t0ken\n").unwrap();
    let arg = |p: &std::path::Path| p.display().to_string();
    let bridge = Bridge::start(
        "sweep",
        &[
            "--mode",
            "lockstep",
            "--tls-cert",
            &arg(&cert),
            "--tls-key",
            &arg(&pem_key),
            "--token-file",
            &arg(&token),
        ],
    );
    let port = bridge.addr.rsplit(':').next().unwrap();
    let addr = format!("localhost:{port}");
    let access = protocol::auth::ClientAccess::from_files(Some(&token), Some(&ca)).unwrap();
    let mut robot = Robot::connect_with(&addr, "spot-1", &access).await.unwrap();
    assert_eq!(robot.observe(true).await.unwrap().images.len(), 2);
    let mut pen = Playpen::connect_with(&addr, &access).await.unwrap();
    pen.world().ground_truth(pb::Empty {}).await.unwrap();
    // Plain HTTP/2 to a TLS bridge, or TLS without the token: refused.
    assert!(Robot::connect(&addr, "spot-1").await.is_err());
    let no_token = protocol::auth::ClientAccess::from_files(None, Some(&ca)).unwrap();
    let err = Robot::connect_with(&addr, "spot-1", &no_token)
        .await
        .unwrap_err();
    assert!(err.to_string().contains("needs a bearer token"), "{err}");
    assert!(bridge.stop().success());
    std::fs::remove_dir_all(&dir).ok();
}

/// File handles `pid` holds.
fn open_files(pid: u32) -> usize {
    std::fs::read_dir(format!("/proc/{pid}/fd")).map_or(0, |d| d.count())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn thousands_of_silent_connections_neither_exhaust_the_bridge_nor_lock_out_a_client() {
    let bridge = Bridge::start("sweep", &["--mode", "lockstep"]);
    let before = open_files(bridge.process.pid());
    // Connections that never send a byte, far beyond the bridge's limit.
    let mut silent = Vec::new();
    for _ in 0..2_000 {
        silent.push(tokio::net::TcpStream::connect(&bridge.addr).await.unwrap());
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    let held = open_files(bridge.process.pid());
    assert!(
        held <= before + protocol::incoming::MAX_CONNECTIONS + 16,
        "{held} file handles (before: {before})"
    );
    // A client that speaks is served at once, the silent ones still open.
    let started = Instant::now();
    let mut robot = Robot::connect(&bridge.addr, "spot-1").await.unwrap();
    robot.observe(false).await.unwrap();
    assert!(
        started.elapsed() < Duration::from_secs(2),
        "{:?}",
        started.elapsed()
    );
    // Within the handshake timeout the silent ones are gone.
    tokio::time::sleep(protocol::incoming::HANDSHAKE_TIMEOUT + Duration::from_secs(1)).await;
    let after = open_files(bridge.process.pid());
    assert!(
        after <= before + 4,
        "{after} file handles (before: {before})"
    );
    robot.observe(false).await.unwrap();
    drop(silent);
    assert!(bridge.stop().success());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_sends_a_thousand_calls_and_never_reads_costs_the_bridge_little() {
    use prost::Message;
    let bridge = Bridge::start("sweep", &["--mode", "lockstep"]);
    let idle = autopractice_tests::memory_of(bridge.process.pid(), "VmRSS").expect("rss");
    let tcp = tokio::net::TcpStream::connect(&bridge.addr).await.unwrap();
    let (client, connection) = h2::client::handshake(tcp).await.unwrap();
    tokio::spawn(connection);
    // The bridge's settings (its stream limit among them) arrive first; a
    // client that ignores them has its extra streams refused.
    tokio::time::sleep(Duration::from_millis(300)).await;
    // Observations with both 256 px cameras, about 1 MB each; the bodies
    // of the answers are never read, so the flow-control window never
    // opens and every answer the bridge starts stays in its memory.
    let body = {
        let request = pb::ObservationRequest {
            robot: "spot-1".into(),
            with_images: true,
            image_px: 256,
            surround: false,
        }
        .encode_to_vec();
        let mut framed = vec![0u8];
        framed.extend_from_slice(&(request.len() as u32).to_be_bytes());
        framed.extend_from_slice(&request);
        bytes::Bytes::from(framed)
    };
    let uri = format!(
        "http://{}/autopractice.robot.v1.RobotService/GetObservation",
        bridge.addr
    );
    let sender = tokio::spawn(async move {
        let mut client = client;
        let mut answers = Vec::new();
        for _ in 0..1_000 {
            client = client.ready().await.unwrap();
            let request = http::Request::post(uri.as_str())
                .header("content-type", "application/grpc")
                .header("te", "trailers")
                .body(())
                .unwrap();
            let (answer, mut stream) = client.send_request(request, false).unwrap();
            stream.send_data(body.clone(), true).unwrap();
            answers.push(answer);
        }
        answers
    });
    let answers = sender.await.expect("the client ran");
    tokio::time::sleep(Duration::from_secs(2)).await;
    eprintln!("{} calls sent", answers.len());
    let peak = autopractice_tests::memory_of(bridge.process.pid(), "VmHWM").expect("hwm");
    let above = peak.saturating_sub(idle);
    eprintln!("peak {} MB above idle", above >> 20);
    assert!(above < 100 << 20, "peak {} MB above idle", above >> 20);
    // Another client is served meanwhile.
    let mut robot = Robot::connect(&bridge.addr, "spot-2").await.unwrap();
    robot.observe(true).await.unwrap();
    drop(answers);
    assert!(bridge.stop().success());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_corpus_of_bad_requests_is_refused_cheaply_naming_the_field() {
    let bridge = Bridge::start("sweep", &["--mode", "lockstep"]);
    let mut c = Corpus::new();
    let idle = autopractice_tests::memory_of(bridge.process.pid(), "VmRSS").expect("rss");
    let mut robots = raw(&bridge.addr).await;
    let mut pen = Playpen::connect(&bridge.addr).await.unwrap();
    let obs = |robot: &str, px| pb::ObservationRequest {
        robot: robot.into(),
        with_images: true,
        image_px: px,
        surround: false,
    };
    c.refused(
        "get_observation: spot-9",
        robots.get_observation(obs("spot-9", 0)).await,
        Code::NotFound,
        "spot-9",
    );
    c.refused(
        "get_observation: image_px = 4000",
        robots.get_observation(obs("spot-1", 4000)).await,
        Code::InvalidArgument,
        "image_px = 4000",
    );
    c.refused(
        "get_observation: image_px = 3",
        robots.get_observation(obs("spot-1", 3)).await,
        Code::InvalidArgument,
        "image_px = 3",
    );
    let hand = HandPose::default();
    c.refused(
        "command: base_dx_m = NaN",
        robots.command(command("spot-1", f64::NAN, hand)).await,
        Code::InvalidArgument,
        "base_dx_m = NaN",
    );
    c.refused(
        "command: base_dx_m = 5",
        robots.command(command("spot-1", 5.0, hand)).await,
        Code::InvalidArgument,
        "base_dx_m = 5",
    );
    let high = HandPose { z: 9.0, ..hand };
    c.refused(
        "command: hand_z_m = 9",
        robots.command(command("spot-1", 0.0, high)).await,
        Code::InvalidArgument,
        "hand_z_m = 9",
    );
    let inf = HandPose {
        yaw: f64::INFINITY,
        ..hand
    };
    c.refused(
        "command: hand_yaw_rad = inf",
        robots.command(command("spot-1", 0.0, inf)).await,
        Code::InvalidArgument,
        "hand_yaw_rad = inf",
    );
    let mut no_hand = command("spot-1", 0.0, hand);
    no_hand.hand = None;
    c.refused(
        "command: hand",
        robots.command(no_hand).await,
        Code::InvalidArgument,
        "hand",
    );
    let mut bad_gripper = command("spot-1", 0.0, hand);
    bad_gripper.gripper = 17;
    c.refused(
        "command: gripper = 17",
        robots.command(bad_gripper).await,
        Code::InvalidArgument,
        "gripper = 17",
    );
    c.refused(
        "command: nobody",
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
    c.refused(
        "grasp: pixel.u = 64",
        robots.grasp(pixel(64, 0, "front_left")).await,
        Code::InvalidArgument,
        "pixel.u = 64",
    );
    c.refused(
        "grasp: periscope",
        robots.grasp(pixel(0, 0, "periscope")).await,
        Code::NotFound,
        "periscope",
    );
    let nan_point = pb::GraspRequest {
        robot: "spot-2".into(),
        target: Some(pb::grasp_request::Target::Point(pb::Point3 {
            x: f64::NAN,
            y: 0.0,
            z: 0.0,
        })),
    };
    c.refused(
        "grasp: point.x = NaN",
        robots.grasp(nan_point).await,
        Code::InvalidArgument,
        "point.x = NaN",
    );
    let no_target = pb::GraspRequest {
        robot: "spot-2".into(),
        target: None,
    };
    c.refused(
        "grasp: target",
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
    c.refused(
        "navigate_to: waypoints",
        robots.navigate_to(nav(vec![], 10.0)).await,
        Code::InvalidArgument,
        "waypoints",
    );
    c.refused(
        "navigate_to: waypoints[0].y = NaN",
        robots.navigate_to(nav(vec![wp(1.0, f64::NAN)], 10.0)).await,
        Code::InvalidArgument,
        "waypoints[0].y = NaN",
    );
    c.refused(
        "navigate_to: waypoints[1]",
        robots
            .navigate_to(nav(vec![wp(2.0, 2.0), wp(0.1, 2.0)], 10.0))
            .await,
        Code::InvalidArgument,
        "waypoints[1]",
    );
    c.refused(
        "navigate_to: timeout_s = -1",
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
    c.refused(
        "set_object_pose: chair",
        world.set_object_pose(object("chair", 1.0)).await,
        Code::NotFound,
        "chair",
    );
    c.refused(
        "set_object_pose: pose.x = NaN",
        world.set_object_pose(object("bag", f64::NAN)).await,
        Code::InvalidArgument,
        "pose.x = NaN",
    );
    c.refused(
        "set_object_pose: pose",
        world.set_object_pose(object("bag", 40.0)).await,
        Code::InvalidArgument,
        "pose",
    );
    // Finite, but beyond any playpen: a yaw of 1e300 (or 1e39 for a robot)
    // used to panic the physics thread inside its bounding-volume build.
    let spun = pb::ObjectPose {
        object: "bag".into(),
        pose: Some(pb::Pose2 {
            x: 2.0,
            y: 2.0,
            yaw: 1e300,
        }),
    };
    c.refused(
        "set_object_pose: pose.yaw = 1",
        world.set_object_pose(spun).await,
        Code::InvalidArgument,
        "pose.yaw = 1",
    );
    let spun_robot = pb::RobotPose {
        robot: "spot-2".into(),
        pose: Some(pb::Pose2 {
            x: 3.0,
            y: 2.5,
            yaw: 1e39,
        }),
    };
    c.refused(
        "set_robot_pose: pose.yaw = 1",
        world.set_robot_pose(spun_robot).await,
        Code::InvalidArgument,
        "pose.yaw = 1",
    );
    let far = pb::RobotPose {
        robot: "spot-2".into(),
        pose: Some(wp(1e7, 2.0)),
    };
    c.refused(
        "set_robot_pose: pose.x = 10000000: must lie within [-100, 100]",
        world.set_robot_pose(far).await,
        Code::InvalidArgument,
        "pose.x = 10000000: must lie within [-100, 100]",
    );
    let robot_pose = pb::RobotPose {
        robot: "spot-1".into(),
        pose: Some(wp(0.1, 0.1)),
    };
    c.refused(
        "set_robot_pose: railings",
        world.set_robot_pose(robot_pose).await,
        Code::InvalidArgument,
        "railings",
    );
    c.refused(
        "reset: kitchen",
        world
            .reset(pb::ResetRequest {
                scene: "kitchen".into(),
                seed: 1,
            })
            .await,
        Code::NotFound,
        "kitchen",
    );
    c.refused(
        "step: steps = 0",
        world.step(pb::StepRequest { steps: 0 }).await,
        Code::InvalidArgument,
        "steps = 0",
    );
    let timing = pb::TimingRequest {
        mode: 0,
        speedup: -3.0,
    };
    c.refused(
        "set_timing: speedup = -3",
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
    c.refused(
        "render: sofa",
        world.render(render).await,
        Code::NotFound,
        "sofa",
    );
    let image = pb::ImageRequest {
        camera: "ceiling".into(),
        image_px: 0,
    };
    c.refused(
        "get_image: ceiling",
        pen_cameras(&bridge.addr).await.get_image(image).await,
        Code::NotFound,
        "ceiling",
    );
    // Bytes that are no protobuf message, to each service.
    for (path, message) in [
        (
            "/autopractice.robot.v1.RobotService/Command",
            "CommandRequest",
        ),
        (
            "/autopractice.robot.v1.RobotService/GetObservation",
            "ObservationRequest",
        ),
        ("/autopractice.robot.v1.WorldService/Reset", "ResetRequest"),
        (
            "/autopractice.robot.v1.CameraService/GetImage",
            "ImageRequest",
        ),
    ] {
        c.refused_status(
            &format!("garbage to {path}"),
            raw_call(&bridge.addr, path, GARBAGE.to_vec(), None).await,
            Code::InvalidArgument,
            message,
        );
    }
    c.refused_status(
        "an unknown method",
        raw_call(
            &bridge.addr,
            "/autopractice.robot.v1.RobotService/Teleport",
            Vec::new(),
            None,
        )
        .await,
        Code::Unimplemented,
        "",
    );
    // Megabyte names: refused, and not echoed back whole.
    let huge = "r".repeat(1 << 20);
    c.refused(
        "get_observation: a 1 MB robot name",
        robots.get_observation(obs(&huge, 0)).await,
        Code::NotFound,
        "(1048576 bytes)",
    );
    c.refused(
        "get_image: a 1 MB camera name",
        pen_cameras(&bridge.addr)
            .await
            .get_image(pb::ImageRequest {
                camera: huge.clone(),
                image_px: 0,
            })
            .await,
        Code::NotFound,
        "(1048576 bytes)",
    );
    c.refused(
        "set_object_pose: a 1 MB object name",
        world.set_object_pose(object(&huge, 1.0)).await,
        Code::NotFound,
        "(1048576 bytes)",
    );
    c.refused(
        "reset: a 1 MB scene name",
        world
            .reset(pb::ResetRequest {
                scene: huge.clone(),
                seed: 0,
            })
            .await,
        Code::NotFound,
        "(1048576 bytes)",
    );
    c.refused(
        "render: a 1 MB object name",
        world
            .render(pb::RenderRequest {
                overrides: vec![object(&huge, 1.0)],
                camera: String::new(),
                image_px: 0,
            })
            .await,
        Code::NotFound,
        "(1048576 bytes)",
    );
    let mut sideways = command("spot-1", 0.0, hand);
    sideways.base_dy_m = f64::INFINITY;
    c.refused(
        "command: base_dy_m = inf",
        robots.command(sideways).await,
        Code::InvalidArgument,
        "base_dy_m = inf",
    );
    let mut turn = command("spot-1", 0.0, hand);
    turn.base_dyaw_rad = f64::NAN;
    c.refused(
        "command: base_dyaw_rad = NaN",
        robots.command(turn).await,
        Code::InvalidArgument,
        "base_dyaw_rad = NaN",
    );
    let far_hand = HandPose { x: 1e300, ..hand };
    c.refused(
        "command: hand_x_m = 1e300",
        robots.command(command("spot-1", 0.0, far_hand)).await,
        Code::InvalidArgument,
        "hand_x_m",
    );
    c.refused(
        "step: steps = 200000",
        world.step(pb::StepRequest { steps: 200_000 }).await,
        Code::InvalidArgument,
        "steps = 200000",
    );
    c.refused(
        "set_timing: mode = 99",
        world
            .set_timing(pb::TimingRequest {
                mode: 99,
                speedup: 0.0,
            })
            .await,
        Code::InvalidArgument,
        "mode = 99",
    );
    c.refused(
        "set_timing: speedup = NaN",
        world
            .set_timing(pb::TimingRequest {
                mode: 0,
                speedup: f64::NAN,
            })
            .await,
        Code::InvalidArgument,
        "speedup = NaN",
    );
    c.refused(
        "render: image_px = 100000",
        world
            .render(pb::RenderRequest {
                overrides: Vec::new(),
                camera: String::new(),
                image_px: 100_000,
            })
            .await,
        Code::InvalidArgument,
        "image_px = 100000",
    );
    c.refused(
        "render: an override at NaN",
        world
            .render(pb::RenderRequest {
                overrides: vec![object("bag", f64::NAN)],
                camera: String::new(),
                image_px: 0,
            })
            .await,
        Code::InvalidArgument,
        "overrides[0].pose.x = NaN",
    );
    c.refused(
        "get_image: image_px = 1",
        pen_cameras(&bridge.addr)
            .await
            .get_image(pb::ImageRequest {
                camera: String::new(),
                image_px: 1,
            })
            .await,
        Code::InvalidArgument,
        "image_px = 1",
    );
    c.refused(
        "navigate_to: 300 waypoints",
        robots.navigate_to(nav(vec![wp(2.0, 2.0); 300], 10.0)).await,
        Code::InvalidArgument,
        "at most 256",
    );
    c.refused(
        "navigate_to: timeout_s = NaN",
        robots.navigate_to(nav(vec![wp(2.0, 2.0)], f64::NAN)).await,
        Code::InvalidArgument,
        "timeout_s = NaN",
    );
    c.refused(
        "set_robot_pose: an unknown robot",
        world
            .set_robot_pose(pb::RobotPose {
                robot: "spot-7".into(),
                pose: Some(wp(2.0, 2.0)),
            })
            .await,
        Code::NotFound,
        "spot-7",
    );
    c.refused(
        "release: an unknown robot",
        robots
            .release(pb::RobotRequest {
                robot: "spot-8".into(),
            })
            .await,
        Code::NotFound,
        "spot-8",
    );
    c.refused(
        "stop: an unknown robot",
        robots
            .stop(pb::RobotRequest {
                robot: "spot-0".into(),
            })
            .await,
        Code::NotFound,
        "spot-0",
    );
    c.refused(
        "set_object_pose: no pose",
        world
            .set_object_pose(pb::ObjectPose {
                object: "bag".into(),
                pose: None,
            })
            .await,
        Code::InvalidArgument,
        "pose",
    );
    let mut tiny = pixel(0, 0, "front_left");
    if let Some(pb::grasp_request::Target::Pixel(p)) = tiny.target.as_mut() {
        p.image_px = 3;
    }
    c.refused(
        "grasp: image_px = 3",
        robots.grasp(tiny).await,
        Code::InvalidArgument,
        "image_px = 3",
    );
    c.finish(40);
    let peak = autopractice_tests::memory_of(bridge.process.pid(), "VmHWM").expect("hwm");
    let above = peak.saturating_sub(idle);
    assert!(above < 100 << 20, "peak {} MB above idle", above >> 20);
    // After all of that the world still serves.
    let mut robot = Robot::connect(&bridge.addr, "spot-1").await.unwrap();
    let o = robot.observe(true).await.unwrap();
    assert_eq!(o.images.len(), 2);
    assert_eq!(o.grasped_object, "broom");
    let all = robot.observe_surround().await.unwrap();
    let names: Vec<&str> = all.images.iter().map(|i| i.camera.as_str()).collect();
    assert_eq!(
        names,
        ["front_left", "front_right", "left", "right", "back"]
    );
    assert_eq!(all.images[..2], o.images[..]);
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
