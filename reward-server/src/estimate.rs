//! One object-state estimate from RGB-D frames: segment with the colour
//! backend, back-project each region, refuse regions below the threshold,
//! outside the pen or inside an exclusion zone (each refusal reported with
//! its reason), and keep the best remaining one.

use crate::colour::ColourModels;
use nalgebra::Isometry3;

use crate::colour::{Detection, SegmentError, segment};
use crate::config::{RewardConfig, RewardTask};
use crate::geometry::{GeometryError, Intrinsics, ObjectState, masked_points, object_state};

/// One camera's frame.
#[derive(Debug, Clone, Copy)]
pub struct RgbdFrame<'a> {
    /// Camera name (for diagnostics).
    pub camera: &'a str,
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Row-major RGB bytes.
    pub rgb: &'a [u8],
    /// Row-major depth along the optical axis, metres.
    pub depth_m: &'a [f32],
    /// Pinhole intrinsics.
    pub intrinsics: Intrinsics,
    /// The camera's pose in the playpen frame.
    pub camera_in_world: Isometry3<f64>,
}

/// A box (x0, y0, x1, y1) in pixels, exclusive upper bounds.
pub type PixelBox = (usize, usize, usize, usize);

/// The region taken as the object.
#[derive(Debug, Clone, PartialEq)]
pub struct Accepted {
    /// Camera it was seen in.
    pub camera: String,
    /// Its box.
    pub bbox: PixelBox,
    /// Its score.
    pub score: f64,
    /// Its pixels.
    pub area: usize,
    /// Its mask over its box (row-major, 1 inside).
    pub mask: Vec<u8>,
    /// The state estimated from it.
    pub state: ObjectState,
}

/// Why a region was not taken as the object.
#[derive(Debug, Clone, PartialEq)]
pub enum RejectReason {
    /// Its score is below the prompt's threshold.
    BelowThreshold,
    /// Too few pixels with depth to estimate a state.
    TooFewPoints,
    /// Its centroid lies outside the pen polygon.
    OutsidePen,
    /// Its centroid lies in an exclusion zone.
    InExclusionZone,
    /// Another detection scored higher.
    NotBest,
}

impl RejectReason {
    /// Its name on the wire.
    pub fn as_str(&self) -> &'static str {
        match self {
            Self::BelowThreshold => "below the prompt's threshold",
            Self::TooFewPoints => "too few points with depth",
            Self::OutsidePen => "outside the pen",
            Self::InExclusionZone => "in an exclusion zone",
            Self::NotBest => "another detection scored higher",
        }
    }
}

/// A region that was refused.
#[derive(Debug, Clone, PartialEq)]
pub struct Rejected {
    /// Camera it was seen in.
    pub camera: String,
    /// Its box.
    pub bbox: PixelBox,
    /// Its score.
    pub score: f64,
    /// Its floor position, when one could be estimated.
    pub position_m: Option<(f64, f64)>,
    /// Its mask over its box (row-major, 1 inside); empty where the
    /// detector made none (a score below the threshold).
    pub mask: Vec<u8>,
    /// Why.
    pub reason: RejectReason,
}

/// The outcome of one estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// The region taken as the object, if any.
    pub accepted: Option<Accepted>,
    /// Every refused region, with its reason.
    pub rejected: Vec<Rejected>,
}

/// Why frames could not be evaluated at all.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EstimateError {
    /// No frame was given.
    #[error("frames: no frame given")]
    NoFrames,
    /// A frame's image is unusable.
    #[error("frames[{camera}].rgb: {source}")]
    Image {
        /// Camera name.
        camera: String,
        /// What is wrong.
        source: SegmentError,
    },
    /// A frame's depth or intrinsics are unusable.
    #[error("frames[{camera}]: {source}")]
    Geometry {
        /// Camera name.
        camera: String,
        /// What is wrong.
        source: GeometryError,
    },
    /// The prompt has no colour model for the colour backend.
    #[error("prompt {} has no colour model in [reward.colours]", protocol::quote(.prompt))]
    NoColourModel {
        /// The prompt.
        prompt: String,
    },
}

/// Estimates the prompted object's state from `frames` with the colour
/// backend.
pub fn estimate(
    config: &RewardConfig,
    frames: &[RgbdFrame<'_>],
) -> Result<Estimate, EstimateError> {
    let model = config
        .colour_model()
        .ok_or_else(|| EstimateError::NoColourModel {
            prompt: config.prompt.clone(),
        })?;
    let mut detections = Vec::with_capacity(frames.len());
    for frame in frames {
        let regions = segment(
            frame.rgb,
            frame.width,
            frame.height,
            &model,
            config.min_area_px,
            None,
        )
        .map_err(|source| EstimateError::Image {
            camera: frame.camera.to_owned(),
            source,
        })?;
        detections.push(regions);
    }
    estimate_with(config, frames, &detections)
}

/// Estimates the object's state from `frames` and the backend's
/// `detections` of each frame.
pub fn estimate_with(
    config: &RewardConfig,
    frames: &[RgbdFrame<'_>],
    detections: &[Vec<Detection>],
) -> Result<Estimate, EstimateError> {
    if frames.is_empty() {
        return Err(EstimateError::NoFrames);
    }
    let mut best: Option<Accepted> = None;
    let mut rejected = Vec::new();
    for (frame, regions) in frames.iter().zip(detections) {
        let camera = frame.camera.to_owned();
        frame
            .intrinsics
            .validate()
            .map_err(|source| EstimateError::Geometry {
                camera: camera.clone(),
                source: source.into(),
            })?;
        for region in regions {
            let mask = || box_mask(&region.mask, frame.width, region.bbox);
            let reject = |reason, position_m| Rejected {
                camera: camera.clone(),
                bbox: region.bbox,
                score: region.score,
                position_m,
                mask: mask(),
                reason,
            };
            if region.score < config.threshold {
                rejected.push(reject(RejectReason::BelowThreshold, None));
                continue;
            }
            let points = masked_points(
                &region.mask,
                frame.depth_m,
                frame.width,
                &frame.intrinsics,
                &frame.camera_in_world,
            )
            .map_err(|source| EstimateError::Geometry {
                camera: camera.clone(),
                source,
            })?;
            let Some(state) = task_state(config, &points) else {
                rejected.push(reject(RejectReason::TooFewPoints, None));
                continue;
            };
            let (x, y) = (state.centroid.x, state.centroid.y);
            if !config.in_pen(x, y) {
                rejected.push(reject(RejectReason::OutsidePen, Some((x, y))));
                continue;
            }
            if config.exclusion_zones.iter().any(|z| z.contains(x, y)) {
                rejected.push(reject(RejectReason::InExclusionZone, Some((x, y))));
                continue;
            }
            // The most confident mass wins: score times pixels, so a
            // speck of the object's colour (a chair leg seen between a
            // robot's legs) does not beat the object itself.
            let mass = |score: f64, area: usize| score * area as f64;
            let better = best
                .as_ref()
                .is_none_or(|b| mass(region.score, region.area) > mass(b.score, b.area));
            if better {
                if let Some(previous) = best.take() {
                    rejected.push(Rejected {
                        camera: previous.camera,
                        bbox: previous.bbox,
                        score: previous.score,
                        position_m: Some((previous.state.centroid.x, previous.state.centroid.y)),
                        mask: previous.mask,
                        reason: RejectReason::NotBest,
                    });
                }
                best = Some(Accepted {
                    camera: camera.clone(),
                    bbox: region.bbox,
                    score: region.score,
                    area: region.area,
                    mask: mask(),
                    state,
                });
            } else {
                rejected.push(reject(RejectReason::NotBest, Some((x, y))));
            }
        }
    }
    Ok(Estimate {
        accepted: best,
        rejected,
    })
}

/// `mask` (a whole frame `width` wide) within `bbox`, row-major, 1
/// inside; empty for an empty mask.
fn box_mask(mask: &[bool], width: usize, bbox: PixelBox) -> Vec<u8> {
    if mask.is_empty() {
        return Vec::new();
    }
    let (x0, y0, x1, y1) = bbox;
    (y0..y1)
        .flat_map(|y| (x0..x1).map(move |x| u8::from(mask[y * width + x])))
        .collect()
}

/// The object's state from its points, by the task's object model:
/// - chair: the backrest (points at least `chair_back_min_height_m` high)
///   is a slab across the chair; its principal axis gives the chair's
///   sideways axis, the seat's points say which way is forward (a full
///   angle: the backrest breaks the seat's symmetry), and the centre is the
///   middle of the points' extent along those two axes, searched from
///   `chair_back_offset_m` ahead of the backrest's middle;
/// - sweeping: the bag's top face, so the visible sides do not pull the
///   centroid towards the camera;
/// - dustpan: all points; the named part's height is the top quantile.
pub fn task_state(config: &RewardConfig, points: &[nalgebra::Point3<f64>]) -> Option<ObjectState> {
    let all = object_state(points, config.trim_keep, 0.95)?;
    match config.task {
        RewardTask::Dustpan => Some(all),
        RewardTask::Sweep => {
            let top: Vec<_> = points
                .iter()
                .copied()
                .filter(|p| p.z >= all.height_m - 0.05)
                .collect();
            let face = object_state(&top, config.trim_keep, 0.95).unwrap_or(all);
            Some(ObjectState {
                height_m: all.height_m,
                points: all.points,
                ..face
            })
        }
        RewardTask::Chair => {
            let back: Vec<_> = points
                .iter()
                .copied()
                .filter(|p| p.z >= config.chair_back_min_height_m)
                .collect();
            let seat: Vec<_> = points
                .iter()
                .copied()
                .filter(|p| p.z < config.chair_back_min_height_m - 0.04)
                .collect();
            let Some(b) = object_state(&back, config.trim_keep, 0.95) else {
                return Some(all);
            };
            // Forward is across the backrest's axis, towards the seat.
            let (s, c) = b.yaw_rad.sin_cos();
            let mut normal = nalgebra::Vector2::new(-s, c);
            let seat_mid = object_state(&seat, config.trim_keep, 0.5)
                .map(|st| st.centroid)
                .unwrap_or(all.centroid);
            if (seat_mid - b.centroid).dot(&normal) < 0.0 {
                normal = -normal;
            }
            // The centre: the middle of the points' extent along the
            // chair's two axes (the seat's edges and the backrest bound
            // it), robust to the part of the chair the camera cannot see.
            let across = nalgebra::Vector2::new(-normal.y, normal.x);
            let origin = b.centroid + normal * config.chair_back_offset_m;
            let mid = |axis: nalgebra::Vector2<f64>| {
                let mut v: Vec<f64> = points
                    .iter()
                    .map(|p| (nalgebra::Point2::new(p.x, p.y) - origin).dot(&axis))
                    .collect();
                v.sort_by(f64::total_cmp);
                let q = |f: f64| v[((v.len() - 1) as f64 * f).round() as usize];
                0.5 * (q(0.02) + q(0.98))
            };
            let centre = origin + normal * mid(normal) + across * mid(across);
            Some(ObjectState {
                centroid: centre,
                yaw_rad: normal.y.atan2(normal.x),
                height_m: all.height_m,
                points: all.points,
                directed: true,
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{ColourEntry, Zone};
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    const W: usize = 200;
    const H: usize = 160;

    /// A camera 5 m above (3, 2.5) looking straight down, f = 100 px: one
    /// pixel is 5 cm of floor; u grows with world x, v against world y.
    fn overhead() -> (Intrinsics, Isometry3<f64>) {
        let k = Intrinsics {
            fx: 100.0,
            fy: 100.0,
            cx: 100.0,
            cy: 80.0,
        };
        let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        (
            k,
            Isometry3::from_parts(Translation3::new(3.0, 2.5, 5.0), down),
        )
    }

    fn pixel_of(x: f64, y: f64) -> (usize, usize) {
        (
            (100.0 + (x - 3.0) * 20.0) as usize,
            (80.0 - (y - 2.5) * 20.0) as usize,
        )
    }

    fn config() -> RewardConfig {
        let mut c = RewardConfig {
            prompt: "bag".to_owned(),
            threshold: 0.1,
            exclusion_zones: vec![Zone {
                x0_m: 2.5,
                y0_m: 2.0,
                x1_m: 3.5,
                y1_m: 3.0,
            }],
            ..RewardConfig::default()
        };
        c.colours.insert(
            "bag".to_owned(),
            ColourEntry {
                hue_from_deg: 25.0,
                hue_to_deg: 45.0,
                min_saturation: 0.4,
                min_value: 0.3,
            },
        );
        c
    }

    #[test]
    fn only_the_object_inside_the_pen_and_outside_the_zones_is_taken() {
        // Orange blobs (6x6 px = 30 cm) at: (1.5, 1.0) in the pen; (7.0, 1.0)
        // beyond the railings; (3.0, 2.5) in the exclusion zone.
        let blobs = [(1.5, 1.0), (7.0, 1.0), (3.0, 2.5)];
        let mut rgb = vec![90u8; W * H * 3];
        for (x, y) in blobs {
            let (u, v) = pixel_of(x, y);
            for dv in 0..6 {
                for du in 0..6 {
                    let i = ((v + dv - 3) * W + (u + du - 3)) * 3;
                    rgb[i..i + 3].copy_from_slice(&[230, 140, 30]);
                }
            }
        }
        let depth = vec![5.0f32; W * H];
        let (k, pose) = overhead();
        let frame = RgbdFrame {
            camera: "third_person",
            width: W,
            height: H,
            rgb: &rgb,
            depth_m: &depth,
            intrinsics: k,
            camera_in_world: pose,
        };
        let est = estimate(&config(), &[frame]).expect("estimate");
        let state = est.accepted.expect("the bag in the pen").state;
        assert!((state.centroid.x - 1.5).abs() < 0.05, "{state:?}");
        assert!((state.centroid.y - 1.0).abs() < 0.05, "{state:?}");
        let reasons: Vec<&RejectReason> = est.rejected.iter().map(|r| &r.reason).collect();
        assert_eq!(est.rejected.len(), 2, "{reasons:?}");
        assert!(reasons.contains(&&RejectReason::OutsidePen));
        assert!(reasons.contains(&&RejectReason::InExclusionZone));
        let outside = est
            .rejected
            .iter()
            .find(|r| r.reason == RejectReason::OutsidePen)
            .and_then(|r| r.position_m)
            .expect("position");
        assert!((outside.0 - 7.0).abs() < 0.05);
    }

    #[test]
    fn bad_frames_are_named() {
        let (k, pose) = overhead();
        let rgb = vec![0u8; 10];
        let depth = vec![1.0f32; W * H];
        let frame = RgbdFrame {
            camera: "ego_front_left",
            width: W,
            height: H,
            rgb: &rgb,
            depth_m: &depth,
            intrinsics: k,
            camera_in_world: pose,
        };
        let msg = estimate(&config(), &[frame])
            .expect_err("short rgb")
            .to_string();
        assert!(msg.contains("frames[ego_front_left].rgb"), "{msg}");
        assert_eq!(estimate(&config(), &[]), Err(EstimateError::NoFrames));
        let no_model = RewardConfig {
            prompt: "chair".to_owned(),
            ..RewardConfig::default()
        };
        assert!(matches!(
            estimate(&no_model, &[frame]),
            Err(EstimateError::NoColourModel { .. })
        ));
    }
}
