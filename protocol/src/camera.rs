//! Cameras on the wire: pinhole [`Intrinsics`], the camera's pose as a
//! `Pose3`, and RGB-D images both ways ([`encode_rgbd`] for servers,
//! [`RgbdFrame::decode`] for clients and the reward server), with every
//! check in one place and the bad field named.

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion};

use crate::pb::common as pb;
use crate::pose::MAX_POSITION_M;

/// Pinhole intrinsics in pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Focal length along x.
    pub fx: f64,
    /// Focal length along y.
    pub fy: f64,
    /// Principal point x.
    pub cx: f64,
    /// Principal point y.
    pub cy: f64,
}

/// An intrinsic is NaN, infinite, or a focal length is not positive.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("intrinsics.{field} = {value} is not usable")]
pub struct IntrinsicsError {
    /// Which field.
    pub field: &'static str,
    /// Its value.
    pub value: f64,
}

impl Intrinsics {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), IntrinsicsError> {
        for (field, value) in [
            ("fx", self.fx),
            ("fy", self.fy),
            ("cx", self.cx),
            ("cy", self.cy),
        ] {
            let positive = !matches!(field, "fx" | "fy") || value > 0.0;
            if !value.is_finite() || !positive {
                return Err(IntrinsicsError { field, value });
            }
        }
        Ok(())
    }

    /// The camera-frame point (x right, y down, z forward) seen at pixel
    /// centre `(u, v)` with depth `z_m` along the optical axis.
    pub fn back_project(&self, u: f64, v: f64, z_m: f64) -> Point3<f64> {
        Point3::new(
            (u - self.cx) * z_m / self.fx,
            (v - self.cy) * z_m / self.fy,
            z_m,
        )
    }

    /// The pixel a camera-frame point projects to.
    pub fn project(&self, p: &Point3<f64>) -> (f64, f64) {
        (self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy)
    }

    /// The wire form.
    pub fn to_wire(self) -> pb::Intrinsics {
        pb::Intrinsics {
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
        }
    }

    /// The intrinsics of a wire message, unchecked (see [`Self::validate`]).
    pub fn from_wire(k: &pb::Intrinsics) -> Self {
        Self {
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
        }
    }
}

/// The wire form of a rigid transform.
pub fn pose3_to_wire(pose: &Isometry3<f64>) -> pb::Pose3 {
    let q = pose.rotation;
    let t = pose.translation.vector;
    pb::Pose3 {
        x: t.x,
        y: t.y,
        z: t.z,
        qw: q.w,
        qx: q.i,
        qy: q.j,
        qz: q.k,
    }
}

/// A wire transform, checked: finite, and a unit quaternion within 1e-3.
pub fn pose3_from_wire(p: &pb::Pose3) -> Result<Isometry3<f64>, ImageDecodeError> {
    for (name, value) in [
        ("x", p.x),
        ("y", p.y),
        ("z", p.z),
        ("qw", p.qw),
        ("qx", p.qx),
        ("qy", p.qy),
        ("qz", p.qz),
    ] {
        if !value.is_finite() {
            return Err(ImageDecodeError::NotFinite {
                field: format!("extrinsics.{name}"),
                value,
            });
        }
    }
    for (name, value) in [("x", p.x), ("y", p.y), ("z", p.z)] {
        if value.abs() > MAX_POSITION_M {
            return Err(ImageDecodeError::OutOfRange {
                field: format!("extrinsics.{name}"),
                value,
                limit: MAX_POSITION_M,
            });
        }
    }
    let q = Quaternion::new(p.qw, p.qx, p.qy, p.qz);
    if (q.norm() - 1.0).abs() > 1e-3 {
        return Err(ImageDecodeError::NotUnit { norm: q.norm() });
    }
    Ok(Isometry3::from_parts(
        Translation3::new(p.x, p.y, p.z),
        UnitQuaternion::from_quaternion(q),
    ))
}

/// Why a wire image cannot be used. Fields are named relative to the
/// image (`rgb`, `extrinsics.qw`); a caller holding a list prefixes its
/// index (`frames[1].depth_m`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ImageDecodeError {
    /// No pixels.
    #[error("rgb: the image is empty ({width}x{height}, {bytes} bytes)")]
    Empty {
        /// Stated width.
        width: u32,
        /// Stated height.
        height: u32,
        /// RGB bytes sent.
        bytes: usize,
    },
    /// RGB bytes that do not fill the stated size.
    #[error("rgb: {bytes} bytes, a {width}x{height} RGB image has {expected}")]
    RgbSize {
        /// Stated width.
        width: u32,
        /// Stated height.
        height: u32,
        /// RGB bytes sent.
        bytes: usize,
        /// What the size needs.
        expected: usize,
    },
    /// Depth bytes that do not fill the stated size.
    #[error(
        "depth_m: {bytes} bytes, a {width}x{height} f32 depth image has {expected} \
         (depth size mismatch)"
    )]
    DepthSize {
        /// Stated width.
        width: u32,
        /// Stated height.
        height: u32,
        /// Depth bytes sent.
        bytes: usize,
        /// What the size needs.
        expected: usize,
    },
    /// A required part is absent.
    #[error("{0}: missing")]
    Missing(&'static str),
    /// Unusable intrinsics.
    #[error(transparent)]
    Intrinsics(#[from] IntrinsicsError),
    /// A transform component is NaN or infinite.
    #[error("{field}: {value} is not finite")]
    NotFinite {
        /// The component (`extrinsics.qx`).
        field: String,
        /// Its value.
        value: f64,
    },
    /// The rotation is not a unit quaternion.
    #[error("extrinsics: the quaternion has norm {norm:.4}, not 1")]
    NotUnit {
        /// Its norm.
        norm: f64,
    },
    /// A camera position beyond the playpen's scale.
    #[error("{field}: {value} m lies beyond {limit} m")]
    OutOfRange {
        /// The component (`extrinsics.z`).
        field: String,
        /// Its value.
        value: f64,
        /// The bound on its magnitude.
        limit: f64,
    },
    /// A side longer than any camera's.
    #[error("{side} = {px}: an image side is at most {MAX_IMAGE_SIDE_PX} pixels")]
    TooLarge {
        /// `width` or `height`.
        side: &'static str,
        /// Its value.
        px: u32,
    },
}

/// The longest image side the protocols accept, pixels: beyond any
/// camera's, and small enough that no size computed from it overflows.
pub const MAX_IMAGE_SIDE_PX: u32 = 8192;

/// Little-endian f32 bytes of a depth image, as the wire carries them.
pub fn depth_to_bytes(depth_m: &[f32]) -> Vec<u8> {
    let mut bytes = Vec::with_capacity(depth_m.len() * 4);
    for d in depth_m {
        bytes.extend_from_slice(&d.to_le_bytes());
    }
    bytes
}

/// The depth image of wire bytes (a trailing partial value is dropped:
/// the size check comes first).
pub fn depth_from_bytes(bytes: &[u8]) -> Vec<f32> {
    bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

/// The wire image of a square `px` x `px` RGB-D frame.
pub fn encode_rgbd(
    camera: &str,
    px: u32,
    rgb: &[u8],
    depth_m: &[f32],
    intrinsics: Intrinsics,
    camera_in_world: &Isometry3<f64>,
    sim_time_s: f64,
) -> pb::RgbdImage {
    pb::RgbdImage {
        camera: camera.to_owned(),
        width: px,
        height: px,
        rgb: rgb.to_vec(),
        depth_m: depth_to_bytes(depth_m),
        intrinsics: Some(intrinsics.to_wire()),
        extrinsics: Some(pose3_to_wire(camera_in_world)),
        sim_time_s,
    }
}

/// Checks that an image's RGB bytes fill its stated size; the size in
/// pixels.
pub fn check_rgb(img: &pb::RgbdImage) -> Result<usize, ImageDecodeError> {
    let (width, height, bytes) = (img.width, img.height, img.rgb.len());
    for (side, px) in [("width", width), ("height", height)] {
        if px > MAX_IMAGE_SIDE_PX {
            return Err(ImageDecodeError::TooLarge { side, px });
        }
    }
    let n = (width as usize) * (height as usize);
    if n == 0 || bytes == 0 {
        return Err(ImageDecodeError::Empty {
            width,
            height,
            bytes,
        });
    }
    if bytes != 3 * n {
        return Err(ImageDecodeError::RgbSize {
            width,
            height,
            bytes,
            expected: 3 * n,
        });
    }
    Ok(n)
}

/// A wire RGB-D image, decoded and checked.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbdFrame {
    /// Camera name.
    pub camera: String,
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// RGB bytes, row-major.
    pub rgb: Vec<u8>,
    /// Depth along the optical axis, metres (0: nothing), row-major.
    pub depth_m: Vec<f32>,
    /// Pinhole intrinsics, validated.
    pub intrinsics: Intrinsics,
    /// Camera-to-playpen transform.
    pub camera_in_world: Isometry3<f64>,
    /// Simulated time of the frame (0 where unknown).
    pub sim_time_s: f64,
}

impl RgbdFrame {
    /// Decodes a wire image (taking its buffers), checking sizes,
    /// intrinsics and extrinsics.
    pub fn decode(img: pb::RgbdImage) -> Result<Self, ImageDecodeError> {
        let n = check_rgb(&img)?;
        if img.depth_m.len() != 4 * n {
            return Err(ImageDecodeError::DepthSize {
                width: img.width,
                height: img.height,
                bytes: img.depth_m.len(),
                expected: 4 * n,
            });
        }
        let k = img
            .intrinsics
            .as_ref()
            .ok_or(ImageDecodeError::Missing("intrinsics"))?;
        let intrinsics = Intrinsics::from_wire(k);
        intrinsics.validate()?;
        let e = img
            .extrinsics
            .as_ref()
            .ok_or(ImageDecodeError::Missing("extrinsics"))?;
        let camera_in_world = pose3_from_wire(e)?;
        Ok(Self {
            depth_m: depth_from_bytes(&img.depth_m),
            camera: img.camera,
            width: img.width,
            height: img.height,
            rgb: img.rgb,
            intrinsics,
            camera_in_world,
            sim_time_s: img.sim_time_s,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn k() -> Intrinsics {
        Intrinsics {
            fx: 100.0,
            fy: 100.0,
            cx: 64.0,
            cy: 48.0,
        }
    }

    fn pose() -> Isometry3<f64> {
        Isometry3::new(Vector3::new(1.0, 2.0, 3.0), Vector3::new(0.1, -0.4, 2.0))
    }

    fn image() -> pb::RgbdImage {
        let depth: Vec<f32> = (0..16).map(|i| i as f32 * 0.25).collect();
        encode_rgbd("third_person", 4, &[7; 48], &depth, k(), &pose(), 1.5)
    }

    #[test]
    fn back_projection_inverts_projection() {
        let p = Point3::new(0.31, -0.12, 2.4);
        let (u, v) = k().project(&p);
        assert!((p - k().back_project(u, v, p.z)).norm() < 1e-9);
    }

    #[test]
    fn an_image_survives_the_wire() {
        let frame = RgbdFrame::decode(image()).expect("decodes");
        assert_eq!((frame.width, frame.height, frame.rgb.len()), (4, 4, 48));
        assert_eq!(frame.depth_m[5], 1.25);
        assert_eq!(frame.intrinsics, k());
        assert!((frame.camera_in_world.to_homogeneous() - pose().to_homogeneous()).norm() < 1e-12);
        assert_eq!(frame.sim_time_s, 1.5);
    }

    #[test]
    fn bad_images_name_the_field() {
        let check = |img: pb::RgbdImage, needle: &str| {
            let err = RgbdFrame::decode(img).expect_err(needle).to_string();
            assert!(err.contains(needle), "{err} lacks {needle}");
        };
        let mut img = image();
        img.rgb.clear();
        check(img, "rgb: the image is empty");
        let mut img = image();
        img.rgb.pop();
        check(img, "rgb: 47 bytes");
        let mut img = image();
        img.depth_m.truncate(10);
        check(img, "depth_m: 10 bytes");
        let mut img = image();
        img.intrinsics = None;
        check(img, "intrinsics: missing");
        let mut img = image();
        if let Some(k) = img.intrinsics.as_mut() {
            k.fy = 0.0;
        }
        check(img, "intrinsics.fy = 0");
        let mut img = image();
        if let Some(e) = img.extrinsics.as_mut() {
            e.qx = f64::INFINITY;
        }
        check(img, "extrinsics.qx: inf");
        let mut img = image();
        if let Some(e) = img.extrinsics.as_mut() {
            e.qw = 3.0;
        }
        check(img, "extrinsics: the quaternion has norm");
        let mut img = image();
        if let Some(e) = img.extrinsics.as_mut() {
            e.z = 1e300;
        }
        check(img, "extrinsics.z: 1");
        // Sizes whose product of bytes would overflow 64 bits.
        let mut img = image();
        (img.width, img.height) = (3_062_868_337, 2_007_567_422);
        img.rgb.truncate(26);
        check(img, "width = 3062868337: an image side is at most 8192");
        let mut img = image();
        img.height = 8193;
        check(img, "height = 8193");
    }
}
