//! Where things go around the car: scene objects (clutter) and other parked cars, with
//! the clearances that keep them off the car, the camera and its line of sight.

use super::*;

/// Clearance kept between any clutter box and the camera, metres (horizontal).
pub const CAMERA_CLEARANCE_M: f64 = 1.5;
/// Clearance kept between any clutter box and the car's footprint, metres.
pub const CAR_CLEARANCE_M: f64 = 0.4;
/// Clearance kept between a tall object (building, tree) and the line of sight from the
/// camera to the car, metres (horizontal).
pub const SIGHT_CLEARANCE_M: f64 = 0.5;

/// Random clutter: buildings, trees, bins, posts, people and boxes scattered 4-35 m around
/// the car, sometimes a kerb beside it and, with probability `occluder_probability`, one or
/// two low objects between the camera and the car that may hide part of it. Nothing comes
/// within [`CAR_CLEARANCE_M`] of the car or [`CAMERA_CLEARANCE_M`] of the camera, and no
/// building or tree stands within [`SIGHT_CLEARANCE_M`] of the line of sight.
pub fn random_clutter<R: Rng>(
    rng: &mut R,
    footprint: &Footprint,
    camera_xy: [f64; 2],
    target_xy: [f64; 2],
    occluder_probability: f64,
) -> Vec<ClutterBox> {
    random_clutter_avoiding(
        rng,
        footprint,
        camera_xy,
        target_xy,
        occluder_probability,
        &[],
    )
}

fn grey_rgb(v: f32) -> Rgb {
    [v, v, v]
}

/// The colours of a piece of clutter: main, second, third part.
fn clutter_colours<R: Rng>(rng: &mut R, kind: ClutterKind) -> (Rgb, [Rgb; 2]) {
    let any = |rng: &mut R| hsv_to_linear(u(rng, 0.0, 360.0), u(rng, 0.0, 0.5), u(rng, 0.15, 0.8));
    match kind {
        ClutterKind::Building => {
            let wall = hsv_to_linear(u(rng, 15.0, 60.0), u(rng, 0.0, 0.35), u(rng, 0.35, 0.85));
            let glass = [u(rng, 0.01, 0.04), u(rng, 0.015, 0.05), u(rng, 0.02, 0.07)];
            (wall, [glass, scale(wall, 0.6)])
        }
        ClutterKind::Tree => (
            hsv_to_linear(u(rng, 70.0, 130.0), u(rng, 0.4, 0.8), u(rng, 0.15, 0.4)),
            [
                hsv_to_linear(u(rng, 20.0, 40.0), u(rng, 0.2, 0.5), u(rng, 0.15, 0.35)),
                grey_rgb(0.1),
            ],
        ),
        ClutterKind::Person => (
            any(rng),
            [
                hsv_to_linear(u(rng, 200.0, 240.0), u(rng, 0.0, 0.6), u(rng, 0.1, 0.5)),
                hsv_to_linear(u(rng, 15.0, 35.0), u(rng, 0.3, 0.6), u(rng, 0.35, 0.9)),
            ],
        ),
        ClutterKind::Kerb => {
            let g = u(rng, 0.25, 0.5);
            (grey_rgb(g), [grey_rgb(g), grey_rgb(g)])
        }
        ClutterKind::Bin => {
            let c = if rng.random::<bool>() {
                hsv_to_linear(u(rng, 90.0, 240.0), u(rng, 0.3, 0.8), u(rng, 0.15, 0.5))
            } else {
                grey_rgb(u(rng, 0.02, 0.2))
            };
            (c, [c, c])
        }
        ClutterKind::Post | ClutterKind::Box => {
            let c = any(rng);
            (c, [c, c])
        }
    }
}

/// A random size for a piece of clutter.
fn clutter_size<R: Rng>(rng: &mut R, kind: ClutterKind) -> [f64; 3] {
    match kind {
        ClutterKind::Building => [
            u64r(rng, 6.0, 20.0),
            u64r(rng, 5.0, 14.0),
            u64r(rng, 4.0, 16.0),
        ],
        ClutterKind::Tree => {
            let d = u64r(rng, 2.0, 6.0);
            [d, d, u64r(rng, d + 1.5, d + 6.0)]
        }
        ClutterKind::Bin => {
            let d = u64r(rng, 0.5, 0.75);
            [d, d * u64r(rng, 0.8, 1.0), u64r(rng, 0.8, 1.25)]
        }
        ClutterKind::Post => {
            let t = u64r(rng, 0.08, 0.22);
            [t, t, u64r(rng, 0.8, 3.5)]
        }
        ClutterKind::Person => [0.32, 0.5, u64r(rng, 1.5, 1.92)],
        ClutterKind::Kerb => [
            u64r(rng, 15.0, 40.0),
            u64r(rng, 0.15, 0.3),
            u64r(rng, 0.1, 0.16),
        ],
        ClutterKind::Box => [
            u64r(rng, 0.3, 3.0),
            u64r(rng, 0.3, 2.0),
            u64r(rng, 0.3, 2.5),
        ],
    }
}

/// [`random_clutter`], also keeping [`CAR_CLEARANCE_M`] from each rectangle of `avoid`
/// (other cars).
pub fn random_clutter_avoiding<R: Rng>(
    rng: &mut R,
    footprint: &Footprint,
    camera_xy: [f64; 2],
    target_xy: [f64; 2],
    occluder_probability: f64,
    avoid: &[GroundRect],
) -> Vec<ClutterBox> {
    let mut boxes: Vec<ClutterBox> = Vec::new();
    let car = GroundRect::of_footprint(footprint);
    let fits = |b: &ClutterBox, placed: &[ClutterBox]| -> bool {
        let r = b.rect();
        let tall = matches!(b.kind, ClutterKind::Building | ClutterKind::Tree);
        let clear_of_sight = !tall
            || (0..=16).all(|k| {
                let f = k as f64 / 16.0;
                let p = [
                    camera_xy[0] + (target_xy[0] - camera_xy[0]) * f,
                    camera_xy[1] + (target_xy[1] - camera_xy[1]) * f,
                ];
                r.distance_to(p) > SIGHT_CLEARANCE_M
            });
        !r.overlaps(&car, CAR_CLEARANCE_M)
            && r.distance_to(camera_xy) > CAMERA_CLEARANCE_M
            && avoid.iter().all(|a| !r.overlaps(a, CAR_CLEARANCE_M))
            && placed
                .iter()
                .all(|p| p.kind == ClutterKind::Kerb || !r.overlaps(&p.rect(), 0.1))
            && clear_of_sight
    };
    if rng.random::<f32>() < 0.35 {
        let side = if rng.random::<bool>() { 1.0 } else { -1.0 };
        let kind = ClutterKind::Kerb;
        let (colour, colours) = clutter_colours(rng, kind);
        let size = clutter_size(rng, kind);
        let b = ClutterBox {
            centre: [
                target_xy[0] + u64r(rng, -5.0, 5.0),
                target_xy[1] + side * (footprint.half_width + u64r(rng, 0.7, 2.5) + 0.5 * size[1]),
            ],
            yaw_rad: u64r(rng, -0.03, 0.03),
            size,
            colour,
            kind,
            colours,
        };
        if fits(&b, &boxes) {
            boxes.push(b);
        }
    }
    let n = rng.random_range(0..14);
    for _ in 0..n {
        let kind = match rng.random_range(0..20) {
            0..=2 => ClutterKind::Building,
            3..=6 => ClutterKind::Tree,
            7..=9 => ClutterKind::Bin,
            10..=12 => ClutterKind::Post,
            13..=15 => ClutterKind::Person,
            _ => ClutterKind::Box,
        };
        let dist = match kind {
            ClutterKind::Building => u64r(rng, 12.0, 35.0),
            ClutterKind::Tree => u64r(rng, 5.0, 30.0),
            _ => u64r(rng, 3.0, 25.0),
        };
        let a = u64r(rng, 0.0, std::f64::consts::TAU);
        let (colour, colours) = clutter_colours(rng, kind);
        let b = ClutterBox {
            centre: [target_xy[0] + dist * a.cos(), target_xy[1] + dist * a.sin()],
            yaw_rad: u64r(rng, 0.0, std::f64::consts::PI),
            size: clutter_size(rng, kind),
            colour,
            kind,
            colours,
        };
        if fits(&b, &boxes) {
            boxes.push(b);
        }
    }
    if rng.random::<f64>() < occluder_probability {
        let count = rng.random_range(1..=2);
        let (dx, dy) = (target_xy[0] - camera_xy[0], target_xy[1] - camera_xy[1]);
        let len = dx.hypot(dy).max(1e-6);
        let (ux, uy) = (dx / len, dy / len);
        for _ in 0..count {
            let f = u64r(rng, 0.3, 0.8);
            let lateral = u64r(rng, -2.5, 2.5) * f;
            let kind = match rng.random_range(0..4) {
                0 => ClutterKind::Bin,
                1 => ClutterKind::Person,
                2 => ClutterKind::Post,
                _ => ClutterKind::Box,
            };
            let size = match kind {
                ClutterKind::Box => [
                    u64r(rng, 0.3, 1.5),
                    u64r(rng, 0.3, 1.0),
                    u64r(rng, 0.4, 1.4),
                ],
                k => clutter_size(rng, k),
            };
            let (colour, colours) = clutter_colours(rng, kind);
            let b = ClutterBox {
                centre: [
                    camera_xy[0] + ux * len * f - uy * lateral,
                    camera_xy[1] + uy * len * f + ux * lateral,
                ],
                yaw_rad: u64r(rng, 0.0, std::f64::consts::PI),
                size,
                colour,
                kind,
                colours,
            };
            if fits(&b, &boxes) {
                boxes.push(b);
            }
        }
    }
    boxes
}

/// Other parked cars around the target: `count` tries, each beside, in front of or behind
/// the target (headings parallel to it, as in a car park) or, with probability
/// `in_front_probability`, between the camera and the target, partly hiding it. Models
/// are built-in cars or procedural ones, each with its own paint. None comes within
/// [`CAR_CLEARANCE_M`] of the target or of another distractor, or within
/// [`CAMERA_CLEARANCE_M`] + its own size of the camera.
pub fn random_distractors<R: Rng>(
    rng: &mut R,
    footprint: &Footprint,
    camera_xy: [f64; 2],
    count: usize,
    in_front_probability: f64,
) -> Vec<Distractor> {
    let builtins = crossvs_world::cars::builtin_cars().unwrap_or_default();
    let target = GroundRect::of_footprint(footprint);
    let mut out: Vec<Distractor> = Vec::new();
    for i in 0..count {
        let model = if builtins.is_empty() || rng.random::<f32>() < 0.5 {
            match crossvs_world::procedural::random_car(
                &format!("distractor_{i}"),
                &crossvs_world::procedural::ShapeRanges::default(),
                rng,
            ) {
                Ok(m) => m,
                Err(_) => continue,
            }
        } else {
            builtins[rng.random_range(0..builtins.len())].clone()
        };
        let paint = hsv_to_linear(
            u(rng, 0.0, 360.0),
            if rng.random::<f32>() < 0.5 {
                u(rng, 0.0, 0.15)
            } else {
                u(rng, 0.3, 0.9)
            },
            u(rng, 0.1, 0.9),
        );
        let half_l = 0.5 * model.dimensions.length_m;
        let half_w = 0.5 * model.dimensions.width_m;
        // a few positions tried for each car: the first that fits is kept
        let mut spare = Some(model);
        for _ in 0..DISTRACTOR_ATTEMPTS {
            let Some(m) = spare.take() else { break };
            let turn = if rng.random::<bool>() {
                0.0
            } else {
                std::f64::consts::PI
            };
            let (centre, yaw) = if rng.random::<f64>() < in_front_probability {
                // on the line of sight, a fraction of the way to the camera, shifted sideways
                let (dx, dy) = (
                    camera_xy[0] - target.centre[0],
                    camera_xy[1] - target.centre[1],
                );
                let len = dx.hypot(dy).max(1e-6);
                let (ux, uy) = (dx / len, dy / len);
                let f = u64r(rng, 0.35, 0.65);
                let lateral = u64r(rng, -1.5, 1.5);
                (
                    [
                        target.centre[0] + ux * len * f - uy * lateral,
                        target.centre[1] + uy * len * f + ux * lateral,
                    ],
                    u64r(rng, 0.0, std::f64::consts::TAU),
                )
            } else {
                let jitter = u64r(rng, -0.08, 0.08);
                match rng.random_range(0..3) {
                    0 | 1 => {
                        let side = if rng.random::<bool>() { 1.0 } else { -1.0 };
                        let y = side * (footprint.half_width + half_w + u64r(rng, 0.8, 2.0));
                        ([target.centre[0] + u64r(rng, -1.0, 1.0), y], turn + jitter)
                    }
                    _ => {
                        let end = if rng.random::<bool>() { 1.0 } else { -1.0 };
                        let x = target.centre[0]
                            + end * (target.half[0] + half_l + u64r(rng, 0.8, 2.5));
                        ([x, u64r(rng, -0.4, 0.4)], turn + jitter)
                    }
                }
            };
            let d = Distractor {
                model: m,
                centre,
                yaw_rad: yaw,
                paint,
            };
            let r = d.rect();
            let camera_gap = CAMERA_CLEARANCE_M + 0.5;
            let fits = !r.overlaps(&target, CAR_CLEARANCE_M)
                && r.distance_to(camera_xy) > camera_gap
                && out.iter().all(|o| !r.overlaps(&o.rect(), CAR_CLEARANCE_M));
            if fits {
                out.push(d);
            } else {
                spare = Some(d.model);
            }
        }
    }
    out
}

/// Positions tried for each distractor car before it is given up.
pub const DISTRACTOR_ATTEMPTS: usize = 4;

/// The clutter as one mesh: piece `i`'s parts get material `Clutter(4 * i + part)` (see
/// [`Look::clutter_albedo`]).
pub fn clutter_mesh(boxes: &[ClutterBox]) -> Mesh {
    let mut mesh = Mesh::default();
    for (i, b) in boxes.iter().enumerate() {
        crate::objects::add_clutter(&mut mesh, b, (i.min(u16::MAX as usize / 4) * 4) as u16);
    }
    mesh
}
