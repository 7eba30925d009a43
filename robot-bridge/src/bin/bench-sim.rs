//! `bench-sim [--out FILE]`: the playpen's physics rate (two-robot sweep
//! scene, both robots moving, the broom pushing the bag) against the rate
//! real time needs, and one RGB-D frame at 64, 128 and 256 px rendered with
//! per-box bounding-box culling against the naive renderer (every ray
//! against every box), in the same run.

use std::path::PathBuf;
use std::time::Instant;

use clap::Parser;
use robot_bridge::config::{BridgeConfig, SceneKind, StepMode};
use robot_bridge::render::{Camera, Culling, Lighting, render};
use robot_bridge::world::{Command, Gripper, HandPose, World};
use shm_schemas::robots::{RobotEntry, Role};

#[derive(Parser, Debug)]
#[command(
    name = "bench-sim",
    after_help = "Examples:\n  deploy/bench sim\n  bench-sim --sim-seconds 60 --out target/bench/sim.json"
)]
struct Args {
    /// Where to write the JSON results.
    #[arg(long, default_value = "target/bench/sim.json")]
    out: PathBuf,
    /// Simulated seconds of the physics run.
    #[arg(long, default_value_t = 120.0)]
    sim_seconds: f64,
}

fn sweep_world() -> World {
    let cfg = BridgeConfig {
        scene: SceneKind::Sweep,
        mode: StepMode::Lockstep,
        ..BridgeConfig::default()
    };
    let robots = [
        RobotEntry {
            name: "spot-1".into(),
            role: Role::Learn,
        },
        RobotEntry {
            name: "spot-2".into(),
            role: Role::Reset,
        },
    ];
    World::new(cfg, &robots)
}

fn physics_steps_per_s(sim_seconds: f64) -> (f64, u64) {
    let mut w = sweep_world();
    let control = w.config().control_dt_s;
    let per_control = (control * w.config().physics_hz).round() as u64;
    let start = Instant::now();
    let mut steps = 0u64;
    let mut k = 0u64;
    while w.time_s() < sim_seconds {
        let turn = if (k / 8).is_multiple_of(2) { 0.2 } else { -0.2 };
        let hand = HandPose {
            x: 0.8,
            y: 0.0,
            z: 0.3,
            yaw: 0.0,
        };
        for (i, dx) in [(0, 0.2), (1, 0.15)] {
            let c = Command {
                base_dx_m: dx,
                base_dy_m: 0.0,
                base_dyaw_rad: turn,
                hand,
                gripper: Gripper::Keep,
            };
            let _ = w.command(i, &c);
        }
        for _ in 0..per_control {
            w.step();
            steps += 1;
        }
        k += 1;
    }
    (steps as f64 / start.elapsed().as_secs_f64(), steps)
}

fn render_ms(px: u32, culling: Culling) -> f64 {
    let w = sweep_world();
    let cam = Camera::third_person(px);
    let boxes = w.draw_boxes(&[]);
    let light = Lighting::at(0.0, 0.0, 600.0);
    let reps = (2_000_000 / (px as usize * px as usize)).clamp(3, 200);
    let _ = render(&cam, &boxes, light, 0.0, 0, culling);
    let start = Instant::now();
    for k in 0..reps {
        std::hint::black_box(render(&cam, &boxes, light, 0.005, k as u64, culling));
    }
    start.elapsed().as_secs_f64() * 1e3 / reps as f64
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let (rate, steps) = physics_steps_per_s(args.sim_seconds);
    let hz = BridgeConfig::default().physics_hz;
    println!(
        "physics: two-robot sweep scene, {steps} steps ({} simulated s)",
        args.sim_seconds
    );
    println!("| measure | ours | baseline | ratio |");
    println!("|---|---:|---:|---:|");
    println!(
        "| physics steps/s | {rate:.0} | {hz:.0} (real time) | {:.0}x real time |",
        rate / hz
    );
    let mut json = serde_json::Map::new();
    json.insert("physics_steps_per_s".into(), rate.into());
    json.insert("physics_realtime_factor".into(), (rate / hz).into());
    for px in [64u32, 128, 256] {
        // Interleaved rounds (screen tiles, per-box AABB, naive), medians.
        let mut times: [Vec<f64>; 3] = Default::default();
        for _ in 0..3 {
            for (k, culling) in [Culling::Screen, Culling::Aabb, Culling::None]
                .into_iter()
                .enumerate()
            {
                times[k].push(render_ms(px, culling));
            }
        }
        let [ours, aabb, naive] = times.map(|mut t| {
            t.sort_by(f64::total_cmp);
            t[t.len() / 2]
        });
        println!(
            "| render {px}x{px} RGB-D, ms | {ours:.2} | {aabb:.2} (per-box AABB) | {:.1}x |",
            aabb / ours
        );
        println!(
            "| render {px}x{px} RGB-D, ms | {ours:.2} | {naive:.2} (naive) | {:.1}x |",
            naive / ours
        );
        json.insert(format!("render_ms_{px}"), ours.into());
        json.insert(format!("render_ms_{px}_aabb"), aabb.into());
        json.insert(format!("render_ms_{px}_naive"), naive.into());
    }
    if let Some(dir) = args.out.parent() {
        std::fs::create_dir_all(dir)?;
    }
    std::fs::write(
        &args.out,
        serde_json::to_string_pretty(&serde_json::Value::Object(json))?,
    )?;
    println!("wrote {}", args.out.display());
    Ok(())
}
