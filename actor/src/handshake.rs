//! The learning robot's half of the goal-cycle reset handshake: ask the
//! resetting robot over the [`CycleChannel`] and wait for its answer to
//! that request. The robot loop and the synthetic actor both ask this way;
//! each counts the outcome in its own summary.

use std::time::{Duration, Instant};

use shm_schemas::{CycleChannel, CycleKind, CycleMessage, Transport};

/// One reset request.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ResetRequest<'a> {
    /// Its cycle number; the answer repeats it.
    pub cycle: u64,
    /// Where the object was last seen (playpen x, y), as a hint.
    pub object: Option<(f32, f32)>,
    /// How long to wait for the answer.
    pub timeout: Duration,
    /// How often to look for it.
    pub poll: Duration,
    /// What the log says while waiting.
    pub waiting: &'a str,
}

/// How a reset request ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ResetAnswer {
    /// The resetting robot put the object back.
    Done,
    /// The resetting robot could not.
    Failed,
    /// No answer within the timeout.
    TimedOut,
    /// The request could not be sent.
    NotSent,
    /// SIGINT/SIGTERM arrived while waiting.
    Stopped,
}

/// Sends `request` and waits for the answer to its cycle; answers to other
/// cycles (stale, or another robot's) are passed over.
pub fn request_reset(
    transport: &Transport,
    channel: &mut CycleChannel,
    request: &ResetRequest<'_>,
) -> ResetAnswer {
    let cycle = request.cycle;
    // The channel stamps the sender and the send time.
    let mut message = CycleMessage::new(CycleKind::NeedsReset, 0, cycle, 0);
    if let Some((x, y)) = request.object {
        message.object_x_m = x;
        message.object_y_m = y;
    }
    if let Err(e) = channel.send(message) {
        tracing::warn!("reset request: {e}");
        return ResetAnswer::NotSent;
    }
    tracing::info!(cycle, "{}", request.waiting);
    let started = Instant::now();
    while started.elapsed() < request.timeout {
        match channel.try_recv() {
            Ok(Some(m)) if m.cycle == cycle && m.kind() == Some(CycleKind::ResetDone) => {
                tracing::info!(cycle, "reset done");
                return ResetAnswer::Done;
            }
            Ok(Some(m)) if m.cycle == cycle && m.kind() == Some(CycleKind::ResetFailed) => {
                tracing::warn!(cycle, "the resetting robot could not reset the bag");
                return ResetAnswer::Failed;
            }
            Ok(_) => {}
            Err(e) => tracing::warn!("{e}"),
        }
        if !transport.wait(request.poll) {
            return ResetAnswer::Stopped;
        }
    }
    tracing::warn!(
        cycle,
        timeout_s = request.timeout.as_secs_f64(),
        "no reset within {} s; going on",
        request.timeout.as_secs()
    );
    ResetAnswer::TimedOut
}

#[cfg(test)]
mod tests {
    use shm_schemas::{RunId, TransportConfig};

    use super::*;

    /// A learning and a resetting robot's channels on a run of their own.
    fn pair(test: &str) -> (Transport, CycleChannel, Transport, CycleChannel) {
        let run =
            RunId::new(&format!("actor-handshake-{}-{test}", std::process::id())).expect("run id");
        let config = TransportConfig::default();
        let learn_t = Transport::new(run.clone(), "learn", config.clone()).expect("transport");
        let reset_t = Transport::new(run, "reset", config).expect("transport");
        let learn = learn_t.cycle_channel(1).expect("learn channel");
        let reset = reset_t.cycle_channel(2).expect("reset channel");
        (learn_t, learn, reset_t, reset)
    }

    fn request(cycle: u64, timeout_ms: u64) -> ResetRequest<'static> {
        ResetRequest {
            cycle,
            object: Some((1.5, -0.5)),
            timeout: Duration::from_millis(timeout_ms),
            poll: Duration::from_millis(2),
            waiting: "waiting for the resetting robot",
        }
    }

    #[test]
    fn the_request_carries_its_cycle_and_the_object_hint() {
        let (learn_t, mut learn, _reset_t, mut reset) = pair("hint");
        let answer = request_reset(&learn_t, &mut learn, &request(3, 20));
        assert_eq!(answer, ResetAnswer::TimedOut);
        let got = reset.try_recv().expect("recv").expect("the request");
        assert_eq!(got.kind(), Some(CycleKind::NeedsReset));
        assert_eq!((got.cycle, got.sender_id), (3, 1));
        assert_eq!((got.object_x_m, got.object_y_m), (1.5, -0.5));
    }

    #[test]
    fn the_answer_to_its_cycle_ends_the_wait() {
        let (learn_t, mut learn, _reset_t, reset) = pair("done");
        // Answers already on the channel: another cycle's first, passed over.
        for (kind, cycle) in [(CycleKind::ResetFailed, 4), (CycleKind::ResetDone, 5)] {
            reset
                .send(CycleMessage::new(kind, 0, cycle, 0))
                .expect("send");
        }
        let started = Instant::now();
        let answer = request_reset(&learn_t, &mut learn, &request(5, 5_000));
        assert_eq!(answer, ResetAnswer::Done);
        assert!(
            started.elapsed() < Duration::from_secs(4),
            "waited to the timeout"
        );
    }

    #[test]
    fn a_failed_reset_is_an_answer_and_other_cycles_are_not() {
        let (learn_t, mut learn, _reset_t, reset) = pair("failed");
        reset
            .send(CycleMessage::new(CycleKind::ResetFailed, 0, 8, 0))
            .expect("send");
        assert_eq!(
            request_reset(&learn_t, &mut learn, &request(8, 5_000)),
            ResetAnswer::Failed
        );
        reset
            .send(CycleMessage::new(CycleKind::ResetDone, 0, 8, 0))
            .expect("send");
        assert_eq!(
            request_reset(&learn_t, &mut learn, &request(9, 50)),
            ResetAnswer::TimedOut
        );
    }
}
