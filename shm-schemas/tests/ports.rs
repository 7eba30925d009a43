//! The typed ports over real iceoryx2 shared memory, within one process.
//! Multi-process behaviour (SIGKILL, separate runs) lives in the `tests` crate.

// A failed expectation is a failed test: panicking is the point here.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::{Duration, Instant};

use shm_schemas::{
    Controller, CycleKind, CycleMessage, FrameLayout, FrameSource, FrameSourceDesc, RunId,
    SCHEMA_VERSION, ServiceKind, ServiceOpenError, TransitionFlags, TransitionHeader,
    TransitionSendError, Transport, TransportConfig, WeightsHeader, WeightsReceiveError,
};

fn run_id(test: &str) -> RunId {
    RunId::new(&format!("ports-{}-{test}", std::process::id())).expect("valid run id")
}

fn quick_config() -> TransportConfig {
    TransportConfig {
        subscriber_buffer: 64,
        send_timeout_ms: 200,
        connect_timeout_ms: 200,
        ..TransportConfig::default()
    }
}

fn transport(run: &RunId, node: &str, config: &TransportConfig) -> Transport {
    Transport::new(run.clone(), node, config.clone()).expect("transport")
}

fn small_layout() -> FrameLayout {
    FrameLayout::new(&[
        FrameSourceDesc::new(FrameSource::ThirdPerson, 8, 4, 3),
        FrameSourceDesc::new(FrameSource::ThirdPersonGoal, 8, 4, 3),
    ])
    .expect("layout")
}

fn header(episode: u64, step: u32, flags: TransitionFlags) -> TransitionHeader {
    let mut h = TransitionHeader {
        episode,
        step,
        flags,
        policy_version: 3,
        controller: Controller::Residual as u8,
        reward: -0.25,
        ..TransitionHeader::default()
    };
    let obs: Vec<f32> = (0..10).map(|i| i as f32 + step as f32).collect();
    let next: Vec<f32> = obs.iter().map(|v| v + 0.5).collect();
    h.set_vectors(&obs, &next, &[0.1, -0.2, 0.3], &[0.0, 0.1, 0.0])
        .expect("fits");
    h
}

/// A learner's and an actor's transport (kept alive with their ports), the
/// learner's subscriber and actor 7's publisher, both of [`small_layout`].
fn connected(
    test: &str,
) -> (
    Transport,
    Transport,
    shm_schemas::TransitionSubscriber,
    shm_schemas::TransitionPublisher,
) {
    let run = run_id(test);
    let config = quick_config();
    let learner = transport(&run, "learner", &config);
    let actor = transport(&run, "actor", &config);
    let sub = learner
        .transition_subscriber(Some(small_layout()))
        .expect("subscriber");
    let publisher = actor
        .transition_publisher(7, small_layout())
        .expect("publisher");
    (learner, actor, sub, publisher)
}

/// The next transition, waiting for it.
fn next(sub: &mut shm_schemas::TransitionSubscriber) -> shm_schemas::ReceivedTransition {
    loop {
        if let Some(t) = sub.receive().expect("receive") {
            return t;
        }
    }
}

fn drain(sub: &mut shm_schemas::TransitionSubscriber, want: usize, timeout: Duration) -> usize {
    let start = Instant::now();
    let mut got = 0;
    while got < want && start.elapsed() < timeout {
        match sub.receive().expect("receive") {
            Some(_) => got += 1,
            None => std::thread::sleep(Duration::from_micros(200)),
        }
    }
    got
}

#[test]
fn transition_round_trip_keeps_every_field_and_byte() {
    let (_learner, _actor, mut sub, mut publisher) = connected("round-trip");

    let step_frame: Vec<u8> = (0..96).map(|i| i as u8).collect();
    let initial_frame: Vec<u8> = (0..96).map(|i| 255 - i as u8).collect();
    let goal_frame = vec![42u8; 96];
    let first = header(
        5,
        0,
        TransitionFlags::FIRST | TransitionFlags::INITIAL_FRAMES | TransitionFlags::GOAL_FRAMES,
    );
    let seq = publisher
        .send(&first, &[&initial_frame, &goal_frame, &step_frame])
        .expect("send first");
    assert_eq!(seq, 0);
    let second = header(5, 1, TransitionFlags::TERMINAL);
    assert_eq!(publisher.send(&second, &[&step_frame]).expect("send"), 1);

    let got = next(&mut sub);
    let h = got.header();
    assert_eq!(h.schema_version, SCHEMA_VERSION);
    assert_eq!(h.actor_id, 7);
    assert_eq!(h.episode, 5);
    assert_eq!(h.step, 0);
    assert_eq!(h.policy_version, 3);
    assert_eq!(h.controller(), Ok(Controller::Residual));
    assert!(
        h.flags
            .contains(TransitionFlags::FIRST | TransitionFlags::GOAL_FRAMES)
    );
    assert_eq!(h.reward, -0.25);
    assert_eq!(h.obs(), first.obs());
    assert_eq!(h.next_obs(), first.next_obs());
    assert_eq!(h.action(), &[0.1, -0.2, 0.3]);
    assert_eq!(h.prior_action(), &[0.0, 0.1, 0.0]);
    assert!(h.sent_ns > 0);
    let payload = got.payload();
    assert_eq!(payload.len(), 3 * 96);
    assert_eq!(&payload[..96], &initial_frame[..]);
    assert_eq!(&payload[96..192], &goal_frame[..]);
    assert_eq!(&payload[192..], &step_frame[..]);
    drop(got);

    let got = next(&mut sub);
    assert_eq!(got.header().step, 1);
    assert!(got.header().flags.contains(TransitionFlags::TERMINAL));
    assert_eq!(got.payload(), &step_frame[..]);
    drop(got);
    assert_eq!(sub.stats().received, 2);
    assert_eq!(sub.stats().lost, 0);
    assert_eq!(publisher.stats().sent, 2);
}

#[test]
fn loaned_frames_are_written_in_place_and_arrive_intact() {
    let (_learner, _actor, mut sub, mut publisher) = connected("loaned");

    // The first loan goes out through the copy (no learner has been
    // reached yet); later ones as they were written.
    let flags =
        TransitionFlags::FIRST | TransitionFlags::INITIAL_FRAMES | TransitionFlags::GOAL_FRAMES;
    for (step, flags) in [(0, flags), (1, TransitionFlags::empty())] {
        let mut loan = publisher.loan(flags).expect("loan");
        assert_eq!(loan.len(), if step == 0 { 3 * 96 } else { 96 });
        let frames = loan.len() / 96;
        for k in 0..frames - 1 {
            loan.push(&[k as u8 + 10 * step as u8; 96]).expect("fits");
        }
        assert!(loan.bytes().is_none(), "not all written yet");
        loan.push_with(96, |i| (i + step as usize) as u8)
            .expect("fits");
        let seq = publisher
            .send_loaned(&header(5, step, flags), loan)
            .expect("send");
        assert_eq!(seq, u64::from(step));
        let got = next(&mut sub);
        let p = got.payload();
        assert_eq!(p.len(), frames * 96);
        for k in 0..frames - 1 {
            assert_eq!(&p[k * 96..(k + 1) * 96], &[k as u8 + 10 * step as u8; 96]);
        }
        let last: Vec<u8> = (0..96).map(|i| (i + step as usize) as u8).collect();
        assert_eq!(&p[(frames - 1) * 96..], &last[..]);
        assert_eq!(got.header().step, step);
    }
    assert_eq!(publisher.stats().sent, 2);
    assert_eq!(sub.stats().lost, 0);

    // Too much, or too little, is refused and names the sizes.
    let mut loan = publisher.loan(TransitionFlags::empty()).expect("loan");
    let too_much = loan.push(&[0; 97]).expect_err("97 bytes into 96");
    assert!(too_much.to_string().contains("97-byte"), "{too_much}");
    loan.push(&[0; 50]).expect("fits");
    let short = publisher
        .send_loaned(&header(5, 2, TransitionFlags::empty()), loan)
        .expect_err("50 of 96 bytes");
    assert!(matches!(short, TransitionSendError::Invalid(_)), "{short}");
    assert!(short.to_string().contains("50"), "{short}");
}

#[test]
fn a_waiting_learner_is_woken_by_a_send() {
    let run = run_id("wakeup");
    let config = quick_config();
    let learner = transport(&run, "learner", &config);
    let sub = learner.transition_subscriber(None).expect("subscriber");
    let mut publisher = learner
        .transition_publisher(1, FrameLayout::empty())
        .expect("publisher");
    let started = Instant::now();
    assert!(!sub.wait(Duration::from_millis(20)), "nothing sent yet");
    assert!(started.elapsed() >= Duration::from_millis(20));
    publisher
        .send(&header(0, 0, TransitionFlags::FIRST), &[])
        .expect("send");
    assert!(
        sub.wait(Duration::from_secs(5)),
        "the send wakes the learner"
    );
}

#[test]
fn state_only_transitions_carry_an_empty_payload() {
    let run = run_id("state-only");
    let config = quick_config();
    let learner = transport(&run, "learner", &config);
    let mut sub = learner
        .transition_subscriber(Some(FrameLayout::empty()))
        .expect("subscriber");
    let mut publisher = learner
        .transition_publisher(1, FrameLayout::empty())
        .expect("publisher");
    publisher
        .send(&header(0, 0, TransitionFlags::FIRST), &[])
        .expect("send");
    assert_eq!(drain(&mut sub, 1, Duration::from_secs(5)), 1);
}

#[test]
fn two_publishers_into_one_subscriber_account_for_every_transition() {
    let run = run_id("two-pubs");
    let config = TransportConfig {
        subscriber_buffer: 8,
        send_timeout_ms: 5_000,
        ..quick_config()
    };
    let learner = transport(&run, "learner", &config);
    let mut sub = learner
        .transition_subscriber(Some(small_layout()))
        .expect("subscriber");
    const PER_ACTOR: u64 = 2_000;
    let publishers: Vec<_> = (0..2u32)
        .map(|actor_id| {
            let run = run.clone();
            let config = config.clone();
            std::thread::spawn(move || {
                let t = transport(&run, &format!("actor-{actor_id}"), &config);
                let mut publisher = t
                    .transition_publisher(actor_id, small_layout())
                    .expect("pub");
                let frame = vec![actor_id as u8; 96];
                for step in 0..PER_ACTOR {
                    publisher
                        .send(&header(0, step as u32, TransitionFlags::empty()), &[&frame])
                        .expect("no drop with a 5 s send timeout");
                }
                publisher.stats()
            })
        })
        .collect();

    // Read slowly at first so the 8-deep queue fills and backpressure acts.
    let mut last_step = [None::<u32>; 2];
    let mut received = 0;
    let deadline = Instant::now() + Duration::from_secs(60);
    while received < 2 * PER_ACTOR && Instant::now() < deadline {
        if received < 50 {
            std::thread::sleep(Duration::from_millis(2));
        }
        if let Some(t) = sub.receive().expect("receive") {
            let h = t.header();
            let actor = h.actor_id as usize;
            assert!(t.payload().iter().all(|b| *b as usize == actor));
            // Per publisher, order is preserved.
            if let Some(prev) = last_step[actor] {
                assert_eq!(h.step, prev + 1);
            }
            last_step[actor] = Some(h.step);
            received += 1;
        }
    }
    let stats: Vec<_> = publishers
        .into_iter()
        .map(|p| p.join().expect("publisher thread"))
        .collect();
    assert_eq!(received, 2 * PER_ACTOR);
    for s in &stats {
        assert_eq!(s.sent, PER_ACTOR);
        assert_eq!(s.dropped, 0);
    }
    assert!(
        stats.iter().any(|s| s.waited > 0),
        "the slow start should have made a publisher wait: {stats:?}"
    );
    let ingest = sub.stats();
    assert_eq!(ingest.received, 2 * PER_ACTOR);
    assert_eq!(ingest.lost, 0);
    assert_eq!(ingest.rejected, 0);
    assert_eq!(ingest.per_actor[&0].received, PER_ACTOR);
    assert_eq!(ingest.per_actor[&1].received, PER_ACTOR);
}

#[test]
fn a_stalled_learner_makes_sends_fail_counted_never_silent() {
    let run = run_id("stalled");
    let config = TransportConfig {
        subscriber_buffer: 4,
        send_timeout_ms: 50,
        ..quick_config()
    };
    let learner = transport(&run, "learner", &config);
    let mut sub = learner.transition_subscriber(None).expect("subscriber");
    let mut publisher = learner
        .transition_publisher(3, FrameLayout::empty())
        .expect("publisher");
    // The learner polls once (attaching to the new publisher), then stalls.
    assert!(sub.receive().expect("receive").is_none());
    let h = header(0, 0, TransitionFlags::empty());
    for _ in 0..4 {
        publisher.send(&h, &[]).expect("fits in the queue");
    }
    let err = publisher.send(&h, &[]).expect_err("queue is full");
    assert!(
        matches!(err, TransitionSendError::Backpressure { seq: 4, .. }),
        "{err}"
    );
    assert_eq!(publisher.stats().dropped, 1);
    assert_eq!(publisher.stats().sent, 4);

    assert_eq!(drain(&mut sub, 4, Duration::from_secs(5)), 4);
    publisher.send(&h, &[]).expect("room again");
    assert_eq!(drain(&mut sub, 1, Duration::from_secs(5)), 1);
    // The subscriber saw the gap the dropped send left: sent = received + lost.
    assert_eq!(sub.stats().lost, 1);
    assert_eq!(sub.stats().received, publisher.stats().sent);
}

#[test]
fn a_learner_that_never_polls_makes_sends_fail_counted() {
    let run = run_id("never-polls");
    let config = TransportConfig {
        subscriber_buffer: 4,
        send_timeout_ms: 50,
        ..quick_config()
    };
    let learner = transport(&run, "learner", &config);
    let _sub = learner.transition_subscriber(None).expect("subscriber");
    let mut publisher = learner
        .transition_publisher(3, FrameLayout::empty())
        .expect("publisher");
    let h = header(0, 0, TransitionFlags::empty());
    for _ in 0..4 {
        publisher
            .send(&h, &[])
            .expect("the queue takes it before the learner attaches");
    }
    let err = publisher.send(&h, &[]).expect_err("never attached");
    assert!(
        matches!(err, TransitionSendError::NotAttached { seq: 4, waited_ms, .. } if waited_ms >= 50),
        "{err}"
    );
    assert_eq!(publisher.stats().dropped, 1);
}

#[test]
fn a_publisher_without_learner_refuses_to_send() {
    let run = run_id("no-learner");
    let config = quick_config();
    let actor = transport(&run, "actor", &config);
    let mut publisher = actor
        .transition_publisher(1, FrameLayout::empty())
        .expect("publisher");
    let start = Instant::now();
    let err = publisher
        .send(&header(0, 0, TransitionFlags::FIRST), &[])
        .expect_err("nobody listens");
    assert!(
        matches!(err, TransitionSendError::NoSubscriber { .. }),
        "{err}"
    );
    assert!(start.elapsed() >= Duration::from_millis(200));
    assert_eq!(publisher.next_seq(), 0, "nothing was attempted on the wire");

    // A learner that starts late gets everything sent from then on.
    let learner = transport(&run, "learner", &config);
    let mut sub = learner.transition_subscriber(None).expect("subscriber");
    publisher
        .send(&header(0, 0, TransitionFlags::FIRST), &[])
        .expect("learner is there now");
    assert_eq!(drain(&mut sub, 1, Duration::from_secs(5)), 1);
    assert_eq!(sub.stats().lost, 0);
}

#[test]
fn invalid_transitions_are_refused_by_the_publisher() {
    let run = run_id("invalid-pub");
    let config = quick_config();
    let t = transport(&run, "actor", &config);
    let _sub = t.transition_subscriber(None).expect("subscriber");
    let mut publisher = t
        .transition_publisher(1, small_layout())
        .expect("publisher");
    let mut h = header(0, 0, TransitionFlags::empty());
    h.obs[1] = f32::NAN;
    let err = publisher.send(&h, &[&[0u8; 96]]).expect_err("NaN");
    assert!(err.to_string().contains("obs[1]"), "{err}");
    let h = header(0, 0, TransitionFlags::empty());
    let err = publisher
        .send(&h, &[&[0u8; 10]])
        .expect_err("short payload");
    assert!(err.to_string().contains("10 bytes"), "{err}");
    assert_eq!(publisher.stats().sent, 0);
}

#[test]
fn the_learner_drops_and_counts_bad_transitions_from_a_raw_publisher() {
    use iceoryx2::prelude::*;
    let run = run_id("ingest-reject");
    let config = quick_config();
    let learner = transport(&run, "learner", &config);
    let mut sub = learner
        .transition_subscriber(Some(small_layout()))
        .expect("subscriber");

    // A misbehaving actor that bypasses the typed publisher.
    let node = NodeBuilder::new().create::<ipc::Service>().expect("node");
    let name = ServiceName::new(&ServiceKind::Transitions.service_name(&run)).expect("name");
    let service = node
        .service_builder(&name)
        .publish_subscribe::<[u8]>()
        .user_header::<TransitionHeader>()
        .open()
        .expect("open raw");
    let raw = service
        .publisher_builder()
        .initial_max_slice_len(4096)
        .create()
        .expect("raw publisher");
    let send = |h: TransitionHeader, len: usize| {
        let mut s = raw.loan_slice(len).expect("loan");
        *s.user_header_mut() = h;
        s.send().expect("send");
    };
    let good = TransitionHeader {
        actor_id: 9,
        layout: small_layout(),
        ..header(0, 0, TransitionFlags::empty())
    };
    let mut nan = good;
    nan.next_obs[0] = f32::NAN;
    nan.publisher_seq = 1;
    let mut old_schema = good;
    old_schema.schema_version = SCHEMA_VERSION + 1;
    old_schema.publisher_seq = 2;
    let mut other_layout = good;
    other_layout.layout =
        FrameLayout::new(&[FrameSourceDesc::new(FrameSource::ThirdPerson, 4, 4, 3)])
            .expect("layout");
    other_layout.publisher_seq = 3;
    let mut good_again = good;
    good_again.publisher_seq = 4;
    send(good, 96);
    send(nan, 96);
    send(old_schema, 96);
    send(other_layout, 48);
    send(good_again, 96);

    assert_eq!(drain(&mut sub, 2, Duration::from_secs(5)), 2);
    let stats = sub.stats();
    assert_eq!(stats.received, 2);
    assert_eq!(stats.rejected, 3);
    assert_eq!(stats.lost, 0);
    let actor = &stats.per_actor[&9];
    assert_eq!(actor.rejected, 3);
    assert!(
        actor
            .last_rejection
            .as_deref()
            .is_some_and(|r| r.contains("layout mismatch")),
        "{actor:?}"
    );
}

#[test]
fn a_service_of_another_schema_version_is_refused_naming_both() {
    let run = run_id("schema");
    let config = quick_config();
    let newer = Transport::with_schema_version(run.clone(), "newer", config.clone(), 99)
        .expect("transport");
    let _sub = newer.transition_subscriber(None).expect("newer creates it");
    let ours = transport(&run, "ours", &config);
    let err = ours
        .transition_publisher(1, FrameLayout::empty())
        .expect_err("mismatch");
    match &err {
        ServiceOpenError::SchemaMismatch { ours, theirs, .. } => {
            assert_eq!(*ours, SCHEMA_VERSION);
            assert_eq!(*theirs, 99);
        }
        other => panic!("expected a schema mismatch, got {other}"),
    }
    let msg = err.to_string();
    assert!(msg.contains("schema version 99"), "{msg}");
    assert!(
        msg.contains(&format!("schema version {SCHEMA_VERSION}")),
        "{msg}"
    );
}

#[test]
fn other_transport_settings_are_refused_with_a_clear_error() {
    let run = run_id("settings");
    let small = quick_config();
    let big = TransportConfig {
        subscriber_buffer: 1024,
        ..quick_config()
    };
    let a = transport(&run, "a", &small);
    let _sub = a.transition_subscriber(None).expect("created");
    let b = transport(&run, "b", &big);
    let err = b.transition_subscriber(None).expect_err("bigger buffer");
    assert!(
        matches!(err, ServiceOpenError::IncompatibleSettings { .. }),
        "{err}"
    );
    assert!(err.to_string().contains("[transport]"), "{err}");
}

#[test]
fn two_run_ids_on_one_host_stay_apart() {
    let config = quick_config();
    let run_a = run_id("apart-a");
    let run_b = run_id("apart-b");
    let a = transport(&run_a, "learner", &config);
    let b = transport(&run_b, "learner", &config);
    let mut sub_a = a.transition_subscriber(None).expect("a");
    let mut sub_b = b.transition_subscriber(None).expect("b");
    let mut pub_a = a.transition_publisher(1, FrameLayout::empty()).expect("a");
    let mut pub_b = b.transition_publisher(2, FrameLayout::empty()).expect("b");
    for _ in 0..3 {
        pub_a
            .send(&header(0, 0, TransitionFlags::empty()), &[])
            .expect("a");
    }
    pub_b
        .send(&header(0, 0, TransitionFlags::empty()), &[])
        .expect("b");
    assert_eq!(drain(&mut sub_a, 10, Duration::from_millis(300)), 3);
    assert_eq!(drain(&mut sub_b, 10, Duration::from_millis(300)), 1);
    assert!(sub_a.stats().per_actor.keys().eq([1u32].iter()));
    assert!(sub_b.stats().per_actor.keys().eq([2u32].iter()));
}

#[test]
fn weights_round_trip_and_a_late_actor_gets_the_newest() {
    let run = run_id("weights");
    let config = TransportConfig {
        weights_initial_bytes: 1024,
        ..quick_config()
    };
    let learner = transport(&run, "learner", &config);
    let actor = transport(&run, "actor", &config);
    let publisher = learner.weights_publisher().expect("publisher");
    let mut early = actor.weights_subscriber().expect("early subscriber");
    let v1: Vec<u8> = (0..5000u32).map(|i| (i % 251) as u8).collect();
    publisher
        .publish(1, &v1)
        .expect("publish v1 (grows past 1 KiB)");
    let v2 = vec![9u8; 300];
    publisher.publish(2, &v2).expect("publish v2");
    let got = early.latest().expect("latest").expect("some weights");
    assert_eq!(got.version, 2);
    assert_eq!(got.bytes, v2);
    assert_eq!(early.latest().expect("latest"), None);

    let mut late = actor.weights_subscriber().expect("late subscriber");
    publisher.update_connections();
    let got = late.latest().expect("latest").expect("history");
    assert_eq!(got.version, 2);
    assert_eq!(got.bytes, v2);
}

#[test]
fn the_weights_checksum_catches_a_corrupted_payload() {
    use iceoryx2::prelude::*;
    let run = run_id("weights-corrupt");
    let config = quick_config();
    let actor = transport(&run, "actor", &config);
    let mut sub = actor.weights_subscriber().expect("subscriber");

    let node = NodeBuilder::new().create::<ipc::Service>().expect("node");
    let name = ServiceName::new(&ServiceKind::Weights.service_name(&run)).expect("name");
    let service = node
        .service_builder(&name)
        .publish_subscribe::<[u8]>()
        .user_header::<WeightsHeader>()
        .open()
        .expect("open raw");
    let raw = service
        .publisher_builder()
        .initial_max_slice_len(64)
        .create()
        .expect("raw publisher");
    let good = vec![1u8; 64];
    let mut s = raw.loan_slice(64).expect("loan");
    s.payload_mut().copy_from_slice(&good);
    s.payload_mut()[17] ^= 0x40; // one bit flipped after the checksum was taken
    *s.user_header_mut() = WeightsHeader::for_payload(5, &good, 0);
    s.send().expect("send");
    let mut s = raw.loan_slice(32).expect("loan");
    *s.user_header_mut() = WeightsHeader::for_payload(6, &good, 0);
    s.send().expect("send");

    let err = sub.receive().expect_err("corrupt");
    assert!(
        matches!(err, WeightsReceiveError::Checksum { version: 5, .. }),
        "{err}"
    );
    let err = sub.receive().expect_err("short");
    assert!(
        matches!(
            err,
            WeightsReceiveError::Length {
                version: 6,
                declared: 64,
                actual: 32
            }
        ),
        "{err}"
    );
    assert_eq!(sub.rejected(), 2);
}

#[test]
fn cycle_messages_reach_the_other_robot_but_not_the_sender() {
    let run = run_id("cycle");
    let config = quick_config();
    let sweeper_t = transport(&run, "sweeper", &config);
    let resetter_t = transport(&run, "resetter", &config);
    let mut sweeper = sweeper_t.cycle_channel(1).expect("sweeper");
    let mut resetter = resetter_t.cycle_channel(2).expect("resetter");
    assert_eq!(sweeper.peer_count(), 2);

    let mut request = CycleMessage::new(CycleKind::NeedsReset, 0, 4, 1);
    request.object_x_m = 1.5;
    request.object_y_m = -0.5;
    sweeper.send(request).expect("send");
    let got = resetter.try_recv().expect("recv").expect("a message");
    assert_eq!(got.kind(), Some(CycleKind::NeedsReset));
    assert_eq!(got.sender_id, 1);
    assert_eq!((got.cycle, got.goal_index), (4, 1));
    assert_eq!((got.object_x_m, got.object_y_m), (1.5, -0.5));
    assert_eq!(
        sweeper.try_recv().expect("recv"),
        None,
        "own message skipped"
    );

    resetter
        .send(CycleMessage::new(CycleKind::ResetDone, 0, 4, 1))
        .expect("send");
    let got = sweeper.try_recv().expect("recv").expect("reply");
    assert_eq!(got.kind(), Some(CycleKind::ResetDone));
    assert_eq!(got.sender_id, 2);
}

extern "C" fn ignore(_: libc::c_int) {}

#[test]
fn a_sleep_cut_short_by_a_signal_other_than_sigint_or_sigterm_goes_on() {
    // SIGUSR1 with a handler and no SA_RESTART: the sleep fails with EINTR,
    // as epoll and nanosleep do after SIGSTOP and SIGCONT (kill -STOP,
    // Ctrl-Z then fg, a debugger). It used to stop the process.
    // SAFETY: a handler that does nothing, installed with a zeroed
    // sigaction whose only field set is the handler.
    unsafe {
        let mut action: libc::sigaction = std::mem::zeroed();
        action.sa_sigaction = ignore as extern "C" fn(libc::c_int) as usize;
        libc::sigaction(libc::SIGUSR1, &action, std::ptr::null_mut());
    }
    let run = run_id("interrupt");
    let t = transport(&run, "waiter", &quick_config());
    // SAFETY: pthread_self of this thread, signalled from another while
    // it sleeps.
    let me = unsafe { libc::pthread_self() };
    let poke = std::thread::spawn(move || {
        for _ in 0..5 {
            std::thread::sleep(Duration::from_millis(20));
            // SAFETY: the test thread outlives this one (joined below).
            unsafe { libc::pthread_kill(me, libc::SIGUSR1) };
        }
    });
    let started = Instant::now();
    while started.elapsed() < Duration::from_millis(300) {
        assert!(t.wait(Duration::from_millis(50)), "stopped by SIGUSR1");
    }
    poke.join().unwrap();
}
