//! The draw list: the scene as coloured boxes ([`DrawBox`]) for the
//! renderer, objects optionally drawn elsewhere than they are (goal images
//! move nothing), robots only where they occlude, look-alike clutter only
//! where the noise config asks; and the scene's [`colours`], which the
//! reward server's colour models are written against.

use super::dustpan::{Dustpan, DustpanState};
use super::{
    BAG_HALF_M, BROOM_HEAD_HALF_M, CHAIR_GRASP_LOCAL, CHAIR_HALF_M, DUSTPAN_LEN_M, DUSTPAN_PAN_M,
    ObjectId, PEN_X_M, PEN_Y_M, Pose2, ROBOT_HALF_M, TABLE_HALF_M, World,
};

/// One drawable box of the scene, for the renderer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DrawBox {
    /// What it belongs to.
    pub tag: Tag,
    /// Centre (x, y, z), metres.
    pub centre: [f64; 3],
    /// Half extents along its own axes, metres.
    pub half: [f64; 3],
    /// Yaw about z, radians.
    pub yaw: f64,
    /// Pitch about its own y axis (positive tips +x up), radians.
    pub pitch: f64,
    /// Albedo, linear RGB in 0..=1.
    pub colour: [f64; 3],
}

/// What a drawn box belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tag {
    /// The railings.
    Railing,
    /// The table.
    Table,
    /// A task object.
    Object(ObjectId),
    /// A robot, by index.
    Robot(usize),
    /// A look-alike object outside the pen.
    Clutter,
}

/// Colours (linear RGB) of the scene; the reward server's colour models
/// in the task files are written against these.
pub mod colours {
    /// Spot yellow (hue ~49 degrees).
    pub const ROBOT: [f64; 3] = [0.95, 0.80, 0.10];
    /// Spot's legs.
    pub const ROBOT_LEGS: [f64; 3] = [0.12, 0.12, 0.12];
    /// The chair (blue, hue ~220 degrees).
    pub const CHAIR: [f64; 3] = [0.15, 0.32, 0.85];
    /// The paper bag (brown, hue ~30 degrees).
    pub const BAG: [f64; 3] = [0.62, 0.41, 0.18];
    /// The dustpan and its red broom handle (hue ~0 degrees).
    pub const DUSTPAN: [f64; 3] = [0.85, 0.08, 0.10];
    /// The sweeper's broom (green, hue ~140 degrees).
    pub const BROOM: [f64; 3] = [0.12, 0.45, 0.22];
    /// The table (near white, low saturation).
    pub const TABLE: [f64; 3] = [0.80, 0.80, 0.77];
    /// The railings.
    pub const RAILING: [f64; 3] = [0.30, 0.30, 0.32];
    /// The pen's floor.
    pub const FLOOR: [f64; 3] = [0.55, 0.57, 0.53];
    /// The floor outside the pen.
    pub const OUTSIDE: [f64; 3] = [0.42, 0.42, 0.42];
    /// What a ray that hits nothing sees.
    pub const SKY: [f64; 3] = [0.70, 0.78, 0.88];
}

impl World {
    /// Every box to draw, with objects placed at `overrides` where given
    /// (goal images are drawn without moving anything).
    pub fn draw_boxes(&self, overrides: &[(ObjectId, Pose2)]) -> Vec<DrawBox> {
        let mut out = Vec::new();
        let over = |id: ObjectId| overrides.iter().find(|(o, _)| *o == id).map(|(_, p)| *p);
        // Railings: a top rail, a kick board and posts every metre.
        let rail = |out: &mut Vec<DrawBox>, centre: [f64; 2], len: f64, along_x: bool| {
            let (hx, hy) = if along_x {
                (len / 2.0, 0.03)
            } else {
                (0.03, len / 2.0)
            };
            for (z, hz) in [(0.85, 0.04), (0.15, 0.1)] {
                out.push(DrawBox {
                    tag: Tag::Railing,
                    centre: [centre[0], centre[1], z],
                    half: [hx, hy, hz],
                    yaw: 0.0,
                    pitch: 0.0,
                    colour: colours::RAILING,
                });
            }
        };
        rail(&mut out, [PEN_X_M / 2.0, -0.03], PEN_X_M, true);
        rail(&mut out, [PEN_X_M / 2.0, PEN_Y_M + 0.03], PEN_X_M, true);
        rail(&mut out, [-0.03, PEN_Y_M / 2.0], PEN_Y_M, false);
        rail(&mut out, [PEN_X_M + 0.03, PEN_Y_M / 2.0], PEN_Y_M, false);
        for k in 0..=6 {
            for (x, y) in [(k as f64, -0.03), (k as f64, PEN_Y_M + 0.03)] {
                out.push(post(x, y));
            }
        }
        for k in 1..5 {
            for (x, y) in [(-0.03, k as f64), (PEN_X_M + 0.03, k as f64)] {
                out.push(post(x, y));
            }
        }
        if let Some(c) = self.table_centre() {
            out.push(DrawBox {
                tag: Tag::Table,
                centre: [c[0], c[1], 0.74],
                half: [TABLE_HALF_M[0], TABLE_HALF_M[1], 0.025],
                yaw: 0.0,
                pitch: 0.0,
                colour: colours::TABLE,
            });
            for (sx, sy) in [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)] {
                out.push(DrawBox {
                    tag: Tag::Table,
                    centre: [
                        c[0] + sx * (TABLE_HALF_M[0] - 0.05),
                        c[1] + sy * (TABLE_HALF_M[1] - 0.05),
                        0.36,
                    ],
                    half: [0.025, 0.025, 0.36],
                    yaw: 0.0,
                    pitch: 0.0,
                    colour: colours::TABLE,
                });
            }
        }
        if let Some(h) = self.chair {
            let pose = over(ObjectId::Chair).unwrap_or_else(|| self.phys.pose(h));
            chair_boxes(&mut out, pose);
        }
        if let Some(h) = self.bag {
            let truth = self.ground_truth();
            let bag = truth.iter().find(|o| o.id == ObjectId::Bag);
            let (pose, z) = match (over(ObjectId::Bag), bag) {
                (Some(p), _) => (p, 0.125),
                (None, Some(b)) if b.held_by.is_some() => {
                    (b.pose, (b.part_height_m - 0.15).max(0.125))
                }
                _ => (self.phys.pose(h), 0.125),
            };
            out.push(DrawBox {
                tag: Tag::Object(ObjectId::Bag),
                centre: [pose.x, pose.y, z],
                half: [BAG_HALF_M[0], BAG_HALF_M[1], 0.125],
                yaw: pose.yaw,
                pitch: 0.0,
                colour: colours::BAG,
            });
        }
        if let Some(d) = &self.dustpan {
            let d = match over(ObjectId::Dustpan) {
                Some(p) => Dustpan {
                    base: [p.x, p.y],
                    heading: p.yaw,
                    tilt: std::f64::consts::FRAC_PI_2,
                    roll: 0.0,
                    state: DustpanState::Standing,
                },
                None => *d,
            };
            dustpan_boxes(&mut out, &d);
        }
        if let Some((h, _)) = self.broom {
            let head = self.phys.pose(h);
            out.push(DrawBox {
                tag: Tag::Object(ObjectId::Broom),
                centre: [head.x, head.y, 0.05],
                half: [BROOM_HEAD_HALF_M[0], BROOM_HEAD_HALF_M[1], 0.05],
                yaw: head.yaw,
                pitch: 0.0,
                colour: colours::BROOM,
            });
            if let Some(i) = self
                .robots
                .iter()
                .position(|r| r.holding == Some(ObjectId::Broom))
            {
                let hand = self.hand_world(i);
                let top = [hand[0], hand[1], hand[2].max(0.3)];
                out.push(DrawBox {
                    tag: Tag::Object(ObjectId::Broom),
                    centre: [top[0], top[1], (top[2] + 0.1) / 2.0],
                    half: [0.015, 0.015, (top[2] - 0.1) / 2.0],
                    yaw: 0.0,
                    pitch: 0.0,
                    colour: colours::BROOM,
                });
            }
        }
        if self.cfg.noise.robots_occlude {
            for i in 0..self.robots.len() {
                self.robot_boxes(&mut out, i);
            }
        }
        if self.cfg.noise.clutter {
            clutter_boxes(&mut out);
        }
        out
    }

    fn robot_boxes(&self, out: &mut Vec<DrawBox>, i: usize) {
        let pose = self.robot_pose(i);
        let tag = Tag::Robot(i);
        let at = |bx: f64, by: f64| pose.apply(bx, by);
        let c = at(0.0, 0.0);
        out.push(DrawBox {
            tag,
            centre: [c[0], c[1], 0.5],
            half: [ROBOT_HALF_M[0], ROBOT_HALF_M[1] - 0.05, 0.12],
            yaw: pose.yaw,
            pitch: 0.0,
            colour: colours::ROBOT,
        });
        for (lx, ly) in [(0.4, 0.17), (0.4, -0.17), (-0.4, 0.17), (-0.4, -0.17)] {
            let p = at(lx, ly);
            out.push(DrawBox {
                tag,
                centre: [p[0], p[1], 0.19],
                half: [0.04, 0.04, 0.19],
                yaw: pose.yaw,
                pitch: 0.0,
                colour: colours::ROBOT_LEGS,
            });
        }
        // The arm: a bar from the shoulder to the hand, and the gripper.
        let r = &self.robots[i];
        let shoulder = [0.3, 0.0, 0.65];
        let hand = [r.hand.x, r.hand.y, r.hand.z];
        let d = [
            hand[0] - shoulder[0],
            hand[1] - shoulder[1],
            hand[2] - shoulder[2],
        ];
        let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-3);
        let mid = at((shoulder[0] + hand[0]) / 2.0, (shoulder[1] + hand[1]) / 2.0);
        let yaw_local = d[1].atan2(d[0]);
        let pitch = (d[2] / len).asin();
        out.push(DrawBox {
            tag,
            centre: [mid[0], mid[1], (shoulder[2] + hand[2]) / 2.0],
            half: [len / 2.0, 0.035, 0.035],
            yaw: pose.yaw + yaw_local,
            pitch,
            colour: colours::ROBOT_LEGS,
        });
        let h = at(hand[0], hand[1]);
        out.push(DrawBox {
            tag,
            centre: [h[0], h[1], hand[2]],
            half: [0.06, 0.04, 0.04],
            yaw: pose.yaw + r.hand.yaw,
            pitch: 0.0,
            colour: colours::ROBOT_LEGS,
        });
    }
}

fn post(x: f64, y: f64) -> DrawBox {
    DrawBox {
        tag: Tag::Railing,
        centre: [x, y, 0.45],
        half: [0.03, 0.03, 0.45],
        yaw: 0.0,
        pitch: 0.0,
        colour: colours::RAILING,
    }
}

fn chair_boxes(out: &mut Vec<DrawBox>, pose: Pose2) {
    let tag = Tag::Object(ObjectId::Chair);
    let at = |bx: f64, by: f64| pose.apply(bx, by);
    let seat = at(0.0, 0.0);
    out.push(DrawBox {
        tag,
        centre: [seat[0], seat[1], 0.45],
        half: [CHAIR_HALF_M - 0.02, CHAIR_HALF_M - 0.02, 0.03],
        yaw: pose.yaw,
        pitch: 0.0,
        colour: colours::CHAIR,
    });
    let back = at(CHAIR_GRASP_LOCAL[0], 0.0);
    out.push(DrawBox {
        tag,
        centre: [back[0], back[1], 0.68],
        half: [0.025, CHAIR_HALF_M - 0.02, 0.22],
        yaw: pose.yaw,
        pitch: 0.0,
        colour: colours::CHAIR,
    });
    for (lx, ly) in [(0.2, 0.2), (0.2, -0.2), (-0.2, 0.2), (-0.2, -0.2)] {
        let p = at(lx, ly);
        out.push(DrawBox {
            tag,
            centre: [p[0], p[1], 0.21],
            half: [0.02, 0.02, 0.21],
            yaw: pose.yaw,
            pitch: 0.0,
            colour: colours::CHAIR,
        });
    }
}

fn dustpan_boxes(out: &mut Vec<DrawBox>, d: &Dustpan) {
    let tag = Tag::Object(ObjectId::Dustpan);
    let (s, c) = d.heading.sin_cos();
    let (st, ct) = d.tilt.sin_cos();
    let along = |l: f64| {
        [
            d.base[0] + c * ct * l,
            d.base[1] + s * ct * l,
            st * l + 0.015,
        ]
    };
    let pan = along(DUSTPAN_PAN_M / 2.0);
    out.push(DrawBox {
        tag,
        centre: pan,
        half: [DUSTPAN_PAN_M / 2.0, 0.15, 0.015],
        yaw: d.heading,
        pitch: d.tilt,
        colour: colours::DUSTPAN,
    });
    let handle_len = DUSTPAN_LEN_M - DUSTPAN_PAN_M;
    let handle = along(DUSTPAN_PAN_M + handle_len / 2.0);
    out.push(DrawBox {
        tag,
        centre: handle,
        half: [handle_len / 2.0, 0.02, 0.02],
        yaw: d.heading,
        pitch: d.tilt,
        colour: colours::DUSTPAN,
    });
}

fn clutter_boxes(out: &mut Vec<DrawBox>) {
    for (centre, half, colour) in [
        ([3.0, 6.2, 0.3], [0.3, 0.3, 0.3], colours::CHAIR),
        ([-1.0, 3.5, 0.15], [0.2, 0.15, 0.15], colours::BAG),
        ([7.0, 2.0, 0.05], [0.5, 0.03, 0.03], colours::DUSTPAN),
        ([1.5, 6.0, 0.15], [0.15, 0.1, 0.15], colours::BAG),
    ] {
        out.push(DrawBox {
            tag: Tag::Clutter,
            centre,
            half,
            yaw: 0.3,
            pitch: 0.0,
            colour,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    #[test]
    fn dustpan_boxes_rise_with_the_tilt() {
        let mut d = Dustpan {
            base: [2.0, 3.0],
            heading: 0.0,
            tilt: 0.0,
            roll: 0.0,
            state: DustpanState::Lying,
        };
        let mut out = Vec::new();
        dustpan_boxes(&mut out, &d);
        let [pan, handle] = [out[0], out[1]];
        assert!(pan.tag == Tag::Object(ObjectId::Dustpan) && handle.tag == pan.tag);
        let handle_mid = DUSTPAN_PAN_M + (DUSTPAN_LEN_M - DUSTPAN_PAN_M) / 2.0;
        assert!((handle.centre[0] - (2.0 + handle_mid)).abs() < 1e-9);
        assert!((handle.centre[2] - 0.015).abs() < 1e-9);
        d.tilt = FRAC_PI_2;
        d.state = DustpanState::Standing;
        out.clear();
        dustpan_boxes(&mut out, &d);
        let handle = out[1];
        assert!((handle.centre[0] - 2.0).abs() < 1e-9);
        assert!((handle.centre[2] - (handle_mid + 0.015)).abs() < 1e-9);
        assert_eq!(handle.pitch, FRAC_PI_2);
    }

    #[test]
    fn chair_backrest_is_drawn_at_the_grasp() {
        let pose = Pose2::new(2.0, 1.0, FRAC_PI_2);
        let mut out = Vec::new();
        chair_boxes(&mut out, pose);
        // Seat, backrest, four legs.
        assert_eq!(out.len(), 6);
        assert!(out.iter().all(|b| b.tag == Tag::Object(ObjectId::Chair)));
        let back = pose.apply(CHAIR_GRASP_LOCAL[0], 0.0);
        assert!((out[1].centre[0] - back[0]).abs() < 1e-9);
        assert!((out[1].centre[1] - back[1]).abs() < 1e-9);
    }
}
