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

use crate::world::{DrawBox, PEN_X_M, PEN_Y_M, Pose2, ROBOT_HALF_M, Tag, colours};

pub use protocol::camera::Intrinsics;

/// Spot's five body cameras: the front stereo pair at the nose (pitched
/// down, turned 20 degrees outwards), one on each flank looking sideways
/// and one at the rear looking back, all pitched 35 degrees down at
/// 0.55 m, just outside the body's footprint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BodyCamera {
    /// `front_left`.
    FrontLeft,
    /// `front_right`.
    FrontRight,
    /// `left`.
    Left,
    /// `right`.
    Right,
    /// `back`.
    Back,
}

impl BodyCamera {
    /// All five, the front pair first.
    pub const ALL: [Self; 5] = [
        Self::FrontLeft,
        Self::FrontRight,
        Self::Left,
        Self::Right,
        Self::Back,
    ];

    /// The camera's name.
    pub fn name(self) -> &'static str {
        match self {
            Self::FrontLeft => "front_left",
            Self::FrontRight => "front_right",
            Self::Left => "left",
            Self::Right => "right",
            Self::Back => "back",
        }
    }

    /// The camera called `name`.
    pub fn named(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|c| c.name() == name)
    }

    /// Where it sits on the body (`[x, y]` in the body frame, metres) and
    /// where it looks (degrees from the body's heading).
    fn mount(self) -> ([f64; 2], f64) {
        let [hx, hy] = ROBOT_HALF_M;
        match self {
            Self::FrontLeft => ([hx + 0.05, 0.08], 20.0),
            Self::FrontRight => ([hx + 0.05, -0.08], -20.0),
            Self::Left => ([0.0, hy + 0.01], 90.0),
            Self::Right => ([0.0, -hy - 0.01], -90.0),
            Self::Back => ([-hx - 0.05, 0.0], 180.0),
        }
    }
}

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
        let mount = if left {
            BodyCamera::FrontLeft
        } else {
            BodyCamera::FrontRight
        };
        Self::body(mount, name, px, body)
    }

    /// One of a robot's five body cameras, named `name`.
    pub fn body(mount: BodyCamera, name: &str, px: u32, body: Pose2) -> Self {
        let (local, turn_deg) = mount.mount();
        let eye = body.apply(local[0], local[1]);
        let yaw = body.yaw + turn_deg.to_radians();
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

/// Which boxes a ray is tested against. Every mode renders the same
/// pixels (a box is skipped only where no ray can hit it); they differ in
/// speed only.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Culling {
    /// Only the boxes whose projected bounding box covers the pixel's
    /// 16 x 16 tile, each tested against its world AABB first (the default).
    Screen,
    /// Test each ray against each box's world AABB first.
    Aabb,
    /// Cast every ray against every box (the benchmark's naive baseline).
    None,
}

/// Side of the screen tiles of [`Culling::Screen`], pixels.
const TILE: usize = 16;

/// For each `TILE` x `TILE` tile of the image (row-major), the indices of
/// the boxes that may be seen in it, in the boxes' order: a box whose
/// bounding box lies in front of the camera covers the rectangle around its
/// eight projected corners (which holds its whole projection, padded by a
/// pixel against rounding); one reaching behind the camera covers every
/// tile.
fn tile_lists(camera: &Camera, prims: &[Prim]) -> (usize, Vec<Vec<u16>>) {
    let n = camera.px as usize;
    let tiles = n.div_ceil(TILE);
    let mut lists = vec![Vec::new(); tiles * tiles];
    let to_cam = camera.pose.inverse();
    let k = camera.intrinsics;
    for (i, p) in prims.iter().enumerate() {
        let (lo, hi) = (p.aabb.mins, p.aabb.maxs);
        let mut rect = [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ];
        let mut behind = false;
        for c in 0..8 {
            let corner = Point3::new(
                f64::from(if c & 1 == 0 { lo.x } else { hi.x }),
                f64::from(if c & 2 == 0 { lo.y } else { hi.y }),
                f64::from(if c & 4 == 0 { lo.z } else { hi.z }),
            );
            let q = to_cam * corner;
            if q.z <= 1e-3 {
                behind = true;
                break;
            }
            let (u, v) = (k.fx * q.x / q.z + k.cx, k.fy * q.y / q.z + k.cy);
            rect = [
                rect[0].min(u),
                rect[1].min(v),
                rect[2].max(u),
                rect[3].max(v),
            ];
        }
        let (t0u, t0v, t1u, t1v) = if behind {
            (0, 0, tiles - 1, tiles - 1)
        } else {
            let last = n as f64 - 1.0;
            if rect[2] < -1.0 || rect[3] < -1.0 || rect[0] > last + 1.0 || rect[1] > last + 1.0 {
                continue;
            }
            let tile = |x: f64| ((x.clamp(0.0, last) as usize) / TILE).min(tiles - 1);
            (
                tile(rect[0] - 1.0),
                tile(rect[1] - 1.0),
                tile(rect[2] + 1.0),
                tile(rect[3] + 1.0),
            )
        };
        for tv in t0v..=t1v {
            for tu in t0u..=t1u {
                lists[tv * tiles + tu].push(i as u16);
            }
        }
    }
    (tiles, lists)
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
    let all: Vec<u16> = (0..prims.len() as u16).collect();
    let screen = (culling == Culling::Screen).then(|| tile_lists(camera, &prims));
    for v in 0..n {
        for u in 0..n {
            let candidates = match &screen {
                Some((tiles, lists)) => &lists[(v / TILE) * tiles + u / TILE],
                None => &all,
            };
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
            for p in candidates.iter().map(|&i| &prims[usize::from(i)]) {
                if culling != Culling::None && p.aabb.cast_local_ray(&ray, nearest, true).is_none()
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
