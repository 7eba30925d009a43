//! `robot-bridge spot check`: what a lab looks at before it lets a Spot
//! practise. It logs in, reads the directory, syncs the clock, and reports
//! the lease's holder, the e-stop, the motors' power, the battery,
//! localisation and the cameras (each colour source's rate), then writes the report (JSON). With
//! `--readonly` nothing is acquired or moved. With `--dry-run` it takes
//! the lease (only if free), registers its e-stop endpoint (replacing the
//! e-stop configuration, as the SDK's simple set-up does), powers on and,
//! once the operator types GO, stands and holds a small forward velocity
//! ([`DRY_RUN_SPEED_MPS`] for [`DRY_RUN_HOLD`]); then it stops, sits and
//! powers off (a safe power-off) and gives the lease back. What the robot lacks or refuses is a
//! problem in the report, and any problem is a failed check.

use std::time::Duration;

use serde::Serialize;
use spot_api::client::{Spot, SpotError, TIME_SYNC_ROUNDS};

/// The dry run's forward speed, m/s.
pub const DRY_RUN_SPEED_MPS: f64 = 0.1;
/// How long the dry run holds it.
pub const DRY_RUN_HOLD: Duration = Duration::from_secs(1);
/// Where the dry run moves the hand in the body frame: x, y, z, yaw (in
/// front of the body, a little above it).
pub const DRY_RUN_HAND: [f64; 4] = [0.6, 0.0, 0.1, 0.0];

/// How far the hand moved between two robot states, in words.
fn hand_moved(
    before: &spot_api::bosdyn::api::RobotState,
    after: &spot_api::bosdyn::api::RobotState,
) -> String {
    let hand = |s| spot_api::frames::body_and_hand(s).and_then(|(_, h)| h);
    match (hand(before), hand(after)) {
        (Some(a), Some(b)) => format!(
            "{:.3} m",
            (b.translation.vector - a.translation.vector).norm()
        ),
        _ => "an unknown distance (no hand in the frame tree)".to_owned(),
    }
}

/// What the check does beyond looking.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Look only.
    Readonly,
    /// One small motion after the operator's GO.
    DryRun,
}

/// Where the robot is and how to log in.
#[derive(Debug, Clone)]
pub struct Target {
    /// `host:port`.
    pub addr: String,
    /// The robot's root CA, PEM.
    pub ca_pem: Vec<u8>,
    /// The login.
    pub username: String,
    /// Its password.
    pub password: String,
}

/// The check's findings.
#[derive(Debug, Default, Serialize)]
pub struct Report {
    /// The robot's address.
    pub robot: String,
    /// `readonly` or `dry-run`.
    pub mode: String,
    /// Logged in.
    pub authenticated: bool,
    /// The directory's services.
    pub services: Vec<String>,
    /// The robot's clock minus ours, seconds, and the round trip, ms.
    pub clock_skew_s: Option<f64>,
    /// The time sync's round trip, milliseconds.
    pub round_trip_ms: Option<f64>,
    /// Who holds the body's lease.
    pub lease_holder: Option<String>,
    /// The e-stop's stop level, and why.
    pub estop: Option<(String, String)>,
    /// Whether the motors are on, and the robot's word.
    pub motors: Option<(bool, String)>,
    /// Each battery's charge, percent.
    pub battery_percent: Vec<f64>,
    /// Localisation (GraphNav).
    pub localisation: Option<String>,
    /// The cameras' image sources.
    pub cameras: Vec<String>,
    /// Frames a second of each colour source, fetched one after another.
    pub camera_rates_hz: Vec<(String, f64)>,
    /// The dry run: what moved.
    pub motion: Option<String>,
    /// What is wrong, each named; empty: the check passed.
    pub problems: Vec<String>,
}

/// Runs the check; `go` asks the operator and says whether they typed GO.
pub async fn check(target: &Target, mode: Mode, go: impl FnOnce() -> bool) -> Report {
    let mut report = Report {
        robot: target.addr.clone(),
        mode: match mode {
            Mode::Readonly => "readonly",
            Mode::DryRun => "dry-run",
        }
        .to_owned(),
        ..Report::default()
    };
    let mut spot = Spot::new(&target.addr, target.ca_pem.clone(), "autopractice-check");
    if let Err(e) = spot.authenticate(&target.username, &target.password).await {
        report.problems.push(e.to_string());
        return report;
    }
    report.authenticated = true;
    match spot.list_services().await {
        Ok(entries) => report.services = entries.into_iter().map(|e| e.name).collect(),
        Err(e) => {
            report.problems.push(e.to_string());
            return report;
        }
    }
    match spot.sync_time(TIME_SYNC_ROUNDS).await {
        Ok(skew) => {
            report.clock_skew_s = Some(skew.skew_ns as f64 / 1e9);
            report.round_trip_ms = Some(skew.round_trip_ns as f64 / 1e6);
        }
        Err(e) => report.problems.push(e.to_string()),
    }
    let note = |r: &mut Report, e: SpotError| r.problems.push(e.to_string());
    match spot_api::lease::holder(&spot).await {
        Ok(h) => report.lease_holder = h,
        Err(e) => note(&mut report, e),
    }
    match spot_api::estop::system_status(&spot).await {
        Ok(s) => report.estop = Some(s),
        Err(e) => note(&mut report, e),
    }
    match spot_api::power::robot_state(&spot).await {
        Ok(state) => {
            report.motors = Some(spot_api::power::motors(&state));
            report.battery_percent = state
                .battery_states
                .iter()
                .filter_map(|b| b.charge_percentage)
                .collect();
            if report.battery_percent.is_empty() {
                report
                    .problems
                    .push("RobotStateService: no battery charge reported".to_owned());
            }
        }
        Err(e) => note(&mut report, e),
    }
    // Localising moves nothing: it tells whether a fiducial is in view
    // and the map is loaded.
    match spot_api::graph_nav::localize_at_fiducial(&spot).await {
        Ok(()) => match spot_api::graph_nav::seed_tform_vision(&spot).await {
            Ok(Some(_)) => {
                report.localisation =
                    Some("localised on the map from the nearest fiducial".to_owned());
            }
            Ok(None) => report.problems.push(
                "localisation: GraphNavService: not localised after SetLocalization".to_owned(),
            ),
            Err(e) => report.problems.push(format!("localisation: {e}")),
        },
        Err(e) => report.problems.push(format!("localisation: {e}")),
    }
    match cameras(&spot).await {
        Ok((names, rates)) => {
            report.cameras = names;
            report.camera_rates_hz = rates;
        }
        Err(e) => report.problems.push(format!("cameras: {e}")),
    }
    if mode == Mode::DryRun && spot.clock().is_none() {
        report
            .problems
            .push("dry run: skipped, no motion without a synced clock".to_owned());
    } else if mode == Mode::DryRun {
        report.motion = Some(dry_run(&spot, go).await.unwrap_or_else(|e| {
            report.problems.push(format!("dry run: {e}"));
            "none (it failed)".to_owned()
        }));
    }
    report
}

/// Frames fetched from each colour source to time its rate.
pub const RATE_FRAMES: u32 = 5;

/// The image sources, and each colour source's rate over
/// [`RATE_FRAMES`] frames (none older than a second).
async fn cameras(spot: &Spot) -> Result<(Vec<String>, Vec<(String, f64)>), SpotError> {
    use spot_api::bosdyn::api::image_source::ImageType;
    let sources = spot_api::image::sources(spot).await?;
    if sources.is_empty() {
        return Err(SpotError::NoService {
            service: "image source".to_owned(),
        });
    }
    let mut rates = Vec::new();
    for s in sources
        .iter()
        .filter(|s| s.image_type == ImageType::Visual as i32)
    {
        let started = std::time::Instant::now();
        for _ in 0..RATE_FRAMES {
            spot_api::image::get(spot, &[s.name.as_str()], Duration::from_secs(1)).await?;
        }
        let hz = f64::from(RATE_FRAMES) / started.elapsed().as_secs_f64();
        rates.push((s.name.clone(), (hz * 10.0).round() / 10.0));
    }
    Ok((sources.into_iter().map(|s| s.name).collect(), rates))
}

/// The dry run's motion; the robot is stopped, powered off and its lease
/// given back whatever happens once it was taken.
async fn dry_run(spot: &Spot, go: impl FnOnce() -> bool) -> Result<String, SpotError> {
    use spot_api::estop::{DEFAULT_TIMEOUT, EstopKeeper};
    use spot_api::lease::{LeaseKeeper, RETAIN_EVERY};
    let lease = LeaseKeeper::start(spot, false, RETAIN_EVERY).await?;
    let estop = match EstopKeeper::start(spot, "autopractice-check", DEFAULT_TIMEOUT).await {
        Ok(e) => e,
        Err(e) => {
            let _ = lease.finish().await;
            return Err(e);
        }
    };
    let moved = async {
        let l = lease.lease()?;
        if !go() {
            return Ok("none (the operator did not type GO)".to_owned());
        }
        spot_api::power::power(spot, &l, true).await?;
        spot_api::command::stand(spot, &l).await?;
        let before = spot_api::power::robot_state(spot).await?;
        let limbs = spot_api::command::Limbs {
            hand: Some(DRY_RUN_HAND),
            gripper_open: None,
        };
        spot_api::command::step(spot, &l, [DRY_RUN_SPEED_MPS, 0.0, 0.0], DRY_RUN_HOLD, limbs).await?;
        tokio::time::sleep(DRY_RUN_HOLD + Duration::from_millis(300)).await;
        spot_api::command::stop(spot, &l).await?;
        let after = spot_api::power::robot_state(spot).await?;
        let d = match (
            spot_api::command::body_pose(&before, "vision"),
            spot_api::command::body_pose(&after, "vision"),
        ) {
            (Some(a), Some(b)) => format!("{:.3} m", ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt()),
            _ => "an unknown distance (no body pose in vision)".to_owned(),
        };
        Ok::<_, SpotError>(format!(
            "base forward at {DRY_RUN_SPEED_MPS} m/s for {:.1} s: moved {d}; hand to {:?} in the body frame: moved {}",
            DRY_RUN_HOLD.as_secs_f64(),
            DRY_RUN_HAND,
            hand_moved(&before, &after)
        ))
    }
    .await;
    // Sat down and powered off; straight from the power service only if
    // that fails (it would drop a standing robot).
    let powered = match spot_api::power::robot_state(spot).await {
        Ok(state) => spot_api::power::motors(&state).0,
        // Unknown: powered off to be sure.
        Err(_) => true,
    };
    let off = match lease.lease() {
        Ok(_) if !powered => Ok(()),
        Ok(l) => match spot_api::command::safe_power_off(spot, &l).await {
            Ok(()) => Ok(()),
            Err(e) => {
                tracing::error!("safe power-off: {e}; cutting power");
                spot_api::power::power(spot, &l, false).await
            }
        },
        Err(e) => Err(e),
    };
    let stopped = estop.finish().await;
    let returned = lease.finish().await;
    let said = moved?;
    off.and(stopped).and(returned)?;
    Ok(said)
}
