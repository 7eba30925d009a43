//! The `[observation]` section of a task file: what one step's observation
//! holds, which fixes the transition layout both actors and the learner use.

use std::path::Path;

use serde::Deserialize;

use crate::config::{ConfigError, invalid};
use crate::transition::{FrameLayout, FrameSource, FrameSourceDesc};
use crate::{MAX_ACTION_DIM, MAX_FRAME_SOURCES, MAX_OBS_DIM};

/// Which observation set a run uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum ObservationProfile {
    /// Vectors only (body pose, hand pose, goal, estimated object state).
    #[default]
    State,
    /// The paper's image set plus vectors.
    Pixels,
    /// Vectors without the object: body pose, hand pose and goal, no
    /// estimated object state and no images. An ablation: the paper's
    /// policies find the object in their images, and this profile shows
    /// what a policy does that is not told where the object is.
    Proprio,
}

impl ObservationProfile {
    /// The profile called `name` (`state`, `pixels` or `proprio`), as
    /// configs spell it.
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "state" => Some(Self::State),
            "pixels" => Some(Self::Pixels),
            "proprio" => Some(Self::Proprio),
            _ => None,
        }
    }

    /// Whether the vector observation gives the estimated object state
    /// (every profile but `proprio`).
    pub fn sees_object(self) -> bool {
        self != Self::Proprio
    }
}

/// The `[observation]` section.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ObservationConfig {
    /// State-only or with images.
    pub profile: ObservationProfile,
    /// Length of the vector observation.
    pub vector_dim: usize,
    /// Length of the action.
    pub action_dim: usize,
    /// Image sources in the `pixels` profile, by name (see [`FrameSource::name`]).
    pub sources: Vec<String>,
    /// Square size of the egocentric images, pixels.
    pub image_px: u16,
    /// Square size of the third-person images (current and goal), pixels.
    pub third_person_px: u16,
    /// Frames stacked per per-step source (the goal image is not stacked).
    pub frame_stack: usize,
}

impl Default for ObservationConfig {
    fn default() -> Self {
        Self {
            profile: ObservationProfile::State,
            vector_dim: 13,
            action_dim: 5,
            sources: vec![
                "ego_front_left".into(),
                "ego_front_right".into(),
                "third_person".into(),
                "third_person_goal".into(),
            ],
            image_px: 64,
            third_person_px: 64,
            frame_stack: 3,
        }
    }
}

impl ObservationConfig {
    /// Checks ranges and source names; `path` names the file in errors.
    pub fn validate(&self, path: &Path) -> Result<(), ConfigError> {
        let invalid =
            |key, value: String, reason| Err(invalid(path, "observation", key, value, reason));
        if !(1..=MAX_OBS_DIM).contains(&self.vector_dim) {
            return invalid(
                "vector_dim",
                self.vector_dim.to_string(),
                "must be within 1..=48",
            );
        }
        if !(1..=MAX_ACTION_DIM).contains(&self.action_dim) {
            return invalid(
                "action_dim",
                self.action_dim.to_string(),
                "must be within 1..=8",
            );
        }
        if !(1..=8).contains(&self.frame_stack) {
            return invalid(
                "frame_stack",
                self.frame_stack.to_string(),
                "must be within 1..=8",
            );
        }
        if !(8..=512).contains(&self.image_px) {
            return invalid(
                "image_px",
                self.image_px.to_string(),
                "must be within 8..=512",
            );
        }
        if !(8..=512).contains(&self.third_person_px) {
            return invalid(
                "third_person_px",
                self.third_person_px.to_string(),
                "must be within 8..=512",
            );
        }
        if self.sources.len() > MAX_FRAME_SOURCES {
            return invalid(
                "sources",
                format!("{:?}", self.sources),
                "holds more sources than a transition can carry",
            );
        }
        for name in &self.sources {
            if FrameSource::from_name(name).is_none() {
                return invalid(
                    "sources",
                    format!("{name:?}"),
                    "unknown source; known: ego_front_left, ego_front_right, third_person, third_person_goal",
                );
            }
        }
        Ok(())
    }

    /// This section with a `--profile` override applied, if one was given.
    pub fn with_profile(mut self, profile: Option<ObservationProfile>) -> Self {
        if let Some(profile) = profile {
            self.profile = profile;
        }
        self
    }

    /// The frames each transition carries in this profile.
    pub fn frame_layout(&self) -> FrameLayout {
        match self.profile {
            ObservationProfile::State | ObservationProfile::Proprio => FrameLayout::empty(),
            ObservationProfile::Pixels => {
                let descs: Vec<FrameSourceDesc> = self
                    .sources
                    .iter()
                    .filter_map(|name| FrameSource::from_name(name))
                    .map(|source| {
                        let px = match source {
                            FrameSource::EgoFrontLeft | FrameSource::EgoFrontRight => self.image_px,
                            FrameSource::ThirdPerson | FrameSource::ThirdPersonGoal => {
                                self.third_person_px
                            }
                        };
                        FrameSourceDesc::new(source, px, px, 3)
                    })
                    .collect();
                // Validated sources and sizes always form a layout.
                FrameLayout::new(&descs).unwrap_or_default()
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::parse_section;

    fn parse(text: &str) -> Result<ObservationConfig, ConfigError> {
        let path = Path::new("fixture.toml");
        let c: ObservationConfig = parse_section(path, text, "observation")?;
        c.validate(path)?;
        Ok(c)
    }

    #[test]
    fn a_profile_override_is_applied_and_unknown_names_are_refused() {
        let c = parse("[observation]\nprofile = \"state\"\nvector_dim = 20\n").expect("valid");
        let pixels = c
            .clone()
            .with_profile(ObservationProfile::from_name("pixels"));
        assert_eq!(pixels.profile, ObservationProfile::Pixels);
        assert_eq!(pixels.frame_layout().sources().len(), 4);
        assert_eq!(c.clone().with_profile(None), c);
        // The command lines parse `--profile` into the enum (clap names a
        // bad value and the choices); a config spelling is refused too.
        assert_eq!(ObservationProfile::from_name("rgbd"), None);
        let err = parse("[observation]\nprofile = \"rgbd\"\n").expect_err("unknown");
        assert!(err.to_string().contains("rgbd"), "{err}");
    }

    #[test]
    fn state_profile_has_no_frames() {
        let c = parse("[observation]\nprofile = \"state\"\nvector_dim = 20\n").expect("valid");
        assert_eq!(c.frame_layout().sources().len(), 0);
        assert_eq!(c.vector_dim, 20);
    }

    #[test]
    fn the_proprio_profile_has_no_frames_and_hides_the_object() {
        let c = parse("[observation]\nprofile = \"proprio\"\n").expect("valid");
        assert_eq!(c.profile, ObservationProfile::Proprio);
        assert_eq!(c.frame_layout().sources().len(), 0);
        assert!(!c.profile.sees_object());
        assert!(ObservationProfile::State.sees_object());
        assert!(ObservationProfile::Pixels.sees_object());
    }

    #[test]
    fn pixels_profile_lays_out_every_source() {
        let c =
            parse("[observation]\nprofile = \"pixels\"\nimage_px = 128\nthird_person_px = 256\n")
                .expect("valid");
        let layout = c.frame_layout();
        assert_eq!(layout.sources().len(), 4);
        assert_eq!(layout.step_bytes(), 2 * 128 * 128 * 3 + 256 * 256 * 3);
        assert_eq!(layout.goal_bytes(), 256 * 256 * 3);
    }

    #[test]
    fn bad_values_name_the_key() {
        let msg = parse("[observation]\nsources = [\"rear\"]\n")
            .expect_err("unknown source")
            .to_string();
        assert!(msg.contains("sources = \"rear\""), "{msg}");
        let msg = parse("[observation]\nprofile = \"lidar\"\n")
            .expect_err("unknown profile")
            .to_string();
        assert!(msg.contains("lidar"), "{msg}");
        let msg = parse("[observation]\naction_dim = 0\n")
            .expect_err("zero")
            .to_string();
        assert!(msg.contains("action_dim = 0"), "{msg}");
    }
}
