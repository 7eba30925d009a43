//! A Spot camera's colour and registered depth as the protocol's
//! `RgbdImage`: resized to the side the observation asks for (colour by
//! area averaging, depth by the nearest pixel, so that no depth is
//! invented between an object and the floor behind it), the pinhole model
//! scaled with it, the sensor's pose in the playpen's frame.

use nalgebra::Isometry3;
use protocol::camera::Intrinsics;
use protocol::pb::common::RgbdImage;
use spot_api::image::Shot;
use tonic::Status;

/// `colour` and `depth` of the camera `name` as one frame of `px` by
/// `px` pixels; both must be square and of one size.
pub fn to_rgbd(
    name: &str,
    colour: &Shot,
    depth: &Shot,
    playpen_tform_vision: &Isometry3<f64>,
    px: u32,
    time_s: f64,
) -> Result<RgbdImage, Status> {
    let bad = |what: String| Status::internal(format!("{}: {what}", colour.source));
    let (Some(rgb), Some(depth_m)) = (&colour.rgb, &depth.depth_m) else {
        return Err(bad("no colour or no depth in the frames".to_owned()));
    };
    if colour.width != colour.height || (colour.width, colour.height) != (depth.width, depth.height)
    {
        return Err(bad(format!(
            "colour {}x{} and depth {}x{}: square frames of one size are needed",
            colour.width, colour.height, depth.width, depth.height
        )));
    }
    let [fx, fy, cx, cy] = colour
        .intrinsics
        .ok_or_else(|| bad("no pinhole model".to_owned()))?;
    let vision_sensor = colour
        .vision_tform_sensor()
        .ok_or_else(|| bad(format!("{} is not in the frame tree", colour.sensor_frame)))?;
    let side = colour.width;
    let s = f64::from(px) / f64::from(side);
    let intrinsics = Intrinsics {
        fx: fx * s,
        fy: fy * s,
        cx: cx * s,
        cy: cy * s,
    };
    let (rgb, depth_m) = if px == side {
        (rgb.clone(), depth_m.clone())
    } else {
        (resize_rgb(rgb, side, px), resize_depth(depth_m, side, px))
    };
    Ok(protocol::camera::encode_rgbd(
        name,
        px,
        &rgb,
        &depth_m,
        intrinsics,
        &(playpen_tform_vision * vision_sensor),
        time_s,
    ))
}

/// Each output pixel the mean of the input pixels under it.
fn resize_rgb(rgb: &[u8], from: u32, to: u32) -> Vec<u8> {
    let (from, to) = (from as usize, to as usize);
    let mut out = Vec::with_capacity(to * to * 3);
    for v in 0..to {
        let (r0, r1) = (v * from / to, ((v + 1) * from / to).max(v * from / to + 1));
        for u in 0..to {
            let (c0, c1) = (u * from / to, ((u + 1) * from / to).max(u * from / to + 1));
            let mut sum = [0u32; 3];
            for r in r0..r1 {
                for c in c0..c1 {
                    for (k, s) in sum.iter_mut().enumerate() {
                        *s += u32::from(rgb[(r * from + c) * 3 + k]);
                    }
                }
            }
            let n = ((r1 - r0) * (c1 - c0)) as u32;
            out.extend(sum.map(|s| ((s + n / 2) / n) as u8));
        }
    }
    out
}

/// Each output pixel the input pixel at its centre.
fn resize_depth(depth: &[f32], from: u32, to: u32) -> Vec<f32> {
    let (from, to) = (from as usize, to as usize);
    let at = |k: usize| ((2 * k + 1) * from / (2 * to)).min(from - 1);
    (0..to)
        .flat_map(|v| (0..to).map(move |u| depth[at(v) * from + at(u)]))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn halving_averages_colour_and_keeps_depth_of_a_pixel_under_each() {
        // 4x4: the left half black, the right half white; depth = column.
        let rgb: Vec<u8> = (0..16)
            .flat_map(|k| if k % 4 < 2 { [0; 3] } else { [255; 3] })
            .collect();
        let depth: Vec<f32> = (0..16).map(|k| (k % 4) as f32).collect();
        assert_eq!(
            resize_rgb(&rgb, 4, 2),
            vec![0, 0, 0, 255, 255, 255, 0, 0, 0, 255, 255, 255]
        );
        let d = resize_depth(&depth, 4, 2);
        assert_eq!(
            d,
            vec![1.0, 3.0, 1.0, 3.0],
            "a depth that is there, never a blend"
        );
    }
}
