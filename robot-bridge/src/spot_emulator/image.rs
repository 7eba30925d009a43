//! `ImageService`: each robot's five body cameras as a Spot's image
//! sources, `<camera>_fisheye_image` (colour, JPEG, or raw RGB when asked)
//! and `<camera>_depth_in_visual_frame` (depth registered to that
//! colour, `PIXEL_FORMAT_DEPTH_U16` in millimetres: `depth_scale` 1000),
//! rendered from the playpen at [`IMAGE_PX`] with pinhole intrinsics, the
//! acquisition time on the robot's clock, and the sensor's pose in the
//! `vision` frame. An unknown source is `STATUS_UNKNOWN_CAMERA`.

use std::sync::Arc;

use spot_api::bosdyn::api;
use tonic::{Request, Response, Status};

use super::Robot;
use crate::render::{BodyCamera, Camera};
use spot_api::frames::se3;

/// The emulated sources' width and height, pixels.
pub const IMAGE_PX: u32 = 128;
/// Depth units per metre.
pub const DEPTH_SCALE: f64 = 1000.0;
/// The JPEG quality unless a request asks for another.
pub const DEFAULT_QUALITY: u8 = 75;

/// A Spot's name of a playpen body camera.
fn spot_name(mount: BodyCamera) -> &'static str {
    match mount {
        BodyCamera::FrontLeft => "frontleft",
        BodyCamera::FrontRight => "frontright",
        BodyCamera::Left => "left",
        BodyCamera::Right => "right",
        BodyCamera::Back => "back",
    }
}

/// The source `name` stands for: a camera and whether it is depth.
pub(super) fn source(name: &str) -> Option<(BodyCamera, bool)> {
    BodyCamera::ALL.iter().find_map(|&m| {
        let s = spot_name(m);
        if name == format!("{s}_fisheye_image") {
            Some((m, false))
        } else if name == format!("{s}_depth_in_visual_frame") {
            Some((m, true))
        } else {
            None
        }
    })
}

fn describe(name: &str, camera: &Camera, depth: bool) -> api::ImageSource {
    use api::image::{Format, PixelFormat};
    use api::image_source::pinhole_model::CameraIntrinsics;
    use api::image_source::{CameraModels, ImageType, PinholeModel};
    let k = &camera.intrinsics;
    api::ImageSource {
        name: name.to_owned(),
        cols: camera.px as i32,
        rows: camera.px as i32,
        depth_scale: if depth { DEPTH_SCALE } else { 0.0 },
        image_type: if depth {
            ImageType::Depth
        } else {
            ImageType::Visual
        } as i32,
        pixel_formats: vec![if depth {
            PixelFormat::DepthU16
        } else {
            PixelFormat::RgbU8
        } as i32],
        image_formats: if depth {
            vec![Format::Raw as i32]
        } else {
            vec![Format::Jpeg as i32, Format::Raw as i32]
        },
        camera_models: Some(CameraModels::Pinhole(PinholeModel {
            intrinsics: Some(CameraIntrinsics {
                focal_length: Some(api::Vec2 { x: k.fx, y: k.fy }),
                principal_point: Some(api::Vec2 { x: k.cx, y: k.cy }),
                skew: Some(api::Vec2::default()),
            }),
        })),
        ..Default::default()
    }
}

/// The service.
#[derive(Debug)]
pub struct Image(pub Arc<Robot>);

impl Image {
    fn camera(&self, mount: BodyCamera) -> Camera {
        let world = self.0.place.sim.world();
        Camera::body(
            mount,
            mount.name(),
            IMAGE_PX,
            world.robot_pose(self.0.place.index),
        )
    }
}

#[tonic::async_trait]
impl api::image_service_server::ImageService for Image {
    async fn list_image_sources(
        &self,
        request: Request<api::ListImageSourcesRequest>,
    ) -> Result<Response<api::ListImageSourcesResponse>, Status> {
        let received = self.0.now_ns();
        let r = request.into_inner();
        let image_sources = BodyCamera::ALL
            .iter()
            .flat_map(|&m| {
                let camera = self.camera(m);
                let s = spot_name(m);
                [
                    describe(&format!("{s}_fisheye_image"), &camera, false),
                    describe(&format!("{s}_depth_in_visual_frame"), &camera, true),
                ]
            })
            .collect();
        Ok(Response::new(api::ListImageSourcesResponse {
            header: Some(self.0.header(r.header, received)),
            image_sources,
            transforms_snapshot: None,
        }))
    }

    async fn get_image(
        &self,
        request: Request<api::GetImageRequest>,
    ) -> Result<Response<api::GetImageResponse>, Status> {
        let received = self.0.now_ns();
        let r = request.into_inner();
        // The fault knobs: frames older than they are, and slow ones
        // (taken now, delivered late).
        let taken = self.0.now_ns() - (self.0.behaviour.image_lag_s * 1e9) as i128;
        if !self.0.behaviour.image_delay.is_zero() {
            tokio::time::sleep(self.0.behaviour.image_delay).await;
        }
        use api::image::{Format, PixelFormat};
        use api::image_response::Status as S;
        let mut image_responses = Vec::new();
        for want in &r.image_requests {
            let Some((mount, depth)) = source(&want.image_source_name) else {
                image_responses.push(api::ImageResponse {
                    source: Some(api::ImageSource {
                        name: want.image_source_name.clone(),
                        ..Default::default()
                    }),
                    status: S::UnknownCamera as i32,
                    ..Default::default()
                });
                continue;
            };
            let camera = self.camera(mount);
            let frame = {
                let world = self.0.place.sim.world();
                crate::server::RenderJob::new(&world, vec![camera.clone()], &[])
            }
            .run()
            .remove(0);
            let raw = want.image_format == Format::Raw as i32;
            let (data, format, pixel_format) = if depth {
                let mm: Vec<u8> = frame
                    .depth_m
                    .iter()
                    .flat_map(|d| {
                        ((f64::from(*d) * DEPTH_SCALE).round().clamp(0.0, 65535.0) as u16)
                            .to_le_bytes()
                    })
                    .collect();
                (mm, Format::Raw, PixelFormat::DepthU16)
            } else if raw {
                (frame.rgb.clone(), Format::Raw, PixelFormat::RgbU8)
            } else {
                let quality = match want.quality_percent {
                    q if q > 0.0 && q <= 100.0 => q.round() as u8,
                    _ => DEFAULT_QUALITY,
                };
                let mut jpeg = Vec::new();
                image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, quality)
                    .encode(
                        &frame.rgb,
                        frame.camera.px,
                        frame.camera.px,
                        image::ExtendedColorType::Rgb8,
                    )
                    .map_err(|e| Status::internal(format!("JPEG encoding: {e}")))?;
                (jpeg, Format::Jpeg, PixelFormat::RgbU8)
            };
            let sensor = format!("{}_sensor", want.image_source_name);
            let edges = [(
                sensor.clone(),
                api::frame_tree_snapshot::ParentEdge {
                    parent_frame_name: "vision".to_owned(),
                    parent_tform_child: Some(se3(&self.0.in_vision(&frame.camera.pose))),
                },
            )];
            image_responses.push(api::ImageResponse {
                shot: Some(api::ImageCapture {
                    acquisition_time: Some(spot_api::time::from_nanos(taken)),
                    transforms_snapshot: Some(api::FrameTreeSnapshot {
                        child_to_parent_edge_map: edges.into_iter().collect(),
                    }),
                    frame_name_image_sensor: sensor,
                    image: Some(api::Image {
                        cols: frame.camera.px as i32,
                        rows: frame.camera.px as i32,
                        data,
                        format: format as i32,
                        pixel_format: pixel_format as i32,
                    }),
                    capture_params: None,
                }),
                source: Some(describe(&want.image_source_name, &camera, depth)),
                status: S::Ok as i32,
                custom_param_error: None,
            });
        }
        Ok(Response::new(api::GetImageResponse {
            header: Some(self.0.header(r.header, received)),
            image_responses,
        }))
    }
}
