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
        (
            protocol::recorded::resize_rgb(rgb, side, px),
            protocol::recorded::resize_depth(depth_m, side, px),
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
