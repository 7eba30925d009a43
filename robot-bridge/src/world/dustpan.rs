//! The dustpan's own model, since top-down physics cannot express standing
//! up: a rigid line from its base on the floor to the handle's grip that,
//! while held, slides and tilts to keep the grip in the hand, and that on
//! release stands or falls flat by the tilt and wrist roll it was let go
//! at. It has no collider, so robots drive over it.

use super::wrap_angle;

/// Base-to-grip length of the dustpan (pan 0.25 m + handle 0.8 m).
pub const DUSTPAN_LEN_M: f64 = 1.05;
/// Length of the pan part of the dustpan.
pub const DUSTPAN_PAN_M: f64 = 0.25;
/// Least tilt from the floor at which a released dustpan stands, degrees.
pub const DUSTPAN_STAND_TILT_DEG: f64 = 75.0;
/// The lying dustpan rests on its side: to stand on its pan it must be
/// rolled a quarter turn (either way) about the handle, degrees.
pub const DUSTPAN_STAND_WRIST_DEG: f64 = 90.0;
/// Largest error from that quarter turn at which a released dustpan
/// stands, degrees.
pub const DUSTPAN_STAND_ROLL_DEG: f64 = 20.0;

#[derive(Debug, Clone, Copy)]
pub(super) enum DustpanState {
    Lying,
    Standing,
    Held,
}

#[derive(Debug, Clone, Copy)]
pub(super) struct Dustpan {
    pub(super) base: [f64; 2],
    /// Direction of the handle from the base, radians.
    pub(super) heading: f64,
    pub(super) tilt: f64,
    /// Wrist yaw minus the handle's back-pointing heading, while held.
    pub(super) roll: f64,
    pub(super) state: DustpanState,
}

impl Dustpan {
    pub(super) fn grip(&self) -> [f64; 3] {
        let (s, c) = self.heading.sin_cos();
        let r = DUSTPAN_LEN_M * self.tilt.cos();
        [
            self.base[0] + c * r,
            self.base[1] + s * r,
            DUSTPAN_LEN_M * self.tilt.sin() + 0.02,
        ]
    }

    /// Held at `hand` (x, y, z) with the wrist at yaw `wrist`: the base
    /// slides so the grip stays in the hand.
    pub(super) fn follow_hand(&mut self, hand: [f64; 3], wrist: f64) {
        let h = hand[2].clamp(0.02, DUSTPAN_LEN_M);
        let reach = (DUSTPAN_LEN_M * DUSTPAN_LEN_M - h * h).max(0.0).sqrt();
        let v = [hand[0] - self.base[0], hand[1] - self.base[1]];
        if (v[0] * v[0] + v[1] * v[1]).sqrt() > 1e-6 {
            self.heading = v[1].atan2(v[0]);
        }
        let (s, c) = self.heading.sin_cos();
        self.base = [hand[0] - c * reach, hand[1] - s * reach];
        self.tilt = (h / DUSTPAN_LEN_M).asin();
        self.roll = wrap_angle(wrist - (self.heading + std::f64::consts::PI));
    }

    /// Let go: it stands or falls flat; says which, and how it was held.
    pub(super) fn release(&mut self) -> String {
        let (tilt, roll) = (self.tilt.to_degrees(), self.roll.to_degrees());
        if stands_on_release(self.tilt, self.roll) {
            self.state = DustpanState::Standing;
            self.tilt = std::f64::consts::FRAC_PI_2;
            format!("the dustpan stands (released at tilt {tilt:.0} deg, roll {roll:.0} deg)")
        } else {
            self.state = DustpanState::Lying;
            self.tilt = 0.0;
            format!("the dustpan fell (released at tilt {tilt:.0} deg, roll {roll:.0} deg)")
        }
    }
}

/// Whether a dustpan let go at `tilt` and `roll` (radians) stands.
fn stands_on_release(tilt: f64, roll: f64) -> bool {
    let roll_error = (roll.abs().to_degrees() - DUSTPAN_STAND_WRIST_DEG).abs();
    tilt.to_degrees() >= DUSTPAN_STAND_TILT_DEG && roll_error <= DUSTPAN_STAND_ROLL_DEG
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    fn close(a: f64, b: f64) {
        assert!((a - b).abs() < 1e-9, "{a} != {b}");
    }

    fn lying(base: [f64; 2], heading: f64) -> Dustpan {
        Dustpan {
            base,
            heading,
            tilt: 0.0,
            roll: 0.0,
            state: DustpanState::Lying,
        }
    }

    #[test]
    fn stands_when_tilted_up_and_rolled_a_quarter_turn_either_way() {
        let deg = f64::to_radians;
        assert!(stands_on_release(deg(80.0), deg(90.0)));
        assert!(stands_on_release(deg(80.0), deg(-90.0)));
        assert!(stands_on_release(deg(75.1), deg(70.1)));
        assert!(stands_on_release(deg(90.0), deg(-109.9)));
        // Too flat.
        assert!(!stands_on_release(deg(74.9), deg(90.0)));
        // Not rolled far enough, or too far.
        assert!(!stands_on_release(deg(85.0), 0.0));
        assert!(!stands_on_release(deg(85.0), deg(69.9)));
        assert!(!stands_on_release(deg(85.0), deg(-110.1)));
        assert!(!stands_on_release(deg(85.0), deg(180.0)));
    }

    #[test]
    fn release_stands_it_up_or_lays_it_flat() {
        let mut d = lying([3.0, 2.0], PI);
        d.state = DustpanState::Held;
        d.tilt = 80f64.to_radians();
        d.roll = -FRAC_PI_2;
        let event = d.release();
        assert!(matches!(d.state, DustpanState::Standing), "{event}");
        assert_eq!(d.tilt, FRAC_PI_2);
        assert!(event.starts_with("the dustpan stands"), "{event}");
        assert!(event.contains("tilt 80 deg, roll -90 deg"), "{event}");

        d.state = DustpanState::Held;
        d.tilt = 80f64.to_radians();
        d.roll = 0.0;
        let event = d.release();
        assert!(matches!(d.state, DustpanState::Lying), "{event}");
        assert_eq!(d.tilt, 0.0);
        assert!(event.starts_with("the dustpan fell"), "{event}");
    }

    #[test]
    fn grip_is_at_the_handle_end() {
        let d = lying([1.0, 2.0], FRAC_PI_2);
        let g = d.grip();
        close(g[0], 1.0);
        close(g[1], 2.0 + DUSTPAN_LEN_M);
        close(g[2], 0.02);
        let standing = Dustpan {
            tilt: FRAC_PI_2,
            state: DustpanState::Standing,
            ..d
        };
        let g = standing.grip();
        close(g[0], 1.0);
        close(g[1], 2.0);
        close(g[2], DUSTPAN_LEN_M + 0.02);
    }

    #[test]
    fn follow_hand_keeps_the_grip_in_the_hand() {
        let mut d = lying([2.0, 2.0], 0.0);
        // The hand lifts the grip to 0.6 m, off to the north-east.
        let hand = [3.0, 2.5, 0.6];
        d.follow_hand(hand, 0.0);
        let g = d.grip();
        close(g[0], hand[0]);
        close(g[1], hand[1]);
        close(g[2], hand[2] + 0.02);
        close(d.tilt, (0.6 / DUSTPAN_LEN_M).asin());
        close(d.heading, 0.5f64.atan2(1.0));
        // The wrist along the handle's back-pointing heading: no roll.
        d.follow_hand(hand, d.heading + PI);
        close(d.roll, 0.0);
        d.follow_hand(hand, d.heading + PI + FRAC_PI_2);
        close(d.roll, FRAC_PI_2);
        // Above the handle's length the dustpan hangs straight up.
        d.follow_hand([3.0, 2.5, 2.0], 0.0);
        close(d.tilt, FRAC_PI_2);
        let g = d.grip();
        close(g[0], 3.0);
        close(g[1], 2.5);
    }
}
