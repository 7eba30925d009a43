//! The task rewards and success criteria of the paper's appendix
//! ("Reward Function", "Success Criteria"), exactly:
//!
//! - chair: `r = -x + e^-x + e^-10x + e^-w + e^-10w` with `x` the position
//!   error of the chair's centre and `w` its yaw error; an episode succeeds
//!   when its largest reward exceeds 1.
//! - dustpan stand-up: `-0.1` at every step before the last; at the last
//!   step (the gripper released) `10` if the handle's centre is at least the
//!   threshold high, else `0`; an episode succeeds when it ends with 10.
//! - sweeping: `r = -0.2 d + e^-10d + 10 max(0, d_prev - d) + (10 if d = 0)`
//!   with `d` the distance from the bag's centre to the target rectangle;
//!   an episode succeeds when it ends with the bag in the rectangle (the
//!   last step earned the bonus of 10).

use nalgebra::{Isometry2, Point2, Vector2};

/// One additive term of a reward: its name (as the appendix writes it)
/// and its value.
pub type Term = (&'static str, f64);

/// The sum of `terms`, added in their order (the reward they make).
pub fn sum_of(terms: &[Term]) -> f64 {
    terms.iter().fold(0.0, |sum, t| sum + t.1)
}

/// Chair reward for position error `x_m` and yaw error `w_rad` (both >= 0).
pub fn chair_reward(position_error_m: f64, yaw_error_rad: f64) -> f64 {
    sum_of(&chair_terms(position_error_m, yaw_error_rad))
}

/// The chair reward's terms: `-x`, `e^-x`, `e^-10x`, `e^-w`, `e^-10w`.
pub fn chair_terms(position_error_m: f64, yaw_error_rad: f64) -> [Term; 5] {
    let x = position_error_m;
    let w = yaw_error_rad;
    [
        ("-x", -x),
        ("e^-x", (-x).exp()),
        ("e^-10x", (-10.0 * x).exp()),
        ("e^-w", (-w).exp()),
        ("e^-10w", (-10.0 * w).exp()),
    ]
}

/// The smallest rotation taking `from_rad` to `to_rad` for an object that
/// looks the same every `2 pi / symmetry` radians (1: no symmetry; 2: a
/// rectangle-like object), in `[0, pi / symmetry]`.
pub fn yaw_error(from_rad: f64, to_rad: f64, symmetry: u32) -> f64 {
    let period = std::f64::consts::TAU / f64::from(symmetry.max(1));
    let d = (to_rad - from_rad).rem_euclid(period);
    d.min(period - d)
}

/// Of the two directions along an axis at `axis_rad`, the one nearer
/// `previous_rad` (the axis itself without a previous estimate).
pub fn direction_nearest(axis_rad: f64, previous_rad: Option<f64>) -> f64 {
    let Some(previous) = previous_rad else {
        return axis_rad;
    };
    let flipped = axis_rad + std::f64::consts::PI;
    if yaw_error(flipped, previous, 1) < yaw_error(axis_rad, previous, 1) {
        flipped
    } else {
        axis_rad
    }
}

/// Dustpan reward of one step. `handle_height_m` is the detected height of
/// the handle's centre at the last step (`None`: not detected).
pub fn dustpan_reward(last_step: bool, handle_height_m: Option<f64>, threshold_m: f64) -> f64 {
    sum_of(&dustpan_terms(last_step, handle_height_m, threshold_m))
}

/// The dustpan reward as its one term: `step` before the last step,
/// `standing` at it.
pub fn dustpan_terms(last_step: bool, handle_height_m: Option<f64>, threshold_m: f64) -> [Term; 1] {
    if !last_step {
        return [("step", -0.1)];
    }
    match handle_height_m {
        Some(h) if h >= threshold_m => [("standing", 10.0)],
        _ => [("standing", 0.0)],
    }
}

/// The target region of the sweeping task: a rectangle placed by
/// `rect_in_world` with half extents `half_extents_m` along its own axes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetRect {
    /// Pose of the rectangle's centre in the playpen frame.
    pub rect_in_world: Isometry2<f64>,
    /// Half width (local x) and half height (local y).
    pub half_extents_m: Vector2<f64>,
}

impl TargetRect {
    /// Distance from `point_in_world` to the closest point of the rectangle
    /// (0 inside it).
    pub fn distance(&self, point_in_world: &Point2<f64>) -> f64 {
        let local = self.rect_in_world.inverse_transform_point(point_in_world);
        let outside = Vector2::new(
            (local.x.abs() - self.half_extents_m.x).max(0.0),
            (local.y.abs() - self.half_extents_m.y).max(0.0),
        );
        outside.norm()
    }
}

/// Sweeping reward for the bag's distance to the target now (`d_m`) and
/// at the previous step (`d_prev_m`).
pub fn sweep_reward(d_prev_m: f64, d_m: f64) -> f64 {
    sum_of(&sweep_terms(d_prev_m, d_m))
}

/// The sweeping reward's terms: `-0.2d`, `e^-10d`, the progress and the
/// bonus for the bag in the target.
pub fn sweep_terms(d_prev_m: f64, d_m: f64) -> [Term; 4] {
    [
        ("-0.2d", -0.2 * d_m),
        ("e^-10d", (-10.0 * d_m).exp()),
        ("progress", 10.0 * (d_prev_m - d_m).max(0.0)),
        ("in target", if d_m == 0.0 { 10.0 } else { 0.0 }),
    ]
}

/// Which success criterion an episode is judged by.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SuccessRule {
    /// The episode's largest reward exceeds 1 (chair tasks).
    MaxRewardAboveOne,
    /// The last step earned the bonus of 10 (dustpan stand-up, sweeping).
    EndsWithBonus,
}

/// Whether an episode with per-step `rewards` succeeded under `rule`.
/// For sweeping, `last_distance_m` is the bag's final distance to the
/// target (the bonus is paid exactly when it is 0); `None` otherwise.
pub fn episode_succeeded(rule: SuccessRule, rewards: &[f64], last_distance_m: Option<f64>) -> bool {
    match rule {
        SuccessRule::MaxRewardAboveOne => rewards.iter().any(|r| *r > 1.0),
        SuccessRule::EndsWithBonus => match last_distance_m {
            Some(d) => d == 0.0,
            None => rewards.last().is_some_and(|r| *r == 10.0),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) {
        assert!((a - b).abs() < 1e-6, "{a} != {b}");
    }

    #[test]
    fn chair_reward_at_hand_computed_points() {
        close(chair_reward(0.0, 0.0), 4.0);
        // -1 + e^-1 + e^-10 + 1 + 1
        close(chair_reward(1.0, 0.0), 1.367_924_84);
        // -0.1 + e^-0.1 + e^-1 + e^-0.2 + e^-2
        close(chair_reward(0.1, 0.2), 2.126_783_15);
        // far away and turned around: -3 + e^-3 + e^-30 + e^-pi + e^-10pi
        close(chair_reward(3.0, std::f64::consts::PI), -2.906_999_01);
    }

    #[test]
    fn the_terms_add_up_to_the_appendix_formulas_bit_for_bit() {
        for (x, w) in [(0.0f64, 0.0f64), (0.37, 1.2), (3.0, std::f64::consts::PI)] {
            let formula = -x + (-x).exp() + (-10.0 * x).exp() + (-w).exp() + (-10.0 * w).exp();
            assert_eq!(
                chair_reward(x, w).to_bits(),
                formula.to_bits(),
                "x {x} w {w}"
            );
        }
        for (prev, d) in [(1.0f64, 0.6f64), (0.2, 0.0), (0.3, 0.5)] {
            let formula = -0.2 * d
                + (-10.0 * d).exp()
                + 10.0 * f64::max(prev - d, 0.0)
                + if d == 0.0 { 10.0 } else { 0.0 };
            assert_eq!(sweep_reward(prev, d).to_bits(), formula.to_bits(), "d {d}");
        }
        assert_eq!(
            sweep_terms(1.0, 0.6)[2],
            ("progress", 10.0 * (1.0f64 - 0.6))
        );
        assert_eq!(dustpan_terms(true, Some(0.3), 0.25), [("standing", 10.0)]);
    }

    #[test]
    fn an_axis_takes_the_direction_nearer_the_previous_estimate() {
        close(direction_nearest(0.2, Some(0.3)), 0.2);
        close(
            direction_nearest(0.2, Some(-2.8)),
            0.2 + std::f64::consts::PI,
        );
        close(direction_nearest(3.0, None), 3.0);
    }

    #[test]
    fn yaw_error_wraps_and_respects_symmetry() {
        close(yaw_error(3.0, -3.0, 1), std::f64::consts::TAU - 6.0);
        close(
            yaw_error(0.0, std::f64::consts::PI, 1),
            std::f64::consts::PI,
        );
        // A two-fold symmetric object turned half a turn is not turned at all.
        close(yaw_error(0.0, std::f64::consts::PI, 2), 0.0);
        close(yaw_error(0.2, -0.3, 2), 0.5);
    }

    #[test]
    fn dustpan_reward_by_step() {
        close(dustpan_reward(false, None, 0.25), -0.1);
        close(dustpan_reward(false, Some(0.4), 0.25), -0.1);
        close(dustpan_reward(true, Some(0.3), 0.25), 10.0);
        close(dustpan_reward(true, Some(0.25), 0.25), 10.0);
        close(dustpan_reward(true, Some(0.1), 0.25), 0.0);
        close(dustpan_reward(true, None, 0.25), 0.0);
    }

    #[test]
    fn distance_to_the_target_rectangle() {
        let rect = TargetRect {
            rect_in_world: Isometry2::new(Vector2::new(1.0, 1.0), 0.0),
            half_extents_m: Vector2::new(0.5, 0.25),
        };
        close(rect.distance(&Point2::new(2.0, 1.0)), 0.5);
        close(rect.distance(&Point2::new(1.2, 1.1)), 0.0);
        close(
            rect.distance(&Point2::new(2.0, 2.0)),
            (0.25f64 + 0.5625).sqrt(),
        );
        // Turned a quarter: the long side now runs along y.
        let turned = TargetRect {
            rect_in_world: Isometry2::new(Vector2::new(1.0, 1.0), std::f64::consts::FRAC_PI_2),
            ..rect
        };
        close(turned.distance(&Point2::new(1.0, 1.45)), 0.0);
        close(turned.distance(&Point2::new(1.5, 1.0)), 0.25);
    }

    #[test]
    fn sweep_reward_at_hand_computed_points() {
        // Closer: -0.06 + e^-3 + 10 * 0.2
        close(sweep_reward(0.5, 0.3), 1.989_787_07);
        // Into the rectangle: 0 + 1 + 10 * 0.3 + 10
        close(sweep_reward(0.3, 0.0), 14.0);
        // Away: -0.08 + e^-4, no progress term
        close(sweep_reward(0.2, 0.4), -0.061_684_36);
        // Staying inside: 1 + 10
        close(sweep_reward(0.0, 0.0), 11.0);
    }

    #[test]
    fn success_rules() {
        use SuccessRule::*;
        assert!(episode_succeeded(MaxRewardAboveOne, &[0.2, 1.3, 0.5], None));
        assert!(!episode_succeeded(
            MaxRewardAboveOne,
            &[0.2, 1.0, 0.5],
            None
        ));
        assert!(episode_succeeded(EndsWithBonus, &[-0.1, -0.1, 10.0], None));
        assert!(!episode_succeeded(EndsWithBonus, &[-0.1, 10.0, 0.0], None));
        assert!(episode_succeeded(EndsWithBonus, &[0.5, 14.0], Some(0.0)));
        assert!(!episode_succeeded(
            EndsWithBonus,
            &[0.5, 14.0, 1.2],
            Some(0.05)
        ));
        assert!(!episode_succeeded(MaxRewardAboveOne, &[], None));
    }
}
