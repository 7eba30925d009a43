//! A learner session: updates follow the data, episode statistics, and
//! checkpoints (a resumed session continues bit-identically; a damaged
//! checkpoint is refused). libtorch's random stream is global to the
//! process, so these tests take turns.

// A failed expectation is a failed test: panicking is the point here.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use learner::replay::ReplaySpec;
use learner::rlpd::RlpdConfig;
use learner::session::{Session, SessionSpec};
use shm_schemas::{FrameLayout, TransitionFlags, TransitionHeader};
use std::sync::Mutex;

use tch::Device;

static TURN: Mutex<()> = Mutex::new(());

fn turn() -> std::sync::MutexGuard<'static, ()> {
    TURN.lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn session(warmup: u64) -> Session {
    let rlpd = RlpdConfig {
        batch_size: 8,
        utd: 2,
        hidden: vec![16, 16],
        critics: 3,
        ..RlpdConfig::default()
    };
    Session::new(
        SessionSpec {
            rlpd,
            vector_dim: 3,
            vector_latent: 8,
            conv_channels: 8,
            image_latent: 8,
            action_dim: 2,
            replay: ReplaySpec {
                capacity: 1000,
                obs_dim: 3,
                action_dim: 2,
                layout: FrameLayout::empty(),
                frame_stack: 1,
                min_episode_len: 4,
            },
            warmup,
            insert_slack: 1,
            seed: 0,
        },
        Device::Cpu,
    )
    .expect("session")
}

fn transition(step: u32, flags: TransitionFlags, reward: f32) -> TransitionHeader {
    let mut h = TransitionHeader {
        step,
        flags,
        reward,
        ..TransitionHeader::default()
    };
    h.set_vectors(
        &[0.1, 0.2, 0.3],
        &[0.2, 0.3, 0.4],
        &[0.5, -0.5],
        &[0.0, 0.0],
    )
    .expect("fits");
    h
}

/// A digest of every tensor of the agent (bit-exact).
fn weights_of(s: &Session) -> (usize, u32) {
    let bytes = learner::tensors::encode(&s.agent().state_tensors()).expect("encode");
    (bytes.len(), crc32fast::hash(&bytes))
}

fn go_on(s: &mut Session) {
    for i in 0..6 {
        s.ingest(&transition(i, TransitionFlags::empty(), 1.0), &[])
            .expect("ingest");
    }
    while s.maybe_update().expect("update").is_some() {}
}

#[test]
fn a_resumed_session_continues_bit_identically() {
    let _turn = turn();
    let dir = std::env::temp_dir().join(format!("session-ckpt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let path = dir.join(runfiles::CHECKPOINT_FILE);
    let mut a = session(10);
    for i in 0..40 {
        let r = i as f32 * 0.1;
        let flags = if i % 5 == 4 {
            TransitionFlags::TRUNCATED
        } else {
            TransitionFlags::empty()
        };
        a.ingest(&transition(i, flags, r), &[]).expect("ingest");
    }
    for _ in 0..12 {
        a.maybe_update().expect("update");
    }
    a.save_checkpoint(&path).expect("save");
    let saved = weights_of(&a);
    let mut replay_a = Vec::new();
    a.buffers().0.encode(&mut replay_a);
    // The original goes on first (libtorch's random stream is global to
    // the process, as it is to a real learner), then the resumed copy.
    go_on(&mut a);
    let mut b = Session::resume(a.spec().clone(), Device::Cpu, &path).expect("resume");
    assert_eq!(weights_of(&b), saved, "state round-trips bit-identically");
    let mut replay_b = Vec::new();
    b.buffers().0.encode(&mut replay_b);
    assert_eq!(replay_a, replay_b, "replay round-trips");
    assert_eq!((b.transitions(), b.agent().updates()), (40, 12));
    go_on(&mut b);
    assert_eq!(a.agent().updates(), b.agent().updates());
    assert_eq!(weights_of(&a), weights_of(&b), "continuation is exact");

    // A damaged file is refused, naming it.
    let mut bytes = std::fs::read(&path).expect("read");
    let middle = bytes.len() / 2;
    bytes[middle] ^= 0x20;
    std::fs::write(&path, &bytes).expect("write");
    let err = Session::resume(a.spec().clone(), Device::Cpu, &path).expect_err("corrupt");
    assert!(err.to_string().contains("checkpoint.bin"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

/// The learner's weights after 16 transitions and every update they earn,
/// `ahead` transitions arriving before each update runs.
fn trained_with_arrivals_ahead(ahead: usize) -> (usize, u32) {
    let mut s = session(4);
    let steps: Vec<TransitionHeader> = (0..16)
        .map(|i| {
            let flags = if i % 4 == 3 {
                TransitionFlags::TERMINAL
            } else {
                TransitionFlags::empty()
            };
            transition(i, flags, i as f32 * 0.25 - 2.0)
        })
        .collect();
    for (i, t) in steps.iter().enumerate() {
        s.ingest(t, &[]).expect("ingest");
        // Past the warm-up, the learner starts `ahead` transitions late and
        // stays that far behind.
        if i >= 4 + ahead {
            s.maybe_update().expect("update");
        }
    }
    while s.maybe_update().expect("update").is_some() {}
    assert_eq!(s.agent().updates(), 12);
    weights_of(&s)
}

#[test]
fn an_update_draws_from_the_data_that_earned_it_whatever_arrived_since() {
    let _turn = turn();
    // In step with the data, or 3 and 8 transitions behind it (an actor
    // running ahead within the limiter's slack): the same learner.
    let in_step = trained_with_arrivals_ahead(0);
    assert_eq!(trained_with_arrivals_ahead(3), in_step);
    assert_eq!(trained_with_arrivals_ahead(8), in_step);
}

#[test]
fn a_checkpoint_whose_contents_make_no_sense_is_refused_despite_its_checksum() {
    let _turn = turn();
    let dir = std::env::temp_dir().join(format!("session-sense-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let path = dir.join(runfiles::CHECKPOINT_FILE);
    let mut a = session(4);
    for i in 0..12 {
        a.ingest(&transition(i, TransitionFlags::empty(), 0.5), &[])
            .expect("ingest");
    }
    a.save_checkpoint(&path).expect("save");
    let good = learner::checkpoint::read(&path).expect("read");
    let meta: serde_json::Value = serde_json::from_slice(&good.meta).expect("json");
    // Each rewrite gets a fresh, valid checksum: only the contents are bad.
    let refused = |blocks: learner::checkpoint::Blocks, needle: &str| {
        learner::checkpoint::write(&path, &blocks).expect("write");
        let err = Session::resume(a.spec().clone(), Device::Cpu, &path).expect_err(needle);
        let msg = err.to_string();
        assert!(
            msg.contains(needle) && msg.contains("checkpoint.bin"),
            "{msg}"
        );
    };
    let with_meta = |key: &str, value: serde_json::Value| {
        let mut m = meta.clone();
        m[key] = value;
        learner::checkpoint::Blocks {
            meta: serde_json::to_vec(&m).expect("json"),
            ..good.clone()
        }
    };
    refused(with_meta("format", 99.into()), "metadata format 99");
    refused(
        with_meta("transitions", 1_000_000_000_000_000_000u64.into()),
        "1000000000000000000 transitions recorded, but the replay buffers hold 12",
    );
    refused(
        with_meta("episodes", 13.into()),
        "13 episodes recorded in 12",
    );
    let mut tensors: Vec<(String, tch::Tensor)> = learner::tensors::decode(&good.tensors)
        .expect("decode")
        .into_iter()
        .collect();
    tensors.sort_by(|x, y| x.0.cmp(&y.0));
    let k = tensors
        .iter()
        .position(|(_, t)| t.is_floating_point() && t.numel() > 1)
        .expect("a weight");
    let name = tensors[k].0.clone();
    let _ = tensors[k].1.fill_(f64::NAN);
    refused(
        learner::checkpoint::Blocks {
            tensors: learner::tensors::encode(&tensors).expect("encode"),
            ..good.clone()
        },
        &format!("tensor {name} holds NaN"),
    );
    // The untouched blocks still resume.
    learner::checkpoint::write(&path, &good).expect("write");
    let b = Session::resume(a.spec().clone(), Device::Cpu, &path).expect("resume");
    assert_eq!(b.transitions(), 12);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn updates_follow_the_data_not_the_clock() {
    let _turn = turn();
    let mut s = session(10);
    for i in 0..10 {
        s.ingest(&transition(i, TransitionFlags::empty(), 0.0), &[])
            .expect("ingest");
    }
    // Warm-up: no update owed yet.
    assert_eq!(s.updates_owed(), 0);
    assert!(s.maybe_update().expect("update").is_none());
    for i in 0..3 {
        s.ingest(&transition(i, TransitionFlags::empty(), 0.0), &[])
            .expect("ingest");
    }
    assert_eq!(s.updates_owed(), 3);
    while s.maybe_update().expect("update").is_some() {}
    // Exactly one update per transition past the warm-up: 3 x utd 2 critic
    // steps over the 3 transitions after the warm-up.
    assert_eq!(s.agent().updates(), 3);
    assert_eq!(s.updates_owed(), 0);
    let row = s.metrics_row();
    assert!((row.achieved_utd - 2.0).abs() < 1e-9, "{row:?}");
}

#[test]
fn returns_success_and_prior_routing_are_tracked() {
    let _turn = turn();
    let mut s = session(1000);
    let first = TransitionFlags::FIRST;
    s.ingest(&transition(0, first, 1.0), &[]).expect("ingest");
    s.ingest(&transition(1, TransitionFlags::empty(), 2.0), &[])
        .expect("ingest");
    s.ingest(
        &transition(2, TransitionFlags::TERMINAL | TransitionFlags::SUCCESS, 3.0),
        &[],
    )
    .expect("ingest");
    s.ingest(
        &transition(0, first | TransitionFlags::PRIOR_DATA, -1.0),
        &[],
    )
    .expect("ingest");
    s.ingest(
        &transition(
            1,
            TransitionFlags::TRUNCATED | TransitionFlags::PRIOR_DATA,
            -1.0,
        ),
        &[],
    )
    .expect("ingest");
    let row = s.metrics_row();
    assert_eq!(row.episodes, 2);
    assert_eq!(row.mean_return, (6.0 - 2.0) / 2.0);
    assert_eq!(row.success_rate, 0.5);
    assert_eq!(s.buffer_lens(), (3, 2));
}
