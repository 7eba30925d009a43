//! The `reward-server` process over real gRPC on loopback, on frames the
//! simulated playpen renders; the TorchScript backend against generated
//! models; the remote backend against a slow fake server.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::Command as Process;
use std::time::{Duration, Instant};

use autopractice_tests::ServerProcess;
use autopractice_tests::corpus::{Corpus, GARBAGE, raw_call};
use protocol::pb::reward as pb;
use protocol::pb::reward::reward_service_client::RewardServiceClient;
#[cfg(feature = "torchscript")]
use reward_server::backend::{Image, Segmenter, TorchScriptBackend};
use reward_server::rewards::{chair_reward, yaw_error};
use robot_bridge::config::StepMode;
use robot_bridge::render::{Camera, Culling, Lighting, RgbdFrame, render};
use robot_bridge::world::{ObjectId, Pose2, World};
use taskfile::TaskFile;
use tonic::Code;

fn task(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(format!("../deploy/tasks/{name}.toml"))
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("reward-server-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// A copy of a task file with `[reward]` lines replaced.
fn task_with(name: &str, replace: &[(&str, &str)]) -> PathBuf {
    let mut text = std::fs::read_to_string(task(name)).unwrap();
    for (from, to) in replace {
        assert!(text.contains(from), "{from}");
        text = text.replace(from, to);
    }
    let path = scratch(&format!("{name}-{}.toml", text.len()));
    std::fs::write(&path, text).unwrap();
    path
}

/// A running reward server; `stop` sends SIGTERM and returns the exit
/// status.
struct Server {
    process: ServerProcess,
    addr: String,
}

impl Server {
    fn start(config: &Path, extra: &[&str]) -> Self {
        let mut command = Process::new(env!("CARGO_BIN_EXE_reward-server"));
        command
            .arg("--config")
            .arg(config)
            .args(["--listen", "127.0.0.1:0"])
            .args(extra);
        let process = ServerProcess::start(command, "reward-server");
        let addr = process.addr().to_owned();
        Self { process, addr }
    }

    async fn client(&self) -> RewardServiceClient<tonic::transport::Channel> {
        RewardServiceClient::connect(format!("http://{}", self.addr))
            .await
            .unwrap()
            .max_decoding_message_size(32 << 20)
            .max_encoding_message_size(32 << 20)
    }

    fn stop(self) -> std::process::ExitStatus {
        self.process.stop(libc::SIGTERM)
    }
}

fn scene(name: &str) -> World {
    let file = TaskFile::load(&task(name)).unwrap();
    let mut cfg = file.bridge().unwrap().clone();
    cfg.mode = StepMode::Lockstep;
    World::new(cfg, file.robots().entries())
}

fn shot(w: &World, overrides: &[(ObjectId, Pose2)], px: u32) -> RgbdFrame {
    render(
        &Camera::third_person(px),
        &w.draw_boxes(overrides),
        Lighting::at(0.0, 0.0, 600.0),
        0.0,
        0,
        Culling::Aabb,
    )
}

/// The wire form of a rendered frame.
fn wire(f: &RgbdFrame) -> pb::RgbdImage {
    f.to_wire(0.0)
}

fn state(x: f64, y: f64, yaw: f64) -> pb::ObjectState {
    pb::ObjectState {
        x,
        y,
        yaw,
        part_height_m: 0.0,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn evaluate_gives_the_paper_reward_from_the_rendered_chair() {
    let server = Server::start(&task("chair-tablecorner"), &[]);
    let mut client = server.client().await;
    let mut w = scene("chair-tablecorner");
    let chair = Pose2::new(3.0, 2.0, 0.4);
    w.set_object_pose("chair", chair).unwrap();
    let goal = state(3.6, 2.3, 0.9);
    let reply = client
        .evaluate(pb::EvaluateRequest {
            task: "chair".into(),
            frames: vec![wire(&shot(&w, &[], 128))],
            previous: None,
            goal: Some(goal),
            last_step: false,
            masks: false,
        })
        .await
        .unwrap()
        .into_inner();
    let s = reply.state.unwrap_or_else(|| panic!("no chair: {reply:?}"));
    assert!(
        ((s.x - chair.x).powi(2) + (s.y - chair.y).powi(2)).sqrt() < 0.05,
        "{s:?}"
    );
    let x = ((s.x - goal.x).powi(2) + (s.y - goal.y).powi(2)).sqrt();
    let expected = chair_reward(x, yaw_error(s.yaw, goal.yaw, 1));
    assert!((reply.reward.unwrap() - expected).abs() < 1e-9);
    assert_eq!(reply.success, expected > 1.0);
    assert_eq!(reply.accepted.len(), 1);
    assert_eq!(reply.accepted[0].camera, "third_person");
    assert!(
        reply.accepted[0].mask.is_empty(),
        "masks were not asked for"
    );
    // The appendix's five terms, summed in order, are the reward.
    let names: Vec<&str> = reply.terms.iter().map(|t| t.name.as_str()).collect();
    assert_eq!(names, ["-x", "e^-x", "e^-10x", "e^-w", "e^-10w"]);
    let sum = reply.terms.iter().fold(0.0, |s, t| s + t.value);
    assert_eq!(sum.to_bits(), reply.reward.unwrap().to_bits());
    let stages: Vec<&str> = reply.latency.iter().map(|l| l.stage.as_str()).collect();
    assert_eq!(stages, ["decode", "segment", "geometry", "reward", "total"]);
    // At the goal the step succeeds; asked for, the accepted detection
    // comes with its mask over its box.
    w.set_object_pose("chair", Pose2::new(3.6, 2.3, 0.9))
        .unwrap();
    let at_goal = client
        .evaluate(pb::EvaluateRequest {
            task: "chair".into(),
            frames: vec![wire(&shot(&w, &[], 128))],
            previous: None,
            goal: Some(goal),
            last_step: false,
            masks: true,
        })
        .await
        .unwrap()
        .into_inner();
    assert!(
        at_goal.success && at_goal.reward.unwrap() > 1.0,
        "{at_goal:?}"
    );
    let a = &at_goal.accepted[0];
    let b = a.r#box.unwrap();
    assert_eq!(a.mask.len() as u32, (b.x1 - b.x0) * (b.y1 - b.y0));
    let inside = a.mask.iter().filter(|&&m| m == 1).count();
    assert!(
        inside > a.mask.len() / 10,
        "{inside} of {} inside",
        a.mask.len()
    );
    // The goal from a goal image: the chair drawn at the goal pose.
    let goal_image = shot(&w, &[(ObjectId::Chair, Pose2::new(1.4, 3.8, 1.57))], 256);
    let g = client
        .goal_from_image(pb::GoalRequest {
            task: "chair".into(),
            frames: vec![wire(&goal_image)],
        })
        .await
        .unwrap()
        .into_inner()
        .goal
        .unwrap();
    assert!(
        ((g.x - 1.4).powi(2) + (g.y - 3.8).powi(2)).sqrt() < 0.05,
        "{g:?}"
    );
    assert!(yaw_error(g.yaw, 1.57, 1).to_degrees() < 10.0, "{g:?}");
    assert!(server.stop().success());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn no_detection_no_reward_and_the_sweep_progress_term() {
    let server = Server::start(&task("sweep"), &[]);
    let mut client = server.client().await;
    let mut w = scene("sweep");
    w.set_object_pose("bag", Pose2::new(4.0, 3.9, 0.0)).unwrap();
    let ask = |frames, previous| pb::EvaluateRequest {
        task: "sweep".into(),
        frames,
        previous,
        goal: None,
        last_step: false,
        masks: false,
    };
    let reply = client
        .evaluate(ask(
            vec![wire(&shot(&w, &[], 128))],
            Some(state(3.0, 3.9, 0.0)),
        ))
        .await
        .unwrap()
        .into_inner();
    // The target spans x 4.3..5.3: the bag at 4.0 is 0.3 m short of it,
    // and was 1.3 m short before: progress 1.0 m.
    let d = reply.distance_m.unwrap();
    assert!((d - 0.3).abs() < 0.05, "{d}");
    let expected = reward_server::rewards::sweep_reward(1.3, d);
    assert!((reply.reward.unwrap() - expected).abs() < 0.6, "{reply:?}");
    assert!(reply.reward.unwrap() > 9.0);
    // A frame without the bag: no state, no reward, nothing made up.
    w.set_object_pose("bag", Pose2::new(0.3, 0.3, 0.0)).unwrap();
    let mut hidden = shot(&w, &[], 64);
    for p in hidden.rgb.chunks_exact_mut(3) {
        p.copy_from_slice(&[120, 120, 120]);
    }
    let reply = client
        .evaluate(ask(vec![wire(&hidden)], None))
        .await
        .unwrap()
        .into_inner();
    assert!(
        reply.state.is_none() && reply.reward.is_none() && !reply.success,
        "{reply:?}"
    );
    assert!(server.stop().success());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_corpus_of_bad_input_is_refused_cheaply_naming_the_field() {
    let mut c = Corpus::new();
    let token = scratch("token");
    std::fs::write(&token, "s3cret\n").unwrap();
    let server = Server::start(
        &task("chair-tablemiddle"),
        &["--token-file", token.to_str().unwrap()],
    );
    let idle = autopractice_tests::memory_of(server.process.pid(), "VmRSS").expect("rss");
    let w = scene("chair-tablemiddle");
    let good = wire(&shot(&w, &[], 64));
    let ask = |frames: Vec<pb::RgbdImage>| {
        let mut r = tonic::Request::new(pb::EvaluateRequest {
            task: "chair".into(),
            frames,
            previous: None,
            goal: Some(state(4.6, 2.5, 0.0)),
            last_step: false,
            masks: false,
        });
        r.metadata_mut()
            .insert("authorization", "Bearer s3cret".parse().unwrap());
        r
    };
    let mut client = server.client().await;
    // Without the token, or with another one: refused.
    let plain = pb::EvaluateRequest {
        task: "chair".into(),
        frames: vec![good.clone()],
        previous: None,
        goal: Some(state(4.6, 2.5, 0.0)),
        last_step: false,
        masks: false,
    };
    c.refused(
        "evaluate: bearer token",
        client.evaluate(plain.clone()).await,
        Code::Unauthenticated,
        "bearer token",
    );
    let mut wrong = tonic::Request::new(plain);
    wrong
        .metadata_mut()
        .insert("authorization", "Bearer guess".parse().unwrap());
    c.refused(
        "evaluate: wrong bearer token",
        client.evaluate(wrong).await,
        Code::Unauthenticated,
        "wrong bearer token",
    );
    assert!(
        client
            .evaluate(ask(vec![good.clone()]))
            .await
            .unwrap()
            .into_inner()
            .state
            .is_some()
    );

    let mut empty = good.clone();
    empty.rgb.clear();
    c.refused(
        "evaluate: frames[0].rgb",
        client.evaluate(ask(vec![empty])).await,
        Code::InvalidArgument,
        "frames[0].rgb",
    );
    let mut short_depth = good.clone();
    short_depth.depth_m.truncate(100);
    c.refused(
        "evaluate: frames[1].depth_m",
        client.evaluate(ask(vec![good.clone(), short_depth])).await,
        Code::InvalidArgument,
        "frames[1].depth_m",
    );
    let mut nan_k = good.clone();
    nan_k.intrinsics.as_mut().unwrap().fx = f64::NAN;
    c.refused(
        "evaluate: intrinsics.fx",
        client.evaluate(ask(vec![nan_k])).await,
        Code::InvalidArgument,
        "intrinsics.fx",
    );
    let mut bad_q = good.clone();
    bad_q.extrinsics.as_mut().unwrap().qw = 3.0;
    c.refused(
        "evaluate: frames[0].extrinsics",
        client.evaluate(ask(vec![bad_q])).await,
        Code::InvalidArgument,
        "frames[0].extrinsics",
    );
    let mut no_k = good.clone();
    no_k.intrinsics = None;
    c.refused(
        "evaluate: frames[0].intrinsics",
        client.evaluate(ask(vec![no_k])).await,
        Code::InvalidArgument,
        "frames[0].intrinsics",
    );
    c.refused(
        "evaluate: frames",
        client.evaluate(ask(vec![])).await,
        Code::InvalidArgument,
        "frames",
    );
    let mut other_task = ask(vec![good.clone()]);
    other_task.get_mut().task = "juggling".into();
    c.refused(
        "evaluate: task = \"juggling\"",
        client.evaluate(other_task).await,
        Code::InvalidArgument,
        "task = \"juggling\"",
    );
    let mut no_goal = ask(vec![good.clone()]);
    no_goal.get_mut().goal = None;
    c.refused(
        "evaluate: goal",
        client.evaluate(no_goal).await,
        Code::InvalidArgument,
        "goal",
    );
    let mut nan_prev = ask(vec![good.clone()]);
    nan_prev.get_mut().previous = Some(state(f64::NAN, 0.0, 0.0));
    c.refused(
        "evaluate: previous.x",
        client.evaluate(nan_prev).await,
        Code::InvalidArgument,
        "previous.x",
    );
    // Finite but physically impossible: an estimate a light-year away, a
    // camera 1e300 m up (the dustpan would stand "upright" at that height).
    let mut far_prev = ask(vec![good.clone()]);
    far_prev.get_mut().previous = Some(state(1e308, 1e308, 0.0));
    c.refused(
        "evaluate: previous.x = 100000000",
        client.evaluate(far_prev).await,
        Code::InvalidArgument,
        "previous.x = 100000000",
    );
    let mut spun_goal = ask(vec![good.clone()]);
    spun_goal.get_mut().goal = Some(state(1.0, 1.0, 1e39));
    c.refused(
        "evaluate: goal.yaw",
        client.evaluate(spun_goal).await,
        Code::InvalidArgument,
        "goal.yaw",
    );
    let mut high = good.clone();
    high.extrinsics.as_mut().unwrap().z = 1e300;
    c.refused(
        "evaluate: frames[0].extrinsics.z",
        client.evaluate(ask(vec![high])).await,
        Code::InvalidArgument,
        "frames[0].extrinsics.z",
    );
    let mut huge = good.clone();
    (huge.width, huge.height) = (3_062_868_337, 2_007_567_422);
    huge.rgb.truncate(26);
    c.refused(
        "evaluate: width = 3062868337",
        client.evaluate(ask(vec![huge.clone()])).await,
        Code::InvalidArgument,
        "width = 3062868337",
    );
    let segment_frame = |frame: pb::RgbdImage| {
        let mut r = tonic::Request::new(pb::SegmentRequest {
            frame: Some(frame),
            prompt: "chair".into(),
        });
        r.metadata_mut()
            .insert("authorization", "Bearer s3cret".parse().unwrap());
        r
    };
    c.refused(
        "segment: width = 3062868337",
        client.segment(segment_frame(huge)).await,
        Code::InvalidArgument,
        "width = 3062868337",
    );
    let segment = |prompt: &str| {
        let mut r = tonic::Request::new(pb::SegmentRequest {
            frame: Some(good.clone()),
            prompt: prompt.into(),
        });
        r.metadata_mut()
            .insert("authorization", "Bearer s3cret".parse().unwrap());
        r
    };
    c.refused(
        "segment: prompt \"unicorn\"",
        client.segment(segment("unicorn")).await,
        Code::InvalidArgument,
        "prompt \"unicorn\"",
    );
    for (path, message) in [
        (
            "/autopractice.reward.v1.RewardService/Evaluate",
            "EvaluateRequest",
        ),
        (
            "/autopractice.reward.v1.RewardService/Segment",
            "SegmentRequest",
        ),
        (
            "/autopractice.reward.v1.RewardService/GoalFromImage",
            "GoalRequest",
        ),
    ] {
        c.refused_status(
            &format!("garbage to {path}"),
            raw_call(&server.addr, path, GARBAGE.to_vec(), Some("s3cret")).await,
            Code::InvalidArgument,
            message,
        );
    }
    c.refused_status(
        "an unknown method",
        raw_call(
            &server.addr,
            "/autopractice.reward.v1.RewardService/Judge",
            Vec::new(),
            Some("s3cret"),
        )
        .await,
        Code::Unimplemented,
        "",
    );
    c.refused_status(
        "garbage without the token",
        raw_call(
            &server.addr,
            "/autopractice.reward.v1.RewardService/Evaluate",
            GARBAGE.to_vec(),
            None,
        )
        .await,
        Code::Unauthenticated,
        "bearer token",
    );
    let mut basic = ask(vec![good.clone()]);
    basic
        .metadata_mut()
        .insert("authorization", "Basic czNjcmV0".parse().unwrap());
    c.refused(
        "evaluate: a Basic authorization",
        client.evaluate(basic).await,
        Code::Unauthenticated,
        "bearer token",
    );
    let huge = "t".repeat(1 << 20);
    let mut long_task = ask(vec![good.clone()]);
    long_task.get_mut().task = huge.clone();
    c.refused(
        "evaluate: a 1 MB task name",
        client.evaluate(long_task).await,
        Code::InvalidArgument,
        "(1048576 bytes)",
    );
    c.refused(
        "segment: a 1 MB prompt",
        client.segment(segment(&huge)).await,
        Code::InvalidArgument,
        "(1048576 bytes)",
    );
    let mut no_frame = segment("chair");
    no_frame.get_mut().frame = None;
    c.refused(
        "segment: no frame",
        client.segment(no_frame).await,
        Code::InvalidArgument,
        "frame",
    );
    let mut short_rgb = good.clone();
    short_rgb.rgb.truncate(1000);
    c.refused(
        "segment: rgb of the wrong size",
        client.segment(segment_frame(short_rgb)).await,
        Code::InvalidArgument,
        "rgb",
    );
    let broken = |edit: &dyn Fn(&mut pb::RgbdImage)| {
        let mut f = good.clone();
        edit(&mut f);
        ask(vec![f])
    };
    for (name, edit, names) in [
        (
            "evaluate: width = 0",
            &(|f: &mut pb::RgbdImage| f.width = 0) as &dyn Fn(&mut pb::RgbdImage),
            "empty (0x64",
        ),
        (
            "evaluate: intrinsics.fy = inf",
            &|f: &mut pb::RgbdImage| f.intrinsics.as_mut().unwrap().fy = f64::INFINITY,
            "intrinsics.fy",
        ),
        (
            "evaluate: intrinsics.cx = NaN",
            &|f: &mut pb::RgbdImage| f.intrinsics.as_mut().unwrap().cx = f64::NAN,
            "intrinsics.cx",
        ),
        (
            "evaluate: intrinsics.fx = -300",
            &|f: &mut pb::RgbdImage| f.intrinsics.as_mut().unwrap().fx = -300.0,
            "intrinsics.fx",
        ),
        (
            "evaluate: no extrinsics",
            &|f: &mut pb::RgbdImage| f.extrinsics = None,
            "extrinsics",
        ),
        (
            "evaluate: extrinsics.qx = NaN",
            &|f: &mut pb::RgbdImage| f.extrinsics.as_mut().unwrap().qx = f64::NAN,
            "extrinsics",
        ),
        (
            "evaluate: extrinsics.x = -1e200",
            &|f: &mut pb::RgbdImage| f.extrinsics.as_mut().unwrap().x = -1e200,
            "extrinsics.x",
        ),
        (
            "evaluate: 9000 x 1 px",
            &|f: &mut pb::RgbdImage| {
                (f.width, f.height) = (9000, 1);
                f.rgb = vec![0; 27_000];
                f.depth_m = vec![0; 36_000];
            },
            "width = 9000",
        ),
        (
            "evaluate: depth of the wrong size",
            &|f: &mut pb::RgbdImage| f.depth_m.push(0),
            "depth_m",
        ),
    ] {
        c.refused(
            name,
            client.evaluate(broken(edit)).await,
            Code::InvalidArgument,
            names,
        );
    }
    let with_state = |previous: Option<pb::ObjectState>, goal: Option<pb::ObjectState>| {
        let mut r = ask(vec![good.clone()]);
        r.get_mut().previous = previous;
        r.get_mut().goal = goal;
        r
    };
    let fine = Some(state(4.6, 2.5, 0.0));
    c.refused(
        "evaluate: goal.x = NaN",
        client
            .evaluate(with_state(None, Some(state(f64::NAN, 0.0, 0.0))))
            .await,
        Code::InvalidArgument,
        "goal.x",
    );
    c.refused(
        "evaluate: previous.yaw = inf",
        client
            .evaluate(with_state(Some(state(1.0, 1.0, f64::INFINITY)), fine))
            .await,
        Code::InvalidArgument,
        "previous.yaw",
    );
    let mut tall = state(1.0, 1.0, 0.0);
    tall.part_height_m = f64::NAN;
    c.refused(
        "evaluate: goal.part_height_m = NaN",
        client.evaluate(with_state(None, Some(tall))).await,
        Code::InvalidArgument,
        "goal.part_height_m",
    );
    c.refused(
        "evaluate: 17 frames",
        client.evaluate(ask(vec![good.clone(); 17])).await,
        Code::InvalidArgument,
        "at most 16",
    );
    let goal_request = |task: &str, frames: Vec<pb::RgbdImage>| {
        let mut r = tonic::Request::new(pb::GoalRequest {
            task: task.into(),
            frames,
        });
        r.metadata_mut()
            .insert("authorization", "Bearer s3cret".parse().unwrap());
        r
    };
    c.refused(
        "goal_from_image: another task",
        client
            .goal_from_image(goal_request("dustpan", vec![good.clone()]))
            .await,
        Code::InvalidArgument,
        "task = \"dustpan\"",
    );
    c.refused(
        "goal_from_image: no frames",
        client.goal_from_image(goal_request("chair", vec![])).await,
        Code::InvalidArgument,
        "frames",
    );
    let mut nan_goal_frame = good.clone();
    nan_goal_frame.intrinsics.as_mut().unwrap().fy = f64::NAN;
    c.refused(
        "goal_from_image: intrinsics.fy = NaN",
        client
            .goal_from_image(goal_request("chair", vec![nan_goal_frame]))
            .await,
        Code::InvalidArgument,
        "intrinsics.fy",
    );
    c.finish(40);
    let peak = autopractice_tests::memory_of(server.process.pid(), "VmHWM").expect("hwm");
    let above = peak.saturating_sub(idle);
    assert!(above < 100 << 20, "peak {} MB above idle", above >> 20);
    let masks = client.segment(segment("chair")).await.unwrap().into_inner();
    assert_eq!(masks.backend, "colour backend");
    assert!(!masks.detections.is_empty());
    assert_eq!(masks.detections[0].mask.len(), 64 * 64);
    assert!(server.stop().success());
}

/// A reward server whose `Segment` answers only after `delay`.
#[derive(Debug, Clone)]
struct Slow {
    delay: Duration,
}

#[tonic::async_trait]
impl pb::reward_service_server::RewardService for Slow {
    async fn evaluate(
        &self,
        _: tonic::Request<pb::EvaluateRequest>,
    ) -> Result<tonic::Response<pb::EvaluateReply>, tonic::Status> {
        Err(tonic::Status::unimplemented("fake"))
    }
    async fn segment(
        &self,
        _: tonic::Request<pb::SegmentRequest>,
    ) -> Result<tonic::Response<pb::SegmentReply>, tonic::Status> {
        tokio::time::sleep(self.delay).await;
        Ok(tonic::Response::new(pb::SegmentReply::default()))
    }
    async fn goal_from_image(
        &self,
        _: tonic::Request<pb::GoalRequest>,
    ) -> Result<tonic::Response<pb::GoalReply>, tonic::Status> {
        Err(tonic::Status::unimplemented("fake"))
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_remote_backend_forwards_and_keeps_its_deadline() {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let slow_addr = listener.local_addr().unwrap().to_string();
    tokio::spawn(
        tonic::transport::Server::builder()
            .add_service(pb::reward_service_server::RewardServiceServer::new(Slow {
                delay: Duration::from_secs(3),
            }))
            .serve_with_incoming(tokio_stream::wrappers::TcpListenerStream::new(listener)),
    );
    let cfg = task_with(
        "chair-tablecorner",
        &[
            (
                "backend = \"colour\"",
                &format!("backend = \"remote\"\nremote_addr = \"{slow_addr}\""),
            ),
            ("backend_timeout_ms = 2000", "backend_timeout_ms = 300"),
        ],
    );
    let server = Server::start(&cfg, &[]);
    let mut client = server.client().await;
    let w = scene("chair-tablecorner");
    let req = pb::EvaluateRequest {
        task: "chair".into(),
        frames: vec![wire(&shot(&w, &[], 64))],
        previous: None,
        goal: Some(state(4.4, 2.4, 0.0)),
        last_step: false,
        masks: false,
    };
    let start = Instant::now();
    let err = client
        .evaluate(req.clone())
        .await
        .expect_err("the remote is too slow");
    assert_eq!(err.code(), Code::Unavailable, "{err:?}");
    assert!(
        err.message()
            .contains(&format!("remote backend at {slow_addr}")),
        "{}",
        err.message()
    );
    assert!(err.message().contains("300 ms"), "{}", err.message());
    assert!(
        start.elapsed() < Duration::from_secs(2),
        "the deadline was not kept"
    );
    assert!(server.stop().success());

    // Forwarding to a real reward server (colour backend) gives its answer.
    let remote = Server::start(&task("chair-tablecorner"), &[]);
    let cfg = task_with(
        "chair-tablecorner",
        &[(
            "backend = \"colour\"",
            &format!("backend = \"remote\"\nremote_addr = \"{}\"", remote.addr),
        )],
    );
    let front = Server::start(&cfg, &[]);
    let via = front
        .client()
        .await
        .evaluate(req.clone())
        .await
        .unwrap()
        .into_inner();
    let direct = remote
        .client()
        .await
        .evaluate(req)
        .await
        .unwrap()
        .into_inner();
    assert_eq!(via.state, direct.state);
    assert_eq!(via.reward, direct.reward);
    assert!(front.stop().success());
    // The remote gone: UNAVAILABLE, never a reward.
    assert!(remote.stop().success());
    let front = Server::start(&cfg, &[]);
    let w = scene("chair-tablecorner");
    let err = front
        .client()
        .await
        .evaluate(pb::EvaluateRequest {
            task: "chair".into(),
            frames: vec![wire(&shot(&w, &[], 64))],
            previous: None,
            goal: Some(state(4.4, 2.4, 0.0)),
            last_step: false,
            masks: false,
        })
        .await
        .expect_err("no remote");
    assert_eq!(err.code(), Code::Unavailable, "{err:?}");
    assert!(front.stop().success());
}

#[cfg(feature = "torchscript")]
const MODELS: &str = r#"
import sys, torch

def red(image: torch.Tensor) -> torch.Tensor:
    r, g, b = image[0, 0], image[0, 1], image[0, 2]
    return (r > 0.15) & (r > 3.0 * g) & (r > 3.0 * b)

class Detector(torch.nn.Module):
    def forward(self, image: torch.Tensor, prompt: str):
        m = red(image)
        idx = torch.nonzero(m)
        if idx.size(0) == 0:
            return torch.zeros(0, 4), torch.zeros(0)
        ys, xs = idx[:, 0], idx[:, 1]
        box = torch.stack([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]).float().unsqueeze(0)
        score = 0.9 if prompt == "red broom" else 0.05
        return box, torch.tensor([score])

class Masker(torch.nn.Module):
    def forward(self, image: torch.Tensor, box: torch.Tensor):
        m = red(image).float()
        h, w = m.shape[0], m.shape[1]
        ys = torch.arange(h).unsqueeze(1)
        xs = torch.arange(w).unsqueeze(0)
        inside = (xs >= box[0, 0]) & (xs < box[0, 2]) & (ys >= box[0, 1]) & (ys < box[0, 3])
        return (m * inside.float() * 2.0 - 1.0).unsqueeze(0).unsqueeze(0)

class BadDetector(torch.nn.Module):
    def forward(self, image: torch.Tensor, prompt: str):
        return torch.zeros(1, 3), torch.ones(1)

out = sys.argv[1]
torch.jit.script(Detector()).save(out + "/detector.pt")
torch.jit.script(Masker()).save(out + "/masker.pt")
torch.jit.script(BadDetector()).save(out + "/bad_detector.pt")
"#;

#[cfg(feature = "torchscript")]
fn generate_models() -> PathBuf {
    let dir = scratch("models");
    std::fs::create_dir_all(&dir).unwrap();
    let script = dir.join("make_models.py");
    std::fs::write(&script, MODELS).unwrap();
    autopractice_tests::python(&script, &[dir.as_os_str()]);
    dir
}

#[cfg(feature = "torchscript")]
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_torchscript_backend_keeps_its_contract() {
    let dir = generate_models();
    let timeout = Duration::from_secs(10);
    let backend =
        TorchScriptBackend::load(&dir.join("detector.pt"), &dir.join("masker.pt"), timeout)
            .unwrap();
    let w = scene("dustpan-standup");
    let frame = shot(&w, &[], 128);
    let image = Image {
        width: 128,
        height: 128,
        rgb: std::sync::Arc::from(frame.rgb.as_slice()),
    };
    // Pre-processing (RGB order, 0..1) and box -> mask: the mask is the red
    // dustpan's pixels, inside the detector's box.
    let found = backend
        .segment(image.clone(), "red broom", 0.2)
        .await
        .unwrap();
    assert_eq!(found.len(), 1);
    let d = &found[0];
    assert!((d.score - 0.9).abs() < 1e-6);
    let truth: usize = frame
        .tags
        .iter()
        .filter(|t| **t == Some(robot_bridge::world::Tag::Object(ObjectId::Dustpan)))
        .count();
    assert!(
        d.area > 0 && d.area.abs_diff(truth) <= truth / 10 + 2,
        "{} vs {truth}",
        d.area
    );
    for (i, m) in d.mask.iter().enumerate() {
        if *m {
            let (x, y) = (i % 128, i / 128);
            assert!(x >= d.bbox.0 && x < d.bbox.2 && y >= d.bbox.1 && y < d.bbox.3);
        }
    }
    // Below the threshold: the box is reported, no mask is computed.
    let weak = backend.segment(image.clone(), "chair", 0.2).await.unwrap();
    assert_eq!(weak.len(), 1);
    assert!(weak[0].score < 0.2 && weak[0].mask.is_empty());
    // Through the estimate, the dustpan lying on the floor is low.
    let file = TaskFile::load(&task("dustpan-standup")).unwrap();
    let cfg = file.reward().unwrap();
    let k = frame.camera.intrinsics;
    let view = reward_server::estimate::RgbdFrame {
        camera: "third_person",
        width: 128,
        height: 128,
        rgb: &frame.rgb,
        depth_m: &frame.depth_m,
        intrinsics: reward_server::geometry::Intrinsics {
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
        },
        camera_in_world: frame.camera.pose,
    };
    let est = reward_server::estimate::estimate_with(cfg, &[view], &[found]).unwrap();
    let s = est.accepted.unwrap().state;
    assert!(s.height_m < cfg.handle_height_threshold_m, "{s:?}");
    // A detector that breaks the contract is named with the shapes.
    let bad = TorchScriptBackend::load(
        &dir.join("bad_detector.pt"),
        &dir.join("masker.pt"),
        timeout,
    )
    .unwrap();
    let err = bad
        .segment(image, "red broom", 0.2)
        .await
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("torchscript backend") && err.contains("[N, 4]"),
        "{err}"
    );
    // A missing model file is named.
    let err = TorchScriptBackend::load(&dir.join("nope.pt"), &dir.join("masker.pt"), timeout)
        .unwrap_err();
    assert!(err.to_string().contains("nope.pt"), "{err}");
    // The server runs the same backend from its config.
    let cfg = task_with(
        "dustpan-standup",
        &[(
            "backend = \"colour\"",
            &format!(
                "backend = \"torchscript\"\ndetector_path = \"{}\"\nmask_path = \"{}\"",
                dir.join("detector.pt").display(),
                dir.join("masker.pt").display()
            ),
        )],
    );
    let server = Server::start(&cfg, &[]);
    let reply = server
        .client()
        .await
        .evaluate(pb::EvaluateRequest {
            task: "dustpan".into(),
            frames: vec![wire(&frame)],
            previous: None,
            goal: None,
            last_step: true,
            masks: false,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(reply.reward, Some(0.0), "lying at the end: 0, {reply:?}");
    assert!(!reply.success);
    assert!(server.stop().success());
}

/// Built without the `torchscript` feature, a server asked for that backend
/// refuses to start and says why.
#[cfg(not(feature = "torchscript"))]
#[test]
fn without_the_feature_the_torchscript_backend_is_refused_at_start() {
    let cfg = task_with(
        "dustpan-standup",
        &[(
            "backend = \"colour\"",
            "backend = \"torchscript\"\ndetector_path = \"detector.pt\"\nmask_path = \"masker.pt\"",
        )],
    );
    let out = Process::new(env!("CARGO_BIN_EXE_reward-server"))
        .arg("--config")
        .arg(&cfg)
        .args(["--listen", "127.0.0.1:0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(out.stdout.is_empty(), "it must not listen");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("backend = \"torchscript\"") && err.contains("`torchscript` feature"),
        "{err}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tls_serves_and_the_remote_backend_speaks_it() {
    let key = rcgen::generate_simple_self_signed(vec!["localhost".to_owned()]).unwrap();
    let (cert, pem_key) = (scratch("cert.pem"), scratch("key.pem"));
    std::fs::write(&cert, key.cert.pem()).unwrap();
    std::fs::write(&pem_key, key.signing_key.serialize_pem()).unwrap();
    let server = Server::start(
        &task("chair-tablecorner"),
        &[
            "--tls-cert",
            cert.to_str().unwrap(),
            "--tls-key",
            pem_key.to_str().unwrap(),
        ],
    );
    let port = server.addr.rsplit(':').next().unwrap().to_owned();
    let w = scene("chair-tablecorner");
    let req = pb::EvaluateRequest {
        task: "chair".into(),
        frames: vec![wire(&shot(&w, &[], 64))],
        previous: None,
        goal: Some(state(4.4, 2.4, 0.0)),
        last_step: false,
        masks: false,
    };
    protocol::auth::tls_crypto();
    let tls = tonic::transport::ClientTlsConfig::new()
        .ca_certificate(tonic::transport::Certificate::from_pem(key.cert.pem()))
        .domain_name("localhost");
    let channel = tonic::transport::Endpoint::from_shared(format!("https://localhost:{port}"))
        .unwrap()
        .tls_config(tls)
        .unwrap()
        .connect()
        .await
        .unwrap();
    let reply = RewardServiceClient::new(channel)
        .evaluate(req.clone())
        .await
        .unwrap()
        .into_inner();
    assert!(reply.state.is_some());
    // Plain text to a TLS server gets nowhere.
    let plain = RewardServiceClient::connect(format!("http://{}", server.addr)).await;
    if let Ok(mut plain) = plain {
        assert!(plain.evaluate(req.clone()).await.is_err());
    }
    // A reward server forwarding to it over TLS.
    let cfg = task_with(
        "chair-tablecorner",
        &[(
            "backend = \"colour\"",
            &format!(
                "backend = \"remote\"\nremote_addr = \"localhost:{port}\"\nremote_ca_path = \"{}\"",
                cert.display()
            ),
        )],
    );
    let front = Server::start(&cfg, &[]);
    let via = front
        .client()
        .await
        .evaluate(req)
        .await
        .unwrap()
        .into_inner();
    assert_eq!(via.state, reply.state);
    assert!(front.stop().success());
    assert!(server.stop().success());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_adversarial_frame_is_served_in_bounded_memory() {
    // 8 x 8 blocks of the chair's colour on black, 512 x 512: 2,048
    // regions each above the minimum area. One full-image mask per region
    // was 2,048 x 262,144 bytes.
    let server = Server::start(&task("chair-tablecorner"), &[]);
    let mut client = server.client().await;
    let w = scene("chair-tablecorner");
    let chair = shot(&w, &[], 64);
    let colour: [u8; 3] = {
        let i = chair
            .tags
            .iter()
            .position(|t| *t == Some(robot_bridge::world::Tag::Object(ObjectId::Chair)))
            .expect("the chair is in view");
        [chair.rgb[3 * i], chair.rgb[3 * i + 1], chair.rgb[3 * i + 2]]
    };
    let px = 512usize;
    let rgb: Vec<u8> = (0..px * px)
        .flat_map(|i| {
            let (x, y) = (i % px, i / px);
            if (x / 8 + y / 8) % 2 == 0 {
                colour
            } else {
                [0, 0, 0]
            }
        })
        .collect();
    let frame = pb::RgbdImage {
        camera: "third_person".into(),
        width: px as u32,
        height: px as u32,
        rgb,
        depth_m: Vec::new(),
        ..wire(&chair)
    };
    let idle = autopractice_tests::memory_of(server.process.pid(), "VmRSS").expect("rss");
    for _ in 0..3 {
        let reply = client
            .segment(pb::SegmentRequest {
                frame: Some(frame.clone()),
                prompt: "chair".into(),
            })
            .await
            .unwrap()
            .into_inner();
        assert!(
            reply.detections.len() <= reward_server::colour::MAX_REGIONS,
            "{} detections",
            reply.detections.len()
        );
    }
    let peak = autopractice_tests::memory_of(server.process.pid(), "VmHWM").expect("hwm");
    let above = peak.saturating_sub(idle);
    assert!(above < 100 << 20, "peak {} MB above idle", above >> 20);
    // Still answering.
    client
        .segment(pb::SegmentRequest {
            frame: Some(wire(&chair)),
            prompt: "chair".into(),
        })
        .await
        .unwrap();
    assert!(server.stop().success());
}
