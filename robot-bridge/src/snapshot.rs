//! `robot-bridge sim snapshot`: PNGs of every camera and an overhead map
//! of the world, for people to look at.

use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::render::{Camera, Culling, Lighting, RgbdFrame, render};
use crate::world::World;

/// Writes an RGB image as a PNG.
pub fn write_png(path: &Path, px: u32, rgb: &[u8]) -> anyhow::Result<()> {
    let file =
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), px, px);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header()?;
    writer.write_image_data(rgb)?;
    writer.finish()?;
    Ok(())
}

/// Depth as grey levels (near bright, far dark, nothing black), for people.
pub fn depth_to_rgb(depth_m: &[f32]) -> Vec<u8> {
    let max = depth_m.iter().copied().fold(0.0f32, f32::max).max(1e-3);
    depth_m
        .iter()
        .flat_map(|&d| {
            let g = if d > 0.0 {
                (255.0 * (1.0 - 0.8 * d / max)) as u8
            } else {
                0
            };
            [g, g, g]
        })
        .collect()
}

/// Every camera of the world: the third-person camera, each robot's two
/// front cameras, and the overhead map.
pub fn all_cameras(world: &World) -> Vec<Camera> {
    let cfg = world.config();
    let mut cams = vec![
        Camera::overhead(256),
        Camera::third_person(cfg.third_person_px),
    ];
    for (i, name) in world.robot_names().iter().enumerate() {
        let body = world.robot_pose(i);
        for (cam, left) in [("front_left", true), ("front_right", false)] {
            cams.push(Camera::ego(
                &format!("{name}-{cam}"),
                cfg.ego_px,
                body,
                left,
            ));
        }
    }
    cams
}

/// Renders every camera; writes `out` (the map) and `out`-`camera`.png and
/// `out`-`camera`-depth.png beside it. Returns the paths written.
pub fn snapshot(world: &World, out: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let noise = &world.config().noise;
    let lighting = Lighting::at(
        world.time_s(),
        noise.lighting_amplitude,
        noise.lighting_period_s,
    );
    let boxes = world.draw_boxes(&[]);
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let stem = out.with_extension("");
    let mut written = Vec::new();
    for cam in all_cameras(world) {
        let frame: RgbdFrame = render(
            &cam,
            &boxes,
            lighting,
            noise.depth_noise_m,
            world.seed(),
            Culling::Screen,
        );
        if cam.name == "map" {
            write_png(out, cam.px, &frame.rgb)?;
            written.push(out.to_owned());
            continue;
        }
        let colour = PathBuf::from(format!("{}-{}.png", stem.display(), cam.name));
        let depth = PathBuf::from(format!("{}-{}-depth.png", stem.display(), cam.name));
        write_png(&colour, cam.px, &frame.rgb)?;
        write_png(&depth, cam.px, &depth_to_rgb(&frame.depth_m))?;
        written.push(colour);
        written.push(depth);
    }
    Ok(written)
}
