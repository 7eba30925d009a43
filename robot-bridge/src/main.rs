//! `robot-bridge sim --config TASK [--listen ADDR]`: the simulated playpen
//! served over gRPC. `robot-bridge sim snapshot --config TASK --out X.png`:
//! PNGs of every camera and a map. `robot-bridge spot --config TASK ...`:
//! the same protocol for real Spots through the Spot API (`spot check`:
//! a Spot's report before practice). `robot-bridge spot-emulator --config
//! TASK --dir DIR`: the task's robots as Spots on loopback, to test the
//! Spot path without a robot. `robot-bridge camera`: the fixed camera
//! from a recording, and recordings of any camera service.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};
use protocol::auth::AccessArgs;
use robot_bridge::config::{BridgeConfig, SceneKind, StepMode};
use robot_bridge::world::World;
use shm_schemas::robots::Robots;

#[derive(Parser, Debug)]
#[command(
    name = "robot-bridge",
    about = "The robots' gRPC service",
    after_help = "Examples:\n  robot-bridge sim --config deploy/tasks/sweep.toml --listen 127.0.0.1:50061\n  robot-bridge sim --config deploy/tasks/sweep.toml --listen 0.0.0.0:50061 \\\n    --token-file bridge.token --tls-cert cert.pem --tls-key key.pem\n  robot-bridge sim snapshot --config deploy/tasks/sweep.toml --out snap/sweep.png\n  robot-bridge spot-emulator --config deploy/tasks/sweep.toml --dir runs/spot --clock-skew-s 2.5\n  BOSDYN_CLIENT_USERNAME=user BOSDYN_CLIENT_PASSWORD=... robot-bridge spot check --robot 192.168.80.3:443 --ca robot-ca.pem --readonly\n  robot-bridge spot --config deploy/tasks/sweep.toml --spot spot-1=192.168.80.3:443 \\\n    --spot spot-2=192.168.80.4:443 --ca robot-ca.pem --camera 192.168.80.10:50063 \\\n    --playpen-in-map 1.2,-0.35,0.02 --listen 0.0.0.0:50061 --token-file bridge.token \\\n    --tls-cert cert.pem --tls-key key.pem\n  robot-bridge spot --config deploy/tasks/sweep.toml --emulator runs/spot --listen 127.0.0.1:0\n  robot-bridge camera serve --recorded recordings/third-person --listen 127.0.0.1:50063\n  robot-bridge camera serve --realsense --pose 3.0,-0.5,2.2,0.62,-0.78,0,0 --listen 0.0.0.0:50063 --token-file camera.token\n  robot-bridge camera record --from 127.0.0.1:50061 --frames 50 --out recordings/third-person"
)]
struct Cli {
    #[command(subcommand)]
    backend: Backend,
}

#[derive(Subcommand, Debug)]
enum Backend {
    /// The simulated playpen.
    Sim(Box<SimArgs>),
    /// Real Spots: the robots' protocol served through the Spot API
    /// (`robot-bridge spot --config TASK ...`), or `spot check`.
    Spot(Box<SpotArgs>),
    /// The task's robots as Spots on loopback over TLS with its own root
    /// CA (authentication, directory, time sync, lease, e-stop, power,
    /// commands of the base, arm and claw, grasps, GraphNav localisation,
    /// robot state, cameras), the playpen behind them.
    SpotEmulator(EmulatorArgs),
    /// The fixed third-person camera as a CameraService of its own:
    /// `camera serve --recorded DIR` replays a recording, `camera record`
    /// makes one from any CameraService.
    Camera(CameraArgs),
}

#[derive(Args, Debug)]
struct CameraArgs {
    #[command(subcommand)]
    action: CameraAction,
}

#[derive(Subcommand, Debug)]
enum CameraAction {
    /// Serve a live RealSense (--realsense) or a recording's frames,
    /// round and round, at their rate (--recorded DIR).
    #[command(group(clap::ArgGroup::new("source").required(true).args(["recorded", "realsense"])))]
    Serve {
        /// The recording (camera.json, NAME-color.png, NAME-depth.png).
        #[arg(long)]
        recorded: Option<PathBuf>,
        /// A live Intel RealSense (colour, and depth aligned to it).
        #[arg(long, requires = "pose")]
        realsense: bool,
        /// The RealSense's serial number (default: the only one attached).
        #[arg(long)]
        serial: Option<String>,
        /// The RealSense's stream width, pixels (the frame served is the
        /// centre square).
        #[arg(long, default_value_t = 640)]
        width: u32,
        /// The RealSense's stream height, pixels.
        #[arg(long, default_value_t = 480)]
        height: u32,
        /// The RealSense's frames a second.
        #[arg(long, default_value_t = 30)]
        rate: u32,
        /// The camera in the playpen, its calibration:
        /// x,y,z,qw,qx,qy,qz (metres; the camera looks along its z).
        #[arg(long, value_parser = camera_pose, allow_hyphen_values = true)]
        pose: Option<nalgebra::Isometry3<f64>>,
        /// The Python with pyrealsense2 (default: the project's venv).
        #[arg(long)]
        python: Option<PathBuf>,
        /// The capture helper.
        #[arg(long, default_value = "deploy/realsense-capture.py")]
        capture_script: PathBuf,
        /// Frames a second.
        #[arg(long, default_value_t = 10.0)]
        fps: f64,
        /// Address to listen on (port 0 picks one).
        #[arg(long, default_value = "127.0.0.1:50063")]
        listen: SocketAddr,
        /// File holding the bearer token every call must carry (required
        /// to listen beyond loopback).
        #[arg(long)]
        token_file: Option<PathBuf>,
    },
    /// Record a CameraService's frames.
    Record {
        /// The CameraService, HOST:PORT.
        #[arg(long)]
        from: String,
        /// File holding its token.
        #[arg(long)]
        token_file: Option<PathBuf>,
        /// The camera to record.
        #[arg(long, default_value = "third_person")]
        camera: String,
        /// Its side in pixels (0: the service's size).
        #[arg(long, default_value_t = 0)]
        image_px: u32,
        /// How many frames.
        #[arg(long, default_value_t = 100)]
        frames: u32,
        /// Milliseconds between frames.
        #[arg(long, default_value_t = 100)]
        every_ms: u64,
        /// The recording's folder.
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Args, Debug)]
#[command(args_conflicts_with_subcommands = true)]
struct SpotArgs {
    #[command(subcommand)]
    action: Option<SpotAction>,
    /// Task file: its robots, limits and cameras.
    #[arg(long)]
    config: Option<PathBuf>,
    /// A Spot emulator's folder (`robot-bridge spot-emulator --dir`): its
    /// robots, CA, login and playpen, instead of --spot/--ca/--camera.
    #[arg(long, conflicts_with_all = ["spot", "ca", "camera"])]
    emulator: Option<PathBuf>,
    /// A robot of the task file and its Spot: NAME=HOST:PORT (repeat per
    /// robot; a Spot listens on 443).
    #[arg(long, value_parser = named_address)]
    spot: Vec<(String, String)>,
    /// The Spots' root CA (PEM).
    #[arg(long)]
    ca: Option<PathBuf>,
    /// The login (default: $BOSDYN_CLIENT_USERNAME, as the SDK reads it).
    #[arg(long)]
    username: Option<String>,
    /// File holding the password (default: $BOSDYN_CLIENT_PASSWORD).
    #[arg(long)]
    password_file: Option<PathBuf>,
    /// The fixed third-person camera's CameraService, HOST:PORT.
    #[arg(long)]
    camera: Option<String>,
    /// File holding the camera service's token.
    #[arg(long)]
    camera_token_file: Option<PathBuf>,
    /// Address to listen on (port 0 picks one).
    #[arg(long, default_value = "127.0.0.1:50061")]
    listen: SocketAddr,
    #[command(flatten)]
    access: AccessArgs,
    /// Where the playpen's frame lies on the Spots' GraphNav map: x,y,yaw
    /// (metres, radians), measured once when the map is recorded.
    #[arg(long, value_parser = planar_pose, default_value = "0,0,0", allow_hyphen_values = true)]
    playpen_in_map: [f64; 3],
    /// Take the lease even from another owner (the tablet, say).
    #[arg(long)]
    take_lease: bool,
    /// Our e-stop endpoint's timeout, seconds (a missed check-in stops
    /// the robot).
    #[arg(long, default_value_t = 3.0)]
    estop_timeout_s: f64,
    /// The oldest camera frame accepted, seconds.
    #[arg(long, default_value_t = 1.0)]
    max_image_age_s: f64,
}

/// The token read and the TLS identity loaded.
fn access(a: &AccessArgs) -> anyhow::Result<robot_bridge::server::Access> {
    Ok(robot_bridge::server::Access {
        token: a.token()?,
        tls: a.tls()?,
    })
}

/// `NAME=HOST:PORT`.
fn named_address(text: &str) -> Result<(String, String), String> {
    match text.split_once('=') {
        Some((name, addr)) if !name.is_empty() && addr.contains(':') => {
            Ok((name.to_owned(), addr.to_owned()))
        }
        _ => Err(format!(
            "{text:?}: NAME=HOST:PORT, e.g. spot-1=192.168.80.3:443"
        )),
    }
}

#[derive(Subcommand, Debug)]
enum SpotAction {
    /// Report a Spot's state before practice (JSON report); moves nothing
    /// with --readonly, one small motion after GO with --dry-run.
    Check(CheckArgs),
}

#[derive(Args, Debug)]
#[command(group(clap::ArgGroup::new("how").required(true).args(["readonly", "dry_run"])))]
struct CheckArgs {
    /// The robot, `host:port` (a Spot listens on 443).
    #[arg(long)]
    robot: String,
    /// The robot's root CA (PEM).
    #[arg(long)]
    ca: PathBuf,
    /// The login (default: $BOSDYN_CLIENT_USERNAME, as the SDK reads it).
    #[arg(long)]
    username: Option<String>,
    /// File holding the password (default: $BOSDYN_CLIENT_PASSWORD).
    #[arg(long)]
    password_file: Option<PathBuf>,
    /// Look only: acquire nothing, move nothing.
    #[arg(long)]
    readonly: bool,
    /// Take the lease if free, power on and, once GO is typed, move the
    /// base forward a little; then power off and give the lease back.
    #[arg(long)]
    dry_run: bool,
    /// Where the report goes.
    #[arg(long, default_value = "spot-check.json")]
    report: PathBuf,
}

#[derive(Args, Debug)]
struct EmulatorArgs {
    /// Task file: its playpen stands behind the robots, each of its
    /// robots a Spot on a port of its own.
    #[arg(long)]
    config: PathBuf,
    /// Where its root CA (`ca.pem`) and login (`username`, `password`) go.
    #[arg(long)]
    dir: PathBuf,
    /// Host to listen on (loopback only); each robot gets a free port.
    #[arg(long, default_value = "127.0.0.1")]
    host: std::net::IpAddr,
    /// The robot's clock minus this machine's, seconds.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    clock_skew_s: f64,
    /// Time-sync samples before the estimate is OK.
    #[arg(long, default_value_t = 3)]
    time_sync_samples: u32,
    /// The login's user name.
    #[arg(long, default_value = "user")]
    username: String,
    /// Override [bridge] seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Where the playpen's frame lies on the robots' GraphNav map: x,y,yaw
    /// (metres, radians); the Spot bridge's --playpen-in-map must agree.
    #[arg(long, value_parser = planar_pose, default_value = "0,0,0", allow_hyphen_values = true)]
    playpen_in_map: [f64; 3],
    /// Fault: every grasp fails.
    #[arg(long)]
    refuse_grasps: bool,
    /// Fault: frames are this many seconds older than they are.
    #[arg(long, default_value_t = 0.0)]
    image_lag_s: f64,
    /// Fault: each image request takes this many milliseconds longer
    /// (its frames as old when they arrive).
    #[arg(long, default_value_t = 0)]
    image_delay_ms: u64,
    /// Fault: e-stop check-ins this many seconds after the first are lost.
    #[arg(long)]
    drop_estop_checkins_after_s: Option<f64>,
}

/// `x,y,z,qw,qx,qy,qz`: a camera's pose, its quaternion of unit length.
fn camera_pose(text: &str) -> Result<nalgebra::Isometry3<f64>, String> {
    let v: Vec<f64> = text
        .split(',')
        .map(|p| p.trim().parse::<f64>().ok().filter(|v| v.is_finite()))
        .collect::<Option<_>>()
        .ok_or_else(|| format!("{text:?}: seven finite numbers x,y,z,qw,qx,qy,qz"))?;
    let [x, y, z, qw, qx, qy, qz] = <[f64; 7]>::try_from(v)
        .map_err(|_| format!("{text:?}: seven numbers x,y,z,qw,qx,qy,qz"))?;
    protocol::camera::pose3_from_wire(&protocol::pb::common::Pose3 {
        x,
        y,
        z,
        qw,
        qx,
        qy,
        qz,
    })
    .map_err(|e| format!("{text:?}: {e}"))
}

/// `x,y,yaw` (metres, radians), each finite.
fn planar_pose(text: &str) -> Result<[f64; 3], String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let values: Vec<f64> = parts
        .iter()
        .map(|p| p.parse::<f64>().ok().filter(|v| v.is_finite()))
        .collect::<Option<_>>()
        .ok_or_else(|| format!("{text:?}: three finite numbers x,y,yaw"))?;
    <[f64; 3]>::try_from(values).map_err(|_| format!("{text:?}: three numbers x,y,yaw"))
}

#[derive(Args, Debug)]
#[command(args_conflicts_with_subcommands = true)]
struct SimArgs {
    #[command(subcommand)]
    action: Option<SimAction>,
    /// Task file (deploy/tasks/<task>.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Address to listen on (default: [bridge] listen); port 0 picks one.
    #[arg(long)]
    listen: Option<SocketAddr>,
    /// Override [bridge] mode.
    #[arg(long, value_enum)]
    mode: Option<StepMode>,
    /// Override [bridge] speedup.
    #[arg(long)]
    speedup: Option<f64>,
    /// Override [bridge] seed.
    #[arg(long)]
    seed: Option<u64>,
    #[command(flatten)]
    access: AccessArgs,
}

#[derive(Subcommand, Debug)]
enum SimAction {
    /// Write PNGs of every camera and a top-down map.
    Snapshot {
        /// Task file.
        #[arg(long)]
        config: PathBuf,
        /// The map's path; cameras go beside it as X-<camera>.png.
        #[arg(long)]
        out: PathBuf,
        /// Simulated seconds to run before the snapshot.
        #[arg(long, default_value_t = 0.0)]
        after_s: f64,
    },
}

fn load(path: &std::path::Path) -> anyhow::Result<(BridgeConfig, Robots)> {
    let file = taskfile::TaskFile::load(path)?;
    Ok((file.bridge()?.clone(), file.robots().clone()))
}

fn run(cli: Cli) -> anyhow::Result<()> {
    let sim = match cli.backend {
        Backend::Spot(spot) => return spot_bridge(*spot),
        Backend::Camera(CameraArgs {
            action:
                CameraAction::Serve {
                    recorded,
                    realsense: _,
                    serial,
                    width,
                    height,
                    rate,
                    pose,
                    python,
                    capture_script,
                    fps,
                    listen,
                    token_file,
                },
        }) => {
            use robot_bridge::camera::{Live, LiveOptions, Replay, Source};
            let token = token_file
                .as_deref()
                .map(protocol::auth::read_token_file)
                .transpose()?;
            protocol::channel::refuse_open_listen(listen, token.is_some())?;
            let source = match (recorded, pose) {
                (Some(dir), _) => Source::Recorded(Replay::load(&dir, fps)?),
                (None, Some(pose)) => {
                    let python = python.unwrap_or_else(|| {
                        let venv = std::env::var_os("TORCH_VENV").map_or_else(
                            || {
                                std::env::var_os("HOME")
                                    .map(PathBuf::from)
                                    .unwrap_or_default()
                                    .join(".cache/autopractice/torch-venv")
                            },
                            PathBuf::from,
                        );
                        venv.join("bin/python")
                    });
                    Source::Live(Live::start(&LiveOptions {
                        python,
                        script: capture_script,
                        width,
                        height,
                        fps: rate,
                        serial,
                        pose,
                    })?)
                }
                (None, None) => {
                    anyhow::bail!("--realsense needs --pose (the camera in the playpen)")
                }
            };
            return robot_bridge::camera::serve(source, listen, token);
        }
        Backend::Camera(CameraArgs {
            action:
                CameraAction::Record {
                    from,
                    token_file,
                    camera,
                    image_px,
                    frames,
                    every_ms,
                    out,
                },
        }) => {
            let access = protocol::auth::ClientAccess::from_files(token_file.as_deref(), None)?;
            return robot_bridge::camera::record(
                &from,
                &access,
                &camera,
                image_px,
                frames,
                std::time::Duration::from_millis(every_ms),
                &out,
            );
        }
        Backend::SpotEmulator(e) => {
            if !(e.clock_skew_s.is_finite() && e.clock_skew_s.abs() < 1e6) {
                anyhow::bail!(
                    "--clock-skew-s {}: must be a finite number of seconds under 10^6",
                    e.clock_skew_s
                );
            }
            if !(e.image_lag_s.is_finite() && (0.0..1e6).contains(&e.image_lag_s)) {
                anyhow::bail!(
                    "--image-lag-s {}: must be a finite number of seconds, 0 or more",
                    e.image_lag_s
                );
            }
            let behaviour = robot_bridge::spot_emulator::Behaviour {
                clock_skew_ns: (e.clock_skew_s * 1e9).round() as i128,
                time_sync_samples: e.time_sync_samples,
                playpen_in_map: e.playpen_in_map,
                refuse_grasps: e.refuse_grasps,
                image_lag_s: e.image_lag_s,
                image_delay: std::time::Duration::from_millis(e.image_delay_ms),
                drop_estop_checkins_after: e
                    .drop_estop_checkins_after_s
                    .map(|s| {
                        std::time::Duration::try_from_secs_f64(s).map_err(|_| {
                            anyhow::anyhow!(
                                "--drop-estop-checkins-after-s {s}: must be a number of seconds, 0 or more"
                            )
                        })
                    })
                    .transpose()?,
                ..robot_bridge::spot_emulator::Behaviour::new(
                    e.username,
                    format!("{:032x}", rand::random::<u128>()),
                )
            };
            return robot_bridge::spot_emulator::run(&e.config, e.host, &e.dir, behaviour, e.seed);
        }
        Backend::Sim(sim) => *sim,
    };
    if let Some(SimAction::Snapshot {
        config,
        out,
        after_s,
    }) = sim.action
    {
        let (cfg, robots) = load(&config)?;
        let mut world = World::new(cfg, robots.entries());
        world.run_for(after_s.max(0.0));
        for path in robot_bridge::snapshot::snapshot(&world, &out)? {
            println!("wrote {}", path.display());
        }
        return Ok(());
    }
    let config = sim.config.ok_or_else(|| {
        anyhow::anyhow!("`robot-bridge sim` needs --config deploy/tasks/<task>.toml")
    })?;
    let (mut cfg, robots) = load(&config)?;
    if let Some(mode) = sim.mode {
        cfg.mode = mode;
    }
    if let Some(speedup) = sim.speedup {
        cfg.speedup = speedup;
    }
    if let Some(seed) = sim.seed {
        cfg.seed = seed;
    }
    cfg.validate(&config)?;
    let listen = match sim.listen {
        Some(addr) => addr,
        None => cfg.listen.parse()?,
    };
    tracing::info!(
        "{} scene, {} robot(s), {:?} at {}x, seed {}",
        SceneKind::name(cfg.scene),
        robots.entries().len(),
        cfg.mode,
        cfg.speedup,
        cfg.seed
    );
    robot_bridge::server::run_sim(cfg, robots.entries(), listen, access(&sim.access)?)
}

/// The login: `--username` or `$BOSDYN_CLIENT_USERNAME`, the password
/// from `--password-file` or `$BOSDYN_CLIENT_PASSWORD`.
fn login(
    username: Option<String>,
    password_file: Option<&std::path::Path>,
) -> anyhow::Result<(String, String)> {
    use anyhow::Context;
    let username = match username {
        Some(u) => u,
        None => std::env::var("BOSDYN_CLIENT_USERNAME")
            .context("no login: pass --username or set BOSDYN_CLIENT_USERNAME")?,
    };
    let password = match password_file {
        Some(f) => std::fs::read_to_string(f)
            .with_context(|| format!("--password-file {}", f.display()))?
            .trim()
            .to_owned(),
        None => std::env::var("BOSDYN_CLIENT_PASSWORD")
            .context("no password: pass --password-file or set BOSDYN_CLIENT_PASSWORD")?,
    };
    Ok((username, password))
}

/// `robot-bridge spot`: `spot check`, or the bridge itself.
fn spot_bridge(a: SpotArgs) -> anyhow::Result<()> {
    use anyhow::Context;
    if let Some(SpotAction::Check(c)) = a.action {
        return spot_check(c);
    }
    let task = a.config.ok_or_else(|| {
        anyhow::anyhow!("`robot-bridge spot` needs --config deploy/tasks/<task>.toml")
    })?;
    for (flag, v) in [
        ("--estop-timeout-s", a.estop_timeout_s),
        ("--max-image-age-s", a.max_image_age_s),
    ] {
        if !(v.is_finite() && v > 0.0 && v <= 60.0) {
            anyhow::bail!("{flag} {v}: must be a number of seconds within (0, 60]");
        }
    }
    let opts = robot_bridge::spot_bridge::Options {
        task,
        listen: a.listen,
        access: access(&a.access)?,
        spots: a.spot,
        ca_pem: Vec::new(),
        username: String::new(),
        password: String::new(),
        playpen_in_map: a.playpen_in_map,
        take_lease: a.take_lease,
        estop_timeout: std::time::Duration::from_secs_f64(a.estop_timeout_s),
        max_image_age: std::time::Duration::from_secs_f64(a.max_image_age_s),
        camera: None,
        world: None,
    };
    let opts = match &a.emulator {
        Some(dir) => opts.from_emulator(dir)?,
        None => {
            let ca = a.ca.ok_or_else(|| {
                anyhow::anyhow!("--ca: the Spots' root CA is needed (or --emulator DIR)")
            })?;
            let ca_pem = std::fs::read(&ca).with_context(|| format!("--ca {}", ca.display()))?;
            let (username, password) = login(a.username, a.password_file.as_deref())?;
            let camera = match a.camera {
                Some(addr) => Some((
                    addr,
                    protocol::auth::ClientAccess::from_files(a.camera_token_file.as_deref(), None)?,
                )),
                None => None,
            };
            robot_bridge::spot_bridge::Options {
                ca_pem,
                username,
                password,
                camera,
                ..opts
            }
        }
    };
    robot_bridge::spot_bridge::run(opts)
}

/// `robot-bridge spot check`: the report, written and summed up; an error
/// when the check found a problem.
fn spot_check(c: CheckArgs) -> anyhow::Result<()> {
    use anyhow::Context;
    use robot_bridge::spot_check::{Mode, Target, check};
    let (username, password) = login(c.username, c.password_file.as_deref())?;
    let ca_pem = std::fs::read(&c.ca).with_context(|| format!("--ca {}", c.ca.display()))?;
    let target = Target {
        addr: c.robot,
        ca_pem,
        username,
        password,
    };
    let mode = if c.dry_run {
        Mode::DryRun
    } else {
        Mode::Readonly
    };
    let go = || {
        eprint!("spot check: the robot will power on and walk forward 0.1 m; type GO to go on: ");
        let mut line = String::new();
        std::io::stdin().read_line(&mut line).is_ok() && line.trim() == "GO"
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let report = runtime.block_on(check(&target, mode, go));
    std::fs::write(&c.report, serde_json::to_string_pretty(&report)? + "\n")
        .with_context(|| format!("writing the report {}", c.report.display()))?;
    println!("spot check: report in {}", c.report.display());
    for p in &report.problems {
        println!("spot check: problem: {p}");
    }
    if report.problems.is_empty() {
        Ok(())
    } else {
        anyhow::bail!(
            "{} problem(s); see {}",
            report.problems.len(),
            c.report.display()
        )
    }
}

fn main() -> ExitCode {
    shm_schemas::logging::init();
    shm_schemas::signal::install();
    // A panic on any thread (the clock's physics, a request's step) leaves
    // a world no one can trust, and the threads left would serve it frozen:
    // the bridge exits instead, so that its supervisor sees it and restarts
    // it.
    let report = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        report(info);
        eprintln!("robot-bridge: a thread panicked; the world is lost, exiting");
        std::process::exit(70);
    }));
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("robot-bridge: {e:#}");
            ExitCode::FAILURE
        }
    }
}
