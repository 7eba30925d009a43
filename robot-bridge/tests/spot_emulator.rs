//! The Spot API from Rust against `robot-bridge spot-emulator` as a real
//! process, over TLS on loopback with the emulator's own root CA: a wrong
//! login is refused by name, no call but the login passes without a token
//! the robot issued, the directory gives each service's authority, time
//! sync converges to the emulated clock's skew only after the samples it
//! needs, a client that trusts another CA cannot connect, and the emulator
//! stops cleanly on SIGINT.

// A failed expectation is a failed test: panicking is the point here.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::BufRead;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use autopractice_tests::{scratch_dir, signal, task_file, wait_with_timeout, workspace_bin};
use robot_bridge::spot_emulator::identity::{CA_FILE, Identity, PASSWORD_FILE, USERNAME_FILE};
use spot_api::client::{SpotError, TIME_SYNC_ROUNDS, services};

/// `robot-bridge spot-emulator` on sweep's playpen: spot-1 and spot-2,
/// each on its own port.
struct Emulator {
    child: Child,
    addrs: Vec<(String, String)>,
}

impl Emulator {
    /// spot-1's address.
    fn addr(&self) -> &str {
        self.addr_of("spot-1")
    }

    fn addr_of(&self, robot: &str) -> &str {
        &self
            .addrs
            .iter()
            .find(|(n, _)| n == robot)
            .expect("a robot of sweep")
            .1
    }

    fn stop(mut self, sig: libc::c_int) -> std::process::ExitStatus {
        signal(&self.child, sig);
        wait_with_timeout(&mut self.child, Duration::from_secs(10)).expect("it stops")
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn emulator(dir: &std::path::Path, args: &[&str]) -> Emulator {
    let mut child = Command::new(workspace_bin("robot-bridge"))
        .arg("spot-emulator")
        .arg("--config")
        .arg(task_file("sweep"))
        .arg("--dir")
        .arg(dir)
        .args(args)
        .stdout(Stdio::piped())
        .spawn()
        .expect("robot-bridge starts");
    let lines = std::io::BufReader::new(child.stdout.take().expect("piped")).lines();
    let mut addrs = Vec::new();
    for line in lines {
        let line = line.expect("text");
        if line == robot_bridge::spot_emulator::READY_LINE {
            break;
        }
        if let Some((robot, addr)) = line
            .strip_prefix("spot-emulator: ")
            .and_then(|l| l.split_once(" listening on "))
            && robot != "playpen"
        {
            addrs.push((robot.to_owned(), addr.to_owned()));
        }
    }
    assert_eq!(addrs.len(), 2, "spot-1 and spot-2: {addrs:?}");
    Emulator { child, addrs }
}

/// What the emulator wrote into `dir`: its root CA, user name, password.
fn login(dir: &std::path::Path) -> (Vec<u8>, String, String) {
    (
        std::fs::read(dir.join(CA_FILE)).unwrap(),
        std::fs::read_to_string(dir.join(USERNAME_FILE)).unwrap(),
        std::fs::read_to_string(dir.join(PASSWORD_FILE)).unwrap(),
    )
}

#[test]
fn a_client_logs_in_finds_its_services_and_syncs_to_the_robots_clock() {
    let dir = scratch_dir("spot-emulator");
    let robot = emulator(
        &dir,
        &["--clock-skew-s", "-2.5", "--time-sync-samples", "4"],
    );
    let (ca, user, password) = login(&dir);
    let mode = std::os::unix::fs::PermissionsExt::mode(
        &std::fs::metadata(dir.join(PASSWORD_FILE))
            .unwrap()
            .permissions(),
    );
    assert_eq!(
        mode & 0o077,
        0,
        "the password is readable by its owner alone"
    );

    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let mut spot = spot_api::client::Spot::new(robot.addr(), ca.clone(), "autopractice-test");
        let err = spot.list_services().await.unwrap_err();
        assert!(matches!(err, SpotError::NoToken { .. }), "{err}");
        let err = spot.authenticate(&user, "wrong").await.unwrap_err();
        assert_eq!(err.to_string(), "AuthService: STATUS_INVALID_LOGIN");

        // A token the robot did not issue is refused by the services.
        let mut forged = spot_api::client::Spot::new(robot.addr(), ca.clone(), "forger");
        let channel = protocol::auth::Bearer::token("0123")
            .unwrap()
            .on(forged.channel(spot_api::client::API_AUTHORITY).unwrap());
        let status =
            spot_api::bosdyn::api::directory_service_client::DirectoryServiceClient::new(channel)
                .list_service_entries(spot_api::bosdyn::api::ListServiceEntriesRequest {
                    header: Some(forged.header()),
                })
                .await
                .unwrap_err();
        assert_eq!(status.code(), tonic::Code::Unauthenticated, "{status:?}");
        assert!(
            forged.sync_time(1).await.is_err(),
            "no directory, no time sync"
        );

        spot.authenticate(&user, &password).await.unwrap();
        let entries = spot.list_services().await.unwrap();
        let names: Vec<&str> = entries.iter().map(|e| e.name.as_str()).collect();
        assert_eq!(
            names,
            [
                services::AUTH,
                services::DIRECTORY,
                services::TIME_SYNC,
                services::LEASE,
                services::ESTOP,
                services::POWER,
                services::IMAGE,
                services::ROBOT_COMMAND,
                services::ROBOT_STATE,
                services::MANIPULATION,
                services::GRAPH_NAV
            ]
        );
        assert_eq!(
            spot.authority(services::TIME_SYNC).unwrap(),
            "api.spot.robot"
        );
        let err = spot.authority("spot-cam-image").unwrap_err();
        assert!(err.to_string().contains("\"spot-cam-image\""), "{err}");

        // Four samples are needed: three rounds are not enough.
        let err = spot.sync_time(3).await.unwrap_err();
        assert!(
            err.to_string().contains("STATUS_MORE_SAMPLES_NEEDED"),
            "{err}"
        );
        let skew = spot.sync_time(TIME_SYNC_ROUNDS).await.unwrap();
        let off_ms = (skew.skew_ns + 2_500_000_000).abs() as f64 / 1e6;
        assert!(
            off_ms < 50.0,
            "skew {} ns, {off_ms} ms off -2.5 s",
            skew.skew_ns
        );
        assert!(skew.round_trip_ns >= 0 && skew.round_trip_ns < 1_000_000_000);
        let robot_now = skew.robot_time(std::time::SystemTime::now());
        let local_now = spot_api::time::timestamp(std::time::SystemTime::now());
        assert!((local_now.seconds - robot_now.seconds - 2).abs() <= 1);

        // A client that trusts another root CA does not get through.
        let other = Identity::generate().unwrap();
        let mut stranger =
            spot_api::client::Spot::new(robot.addr(), other.ca_pem.into_bytes(), "stranger");
        let err = stranger.authenticate(&user, &password).await.unwrap_err();
        assert!(matches!(err, SpotError::Rpc { .. }), "{err}");
    });
    assert!(robot.stop(libc::SIGINT).success());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_emulator_refuses_to_listen_beyond_loopback() {
    let dir = scratch_dir("spot-emulator-open");
    let out = Command::new(workspace_bin("robot-bridge"))
        .args(["spot-emulator", "--host", "0.0.0.0", "--dir"])
        .arg(&dir)
        .arg("--config")
        .arg(task_file("sweep"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("--host 0.0.0.0") && err.contains("loopback only"),
        "{err}"
    );
    let out = Command::new(workspace_bin("robot-bridge"))
        .args(["spot-emulator", "--clock-skew-s", "inf", "--dir"])
        .arg(&dir)
        .arg("--config")
        .arg(task_file("sweep"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("--clock-skew-s inf"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// Logged in, with the directory read and the clock synced.
async fn logged_in(addr: &str, dir: &std::path::Path, name: &str) -> spot_api::client::Spot {
    let (ca, user, password) = login(dir);
    let mut spot = spot_api::client::Spot::new(addr, ca, name);
    spot.authenticate(&user, &password).await.unwrap();
    spot.list_services().await.unwrap();
    spot.sync_time(TIME_SYNC_ROUNDS).await.unwrap();
    spot
}

async fn motors(spot: &spot_api::client::Spot) -> (bool, String) {
    spot_api::power::motors(&spot_api::power::robot_state(spot).await.unwrap())
}

#[test]
fn the_lease_is_kept_lost_to_a_taker_and_given_back_and_a_missed_estop_cuts_the_motors() {
    use spot_api::estop::EstopKeeper;
    use spot_api::lease::{LeaseKeeper, acquire};
    use std::time::Duration;
    let dir = scratch_dir("spot-emulator-lease");
    let robot = emulator(&dir, &[]);
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let bridge = logged_in(robot.addr(), &dir, "bridge").await;
        let tablet = logged_in(robot.addr(), &dir, "tablet").await;
        let retain = Duration::from_millis(200);
        let keeper = LeaseKeeper::start(&bridge, false, retain).await.unwrap();

        // No e-stop endpoint: no power.
        let lease = keeper.lease().unwrap();
        let err = spot_api::power::power(&bridge, &lease, true)
            .await
            .unwrap_err();
        assert_eq!(err.to_string(), "PowerService: STATUS_ESTOPPED");
        let estop_timeout = Duration::from_secs(3);
        let estop = EstopKeeper::start(&bridge, "bridge", estop_timeout)
            .await
            .unwrap();
        spot_api::power::power(&bridge, &lease, true).await.unwrap();
        assert!(motors(&bridge).await.0, "powered on");
        // Check-ins keep it on past the timeout.
        tokio::time::sleep(estop_timeout * 2).await;
        assert!(
            motors(&bridge).await.0,
            "the keeper's check-ins hold the e-stop off"
        );

        // The tablet is told who holds the lease, then takes it.
        let err = acquire(&tablet, false).await.unwrap_err();
        assert!(err.to_string().contains("held by bridge"), "{err}");
        let taken = acquire(&tablet, true).await.unwrap();
        // The keeper notices at its next retain (10 s at most here).
        let deadline = std::time::Instant::now() + Duration::from_secs(10);
        let err = loop {
            match keeper.lease() {
                Err(e) => break e,
                Ok(_) => {
                    assert!(
                        std::time::Instant::now() < deadline,
                        "the loss went unnoticed"
                    );
                    tokio::time::sleep(retain).await;
                }
            }
        };
        assert!(
            matches!(&err, SpotError::LeaseLost { owner, .. } if owner == "tablet"),
            "{err}"
        );
        let err = spot_api::power::power(&bridge, &lease, false)
            .await
            .unwrap_err();
        assert!(err.to_string().contains("STATUS_OLDER"), "{err}");
        keeper.finish().await.unwrap();
        spot_api::lease::give_back(&tablet, &taken).await.unwrap();

        // Acquired again, the bridge commands again.
        let keeper = LeaseKeeper::start(&bridge, false, retain).await.unwrap();
        let lease = keeper.lease().unwrap();
        spot_api::power::power(&bridge, &lease, true).await.unwrap();

        // Check-ins stop (a hung bridge): the motors are cut.
        estop.abandon();
        let abandoned = std::time::Instant::now();
        let (on, why) = loop {
            let (on, why) = motors(&bridge).await;
            if !on || abandoned.elapsed() > estop_timeout * 4 {
                break (on, why);
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        };
        assert!(
            abandoned.elapsed() >= estop_timeout - Duration::from_millis(400),
            "cut only once the timeout passed ({:?})",
            abandoned.elapsed()
        );
        assert!(!on, "a missed check-in cuts the motors");
        assert!(why.contains("missed its check-in"), "{why}");
        let err = spot_api::power::power(&bridge, &lease, true)
            .await
            .unwrap_err();
        assert_eq!(err.to_string(), "PowerService: STATUS_ESTOPPED");

        // A fresh endpoint; on the way out it asks for a settle-then-cut.
        let estop = EstopKeeper::start(&bridge, "bridge", estop_timeout)
            .await
            .unwrap();
        spot_api::power::power(&bridge, &lease, true).await.unwrap();
        estop.finish().await.unwrap();
        let (on, why) = motors(&bridge).await;
        assert!(!on && why.contains("SETTLE_THEN_CUT"), "{on} {why}");

        // Given back, the lease is free for the tablet.
        keeper.finish().await.unwrap();
        acquire(&tablet, false).await.unwrap();
    });
    assert!(robot.stop(libc::SIGTERM).success());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_velocity_until_an_end_time_on_the_robots_clock_moves_the_playpens_robot() {
    use spot_api::command::{body_pose, stop, velocity};
    use spot_api::estop::EstopKeeper;
    use spot_api::lease::LeaseKeeper;
    let dir = scratch_dir("spot-emulator-move");
    // The robot's clock 30 s ahead: end times must be on its clock.
    let robot = emulator(&dir, &["--clock-skew-s", "30"]);
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let (ca, user, password) = login(&dir);
        let mut unsynced = spot_api::client::Spot::new(robot.addr(), ca, "unsynced");
        unsynced.authenticate(&user, &password).await.unwrap();
        unsynced.list_services().await.unwrap();
        let spot = logged_in(robot.addr(), &dir, "bridge").await;
        let lease = LeaseKeeper::start(&spot, false, Duration::from_secs(2))
            .await
            .unwrap();
        let l = lease.lease().unwrap();
        let err = velocity(&spot, &l, [0.3, 0.0, 0.0], Duration::from_secs(1))
            .await
            .unwrap_err();
        assert!(err.to_string().contains("STATUS_NOT_POWERED_ON"), "{err}");
        let estop = EstopKeeper::start(&spot, "bridge", Duration::from_secs(2))
            .await
            .unwrap();
        spot_api::power::power(&spot, &l, true).await.unwrap();
        let err = velocity(&unsynced, &l, [0.3, 0.0, 0.0], Duration::from_secs(1))
            .await
            .unwrap_err();
        assert!(err.to_string().contains("before time sync"), "{err}");

        let state = spot_api::power::robot_state(&spot).await.unwrap();
        let start = body_pose(&state, "vision").expect("the body in vision");
        velocity(&spot, &l, [0.3, 0.0, 0.0], Duration::from_secs(1))
            .await
            .unwrap();
        // Until it stands still (the end time passed), 5 s at most.
        let pose = || async {
            body_pose(
                &spot_api::power::robot_state(&spot).await.unwrap(),
                "vision",
            )
            .unwrap()
        };
        let mut end = pose().await;
        for _ in 0..25 {
            tokio::time::sleep(Duration::from_millis(200)).await;
            let now = pose().await;
            let still = (now[0] - end[0]).abs() + (now[1] - end[1]).abs() < 1e-6;
            end = now;
            if still {
                break;
            }
        }
        let moved = ((end[0] - start[0]).powi(2) + (end[1] - start[1]).powi(2)).sqrt();
        assert!(
            (0.27..0.33).contains(&moved),
            "moved {moved} m for 0.3 m/s held 1 s, then stopped"
        );
        let along = (end[0] - start[0]) * start[2].cos() + (end[1] - start[1]) * start[2].sin();
        assert!(
            along > 0.99 * moved,
            "forward in the body frame: {along} of {moved}"
        );

        // spot-2 is another robot of the same playpen, with a lease of its own.
        let other = logged_in(robot.addr_of("spot-2"), &dir, "bridge-2").await;
        let err = velocity(&other, &l, [0.3, 0.0, 0.0], Duration::from_secs(1))
            .await
            .unwrap_err();
        assert!(
            err.to_string().contains("lease"),
            "spot-1's lease is not spot-2's: {err}"
        );

        // Too far ahead, and too fast for the robot.
        let err = velocity(&spot, &l, [0.3, 0.0, 0.0], Duration::from_secs(60))
            .await
            .unwrap_err();
        assert!(err.to_string().contains("STATUS_TOO_DISTANT"), "{err}");
        let err = velocity(&spot, &l, [50.0, 0.0, 0.0], Duration::from_secs(1))
            .await
            .unwrap_err();
        assert!(err.to_string().contains("v_x"), "{err}");
        stop(&spot, &l).await.unwrap();
        spot_api::power::power(&spot, &l, false).await.unwrap();
        estop.finish().await.unwrap();
        lease.finish().await.unwrap();
    });
    assert!(robot.stop(libc::SIGINT).success());
    std::fs::remove_dir_all(&dir).ok();
}

/// `robot-bridge spot check` against `robot`, with `stdin` typed; its
/// exit status and report.
fn spot_check(
    robot: &Emulator,
    dir: &std::path::Path,
    how: &str,
    stdin: &str,
) -> (std::process::ExitStatus, serde_json::Value) {
    use std::io::Write;
    let report = dir.join(format!("check{how}.json"));
    let (_, user, password) = login(dir);
    let mut child = Command::new(workspace_bin("robot-bridge"))
        .args(["spot", "check", "--robot", robot.addr(), how, "--ca"])
        .arg(dir.join(CA_FILE))
        .arg("--report")
        .arg(&report)
        .env("BOSDYN_CLIENT_USERNAME", &user)
        .env("BOSDYN_CLIENT_PASSWORD", &password)
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(stdin.as_bytes())
        .unwrap();
    let status = wait_with_timeout(&mut child, Duration::from_secs(60)).expect("it ends");
    let text = std::fs::read_to_string(&report).unwrap();
    (status, serde_json::from_str(&text).unwrap())
}

#[test]
fn the_check_reports_the_robot_and_moves_it_only_after_go() {
    use spot_api::command::body_pose;
    let dir = scratch_dir("spot-emulator-check");
    let robot = emulator(&dir, &[]);
    let rt = tokio::runtime::Runtime::new().unwrap();
    let watcher = rt.block_on(logged_in(robot.addr(), &dir, "watcher"));
    let pose = || {
        rt.block_on(async {
            body_pose(
                &spot_api::power::robot_state(&watcher).await.unwrap(),
                "vision",
            )
            .unwrap()
        })
    };
    let holder = || rt.block_on(spot_api::lease::holder(&watcher)).unwrap();
    let start = pose();

    // Read only: a report, nothing taken, nothing moved; localised from
    // a fiducial in view.
    let (status, r) = spot_check(&robot, &dir, "--readonly", "");
    assert!(status.success(), "{r}");
    assert_eq!(r["authenticated"], true, "{r}");
    assert!(
        r["services"]
            .as_array()
            .unwrap()
            .contains(&"robot-command".into())
    );
    assert_eq!(r["lease_holder"], serde_json::Value::Null);
    assert_eq!(r["estop"][0], "ESTOP_LEVEL_CUT", "{r}");
    assert_eq!(r["motors"][0], false);
    assert_eq!(r["battery_percent"][0], 100.0);
    assert!(r["clock_skew_s"].as_f64().unwrap().abs() < 0.05, "{r}");
    assert!(
        r["localisation"].as_str().unwrap().contains("fiducial"),
        "{r}"
    );
    assert_eq!(r["problems"].as_array().unwrap().len(), 0, "{r}");
    assert_eq!(r["cameras"].as_array().unwrap().len(), 10, "{r}");
    let rates = r["camera_rates_hz"].as_array().unwrap();
    assert_eq!(rates.len(), 5, "{r}");
    assert!(rates.iter().all(|x| x[1].as_f64().unwrap() > 0.0), "{r}");
    assert_eq!(r["motion"], serde_json::Value::Null);
    assert_eq!(holder(), None);

    // A dry run the operator does not confirm moves nothing.
    let (_, r) = spot_check(&robot, &dir, "--dry-run", "no\n");
    assert!(
        r["motion"].as_str().unwrap().contains("did not type GO"),
        "{r}"
    );
    assert_eq!(pose(), start);
    assert_eq!(holder(), None, "the lease is given back");

    // After GO it moves the base a little, then stops, powers off and
    // gives the lease back.
    let (_, r) = spot_check(&robot, &dir, "--dry-run", "GO\n");
    let motion = r["motion"].as_str().unwrap();
    assert!(motion.contains("moved "), "{r}");
    let end = pose();
    let moved = ((end[0] - start[0]).powi(2) + (end[1] - start[1]).powi(2)).sqrt();
    assert!((0.08..0.12).contains(&moved), "moved {moved} m");
    assert_eq!(holder(), None, "the lease is given back");
    let state = rt.block_on(spot_api::power::robot_state(&watcher)).unwrap();
    assert!(!spot_api::power::motors(&state).0, "powered off");
    assert!(motion.contains("hand to"), "{r}");
    assert_eq!(r["problems"].as_array().unwrap().len(), 0, "{r}");
    drop(watcher);
    assert!(robot.stop(libc::SIGINT).success());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_body_cameras_come_as_jpeg_colour_and_u16_depth_and_stale_frames_are_refused() {
    let dir = scratch_dir("spot-emulator-images");
    let robot = emulator(&dir, &["--clock-skew-s", "-4"]);
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let spot = logged_in(robot.addr(), &dir, "bridge").await;
        let sources = spot_api::image::sources(&spot).await.unwrap();
        let names: Vec<&str> = sources.iter().map(|s| s.name.as_str()).collect();
        assert!(names.contains(&"frontleft_fisheye_image"), "{names:?}");
        assert!(names.contains(&"back_depth_in_visual_frame"), "{names:?}");
        let wanted = ["frontleft_fisheye_image", "frontleft_depth_in_visual_frame"];
        let shots = spot_api::image::get(&spot, &wanted, Duration::from_secs(1))
            .await
            .unwrap();
        let (colour, depth) = (&shots[0], &shots[1]);
        assert_eq!((colour.width, colour.height), (128, 128));
        let rgb = colour.rgb.as_ref().expect("colour decoded from JPEG");
        assert_eq!(rgb.len(), 128 * 128 * 3);
        assert!(rgb.iter().any(|&b| b > 20), "not a black frame");
        let d = depth.depth_m.as_ref().expect("depth from U16");
        assert_eq!(d.len(), 128 * 128);
        let seen: Vec<f32> = d.iter().copied().filter(|m| *m > 0.0).collect();
        assert!(!seen.is_empty(), "the camera sees something");
        assert!(
            seen.iter().all(|m| *m < 20.0),
            "depth in metres, inside the pen"
        );
        assert!(colour.intrinsics.unwrap()[0] > 0.0);
        assert!(colour.age < Duration::from_secs(1), "{:?}", colour.age);

        // Nothing is fresh enough for no age at all; an unknown source is named.
        let err = spot_api::image::get(&spot, &wanted[..1], Duration::ZERO)
            .await
            .unwrap_err();
        assert!(err.to_string().contains("stale frame"), "{err}");
        let err = spot_api::image::get(&spot, &["hand_color_image"], Duration::from_secs(1))
            .await
            .unwrap_err();
        assert!(
            err.to_string()
                .contains("hand_color_image: STATUS_UNKNOWN_CAMERA"),
            "{err}"
        );
    });
    assert!(robot.stop(libc::SIGINT).success());
    std::fs::remove_dir_all(&dir).ok();
}
