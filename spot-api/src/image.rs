//! Image sources: the ones the observation and the reward need, asked for
//! by name; colour decoded from JPEG (or taken raw), depth from
//! `PIXEL_FORMAT_DEPTH_U16` over the source's `depth_scale`; a frame whose
//! acquisition time on the robot's clock is older than `max_age` refused.

use std::time::{Duration, SystemTime};

use crate::bosdyn::api;
use crate::client::{MAX_MESSAGE_BYTES, Spot, SpotError, check_header, rpc, services, status_name};

const SERVICE: &str = "ImageService";

/// One source's frame.
#[derive(Debug, Clone)]
pub struct Shot {
    /// The source's name.
    pub source: String,
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Row-major RGB (colour sources).
    pub rgb: Option<Vec<u8>>,
    /// Row-major depth, metres, 0 where none (depth sources).
    pub depth_m: Option<Vec<f32>>,
    /// How old it was when it arrived, on the robot's clock.
    pub age: Duration,
    /// fx, fy, cx, cy (pinhole sources).
    pub intrinsics: Option<[f64; 4]>,
    /// The sensor's frame name.
    pub sensor_frame: String,
    /// The frame tree as the frame was taken (the sensor in it).
    pub snapshot: api::FrameTreeSnapshot,
}

impl Shot {
    /// `vision_tform_sensor` as the frame was taken.
    pub fn vision_tform_sensor(&self) -> Option<nalgebra::Isometry3<f64>> {
        crate::frames::tform(&self.snapshot, "vision", &self.sensor_frame)
    }
}

fn client(
    spot: &Spot,
) -> Result<api::image_service_client::ImageServiceClient<crate::client::Authed>, SpotError> {
    Ok(
        api::image_service_client::ImageServiceClient::new(spot.service(SERVICE, services::IMAGE)?)
            .max_decoding_message_size(MAX_MESSAGE_BYTES),
    )
}

fn bad(source: &str, what: String) -> SpotError {
    SpotError::Refused {
        service: SERVICE,
        status: format!("{source}: {what}"),
    }
}

/// The robot's image sources.
pub async fn sources(spot: &Spot) -> Result<Vec<api::ImageSource>, SpotError> {
    let r = client(spot)?
        .list_image_sources(api::ListImageSourcesRequest {
            header: Some(spot.header()),
        })
        .await
        .map_err(rpc(SERVICE))?
        .into_inner();
    check_header(SERVICE, r.header.as_ref())?;
    Ok(r.image_sources)
}

/// One frame of each of `names`, none older than `max_age`.
pub async fn get(spot: &Spot, names: &[&str], max_age: Duration) -> Result<Vec<Shot>, SpotError> {
    let clock = spot.clock().ok_or_else(|| SpotError::TimeSync {
        rounds: 0,
        status: "no estimate yet: frame ages need the robot's clock".to_owned(),
    })?;
    let r = client(spot)?
        .get_image(api::GetImageRequest {
            header: Some(spot.header()),
            image_requests: names
                .iter()
                .map(|n| api::ImageRequest {
                    image_source_name: (*n).to_owned(),
                    quality_percent: 90.0,
                    ..Default::default()
                })
                .collect(),
        })
        .await
        .map_err(rpc(SERVICE))?
        .into_inner();
    check_header(SERVICE, r.header.as_ref())?;
    let now = crate::time::nanos(&clock.robot_time(SystemTime::now()));
    let answered: Vec<String> = r
        .image_responses
        .iter()
        .map(|resp| {
            resp.source
                .as_ref()
                .map(|s| s.name.clone())
                .unwrap_or_default()
        })
        .collect();
    if answered.len() != names.len() || answered.iter().zip(names).any(|(a, n)| a != n) {
        return Err(SpotError::Refused {
            service: SERVICE,
            status: format!("asked for {names:?}, answered with {answered:?}"),
        });
    }
    r.image_responses
        .into_iter()
        .map(|resp| {
            let source = resp.source.clone().unwrap_or_default();
            let name = source.name.clone();
            if resp.status != api::image_response::Status::Ok as i32 {
                return Err(bad(
                    &name,
                    status_name(resp.status, api::image_response::Status::as_str_name),
                ));
            }
            let shot = resp.shot.unwrap_or_default();
            let acquired = shot.acquisition_time.as_ref().map_or(0, crate::time::nanos);
            let age = Duration::from_nanos(u64::try_from(now - acquired).unwrap_or(0));
            if age > max_age {
                return Err(bad(
                    &name,
                    format!(
                        "a stale frame, {:.3} s old (at most {:.3} s)",
                        age.as_secs_f64(),
                        max_age.as_secs_f64()
                    ),
                ));
            }
            let mut decoded = decode(&name, &source, shot.image.unwrap_or_default(), age)?;
            decoded.sensor_frame = shot.frame_name_image_sensor;
            decoded.snapshot = shot.transforms_snapshot.unwrap_or_default();
            Ok(decoded)
        })
        .collect()
}

fn decode(
    name: &str,
    source: &api::ImageSource,
    image: api::Image,
    age: Duration,
) -> Result<Shot, SpotError> {
    use api::image::{Format, PixelFormat};
    let (w, h) = (
        u32::try_from(image.cols).map_err(|_| bad(name, format!("cols {}", image.cols)))?,
        u32::try_from(image.rows).map_err(|_| bad(name, format!("rows {}", image.rows)))?,
    );
    let n = (w as usize)
        .checked_mul(h as usize)
        .filter(|n| *n > 0)
        .ok_or_else(|| bad(name, format!("an image of {w}x{h} pixels")))?;
    let intrinsics = match &source.camera_models {
        Some(api::image_source::CameraModels::Pinhole(p)) => p.intrinsics.as_ref().map(|k| {
            let f = k.focal_length.unwrap_or_default();
            let c = k.principal_point.unwrap_or_default();
            [f.x, f.y, c.x, c.y]
        }),
        _ => None,
    };
    let mut shot = Shot {
        source: name.to_owned(),
        width: w,
        height: h,
        rgb: None,
        depth_m: None,
        age,
        intrinsics,
        sensor_frame: String::new(),
        snapshot: api::FrameTreeSnapshot::default(),
    };
    match (
        Format::try_from(image.format),
        PixelFormat::try_from(image.pixel_format),
    ) {
        (Ok(Format::Raw), Ok(PixelFormat::DepthU16)) => {
            if Some(image.data.len()) != n.checked_mul(2) || source.depth_scale <= 0.0 {
                return Err(bad(
                    name,
                    format!(
                        "{} depth bytes for {w}x{h}, depth_scale {}",
                        image.data.len(),
                        source.depth_scale
                    ),
                ));
            }
            shot.depth_m = Some(
                image
                    .data
                    .chunks_exact(2)
                    .map(|b| {
                        (f64::from(u16::from_le_bytes([b[0], b[1]])) / source.depth_scale) as f32
                    })
                    .collect(),
            );
        }
        (Ok(Format::Raw), Ok(PixelFormat::RgbU8)) if image.data.len() == 3 * n => {
            shot.rgb = Some(image.data)
        }
        (Ok(Format::Jpeg), _) => {
            let rgb = image::load_from_memory_with_format(&image.data, image::ImageFormat::Jpeg)
                .map_err(|e| bad(name, format!("undecodable JPEG: {e}")))?
                .to_rgb8();
            if rgb.dimensions() != (w, h) {
                return Err(bad(
                    name,
                    format!("a {:?} JPEG for {w}x{h}", rgb.dimensions()),
                ));
            }
            shot.rgb = Some(rgb.into_raw());
        }
        _ => {
            return Err(bad(
                name,
                format!(
                    "format {} pixel format {} is not decoded here",
                    image.format, image.pixel_format
                ),
            ));
        }
    }
    Ok(shot)
}
