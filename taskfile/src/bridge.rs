//! The `[bridge]` section of a task file: which scene the simulated
//! playpen builds, how time advances, the robots' velocity limits, the
//! cameras' sizes and the noise knobs of the reward pipeline.

use std::path::Path;

use serde::Deserialize;
use shm_schemas::config::{ConfigError, invalid};

/// The playpen's floor along x, metres (the paper's 6 x 5 m pen; the
/// simulated world builds its railings here and `[reward] pen` must lie
/// within it).
pub const PEN_X_M: f64 = 6.0;
/// The playpen's floor along y, metres.
pub const PEN_Y_M: f64 = 5.0;
/// Half extents of a robot's footprint (Spot, 1.1 x 0.5 m), body x and y,
/// metres: what the world collides, and what the actor's planner and
/// safety layer keep clear of the railings.
pub const ROBOT_HALF_M: [f64; 2] = [0.55, 0.25];
/// From the chair's centre back to its backrest, where the hand grips it
/// and where the reward server places the backrest's points, metres.
pub const CHAIR_BACK_OFFSET_M: f64 = 0.22;

/// Which objects the playpen holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum SceneKind {
    /// A chair to move and a table (chair-tablecorner, chair-tablemiddle).
    #[default]
    Chair,
    /// A dustpan lying on the floor.
    Dustpan,
    /// A paper bag, the sweeper's broom, and a second robot.
    Sweep,
}

impl SceneKind {
    /// The name used in `WorldService.Reset`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Chair => "chair",
            Self::Dustpan => "dustpan",
            Self::Sweep => "sweep",
        }
    }

    /// The scene called `name`.
    pub fn from_name(name: &str) -> Option<Self> {
        [Self::Chair, Self::Dustpan, Self::Sweep]
            .into_iter()
            .find(|s| s.name() == name)
    }
}

/// Where the table stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum TablePlacement {
    /// No table.
    #[default]
    None,
    /// In the pen's far corner.
    Corner,
    /// In the middle of the pen.
    Middle,
}

/// How simulated time advances.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum StepMode {
    /// Time waits for nobody and for no wall clock: a `Command` or
    /// `NavigateTo` steps the world (for every robot) until its motion has
    /// run, as fast as the CPU allows, and returns; while no request needs
    /// time, the world stands still (an actor waiting for the learner does
    /// not see the world move). `Step` also works. The same motion, physics
    /// and outcomes as `realtime`, produced faster.
    #[default]
    Fast,
    /// A physics thread steps the world in real time times `speedup`;
    /// `Command` and `NavigateTo` return once their motion has run.
    Realtime,
    /// Time stands still until `WorldService.Step`; commands only set what
    /// the next steps execute. Same seed + same calls = same observations.
    Lockstep,
}

/// Noise knobs for the reward pipeline.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NoiseConfig {
    /// Standard deviation of Gaussian depth noise, metres.
    pub depth_noise_m: f64,
    /// Look-alike objects (same colours as the task objects) outside the pen.
    pub clutter: bool,
    /// Depth of the sunlight change: 0 constant, 1 from full to dark.
    pub lighting_amplitude: f64,
    /// Period of the sunlight change, simulated seconds.
    pub lighting_period_s: f64,
    /// Whether robots are drawn (and so occlude objects) in the cameras.
    pub robots_occlude: bool,
    /// Probability that a reachable grasp still fails (exercises retries).
    pub grasp_failure_prob: f64,
}

impl Default for NoiseConfig {
    fn default() -> Self {
        Self {
            depth_noise_m: 0.0,
            clutter: false,
            lighting_amplitude: 0.0,
            lighting_period_s: 600.0,
            robots_occlude: true,
            grasp_failure_prob: 0.0,
        }
    }
}

/// The `[bridge]` section.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BridgeConfig {
    /// The scene.
    pub scene: SceneKind,
    /// Where the table stands (chair scenes).
    pub table: TablePlacement,
    /// gRPC address the bridge listens on.
    pub listen: String,
    /// How time advances.
    pub mode: StepMode,
    /// Simulated seconds per wall second in real-time mode.
    pub speedup: f64,
    /// Physics steps per simulated second.
    pub physics_hz: f64,
    /// Simulated seconds one `Command` runs for.
    pub control_dt_s: f64,
    /// The base's speed limit, metres per second (each axis).
    pub max_speed_mps: f64,
    /// The base's yaw-rate limit, radians per second.
    pub max_yaw_rate_rps: f64,
    /// The hand's speed limit, metres per second.
    pub max_hand_speed_mps: f64,
    /// Closest a robot's footprint may come to a railing, metres.
    pub railing_margin_m: f64,
    /// Ego camera images are `ego_px` x `ego_px`.
    pub ego_px: u32,
    /// The third-person camera's images are this size.
    pub third_person_px: u32,
    /// Seed of the initial scene and of every noise source.
    pub seed: u64,
    /// Noise knobs.
    pub noise: NoiseConfig,
}

impl Default for BridgeConfig {
    fn default() -> Self {
        Self {
            scene: SceneKind::Chair,
            table: TablePlacement::None,
            listen: "127.0.0.1:50061".into(),
            mode: StepMode::Fast,
            speedup: 1.0,
            physics_hz: 60.0,
            control_dt_s: 0.5,
            max_speed_mps: 0.6,
            max_yaw_rate_rps: 1.0,
            max_hand_speed_mps: 1.5,
            railing_margin_m: 0.05,
            ego_px: 64,
            third_person_px: 64,
            seed: 0,
            noise: NoiseConfig::default(),
        }
    }
}

/// Smallest and largest image side the renderer produces.
pub const IMAGE_PX_RANGE: std::ops::RangeInclusive<u32> = 8..=512;

impl BridgeConfig {
    /// Checks every field; `path` names the file in errors.
    pub fn validate(&self, path: &Path) -> Result<(), ConfigError> {
        let bad = |key, value: f64, reason| Err(invalid(path, "bridge", key, value, reason));
        let within = |v: f64, lo: f64, hi: f64| v.is_finite() && v >= lo && v <= hi;
        if !within(self.speedup, 0.01, 1000.0) {
            return bad("speedup", self.speedup, "must be within 0.01..=1000");
        }
        if !within(self.physics_hz, 10.0, 2000.0) {
            return bad("physics_hz", self.physics_hz, "must be within 10..=2000");
        }
        if !within(self.control_dt_s, 1.0 / self.physics_hz, 10.0) {
            return bad(
                "control_dt_s",
                self.control_dt_s,
                "must be at least one physics step and at most 10 s",
            );
        }
        for (key, value) in [
            ("max_speed_mps", self.max_speed_mps),
            ("max_yaw_rate_rps", self.max_yaw_rate_rps),
            ("max_hand_speed_mps", self.max_hand_speed_mps),
        ] {
            if !within(value, 1e-3, 5.0) {
                return bad(key, value, "must be within 0.001..=5");
            }
        }
        if !within(self.railing_margin_m, 0.0, 0.5) {
            return bad(
                "railing_margin_m",
                self.railing_margin_m,
                "must be within 0..=0.5",
            );
        }
        for (key, value) in [
            ("ego_px", self.ego_px),
            ("third_person_px", self.third_person_px),
        ] {
            if !IMAGE_PX_RANGE.contains(&value) {
                return Err(invalid(
                    path,
                    "bridge",
                    key,
                    value,
                    "must be within 8..=512",
                ));
            }
        }
        if self.listen.parse::<std::net::SocketAddr>().is_err() {
            return Err(invalid(
                path,
                "bridge",
                "listen",
                &self.listen,
                "must be an address such as 127.0.0.1:50061",
            ));
        }
        let noise = &self.noise;
        if !within(noise.depth_noise_m, 0.0, 0.5) {
            return bad(
                "noise.depth_noise_m",
                noise.depth_noise_m,
                "must be within 0..=0.5",
            );
        }
        if !within(noise.lighting_amplitude, 0.0, 1.0) {
            return bad(
                "noise.lighting_amplitude",
                noise.lighting_amplitude,
                "must be within 0..=1",
            );
        }
        if !within(noise.lighting_period_s, 1.0, 1e7) {
            return bad(
                "noise.lighting_period_s",
                noise.lighting_period_s,
                "must be within 1..=1e7",
            );
        }
        if !within(noise.grasp_failure_prob, 0.0, 1.0) {
            return bad(
                "noise.grasp_failure_prob",
                noise.grasp_failure_prob,
                "must be within 0..=1",
            );
        }
        Ok(())
    }

    /// Seconds of one physics step.
    pub fn physics_dt(&self) -> f64 {
        1.0 / self.physics_hz
    }
}
