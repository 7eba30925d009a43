//! `reward-server --config deploy/tasks/<task>.toml [--listen ADDR]
//! [--token-file F] [--tls-cert F --tls-key F]`: the segmentation calls
//! wrapped as the gRPC
//! `RewardService`. Prints `reward-server: listening on ADDR` once bound
//! (port 0 picks a free port) and stops cleanly on SIGINT/SIGTERM.

use reward_server::colour::ColourModels;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use protocol::auth::AccessArgs;
use protocol::channel::REWARD_MAX_MESSAGE_BYTES;
use protocol::pb::reward::reward_service_server::RewardServiceServer;
#[cfg(feature = "torchscript")]
use reward_server::backend::TorchScriptBackend;
use reward_server::backend::{ColourBackend, RemoteBackend, Segmenter};
use reward_server::config::{BackendKind, RewardConfig};
use reward_server::service::{RewardServer, TokenCheck, task_name};

#[derive(Parser, Debug)]
#[command(
    name = "reward-server",
    about = "Text-prompted segmentation + depth -> rewards over gRPC",
    after_help = "The --token-file token is also sent to a remote backend ([reward] backend = \"remote\").\n\nExample:\n  reward-server --config deploy/tasks/sweep.toml --listen 127.0.0.1:50062 --token-file reward.token"
)]
struct Args {
    /// Task file (deploy/tasks/<task>.toml); reads its [reward] section.
    #[arg(long)]
    config: PathBuf,
    /// Address to listen on (default: [reward] listen, 127.0.0.1:50062).
    #[arg(long)]
    listen: Option<SocketAddr>,
    // Who may call it (the token also goes to a remote backend).
    #[command(flatten)]
    access: AccessArgs,
}

fn backend(cfg: &RewardConfig, token: Option<String>) -> anyhow::Result<Arc<dyn Segmenter>> {
    let timeout = Duration::from_millis(cfg.backend_timeout_ms);
    Ok(match cfg.backend {
        BackendKind::Colour => Arc::new(ColourBackend::new(
            cfg.colour_models(),
            cfg.min_area_px,
            timeout,
        )),
        #[cfg(feature = "torchscript")]
        BackendKind::Torchscript => {
            let (Some(d), Some(m)) = (&cfg.detector_path, &cfg.mask_path) else {
                anyhow::bail!(
                    "[reward] backend = \"torchscript\" needs detector_path and mask_path"
                );
            };
            Arc::new(TorchScriptBackend::load(d, m, timeout)?)
        }
        #[cfg(not(feature = "torchscript"))]
        BackendKind::Torchscript => anyhow::bail!(
            "[reward] backend = \"torchscript\": this reward-server was built without the \
             `torchscript` feature (libtorch); rebuild it with `--features torchscript` (on by \
             default), or use backend = \"colour\" or \"remote\""
        ),
        BackendKind::Remote => {
            let Some(addr) = &cfg.remote_addr else {
                anyhow::bail!("[reward] backend = \"remote\" needs remote_addr");
            };
            let ca = match &cfg.remote_ca_path {
                Some(p) => {
                    Some(std::fs::read(p).with_context(|| format!("cannot read {}", p.display()))?)
                }
                None => None,
            };
            Arc::new(RemoteBackend::new(addr, timeout, token, ca)?)
        }
    })
}

fn run(args: Args) -> anyhow::Result<()> {
    let cfg = taskfile::TaskFile::load(&args.config)?.reward()?.clone();
    let token = args.access.token()?;
    let tls = args.access.tls()?;
    let listen = match args.listen {
        Some(a) => a,
        None => cfg.listen.parse()?,
    };
    protocol::channel::refuse_open_listen(listen, token.is_some())?;
    // The TLS identity is checked before the port is announced: a bad key
    // is an error at start, not after "listening".
    let mut builder = protocol::channel::server();
    if let Some(tls) = tls {
        builder = builder
            .tls_config(tls)
            .context("the TLS certificate or key is unusable")?;
        tracing::info!("serving TLS");
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    runtime.block_on(async move {
        let backend = backend(&cfg, token.clone())?;
        tracing::info!(
            "task {}, prompt {:?} (threshold {}), {}",
            task_name(cfg.task),
            cfg.prompt,
            cfg.threshold,
            backend.name()
        );
        let listener = tokio::net::TcpListener::bind(listen)
            .await
            .with_context(|| format!("cannot listen on {listen}"))?;
        println!("reward-server: listening on {}", listener.local_addr()?);
        use std::io::Write;
        std::io::stdout().flush()?;
        let server = RewardServiceServer::new(RewardServer::new(cfg, backend))
            .max_decoding_message_size(REWARD_MAX_MESSAGE_BYTES)
            .max_encoding_message_size(REWARD_MAX_MESSAGE_BYTES);
        let service =
            tonic::service::interceptor::InterceptedService::new(server, TokenCheck::new(token));
        let shutdown = async {
            shm_schemas::signal::terminated().await;
            tracing::info!("stopping");
        };
        let incoming = protocol::incoming::guarded(listener);
        builder
            .add_service(service)
            .serve_with_incoming_shutdown(incoming, shutdown)
            .await?;
        anyhow::Ok(())
    })
}

fn main() -> ExitCode {
    shm_schemas::logging::init();
    shm_schemas::signal::install();
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("reward-server: {e:#}");
            ExitCode::FAILURE
        }
    }
}
