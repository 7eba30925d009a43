//! `bench-transport [--out FILE] [--sizes-kib 16,256,1024,4096]`
//!
//! Two publishers stream transitions (header + frames) into one subscriber,
//! over iceoryx2 shared memory (frames copied in from a finished buffer,
//! or written in place into the loaned sample) and, in the same run, over
//! tonic gRPC client streaming on loopback. Prints a table and writes JSON.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Barrier, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use autopractice_bench::stats::quantile;
use clap::Parser;
use prost::bytes::Bytes;
use protocol::pb::bench::transition_sink_client::TransitionSinkClient;
use protocol::pb::bench::transition_sink_server::{TransitionSink, TransitionSinkServer};
use protocol::pb::bench::{StreamSummary, TransitionMessage};
use serde::Serialize;
use shm_schemas::clock::monotonic_ns;
use shm_schemas::{
    FrameLayout, FrameSource, FrameSourceDesc, RunId, TransitionHeader, TransitionSendError,
    Transport, TransportConfig,
};

const PUBLISHERS: usize = 2;
const LATENCY_MESSAGES_PER_PUBLISHER: usize = 200;

/// In the latency phase the iceoryx2 subscriber (the learner's ingest
/// thread) gets a core of its own; both publishers share the other. Without pinning, three busy
/// threads on two cores make the tail latency a measure of the scheduler.
const SUBSCRIBER_CPU: usize = 0;
const PUBLISHER_CPU: usize = 1;

fn pin_to_cpu(cpu: usize) {
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    if cpus < 2 {
        return;
    }
    // SAFETY: a zeroed cpu_set_t is valid; CPU_SET writes within it.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu % cpus, &mut set);
        libc::sched_setaffinity(0, size_of::<libc::cpu_set_t>(), &set);
    }
}

fn unpin() {
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    // SAFETY: as in pin_to_cpu.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for cpu in 0..cpus {
            libc::CPU_SET(cpu, &mut set);
        }
        libc::sched_setaffinity(0, size_of::<libc::cpu_set_t>(), &set);
    }
}

/// The latency phase paces each publisher so the offered load stays far
/// below either transport's capacity: latency, not queueing, is measured.
fn latency_interval(size: usize) -> Duration {
    let per_mib = Duration::from_millis(5).mul_f64(size as f64 / f64::from(1 << 20));
    per_mib.max(Duration::from_millis(1))
}

#[derive(Debug, Parser)]
#[command(
    name = "bench-transport",
    after_help = "Examples:\n  deploy/bench transport\n  bench-transport --sizes-kib 16,1024 --pin"
)]
struct Args {
    /// Where the JSON goes.
    #[arg(long, default_value = "target/bench/transport.json")]
    out: std::path::PathBuf,
    /// Payload sizes in KiB.
    #[arg(long, value_delimiter = ',', default_value = "16,256,1024,4096")]
    sizes_kib: Vec<usize>,
    /// Pin the subscriber and the publishers to separate cores in the latency phase.
    #[arg(long)]
    pin: bool,
    /// Payload bytes each publisher sends in the throughput phase.
    #[arg(long, default_value_t = 512 << 20)]
    bytes_per_publisher: usize,
}

#[derive(Debug, Clone, Serialize)]
struct Row {
    transport: &'static str,
    payload_bytes: usize,
    messages: usize,
    msgs_per_s: f64,
    mb_per_s: f64,
    latency_p50_us: f64,
    latency_p99_us: f64,
    /// iceoryx2 only: the publisher's send() (including the copy into
    /// shared memory where the frame was finished elsewhere).
    send_call_p50_us: Option<f64>,
    /// iceoryx2 in place only: loaning the sample and writing the frame
    /// into it (the producer's work, before send()).
    write_p50_us: Option<f64>,
}

fn main() -> anyhow::Result<()> {
    shm_schemas::logging::quiet_iceoryx2();
    let args = Args::parse();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let mut rows = Vec::new();
    for &kib in &args.sizes_kib {
        let size = kib * 1024;
        let per_publisher = (args.bytes_per_publisher / size).clamp(200, 20_000);
        eprintln!("payload {kib} KiB: {per_publisher} messages per publisher");
        for write in [Write::Copy, Write::InPlace] {
            for mode in [Reader::Spin, Reader::Wait] {
                rows.push(
                    iceoryx2_run(size, per_publisher, args.pin, mode, write)
                        .context("iceoryx2 run")?,
                );
            }
        }
        rows.push(
            runtime
                .block_on(grpc_run(size, per_publisher, true))
                .context("gRPC run")?,
        );
        rows.push(
            runtime
                .block_on(grpc_run(size, per_publisher, false))
                .context("gRPC run")?,
        );
    }
    print_table(&rows);
    write_json(&args.out, &rows)?;
    Ok(())
}

fn layout_for(size: usize) -> anyhow::Result<FrameLayout> {
    // One grey frame of exactly `size` bytes.
    let side = (size as f64).sqrt() as usize;
    anyhow::ensure!(side * side == size, "payload {size} is not a square frame");
    let side = u16::try_from(side)?;
    Ok(FrameLayout::new(&[FrameSourceDesc::new(
        FrameSource::ThirdPerson,
        side,
        side,
        1,
    )])?)
}

fn bench_config() -> TransportConfig {
    TransportConfig {
        subscriber_buffer: 16,
        max_actors: PUBLISHERS,
        send_timeout_ms: 30_000,
        ..TransportConfig::default()
    }
}

fn payload(size: usize) -> Vec<u8> {
    (0..size).map(|i| (i * 31 % 251) as u8).collect()
}

/// How the iceoryx2 subscriber waits for data.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Reader {
    /// Polls, yielding the CPU between empty polls.
    Spin,
    /// Sleeps on the transport's wake-up event (what the learner does).
    Wait,
}

/// How a publisher's frame gets into shared memory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Write {
    /// A finished frame (a buffer made once) copied in by `send`.
    Copy,
    /// Each frame produced straight into the loaned sample (a gradient
    /// stamped with the step, written byte by byte), then `send_loaned`:
    /// what an actor does with the frames it receives. The frame's write
    /// is counted here and nowhere else: the gRPC and copy rows send
    /// frames made once before the run.
    InPlace,
}

/// Byte `i` of step `step`'s frame in the in-place rows.
fn stamped(i: usize, step: u32) -> u8 {
    (i as u8) ^ (step as u8)
}

/// Both phases over iceoryx2: throughput (as fast as possible), then
/// latency (each publisher sends every millisecond).
fn iceoryx2_run(
    size: usize,
    per_publisher: usize,
    pin: bool,
    reader: Reader,
    write: Write,
) -> anyhow::Result<Row> {
    let run = RunId::new(&format!(
        "bench-{}-{size}-{reader:?}-{write:?}",
        std::process::id()
    ))?;
    let layout = layout_for(size)?;
    let transport = Transport::new(run.clone(), "bench-sub", bench_config())?;
    let mut sub = transport.transition_subscriber(Some(layout))?;

    type Timings = (f64, Vec<u64>, Vec<u64>, Vec<u64>);
    let mut phase = |count: usize, pace: Option<Duration>| -> anyhow::Result<Timings> {
        let barrier = Arc::new(Barrier::new(PUBLISHERS + 1));
        let mut handles: Vec<_> = (0..PUBLISHERS)
            .map(|actor| {
                let run = run.clone();
                let barrier = barrier.clone();
                std::thread::spawn(move || -> anyhow::Result<(Vec<u64>, Vec<u64>)> {
                    if pin && pace.is_some() {
                        pin_to_cpu(PUBLISHER_CPU);
                    }
                    let t = Transport::new(run, &format!("bench-pub-{actor}"), bench_config())?;
                    let mut publisher = t.transition_publisher(actor as u32, layout)?;
                    let frames = payload(size);
                    let mut header = TransitionHeader::default();
                    header.set_vectors(&[0.0; 18], &[0.0; 18], &[0.0; 5], &[0.0; 5])?;
                    let mut send_ns = Vec::with_capacity(count);
                    let mut write_ns = Vec::with_capacity(count);
                    barrier.wait();
                    if let Some(p) = pace {
                        // Stagger the publishers so their sends do not coincide.
                        std::thread::sleep(p.mul_f64(actor as f64 / PUBLISHERS as f64));
                    }
                    for step in 0..count {
                        header.step = step as u32;
                        let started = Instant::now();
                        let sending = match write {
                            Write::Copy => {
                                publisher.send(&header, &[&frames])?;
                                started
                            }
                            Write::InPlace => loop {
                                let started = Instant::now();
                                let mut loan = publisher.loan(header.flags)?;
                                loan.push_with(size, |i| stamped(i, header.step))?;
                                let written = Instant::now();
                                write_ns.push((written - started).as_nanos() as u64);
                                match publisher.send_loaned(&header, loan) {
                                    Ok(_) => break written,
                                    // The subscriber had not attached yet (it
                                    // waits at the barrier): produce it again.
                                    Err(TransitionSendError::NotAttached { .. }) => {}
                                    Err(e) => return Err(e.into()),
                                }
                            },
                        };
                        send_ns.push(sending.elapsed().as_nanos() as u64);
                        if let Some(p) = pace {
                            std::thread::sleep(p);
                        }
                    }
                    Ok((send_ns, write_ns))
                })
            })
            .collect();
        let total = count * PUBLISHERS;
        let mut latencies = Vec::with_capacity(total);
        if pin && pace.is_some() {
            pin_to_cpu(SUBSCRIBER_CPU);
        }
        barrier.wait();
        let started = Instant::now();
        let mut received = 0;
        let mut checksum = 0u64;
        let mut finished = Vec::new();
        while received < total {
            match sub.receive()? {
                Some(t) => {
                    latencies.push(monotonic_ns().saturating_sub(t.header().sent_ns));
                    let p = t.payload();
                    let (first, last) = (p[0], p[p.len() - 1]);
                    if write == Write::InPlace {
                        let step = t.header().step;
                        anyhow::ensure!(
                            (first, last) == (stamped(0, step), stamped(p.len() - 1, step)),
                            "step {step}'s frame arrived with bytes {first}..{last}"
                        );
                    }
                    checksum += u64::from(first) + u64::from(last);
                    received += 1;
                }
                None if reader == Reader::Spin => std::thread::yield_now(),
                None => {
                    sub.wait(Duration::from_millis(1));
                }
            }
            anyhow::ensure!(
                started.elapsed() < Duration::from_secs(300),
                "iceoryx2 phase stalled at {received}/{total}"
            );
            // A publisher that failed sends no more: say why now.
            if let Some(k) = handles.iter().position(|h| h.is_finished()) {
                match handles.remove(k).join() {
                    Ok(Ok(done)) => finished.push(done),
                    Ok(Err(e)) => {
                        return Err(e.context(format!("a publisher failed at {received}/{total}")));
                    }
                    Err(_) => anyhow::bail!("publisher panicked"),
                }
            }
        }
        let elapsed = started.elapsed().as_secs_f64();
        unpin();
        std::hint::black_box(checksum);
        let (mut send_ns, mut write_ns) = (Vec::new(), Vec::new());
        for h in handles {
            finished.push(
                h.join()
                    .map_err(|_| anyhow::anyhow!("publisher panicked"))??,
            );
        }
        for (send, write) in finished {
            send_ns.extend(send);
            write_ns.extend(write);
        }
        anyhow::ensure!(
            sub.stats().lost == 0 && sub.stats().rejected == 0,
            "losses: {:?}",
            sub.stats()
        );
        Ok((elapsed, latencies, send_ns, write_ns))
    };

    let (elapsed, _, _, _) = phase(per_publisher, None)?;
    let (_, mut latencies, mut send_ns, mut write_ns) =
        phase(LATENCY_MESSAGES_PER_PUBLISHER, Some(latency_interval(size)))?;
    let messages = per_publisher * PUBLISHERS;
    Ok(Row {
        transport: match (reader, write) {
            (Reader::Spin, Write::Copy) => "iceoryx2",
            (Reader::Wait, Write::Copy) => "iceoryx2 wake-up",
            (Reader::Spin, Write::InPlace) => "iceoryx2 in place",
            (Reader::Wait, Write::InPlace) => "iceoryx2 wake-up in place",
        },
        payload_bytes: size,
        messages,
        msgs_per_s: messages as f64 / elapsed,
        mb_per_s: (messages * size) as f64 / elapsed / 1e6,
        latency_p50_us: quantile(&mut latencies, 0.50) as f64 / 1e3,
        latency_p99_us: quantile(&mut latencies, 0.99) as f64 / 1e3,
        send_call_p50_us: Some(quantile(&mut send_ns, 0.50) as f64 / 1e3),
        write_p50_us: (!write_ns.is_empty()).then(|| quantile(&mut write_ns, 0.50) as f64 / 1e3),
    })
}

/// The gRPC sink: counts messages, touches their frames, records latency.
#[derive(Debug, Default)]
struct Sink {
    received: AtomicU64,
    latencies: Mutex<Vec<u64>>,
}

#[derive(Debug, Clone)]
struct SinkService(Arc<Sink>);

#[tonic::async_trait]
impl TransitionSink for SinkService {
    async fn push(
        &self,
        request: tonic::Request<tonic::Streaming<TransitionMessage>>,
    ) -> Result<tonic::Response<StreamSummary>, tonic::Status> {
        let mut stream = request.into_inner();
        let mut n = 0;
        let mut checksum = 0u64;
        while let Some(message) = stream.message().await? {
            let latency = monotonic_ns().saturating_sub(message.sent_ns);
            if let Ok(mut l) = self.0.latencies.lock() {
                l.push(latency);
            }
            let f = &message.frames;
            if let (Some(a), Some(b)) = (f.first(), f.last()) {
                checksum += u64::from(*a) + u64::from(*b);
            }
            self.0.received.fetch_add(1, Ordering::Relaxed);
            n += 1;
        }
        std::hint::black_box(checksum);
        Ok(tonic::Response::new(StreamSummary { received: n }))
    }
}

/// `tuned`: 16 MiB HTTP/2 stream windows and large frames (what a careful
/// user would set for megabyte messages); otherwise tonic's defaults.
async fn grpc_run(size: usize, per_publisher: usize, tuned: bool) -> anyhow::Result<Row> {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
    let addr = listener.local_addr()?;
    let sink = Arc::new(Sink::default());
    let service =
        TransitionSinkServer::new(SinkService(sink.clone())).max_decoding_message_size(64 << 20);
    let server = tokio::spawn(
        server_builder(tuned)
            .add_service(service)
            .serve_with_incoming(tokio_stream::wrappers::TcpListenerStream::new(listener)),
    );

    let header = {
        let mut h = TransitionHeader::default();
        h.set_vectors(&[0.0; 18], &[0.0; 18], &[0.0; 5], &[0.0; 5])?;
        // SAFETY: TransitionHeader is #[repr(C)] plain data; viewing it as bytes is sound.
        let bytes = unsafe {
            std::slice::from_raw_parts(
                (&h as *const TransitionHeader).cast::<u8>(),
                size_of::<TransitionHeader>(),
            )
        };
        Bytes::copy_from_slice(bytes)
    };
    let frames = Bytes::from(payload(size));

    let phase = |count: usize, pace: Option<Duration>| {
        let header = header.clone();
        let frames = frames.clone();
        let sink = sink.clone();
        async move {
            sink.received.store(0, Ordering::Relaxed);
            if let Ok(mut l) = sink.latencies.lock() {
                l.clear();
            }
            let mut clients = Vec::new();
            for _ in 0..PUBLISHERS {
                let mut endpoint =
                    tonic::transport::Endpoint::from_shared(format!("http://{addr}"))?;
                if tuned {
                    endpoint = endpoint
                        .initial_stream_window_size(Some(16 << 20))
                        .initial_connection_window_size(Some(32 << 20))
                        .tcp_nodelay(true);
                }
                let channel = endpoint.connect().await?;
                clients
                    .push(TransitionSinkClient::new(channel).max_encoding_message_size(64 << 20));
            }
            let started = Instant::now();
            let tasks: Vec<_> = clients
                .into_iter()
                .enumerate()
                .map(|(k, mut client)| {
                    let header = header.clone();
                    let frames = frames.clone();
                    tokio::spawn(async move {
                        let (tx, rx) = tokio::sync::mpsc::channel(16);
                        let producer = tokio::spawn(async move {
                            if let Some(p) = pace {
                                tokio::time::sleep(p.mul_f64(k as f64 / PUBLISHERS as f64)).await;
                            }
                            for _ in 0..count {
                                let message = TransitionMessage {
                                    header: header.clone(),
                                    frames: frames.clone(),
                                    sent_ns: monotonic_ns(),
                                };
                                if tx.send(message).await.is_err() {
                                    break;
                                }
                                if let Some(p) = pace {
                                    tokio::time::sleep(p).await;
                                }
                            }
                        });
                        let summary = client
                            .push(tokio_stream::wrappers::ReceiverStream::new(rx))
                            .await?;
                        producer.await?;
                        anyhow::Ok(summary.into_inner().received)
                    })
                })
                .collect();
            let mut received = 0;
            for t in tasks {
                received += t.await??;
            }
            let elapsed = started.elapsed().as_secs_f64();
            anyhow::ensure!(
                received as usize == count * PUBLISHERS,
                "gRPC lost messages"
            );
            let latencies = sink.latencies.lock().map(|l| l.clone()).unwrap_or_default();
            anyhow::Ok((elapsed, latencies))
        }
    };
    let (elapsed, _) = phase(per_publisher, None).await?;
    let (_, mut latencies) =
        phase(LATENCY_MESSAGES_PER_PUBLISHER, Some(latency_interval(size))).await?;
    server.abort();
    let messages = per_publisher * PUBLISHERS;
    Ok(Row {
        transport: if tuned { "gRPC tuned" } else { "gRPC defaults" },
        payload_bytes: size,
        messages,
        msgs_per_s: messages as f64 / elapsed,
        mb_per_s: (messages * size) as f64 / elapsed / 1e6,
        latency_p50_us: quantile(&mut latencies, 0.50) as f64 / 1e3,
        latency_p99_us: quantile(&mut latencies, 0.99) as f64 / 1e3,
        send_call_p50_us: None,
        write_p50_us: None,
    })
}

fn server_builder(tuned: bool) -> tonic::transport::Server {
    let builder = tonic::transport::Server::builder();
    if !tuned {
        return builder;
    }
    builder
        .initial_stream_window_size(Some(16 << 20))
        .initial_connection_window_size(Some(32 << 20))
        .max_frame_size(Some((1 << 24) - 1))
        .tcp_nodelay(true)
}

fn size_label(bytes: usize) -> String {
    if bytes >= 1 << 20 {
        format!("{} MiB", bytes >> 20)
    } else {
        format!("{} KiB", bytes >> 10)
    }
}

fn print_table(rows: &[Row]) {
    println!();
    println!(
        "| payload | transport | messages | msgs/s | MB/s | latency p50 us | latency p99 us | send() p50 us | write in place p50 us |"
    );
    println!("|---|---|---:|---:|---:|---:|---:|---:|---:|");
    let us = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{v:.1}"));
    for r in rows {
        println!(
            "| {} | {} | {} | {:.0} | {:.0} | {:.1} | {:.1} | {} | {} |",
            size_label(r.payload_bytes),
            r.transport,
            r.messages,
            r.msgs_per_s,
            r.mb_per_s,
            r.latency_p50_us,
            r.latency_p99_us,
            us(r.send_call_p50_us),
            us(r.write_p50_us),
        );
    }
    println!();
    for reader in READERS {
        let m = summary(rows, reader);
        println!(
            "{reader:>25}: 1 MiB msgs/s over tuned gRPC {:.1} (target >= 20), over tonic defaults {:.1}; \
             worst p99 {:.1} us (target < 50)",
            m.ratio_tuned, m.ratio_defaults, m.p99_max_us
        );
    }
}

/// The iceoryx2 rows, the headline (what the actors and the learner do)
/// first.
const READERS: [&str; 4] = [
    "iceoryx2 wake-up in place",
    "iceoryx2 in place",
    "iceoryx2 wake-up",
    "iceoryx2",
];

/// Headline figures of one iceoryx2 reader mode.
#[derive(Debug, Clone, Copy)]
struct Summary {
    ratio_tuned: f64,
    ratio_defaults: f64,
    p99_max_us: f64,
}

fn summary(rows: &[Row], reader: &str) -> Summary {
    let at = |t: &str, size: usize| {
        rows.iter()
            .find(|r| r.transport == t && r.payload_bytes == size)
            .map(|r| r.msgs_per_s)
    };
    let ratio = |baseline| match (at(reader, 1 << 20), at(baseline, 1 << 20)) {
        (Some(a), Some(b)) if b > 0.0 => a / b,
        _ => f64::NAN,
    };
    let p99_max_us = rows
        .iter()
        .filter(|r| r.transport == reader)
        .map(|r| r.latency_p99_us)
        .fold(0.0, f64::max);
    Summary {
        ratio_tuned: ratio("gRPC tuned"),
        ratio_defaults: ratio("gRPC defaults"),
        p99_max_us,
    }
}

fn write_json(path: &std::path::Path, rows: &[Row]) -> anyhow::Result<()> {
    // Headline: what the actors and the learner do (frames written in
    // place, the wake-up reader); the other rows are reported beside it.
    let figures = |reader: &str| {
        let m = summary(rows, reader);
        serde_json::json!({
            "throughput_ratio_1MiB": m.ratio_tuned,
            "throughput_ratio_1MiB_vs_grpc_defaults": m.ratio_defaults,
            "iceoryx2_p99_us_max": m.p99_max_us,
        })
    };
    let headline = summary(rows, READERS[0]);
    let json = serde_json::json!({
        "benchmark": "transport",
        "publishers": PUBLISHERS,
        "latency_messages_per_publisher": LATENCY_MESSAGES_PER_PUBLISHER,
        "rows": rows,
        "headline_reader": READERS[0],
        "throughput_ratio_1MiB": headline.ratio_tuned,
        "throughput_ratio_1MiB_vs_grpc_defaults": headline.ratio_defaults,
        "iceoryx2_p99_us_max": headline.p99_max_us,
        "by_reader": READERS.iter().map(|r| (r.to_string(), figures(r))).collect::<serde_json::Map<_, _>>(),
        "targets": { "throughput_ratio_1MiB_min": 20.0, "iceoryx2_p99_us_max": 50.0 },
        "meets_targets": {
            "throughput": headline.ratio_tuned >= 20.0,
            "latency": headline.p99_max_us < 50.0,
        },
    });
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    std::fs::write(path, serde_json::to_string_pretty(&json)?)?;
    eprintln!("wrote {}", path.display());
    Ok(())
}
