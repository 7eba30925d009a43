//! The classical colour segmenter of the simulated playpen: a prompt names
//! a colour model (from config), pixels are thresholded in HSV, connected
//! regions become detections with a box, a score and a mask. It sees only
//! pixels, never the simulator's ground truth.

use std::collections::BTreeMap;

use taskfile::reward::{ColourEntry, RewardConfig};

/// A colour in HSV: hue in degrees (a range that may wrap past 360), and
/// minimum saturation and value in 0..=1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ColourModel {
    /// Lowest hue, degrees.
    pub hue_from_deg: f64,
    /// Highest hue, degrees (less than `hue_from_deg` when the range wraps through red).
    pub hue_to_deg: f64,
    /// Minimum saturation.
    pub min_saturation: f64,
    /// Minimum value (brightness).
    pub min_value: f64,
}

impl ColourModel {
    /// Whether an RGB pixel matches.
    pub fn matches(&self, rgb: [u8; 3]) -> bool {
        let (h, s, v) = hsv(rgb);
        let in_hue = if self.hue_from_deg <= self.hue_to_deg {
            (self.hue_from_deg..=self.hue_to_deg).contains(&h)
        } else {
            h >= self.hue_from_deg || h <= self.hue_to_deg
        };
        in_hue && s >= self.min_saturation && v >= self.min_value
    }
}

impl From<&ColourEntry> for ColourModel {
    fn from(c: &ColourEntry) -> Self {
        Self {
            hue_from_deg: c.hue_from_deg,
            hue_to_deg: c.hue_to_deg,
            min_saturation: c.min_saturation,
            min_value: c.min_value,
        }
    }
}

/// The colour models a `[reward]` section configures.
pub trait ColourModels {
    /// Every configured colour model, by prompt.
    fn colour_models(&self) -> BTreeMap<String, ColourModel>;
    /// The colour model of the prompt, if configured.
    fn colour_model(&self) -> Option<ColourModel>;
}

impl ColourModels for RewardConfig {
    fn colour_models(&self) -> BTreeMap<String, ColourModel> {
        self.colours
            .iter()
            .map(|(prompt, c)| (prompt.clone(), ColourModel::from(c)))
            .collect()
    }

    fn colour_model(&self) -> Option<ColourModel> {
        self.colours.get(&self.prompt).map(ColourModel::from)
    }
}

/// Hue (degrees), saturation and value of an RGB pixel.
pub fn hsv(rgb: [u8; 3]) -> (f64, f64, f64) {
    let [r, g, b] = rgb.map(|c| f64::from(c) / 255.0);
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let delta = max - min;
    let hue = if delta == 0.0 {
        0.0
    } else if max == r {
        60.0 * ((g - b) / delta).rem_euclid(6.0)
    } else if max == g {
        60.0 * ((b - r) / delta + 2.0)
    } else {
        60.0 * ((r - g) / delta + 4.0)
    };
    let saturation = if max == 0.0 { 0.0 } else { delta / max };
    (hue, saturation, max)
}

/// One connected region of matching pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// Box as (x0, y0, x1, y1), pixels, exclusive upper bounds.
    pub bbox: (usize, usize, usize, usize),
    /// Colour confidence in 0..=1: the region's mean saturation margin
    /// above the model's minimum, `(s - s_min) / (1 - s_min)` (a vivid
    /// match scores high, a washed-out one low; shading does not change it).
    pub score: f64,
    /// Pixels in the region.
    pub area: usize,
    /// Per-pixel mask of the whole image.
    pub mask: Vec<bool>,
}

/// The most regions one image yields (the largest ones): the segmenter's
/// mask budget. A scene has a handful of objects of one colour; beyond
/// that, an image is noise or an attack.
pub const MAX_REGIONS: usize = 16;

/// Why an image cannot be segmented.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SegmentError {
    /// The image has no pixels.
    #[error("image is empty ({width}x{height})")]
    Empty {
        /// Width.
        width: usize,
        /// Height.
        height: usize,
    },
    /// The byte count is not width x height x 3.
    /// The deadline passed before the work was done.
    #[error("the deadline passed before the image was segmented")]
    Late,
    #[error("rgb has {got} bytes, a {width}x{height} RGB image needs {expected}")]
    Size {
        /// Width.
        width: usize,
        /// Height.
        height: usize,
        /// Needed.
        expected: usize,
        /// Given.
        got: usize,
    },
}

/// Pixels the segmenter labels between two looks at its deadline.
const DEADLINE_EVERY_PX: usize = 1 << 16;

/// Regions of `rgb` (row-major RGB, `width` x `height`) matching `model`,
/// with at least `min_area` pixels, largest first. With `until`, the work
/// stops (an error) once that instant has passed: an answer nobody waits
/// for any more costs no more CPU.
pub fn segment(
    rgb: &[u8],
    width: usize,
    height: usize,
    model: &ColourModel,
    min_area: usize,
    until: Option<std::time::Instant>,
) -> Result<Vec<Detection>, SegmentError> {
    let late = || until.is_some_and(|t| std::time::Instant::now() > t);
    if width == 0 || height == 0 {
        return Err(SegmentError::Empty { width, height });
    }
    let expected = width * height * 3;
    if rgb.len() != expected {
        return Err(SegmentError::Size {
            width,
            height,
            expected,
            got: rgb.len(),
        });
    }
    let hits: Vec<bool> = rgb
        .chunks_exact(3)
        .map(|p| model.matches([p[0], p[1], p[2]]))
        .collect();
    // One label image and one summary per region; masks only for the
    // regions kept, so an image of a million specks (a checkerboard of the
    // prompt's colour) costs two image-sized buffers, not one per speck.
    let mut label = vec![u32::MAX; hits.len()];
    let mut regions: Vec<(u32, Detection)> = Vec::new();
    let mut stack = Vec::new();
    let span = (1.0 - model.min_saturation).max(1e-9);
    let mut next_id = 0u32;
    let mut labelled = 0usize;
    for start in 0..hits.len() {
        if start.is_multiple_of(DEADLINE_EVERY_PX) && late() {
            return Err(SegmentError::Late);
        }
        if !hits[start] || label[start] != u32::MAX {
            continue;
        }
        let id = next_id;
        next_id += 1;
        label[start] = id;
        stack.push(start);
        let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
        let (mut area, mut margin) = (0usize, 0.0f64);
        while let Some(i) = stack.pop() {
            area += 1;
            labelled += 1;
            if labelled.is_multiple_of(DEADLINE_EVERY_PX) && late() {
                return Err(SegmentError::Late);
            }
            let (_, sat, _) = hsv([rgb[i * 3], rgb[i * 3 + 1], rgb[i * 3 + 2]]);
            margin += ((sat - model.min_saturation) / span).clamp(0.0, 1.0);
            let (x, y) = (i % width, i / width);
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x + 1), y1.max(y + 1));
            let neighbours = [
                (x > 0).then(|| i - 1),
                (x + 1 < width).then(|| i + 1),
                (y > 0).then(|| i - width),
                (y + 1 < height).then(|| i + width),
            ];
            for n in neighbours.into_iter().flatten() {
                if hits[n] && label[n] == u32::MAX {
                    label[n] = id;
                    stack.push(n);
                }
            }
        }
        if area < min_area {
            continue;
        }
        regions.push((
            id,
            Detection {
                bbox: (x0, y0, x1, y1),
                score: margin / area as f64,
                area,
                mask: Vec::new(),
            },
        ));
    }
    // The largest first; only the first MAX_REGIONS get a mask and go on.
    regions.sort_by_key(|(_, d)| std::cmp::Reverse(d.area));
    regions.truncate(MAX_REGIONS);
    let mut detections = Vec::with_capacity(regions.len());
    for (id, mut d) in regions {
        let (x0, y0, x1, y1) = d.bbox;
        let mut mask = vec![false; hits.len()];
        for y in y0..y1 {
            for x in x0..x1 {
                let i = y * width + x;
                mask[i] = label[i] == id;
            }
        }
        d.mask = mask;
        detections.push(d);
    }
    Ok(detections)
}

#[cfg(test)]
mod tests {
    use super::*;

    const RED: ColourModel = ColourModel {
        hue_from_deg: 340.0,
        hue_to_deg: 20.0,
        min_saturation: 0.5,
        min_value: 0.3,
    };

    fn image(width: usize, height: usize, paint: impl Fn(usize, usize) -> [u8; 3]) -> Vec<u8> {
        (0..width * height)
            .flat_map(|i| paint(i % width, i / width))
            .collect()
    }

    #[test]
    fn hsv_of_known_colours() {
        assert_eq!(hsv([255, 0, 0]), (0.0, 1.0, 1.0));
        let (h, s, v) = hsv([0, 128, 0]);
        assert_eq!((h, s), (120.0, 1.0));
        assert!((v - 128.0 / 255.0).abs() < 1e-12);
        assert_eq!(hsv([100, 100, 100]).1, 0.0);
        // Hue ranges wrap through red.
        assert!(RED.matches([200, 10, 40]));
        assert!(RED.matches([200, 40, 10]));
        assert!(!RED.matches([10, 200, 40]));
        assert!(
            !RED.matches([120, 110, 110]),
            "greyish red is not saturated enough"
        );
    }

    #[test]
    fn a_red_box_on_grey_is_found_and_specks_are_dropped() {
        let rgb = image(64, 48, |x, y| {
            if (10..30).contains(&x) && (5..20).contains(&y) {
                [210, 20, 30]
            } else if (x, y) == (50, 40) || (x, y) == (51, 40) {
                [220, 10, 10] // a two-pixel speck
            } else {
                [120, 120, 120]
            }
        });
        let found = segment(&rgb, 64, 48, &RED, 10, None).expect("segment");
        assert_eq!(found.len(), 1);
        let d = &found[0];
        assert_eq!(d.bbox, (10, 5, 30, 20));
        assert_eq!(d.area, 300);
        // Saturation (210 - 20) / 210 against the model's minimum 0.5.
        let expected = ((190.0 / 210.0) - 0.5) / 0.5;
        assert!((d.score - expected).abs() < 1e-12, "{}", d.score);
        assert!(d.mask[5 * 64 + 10] && !d.mask[0]);
        assert_eq!(
            segment(&rgb, 64, 48, &RED, 1, None).expect("segment").len(),
            2
        );
    }

    #[test]
    fn bad_images_are_named() {
        assert_eq!(
            segment(&[], 0, 4, &RED, 1, None),
            Err(SegmentError::Empty {
                width: 0,
                height: 4
            })
        );
        let err = segment(&[0; 10], 2, 2, &RED, 1, None).expect_err("short");
        assert!(err.to_string().contains("needs 12"), "{err}");
    }

    #[test]
    fn work_past_its_deadline_stops() {
        let rgb = image(512, 512, |x, y| {
            if (x / 8 + y / 8) % 2 == 0 {
                [220, 30, 30]
            } else {
                [0, 0, 0]
            }
        });
        let past = std::time::Instant::now();
        std::thread::sleep(std::time::Duration::from_millis(1));
        assert_eq!(
            segment(&rgb, 512, 512, &RED, 1, Some(past)),
            Err(SegmentError::Late)
        );
        let ample = past + std::time::Duration::from_secs(600);
        assert!(segment(&rgb, 512, 512, &RED, 1, Some(ample)).is_ok());
    }
}
