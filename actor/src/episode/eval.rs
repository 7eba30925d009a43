//! Evaluation: each episode starts from the scene's initial state with the
//! object where the task's evaluation puts it, and the success rate counts
//! every started episode.

use protocol::Pose2;
use rand::Rng;
use rand::rngs::StdRng;

use super::learn::LearnLoop;
use super::links::LoopError;

impl LearnLoop<'_> {
    /// Eval: every episode starts from the scene's initial state (the
    /// robot at its start, nothing held; a fresh seed each episode), with
    /// the chair moved near the goal opposite the current one, or the bag
    /// dropped at a random point of the reset region (where the resetting
    /// robot drops it in training); the dustpan lies where the scene puts it.
    /// Starting the robot where the previous episode left it made every
    /// chair evaluation after the first depend on how well the chair is
    /// seen past the robot standing next to it, not on the policy.
    pub(super) fn eval_start(&mut self, current: usize, rng: &mut StdRng) -> Result<(), LoopError> {
        self.rig.links.reset_scene(rng.random())?;
        match self
            .task
            .eval_start(&self.goal_poses, current, &self.rig.cfg, rng)
        {
            Some(pose) => self.rig.links.place(self.task.object(), pose),
            None => Ok(()),
        }
    }
}

fn jitter(rng: &mut StdRng, r: f64) -> f64 {
    rng.random_range(-r..=r)
}

/// A start near `pose` (x, y, yaw): up to 0.15 m off along each axis and
/// 0.3 rad turned.
pub(crate) fn near(pose: [f64; 3], rng: &mut StdRng) -> Pose2 {
    Pose2::new(
        pose[0] + jitter(rng, 0.15),
        pose[1] + jitter(rng, 0.15),
        pose[2] + jitter(rng, 0.3),
    )
}

/// A start anywhere in `region` (two corners, x0, y0, x1, y1, in either
/// order), at any yaw.
pub(crate) fn in_region(region: [f64; 4], rng: &mut StdRng) -> Pose2 {
    let [x0, y0, x1, y1] = region;
    Pose2::new(
        rng.random_range(x0.min(x1)..=x0.max(x1)),
        rng.random_range(y0.min(y1)..=y0.max(y1)),
        jitter(rng, std::f64::consts::PI),
    )
}

/// Over every started episode: a failed grasp is a failure.
pub(crate) fn success_rate(successes: u64, attempts: u64) -> f64 {
    successes as f64 / attempts.max(1) as f64
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;

    use super::*;

    #[test]
    fn starts_stay_within_their_jitter_and_region() {
        let mut rng = StdRng::seed_from_u64(1);
        for _ in 0..100 {
            let p = near([2.0, 3.0, -1.0], &mut rng);
            assert!(
                (p.x - 2.0).abs() <= 0.15 && (p.y - 3.0).abs() <= 0.15,
                "{p:?}"
            );
            assert!((p.yaw + 1.0).abs() <= 0.3, "{p:?}");
            let q = in_region([1.0, 1.0, 1.5, 0.5], &mut rng);
            assert!(
                (1.0..=1.5).contains(&q.x) && (0.5..=1.0).contains(&q.y),
                "{q:?}"
            );
        }
    }

    #[test]
    fn a_seed_gives_the_same_starts() {
        let draw = |seed| {
            let mut rng = StdRng::seed_from_u64(seed);
            (
                near([1.0, 1.0, 0.0], &mut rng),
                in_region([0.0, 0.0, 2.0, 2.0], &mut rng),
            )
        };
        assert_eq!(draw(5), draw(5));
        assert_ne!(draw(5), draw(6));
    }

    #[test]
    fn the_success_rate_counts_every_started_episode() {
        assert_eq!(success_rate(3, 4), 0.75);
        assert_eq!(success_rate(0, 0), 0.0);
    }
}
