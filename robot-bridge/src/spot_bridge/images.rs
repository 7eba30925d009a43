//! A Spot camera's colour and registered depth as the protocol's
//! `RgbdImage`: the centre square of the source, resized to the side the
//! observation asks for (colour by
//! area averaging, depth by the nearest pixel, so that no depth is
//! invented between an object and the floor behind it), the pinhole model
//! scaled with it, the sensor's pose in the playpen's frame.

use nalgebra::Isometry3;
use protocol::camera::Intrinsics;
use protocol::pb::common::RgbdImage;
use spot_api::image::Shot;
use tonic::Status;

/// The centre square of a `width` by `height` frame: its side and its
/// top-left corner.
pub fn centre_square(width: u32, height: u32) -> (u32, [u32; 2]) {
    let side = width.min(height);
    (side, [(width - side) / 2, (height - side) / 2])
}

/// `colour` and `depth` of the camera `name` as one frame of `px` by
/// `px` pixels: the centre square of the source (a Spot's are 640x480
/// or 480x640), resized; colour and depth must be of one size.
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
    if (colour.width, colour.height) != (depth.width, depth.height)
        || colour.width == 0
        || colour.height == 0
    {
        return Err(bad(format!(
            "colour {}x{} and depth {}x{}: frames of one size are needed",
            colour.width, colour.height, depth.width, depth.height
        )));
    }
    let [fx, fy, cx, cy] = colour
        .intrinsics
        .ok_or_else(|| bad("no pinhole model".to_owned()))?;
    let vision_sensor = colour
        .vision_tform_sensor()
        .ok_or_else(|| bad(format!("{} is not in the frame tree", colour.sensor_frame)))?;
    let (w, h) = (colour.width as usize, colour.height as usize);
    let (side, [x0, y0]) = centre_square(colour.width, colour.height);
    let (s_side, x0u, y0u) = (side as usize, x0 as usize, y0 as usize);
    let (rgb_sq, depth_sq): (Vec<u8>, Vec<f32>) = if w == h {
        (rgb.clone(), depth_m.clone())
    } else {
        let mut r = Vec::with_capacity(s_side * s_side * 3);
        let mut d = Vec::with_capacity(s_side * s_side);
        for row in y0u..y0u + s_side {
            r.extend_from_slice(&rgb[(row * w + x0u) * 3..(row * w + x0u + s_side) * 3]);
            d.extend_from_slice(&depth_m[row * w + x0u..row * w + x0u + s_side]);
        }
        (r, d)
    };
    let s = f64::from(px) / f64::from(side);
    let intrinsics = Intrinsics {
        fx: fx * s,
        fy: fy * s,
        cx: (cx - f64::from(x0)) * s,
        cy: (cy - f64::from(y0)) * s,
    };
    let (rgb, depth_m) = if px == side {
        (rgb_sq, depth_sq)
    } else {
        (
            protocol::recorded::resize_rgb(&rgb_sq, side, px),
            protocol::recorded::resize_depth(&depth_sq, side, px),
        )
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
