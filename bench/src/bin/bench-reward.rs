//! `bench-reward [--out FILE]`: one `Evaluate` (chair task, colour
//! backend, one third-person RGB-D frame of the simulated playpen at 128
//! and 256 px) over gRPC on loopback, with the server's per-stage latency,
//! against the same estimate computed in-process (no gRPC, no copies) in
//! the same run. Both ends use TCP_NODELAY and 4 MiB HTTP/2 stream windows,
//! as the reward server and its clients do.

use reward_server::colour::ColourModels;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use clap::Parser;
use protocol::channel::REWARD_MAX_MESSAGE_BYTES;
use protocol::pb::reward as pb;
use reward_server::backend::ColourBackend;
use reward_server::estimate::{RgbdFrame as View, estimate};
use reward_server::service::RewardServer;
use robot_bridge::config::StepMode;
use robot_bridge::render::{Camera, Culling, Lighting, render};
use robot_bridge::world::World;

#[derive(Parser, Debug)]
#[command(
    name = "bench-reward",
    after_help = "Examples:\n  deploy/bench reward\n  bench-reward --out target/bench/reward.json"
)]
struct Args {
    /// Where to write the JSON results.
    #[arg(long, default_value = "target/bench/reward.json")]
    out: PathBuf,
    /// The task file whose [bridge] and [reward] sections are used.
    #[arg(long, default_value = "deploy/tasks/chair-tablecorner.toml")]
    config: PathBuf,
    /// Seconds per measurement.
    #[arg(long, default_value_t = 3.0)]
    seconds: f64,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let file = taskfile::TaskFile::load(&args.config)?;
    let mut bridge = file.bridge()?.clone();
    bridge.mode = StepMode::Lockstep;
    let world = World::new(bridge, file.robots().entries());
    let reward = file.reward()?.clone();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let backend = Arc::new(ColourBackend::new(
        reward.colour_models(),
        reward.min_area_px,
        Duration::from_secs(5),
    ));
    let server = RewardServer::new(reward.clone(), backend);
    let listener = runtime.block_on(tokio::net::TcpListener::bind("127.0.0.1:0"))?;
    let addr = listener.local_addr()?;
    let incoming = protocol::incoming::guarded(listener);
    runtime.spawn(
        protocol::channel::server()
            .add_service(
                pb::reward_service_server::RewardServiceServer::new(server)
                    .max_decoding_message_size(REWARD_MAX_MESSAGE_BYTES),
            )
            .serve_with_incoming(incoming),
    );
    let channel =
        runtime.block_on(protocol::channel::endpoint(&addr.to_string(), "http")?.connect())?;
    let mut client = protocol::reward::client(channel, &protocol::auth::Bearer::none());
    println!(
        "| size | gRPC evals/s | in-process evals/s | decode ms | segment ms | geometry ms | reward ms | server total ms | round trip ms |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|");
    let mut json = serde_json::Map::new();
    for px in [128u32, 256] {
        let frame = render(
            &Camera::third_person(px),
            &world.draw_boxes(&[]),
            Lighting::at(0.0, 0.0, 600.0),
            0.0,
            0,
            Culling::Aabb,
        );
        let request = pb::EvaluateRequest {
            task: "chair".into(),
            frames: vec![frame.to_wire(0.0)],
            previous: None,
            goal: Some(pb::ObjectState {
                x: 4.4,
                y: 2.4,
                yaw: 0.0,
                part_height_m: 0.0,
            }),
            last_step: false,
            masks: false,
        };
        // Over gRPC.
        let mut stages = [0.0f64; 5];
        let (mut n, start) = (0u64, Instant::now());
        while start.elapsed().as_secs_f64() < args.seconds {
            let reply = runtime
                .block_on(client.evaluate(request.clone()))?
                .into_inner();
            anyhow::ensure!(
                reply.reward.is_some(),
                "the chair was not found: {:?}",
                reply.rejected
            );
            for (s, l) in stages.iter_mut().zip(&reply.latency) {
                *s += l.ms;
            }
            n += 1;
        }
        let grpc = n as f64 / start.elapsed().as_secs_f64();
        let stages = stages.map(|s| s / n as f64);
        // In-process baseline.
        let view = View {
            camera: "third_person",
            width: px as usize,
            height: px as usize,
            rgb: &frame.rgb,
            depth_m: &frame.depth_m,
            intrinsics: frame.camera.intrinsics,
            camera_in_world: frame.camera.pose,
        };
        let (mut m, start) = (0u64, Instant::now());
        while start.elapsed().as_secs_f64() < args.seconds {
            let est = estimate(&reward, &[view])?;
            anyhow::ensure!(est.accepted.is_some());
            std::hint::black_box(est);
            m += 1;
        }
        let local = m as f64 / start.elapsed().as_secs_f64();
        println!(
            "| {px}x{px} | {grpc:.0} | {local:.0} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |",
            stages[0],
            stages[1],
            stages[2],
            stages[3],
            stages[4],
            1e3 / grpc
        );
        json.insert(format!("evals_per_s_{px}"), grpc.into());
        json.insert(format!("evals_per_s_{px}_in_process"), local.into());
        for (name, ms) in ["decode", "segment", "geometry", "reward", "server_total"]
            .iter()
            .zip(stages)
        {
            json.insert(format!("{name}_ms_{px}"), ms.into());
        }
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
