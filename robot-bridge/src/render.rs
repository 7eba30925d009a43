//! RGB-D cameras rendered by ray casting the scene's boxes (parry3d).
//!
//! Pinhole model: camera frame x right, y down, z forward; pixel `(u, v)`
//! is seen through its centre `(u + 0.5, v + 0.5)`; depth is the distance
//! along the optical axis (what RGB-D cameras report), so
//! `((u + 0.5 - cx) z / fx, (v + 0.5 - cy) z / fy, z)` is the camera-frame
//! point, and the extrinsics (camera pose in the playpen) take it to the
//! playpen frame. A ray that hits nothing has depth 0 (invalid).
//!
//! Shading: albedo x (ambient + diffuse from a sun whose brightness and
//! direction change over time when the lighting knob is on). Shading
//! scales all three channels alike, so hue and saturation stay the
//! object's own: what the colour segmenter relies on.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use parry3d::query::{Ray, RayCast};
use parry3d::shape::Cuboid;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::world::{DrawBox, PEN_X_M, PEN_Y_M, Pose2, Tag, colours};

pub use protocol::camera::Intrinsics;

/// A camera: size, intrinsics, and its pose in the playpen.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// Name, e.g. `third_person` or `front_left`.
    pub name: String,
    /// Image width and height, pixels.
    pub px: u32,
    /// Intrinsics.
    pub intrinsics: Intrinsics,
    /// Camera-to-playpen transform.
    pub pose: Isometry3<f64>,
}

impl Camera {
    /// A square camera at `eye` looking at `target` with horizontal field
    /// of view `hfov_deg`.
    pub fn look_at(name: &str, px: u32, eye: [f64; 3], target: [f64; 3], hfov_deg: f64) -> Self {
        let f = (Vector3::from(target) - Vector3::from(eye)).normalize();
        let up = Vector3::z();
        let mut right = f.cross(&up);
        if right.norm() < 1e-9 {
            right = Vector3::x();
        }
        let right = right.normalize();
        let down = f.cross(&right);
        let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[right, down, f]));
        let pose = Isometry3::from_parts(
            Translation3::from(Vector3::from(eye)),
            UnitQuaternion::from_rotation_matrix(&rot),
        );
        let focal = (px as f64 / 2.0) / (hfov_deg.to_radians() / 2.0).tan();
        Self {
            name: name.to_owned(),
            px,
            intrinsics: Intrinsics {
                fx: focal,
                fy: focal,
                cx: px as f64 / 2.0,
                cy: px as f64 / 2.0,
            },
            pose,
        }
    }

    /// The fixed third-person camera, above the pen's south railing.
    pub fn third_person(px: u32) -> Self {
        Self::look_at(
            "third_person",
            px,
            [PEN_X_M / 2.0, -1.6, 3.4],
            [PEN_X_M / 2.0, PEN_Y_M / 2.0 + 0.2, 0.0],
            82.0,
        )
    }

    /// A robot's front-left or front-right camera (Spot's front stereo
    /// pair): at the body's nose, pitched down and turned outwards.
    pub fn ego(name: &str, px: u32, body: Pose2, left: bool) -> Self {
        let side = if left { 1.0 } else { -1.0 };
        let eye_local = [0.6, 0.08 * side];
        let eye = body.apply(eye_local[0], eye_local[1]);
        let yaw = body.yaw + side * 20f64.to_radians();
        let pitch = 35f64.to_radians();
        let dir = [
            yaw.cos() * pitch.cos(),
            yaw.sin() * pitch.cos(),
            -pitch.sin(),
        ];
        let eye3 = [eye[0], eye[1], 0.55];
        let target = [eye3[0] + dir[0], eye3[1] + dir[1], eye3[2] + dir[2]];
        Self::look_at(name, px, eye3, target, 90.0)
    }

    /// A camera high above the pen looking straight down: the snapshot's
    /// map of the world.
    pub fn overhead(px: u32) -> Self {
        let mut cam = Self::look_at(
            "map",
            px,
            [PEN_X_M / 2.0, PEN_Y_M / 2.0, 14.0],
            [PEN_X_M / 2.0, PEN_Y_M / 2.0, 0.0],
            30.0,
        );
        // Looking straight down, "up" is degenerate; make image up = north.
        let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
            Vector3::x(),
            -Vector3::y(),
            -Vector3::z(),
        ]));
        cam.pose.rotation = UnitQuaternion::from_rotation_matrix(&rot);
        cam
    }

    /// The playpen point seen at pixel centre `(u, v)` with depth `z`.
    pub fn back_project(&self, u: f64, v: f64, z: f64) -> Point3<f64> {
        let k = &self.intrinsics;
        let p = Point3::new((u - k.cx) * z / k.fx, (v - k.cy) * z / k.fy, z);
        self.pose * p
    }

    /// The pixel a playpen point projects to, and its depth.
    pub fn project(&self, p: [f64; 3]) -> (f64, f64, f64) {
        let c = self.pose.inverse() * Point3::from(p);
        let k = &self.intrinsics;
        (k.fx * c.x / c.z + k.cx, k.fy * c.y / c.z + k.cy, c.z)
    }
}

/// One rendered RGB-D frame.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbdFrame {
    /// The camera it was taken with.
    pub camera: Camera,
    /// Row-major RGB, 3 bytes a pixel.
    pub rgb: Vec<u8>,
    /// Row-major depth along the optical axis, metres (0: nothing).
    pub depth_m: Vec<f32>,
    /// What each pixel sees (none: floor or sky).
    pub tags: Vec<Option<Tag>>,
}

impl RgbdFrame {
    /// The wire form, stamped with the simulated time it was taken at.
    pub fn to_wire(&self, sim_time_s: f64) -> protocol::pb::common::RgbdImage {
        let cam = &self.camera;
        protocol::camera::encode_rgbd(
            &cam.name,
            cam.px,
            &self.rgb,
            &self.depth_m,
            cam.intrinsics,
            &cam.pose,
            sim_time_s,
        )
    }
}

/// How the scene is lit and what noise the frame gets.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lighting {
    /// Sun brightness multiplier.
    pub intensity: f64,
    /// Sun azimuth, radians.
    pub azimuth: f64,
}

impl Lighting {
    /// The sun at simulated time `t_s` under the lighting knob.
    pub fn at(t_s: f64, amplitude: f64, period_s: f64) -> Self {
        let phase = std::f64::consts::TAU * t_s / period_s;
        Self {
            intensity: 1.0 - amplitude * (0.5 - 0.5 * phase.cos()),
            azimuth: 0.8 + 0.6 * phase.sin() * amplitude,
        }
    }
}

/// The nearest surface a ray meets.
struct Hit {
    t: f32,
    normal: Vector3<f64>,
    colour: [f64; 3],
    tag: Option<Tag>,
}

struct Prim {
    tag: Tag,
    shape: Cuboid,
    iso: parry3d::math::Isometry<f32>,
    aabb: parry3d::bounding_volume::Aabb,
    colour: [f64; 3],
}

/// Whether to skip the per-box bounding-box test (the benchmark's naive
/// baseline).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Culling {
    /// Test each ray against each box's world AABB first.
    Aabb,
    /// Cast every ray against every box.
    None,
}

/// Renders `boxes` through `camera`; `noise_seed` seeds the depth noise.
pub fn render(
    camera: &Camera,
    boxes: &[DrawBox],
    lighting: Lighting,
    depth_noise_m: f64,
    noise_seed: u64,
    culling: Culling,
) -> RgbdFrame {
    let prims: Vec<Prim> = boxes
        .iter()
        .map(|b| {
            let rot = UnitQuaternion::from_euler_angles(0.0, 0.0, b.yaw)
                * UnitQuaternion::from_euler_angles(0.0, -b.pitch, 0.0);
            let iso = Isometry3::from_parts(Translation3::from(Vector3::from(b.centre)), rot);
            let iso: parry3d::math::Isometry<f32> = iso.cast();
            let shape = Cuboid::new(Vector3::from(b.half).cast());
            let aabb = shape.aabb(&iso);
            Prim {
                tag: b.tag,
                shape,
                iso,
                aabb,
                colour: b.colour,
            }
        })
        .collect();
    let elevation = 50f64.to_radians();
    let sun = Vector3::new(
        lighting.azimuth.cos() * elevation.cos(),
        lighting.azimuth.sin() * elevation.cos(),
        elevation.sin(),
    );
    let ambient = 0.35;
    let n = camera.px as usize;
    let mut rgb = vec![0u8; n * n * 3];
    let mut depth = vec![0f32; n * n];
    let mut tags = vec![None; n * n];
    let origin = camera.pose.translation.vector;
    let rot = camera.pose.rotation;
    let k = camera.intrinsics;
    let noise = Normal::new(0.0, depth_noise_m.max(1e-12)).ok();
    let mut rng = ChaCha8Rng::seed_from_u64(noise_seed);
    let max_range = 30.0f32;
    for v in 0..n {
        for u in 0..n {
            let dir_cam = Vector3::new(
                (u as f64 + 0.5 - k.cx) / k.fx,
                (v as f64 + 0.5 - k.cy) / k.fy,
                1.0,
            );
            let dir_cam = dir_cam.normalize();
            let dir = rot * dir_cam;
            let ray = Ray::new(Point3::from(origin).cast(), dir.cast());
            let mut best: Option<Hit> = None;
            let mut nearest = max_range;
            for p in &prims {
                if culling == Culling::Aabb && p.aabb.cast_local_ray(&ray, nearest, true).is_none()
                {
                    continue;
                }
                if let Some(hit) = p.shape.cast_ray_and_get_normal(&p.iso, &ray, nearest, true)
                    && hit.time_of_impact < nearest
                {
                    nearest = hit.time_of_impact;
                    best = Some(Hit {
                        t: nearest,
                        normal: hit.normal.cast(),
                        colour: p.colour,
                        tag: Some(p.tag),
                    });
                }
            }
            if dir.z < 0.0 {
                let t = (-origin.z / dir.z) as f32;
                if t < nearest {
                    let hit = origin + dir * t as f64;
                    best = Some(Hit {
                        t,
                        normal: Vector3::z(),
                        colour: floor_colour(hit.x, hit.y),
                        tag: None,
                    });
                }
            }
            let i = v * n + u;
            let (colour, shade) = match best {
                Some(Hit {
                    t,
                    normal,
                    colour,
                    tag,
                }) => {
                    let mut z = t as f64 * dir_cam.z;
                    if depth_noise_m > 0.0
                        && let Some(noise) = &noise
                    {
                        z = (z + noise.sample(&mut rng)).max(0.01);
                    }
                    depth[i] = z as f32;
                    tags[i] = tag;
                    let normal = if normal.dot(&dir) > 0.0 {
                        -normal
                    } else {
                        normal
                    };
                    let diffuse = normal.dot(&sun).max(0.0);
                    (
                        colour,
                        (ambient + (1.0 - ambient) * diffuse) * lighting.intensity,
                    )
                }
                None => (colours::SKY, lighting.intensity.max(0.3)),
            };
            for c in 0..3 {
                rgb[i * 3 + c] = (colour[c] * shade * 255.0).round().clamp(0.0, 255.0) as u8;
            }
        }
    }
    RgbdFrame {
        camera: camera.clone(),
        rgb,
        depth_m: depth,
        tags,
    }
}

/// The floor: half-metre tiles of slightly different brightness inside
/// the pen, darker concrete outside.
fn floor_colour(x: f64, y: f64) -> [f64; 3] {
    let inside = (0.0..=PEN_X_M).contains(&x) && (0.0..=PEN_Y_M).contains(&y);
    if !inside {
        return colours::OUTSIDE;
    }
    let tile = ((x * 2.0).floor() as i64 + (y * 2.0).floor() as i64).rem_euclid(2);
    let k = if tile == 0 { 1.0 } else { 0.94 };
    colours::FLOOR.map(|c| c * k)
}
