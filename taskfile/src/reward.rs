//! The `[reward]` section of a task file: which task's reward, the text
//! prompt and its detection threshold (the paper's detection table), the
//! colour model each prompt stands for in the simulated playpen, the pen
//! and exclusion zones that filter detections, and the task's goal region.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Deserialize;
use shm_schemas::config::{ConfigError, invalid};

use crate::bridge::{CHAIR_BACK_OFFSET_M, PEN_X_M, PEN_Y_M};

/// Which task's reward and success criterion.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum RewardTask {
    /// Chair moving (both table placements).
    #[default]
    Chair,
    /// Dustpan stand-up.
    Dustpan,
    /// Sweeping the bag into the target rectangle.
    Sweep,
}

/// Which detection + segmentation backend serves the prompts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum BackendKind {
    /// The classical colour segmenter (the simulated playpen).
    #[default]
    Colour,
    /// TorchScript detector + mask model through tch.
    Torchscript,
    /// Another reward server's `Segment` over gRPC.
    Remote,
}

/// A colour model as written in the config.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ColourEntry {
    /// Lowest hue, degrees.
    pub hue_from_deg: f64,
    /// Highest hue, degrees (may wrap through 360).
    pub hue_to_deg: f64,
    /// Minimum saturation, 0..=1.
    pub min_saturation: f64,
    /// Minimum value, 0..=1.
    pub min_value: f64,
}

/// An axis-aligned zone of the playpen floor where detections are refused
/// (the paper's "box in the middle of the playpen").
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Zone {
    /// Lowest x, metres.
    pub x0_m: f64,
    /// Lowest y, metres.
    pub y0_m: f64,
    /// Highest x, metres.
    pub x1_m: f64,
    /// Highest y, metres.
    pub y1_m: f64,
}

impl Zone {
    /// Whether the floor point lies in the zone.
    pub fn contains(&self, x: f64, y: f64) -> bool {
        (self.x0_m..=self.x1_m).contains(&x) && (self.y0_m..=self.y1_m).contains(&y)
    }
}

/// The `[reward]` section.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardConfig {
    /// The task.
    pub task: RewardTask,
    /// The text prompt of the object of interest.
    pub prompt: String,
    /// Detections scoring below this are ignored.
    pub threshold: f64,
    /// Colour model per prompt, for the colour backend.
    pub colours: BTreeMap<String, ColourEntry>,
    /// Smallest region, in pixels, the colour backend reports.
    pub min_area_px: usize,
    /// The pen's floor, a polygon of (x, y) corners in metres.
    pub pen: Vec<[f64; 2]>,
    /// Zones where detections are refused.
    pub exclusion_zones: Vec<Zone>,
    /// Fraction of an object's points kept by the trimmed estimate.
    pub trim_keep: f64,
    /// Dustpan: the handle height that counts as standing, metres.
    pub handle_height_threshold_m: f64,
    /// Sweeping: target rectangle centre x, y (m), yaw (rad), half extents (m).
    pub target: Option<[f64; 5]>,
    /// Chair: points at least this high belong to the backrest, metres.
    pub chair_back_min_height_m: f64,
    /// Chair: from the backrest's middle to the chair's centre, metres.
    pub chair_back_offset_m: f64,
    /// Address the server listens on.
    pub listen: String,
    /// Which backend segments.
    pub backend: BackendKind,
    /// Deadline of one backend call, milliseconds.
    pub backend_timeout_ms: u64,
    /// TorchScript detector (backend = "torchscript").
    pub detector_path: Option<std::path::PathBuf>,
    /// TorchScript mask model (backend = "torchscript").
    pub mask_path: Option<std::path::PathBuf>,
    /// The remote reward server (backend = "remote"), `host:port`.
    pub remote_addr: Option<String>,
    /// PEM CA certificate of a remote that serves TLS.
    pub remote_ca_path: Option<std::path::PathBuf>,
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            task: RewardTask::Chair,
            prompt: "chair".to_owned(),
            threshold: 0.4,
            colours: BTreeMap::new(),
            min_area_px: 20,
            pen: vec![
                [0.0, 0.0],
                [PEN_X_M, 0.0],
                [PEN_X_M, PEN_Y_M],
                [0.0, PEN_Y_M],
            ],
            exclusion_zones: Vec::new(),
            trim_keep: 0.9,
            handle_height_threshold_m: 0.25,
            target: None,
            chair_back_min_height_m: 0.58,
            chair_back_offset_m: CHAIR_BACK_OFFSET_M,
            listen: "127.0.0.1:50062".to_owned(),
            backend: BackendKind::Colour,
            backend_timeout_ms: 2000,
            detector_path: None,
            mask_path: None,
            remote_addr: None,
            remote_ca_path: None,
        }
    }
}

impl RewardConfig {
    /// Checks the section; `path` names the file in errors.
    pub fn validate(&self, path: &Path) -> Result<(), ConfigError> {
        let bad = |key, value: String, reason| Err(invalid(path, "reward", key, value, reason));
        if self.prompt.trim().is_empty() {
            return bad(
                "prompt",
                format!("{:?}", self.prompt),
                "must name the object",
            );
        }
        if !(0.0..=1.0).contains(&self.threshold) {
            return bad(
                "threshold",
                self.threshold.to_string(),
                "must be within 0..=1",
            );
        }
        if !self.colours.is_empty() && !self.colours.contains_key(&self.prompt) {
            return bad(
                "colours",
                format!("{:?}", self.colours.keys().collect::<Vec<_>>()),
                "has no colour model for the prompt",
            );
        }
        if self.pen.len() < 3 || self.pen.iter().flatten().any(|v| !v.is_finite()) {
            return bad(
                "pen",
                format!("{:?}", self.pen),
                "must list at least 3 finite corners",
            );
        }
        if !(0.1..=1.0).contains(&self.trim_keep) {
            return bad(
                "trim_keep",
                self.trim_keep.to_string(),
                "must be within 0.1..=1",
            );
        }
        if self.listen.parse::<std::net::SocketAddr>().is_err() {
            return bad(
                "listen",
                self.listen.clone(),
                "must be an address such as 127.0.0.1:50062",
            );
        }
        if !(1..=600_000).contains(&self.backend_timeout_ms) {
            return bad(
                "backend_timeout_ms",
                self.backend_timeout_ms.to_string(),
                "must be within 1..=600000",
            );
        }
        if self.task == RewardTask::Sweep {
            match self.target {
                Some(t) if t.iter().all(|v| v.is_finite()) && t[3] > 0.0 && t[4] > 0.0 => {}
                other => {
                    return bad(
                        "target",
                        format!("{other:?}"),
                        "the sweep task needs [x, y, yaw, half_width, half_height] with positive extents",
                    );
                }
            }
        }
        match self.backend {
            BackendKind::Colour if self.colours.is_empty() => {
                return bad(
                    "colours",
                    "{}".to_owned(),
                    "the colour backend needs a colour model for the prompt",
                );
            }
            BackendKind::Torchscript
                if self.detector_path.is_none() || self.mask_path.is_none() =>
            {
                return bad(
                    "detector_path",
                    format!("{:?} / mask_path {:?}", self.detector_path, self.mask_path),
                    "the torchscript backend needs detector_path and mask_path",
                );
            }
            BackendKind::Remote if self.remote_addr.is_none() => {
                return bad(
                    "remote_addr",
                    "none".to_owned(),
                    "the remote backend needs remote_addr = \"host:port\"",
                );
            }
            _ => {}
        }
        Ok(())
    }

    /// Whether a floor point is inside the pen polygon (even-odd rule).
    pub fn in_pen(&self, x: f64, y: f64) -> bool {
        let mut inside = false;
        let n = self.pen.len();
        for i in 0..n {
            let [xi, yi] = self.pen[i];
            let [xj, yj] = self.pen[(i + n - 1) % n];
            if (yi > y) != (yj > y) && x < (xj - xi) * (y - yi) / (yj - yi) + xi {
                inside = !inside;
            }
        }
        inside
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shm_schemas::config::parse_section;

    fn parse(text: &str) -> Result<RewardConfig, ConfigError> {
        let path = Path::new("tasks/fixture.toml");
        let c: RewardConfig = parse_section(path, text, "reward")?;
        c.validate(path)?;
        Ok(c)
    }

    const SWEEP: &str = r#"
[reward]
task = "sweep"
prompt = "box.bag.poster.signboard.envelope.tag.clipboard.street_sign"
threshold = 0.1
target = [4.5, 1.0, 0.0, 0.5, 0.4]
exclusion_zones = [{ x0_m = 2.5, y0_m = 2.0, x1_m = 3.5, y1_m = 3.0 }]

[reward.colours]
"box.bag.poster.signboard.envelope.tag.clipboard.street_sign" = { hue_from_deg = 25.0, hue_to_deg = 45.0, min_saturation = 0.4, min_value = 0.3 }
"#;

    #[test]
    fn the_sweep_section_reads_and_filters() {
        let c = parse(SWEEP).expect("valid");
        assert_eq!(c.task, RewardTask::Sweep);
        assert_eq!(c.threshold, 0.1);
        assert!(c.colours.contains_key(&c.prompt));
        assert!(c.in_pen(1.0, 1.0));
        assert!(!c.in_pen(7.0, 1.0), "outside the railings");
        assert!(!c.in_pen(3.0, -0.1));
        assert!(c.exclusion_zones[0].contains(3.0, 2.5));
    }

    #[test]
    fn bad_sections_name_file_and_key() {
        for (text, needle) in [
            ("[reward]\nthreshold = 1.5\n", "threshold = 1.5"),
            ("[reward]\ntask = \"sweep\"\n", "target"),
            (
                "[reward]\nprompt = \"chair\"\n[reward.colours]\nbroom = { hue_from_deg = 0.0, hue_to_deg = 10.0, min_saturation = 0.5, min_value = 0.3 }\n",
                "colours",
            ),
            ("[reward]\npen = [[0.0, 0.0], [1.0, 0.0]]\n", "pen"),
            ("[reward]\npromt = \"chair\"\n", "promt"),
        ] {
            let msg = parse(text).expect_err(text).to_string();
            assert!(
                msg.contains(needle) && msg.contains("tasks/fixture.toml"),
                "{text}: {msg}"
            );
        }
    }
}
