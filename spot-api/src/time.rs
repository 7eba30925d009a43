//! Time on the wire and time sync: protobuf timestamps to and from
//! `SystemTime`, and the estimate of the robot's clock against ours that
//! `TimeSyncService` converges to (NTP's four timestamps: the skew is the
//! mean of the two one-way offsets, the round trip what the robot did not
//! spend). Command end times go out on the robot's clock.

use std::time::{Duration, SystemTime, UNIX_EPOCH};

use prost_types::Timestamp;

/// `t` as a protobuf timestamp (times before 1970 clamp to it).
pub fn timestamp(t: SystemTime) -> Timestamp {
    let d = t.duration_since(UNIX_EPOCH).unwrap_or_default();
    Timestamp {
        seconds: i64::try_from(d.as_secs()).unwrap_or(i64::MAX),
        nanos: i32::try_from(d.subsec_nanos()).unwrap_or(0),
    }
}

/// Nanoseconds since 1970 of a timestamp (negative before it).
pub fn nanos(t: &Timestamp) -> i128 {
    i128::from(t.seconds) * 1_000_000_000 + i128::from(t.nanos)
}

/// A timestamp `n` nanoseconds since 1970.
pub fn from_nanos(n: i128) -> Timestamp {
    let seconds = n.div_euclid(1_000_000_000);
    Timestamp {
        seconds: i64::try_from(seconds).unwrap_or(i64::MAX),
        nanos: i32::try_from(n.rem_euclid(1_000_000_000)).unwrap_or(0),
    }
}

/// A signed duration in protobuf form.
pub fn duration_from_nanos(n: i128) -> prost_types::Duration {
    // Both parts carry the sign, as protobuf's Duration requires.
    let seconds = n / 1_000_000_000;
    prost_types::Duration {
        seconds: i64::try_from(seconds).unwrap_or(i64::MAX),
        nanos: i32::try_from(n % 1_000_000_000).unwrap_or(0),
    }
}

/// A protobuf duration's nanoseconds.
pub fn duration_nanos(d: &prost_types::Duration) -> i128 {
    i128::from(d.seconds) * 1_000_000_000 + i128::from(d.nanos)
}

/// One exchange's four timestamps, nanoseconds since 1970 on each side's
/// clock: the client sent (`client_tx`), the robot received (`server_rx`)
/// and answered (`server_tx`), the client received (`client_rx`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RoundTrip {
    /// Sent, our clock.
    pub client_tx: i128,
    /// Received, the robot's clock.
    pub server_rx: i128,
    /// Answered, the robot's clock.
    pub server_tx: i128,
    /// Received back, our clock.
    pub client_rx: i128,
}

impl RoundTrip {
    /// The robot's clock minus ours, nanoseconds.
    pub fn skew(&self) -> i128 {
        ((self.server_rx - self.client_tx) + (self.server_tx - self.client_rx)) / 2
    }

    /// The time on the wire, nanoseconds (the robot's time in hand taken
    /// out; never negative).
    pub fn round_trip(&self) -> i128 {
        ((self.client_rx - self.client_tx) - (self.server_tx - self.server_rx)).max(0)
    }
}

/// The converged estimate: the robot's clock against ours.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClockSkew {
    /// The robot's clock minus ours, nanoseconds.
    pub skew_ns: i128,
    /// The round trip of the estimate, nanoseconds.
    pub round_trip_ns: i128,
}

impl ClockSkew {
    /// `local` on the robot's clock.
    pub fn robot_time(&self, local: SystemTime) -> Timestamp {
        from_nanos(nanos(&timestamp(local)) + self.skew_ns)
    }

    /// The robot's time `after` from now: a command's end time.
    pub fn robot_deadline(&self, after: Duration) -> Timestamp {
        self.robot_time(SystemTime::now() + after)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn four_timestamps_give_the_skew_and_the_time_on_the_wire() {
        // The robot's clock runs 5 s ahead; 10 ms each way; 2 ms in hand.
        let s = 5_000_000_000;
        let t = RoundTrip {
            client_tx: 1_000_000_000,
            server_rx: 1_010_000_000 + s,
            server_tx: 1_012_000_000 + s,
            client_rx: 1_022_000_000,
        };
        assert_eq!(t.skew(), s);
        assert_eq!(t.round_trip(), 20_000_000);
        let skew = ClockSkew {
            skew_ns: t.skew(),
            round_trip_ns: t.round_trip(),
        };
        let at = UNIX_EPOCH + Duration::from_secs(100);
        assert_eq!(skew.robot_time(at).seconds, 105);
    }

    #[test]
    fn timestamps_and_durations_round_trip_with_their_signs() {
        for n in [
            0i128,
            1,
            999_999_999,
            1_000_000_001,
            1_765_000_000_123_456_789,
        ] {
            assert_eq!(nanos(&from_nanos(n)), n);
        }
        assert_eq!(nanos(&from_nanos(-1)), -1, "before 1970");
        let d = duration_from_nanos(-1_500_000_000);
        assert_eq!((d.seconds, d.nanos), (-1, -500_000_000));
        assert_eq!(duration_nanos(&d), -1_500_000_000);
    }
}
