//! The low-poly car mesh, built around a car's 14 keypoints and dimensions.
//!
//! Car frame: x forward, y left, z up, metres (see [`crossvs_world::cars`]). The mesh passes
//! exactly through every keypoint, each one a vertex of the mesh
//! ([`CarMesh::keypoint_vertices`]), so the depth of a keypoint is the depth of the surface
//! it marks:
//! - **lower body**: a loft of one cross-section ring (14 vertices per side) through
//!   stations along x, closed by a front and a rear fascia. A fascia is a 5 x 6 vertex
//!   grid (columns across y, rows up z) whose light vertex is the head or tail light
//!   keypoint; the four cells around it are the light lens, the bumper protrudes
//!   [`crossvs_world::cars::LIGHT_INSET_M`] ahead of the lights, the corners are rounded back in
//!   plan. Stations follow the bonnet, the belt line and the boot deck; the side wall's
//!   lower edge follows a wheel arch around each wheel; the underbody and wheel wells stay
//!   inboard of the tyres;
//! - **cabin**: a six-faced greenhouse from the belt line to the four roof-corner
//!   keypoints; windscreen, rear and side windows are glass cells inset in their faces
//!   (pillars in paint);
//! - **wheels**: a tyre (tread, outer sidewall, inner disc) around each wheel-centre
//!   keypoint; the hub disc, whose centre is the keypoint, is recessed a few centimetres
//!   inside the sidewall, so it hides behind the tyre when seen nearly edge-on;
//! - **mirrors**: a housing from inside the cabin wall to a shallow pyramid whose apex is
//!   the mirror keypoint (the part of the car sticking out farthest), mirror glass facing
//!   back.
//!
//! - **pickup bed**: for a pickup, the loft's top behind the cab drops to a floor above
//!   the rear wheels between nearly upright end walls, lined in black plastic;
//! - **shape**: the side wall tucks in towards the sill and the shoulder (tumblehome), the
//!   shoulder is bevelled where the lights leave room, bonnet, boot and roof are crowned.
//!
//! Every part is wound outwards, and after subdivision the mesh gets smooth-shading
//! attributes ([`Mesh::smooth_shading`]): per-corner normals averaged within a material's
//! smoothing group and creased above [`CREASE_DEG`] (so glass meets paint, and the wheel
//! arches meet the wheel wells, in a crease), and per-corner detail coordinates on the
//! panels the shader paints details on ([`crate::material`]: door seams and handles,
//! plates, grille, wipers, tread, sidewall, spokes, lamps).
//!
//! The left half is built from the left keypoints and the right half from the right ones
//! (so an asymmetric car file is honoured); the centre-line vertices come from the mean of
//! both sides, so the halves meet without a crack.

use std::cell::RefCell;

use firmware_core::nalgebra::{Point3, Vector3};

use crate::mesh::{triangle_normal, Detail, Material, Mesh, Triangle};

mod detail;
mod parts;
use crossvs_world::cars::{CarModel, CAR_KEYPOINTS, LIGHT_INSET_M};
use detail::*;
use parts::*;

/// Longest mesh edge after subdivision, metres (see [`Mesh::subdivide`]).
pub const MAX_EDGE_M: f64 = 0.3;

/// Segments around a wheel.
pub const WHEEL_SEGMENTS: usize = 18;

/// Why a car cannot be meshed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CarMeshError {
    /// The keypoints are not laid out like a car's.
    #[error("car `{car}` cannot be meshed: {problem}")]
    Layout {
        /// The car's name.
        car: String,
        /// What is wrong.
        problem: &'static str,
    },
}

/// A car mesh and where its keypoints are in it.
#[derive(Clone, Debug, PartialEq)]
pub struct CarMesh {
    /// The mesh, car frame.
    pub mesh: Mesh,
    /// For each keypoint (order of `CAR_KEYPOINT_NAMES`), the index of the vertex placed
    /// exactly on it.
    pub keypoint_vertices: [u32; CAR_KEYPOINTS],
    /// The body's footprint: rear and front bumper x, half-width, metres (for the ground
    /// shadow).
    pub footprint: Footprint,
}

/// The body's extent on the ground, car frame, metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Footprint {
    /// Rear bumper x.
    pub x_min: f64,
    /// Front bumper x.
    pub x_max: f64,
    /// Half of the body width.
    pub half_width: f64,
    /// Roof height.
    pub height: f64,
}

/// Dimensions shared by both halves.
#[derive(Clone, Debug)]
struct Shared {
    /// Half body width.
    hw: f64,
    /// Sill (underbody) height.
    z0: f64,
    /// Belt line (base of the side windows).
    z_belt: f64,
    /// Bonnet leading edge and boot deck trailing edge heights.
    z_bonnet: f64,
    z_deck: f64,
    /// Windscreen and rear window base x.
    x_ws: f64,
    x_rw: f64,
    /// Centre-line crown of the upper surfaces.
    crown: f64,
    /// Inset of the top edge of the side wall.
    bevel: f64,
    /// Light x (mean of both sides) of the front and rear fascia.
    x_head: f64,
    x_tail: f64,
    /// Middle stations, front to rear.
    stations: Vec<f64>,
    /// A pickup's bed.
    bed: Option<Bed>,
}

/// A pickup's open bed: the loft's top is lowered to its floor between its ends.
#[derive(Clone, Copy, Debug)]
struct Bed {
    /// Front (behind the cab) and rear (inside the tailgate) x of the floor's ends.
    x_front: f64,
    x_back: f64,
    /// Floor height.
    z_floor: f64,
}

impl Bed {
    /// Whether station `x` lies over the bed's floor.
    fn holds(&self, x: f64) -> bool {
        x < self.x_front - 0.01 && x > self.x_back + 0.01
    }

    /// Whether a triangle of material `m` with centroid `c` lines the bed.
    fn lines(&self, c: &Point3<f64>, m: Material) -> bool {
        m == Material::Trim
            && c.x < self.x_front + 0.01
            && c.x > self.x_back - 0.01
            && c.z > self.z_floor - 0.01
    }
}

/// One fascia (front or rear) of one side.
#[derive(Clone, Copy, Debug)]
struct Fascia {
    /// +1 at the front, -1 at the rear.
    dir: f64,
    /// Light keypoint (x, |y|, z).
    light: [f64; 3],
    /// Light lens half-width and half-height.
    lw: f64,
    lh: f64,
    /// Plan-view rounding of the corners (how far the side edge sits behind the lights).
    corner: f64,
    /// Bumper top height.
    z_bumper: f64,
    /// Top edge height (bonnet front or deck rear).
    z_top: f64,
}

/// A wheel of one side.
#[derive(Clone, Copy, Debug)]
struct Wheel {
    /// Centre keypoint (x, |y|, z).
    centre: [f64; 3],
    radius: f64,
    /// Outer sidewall and inner face, |y|.
    y_outer: f64,
    y_inner: f64,
    /// Wheel arch radius.
    arch: f64,
}

/// The parameters of one side.
#[derive(Clone, Copy, Debug)]
struct Side {
    /// +1 left, -1 right.
    s: f64,
    front: Fascia,
    rear: Fascia,
    wheels: [Wheel; 2],
}

fn lerp(a: f64, b: f64, t: f64) -> f64 {
    a + (b - a) * t
}

impl Fascia {
    fn cols(&self, hw: f64) -> [f64; 5] {
        let y = self.light[1];
        [0.0, y - self.lw, y, y + self.lw, hw]
    }

    fn rows(&self, z0: f64) -> [f64; 6] {
        let z = self.light[2];
        [z0, self.z_bumper, z - self.lh, z, z + self.lh, self.z_top]
    }

    /// x of row `r` at the centre columns (before the corner rounding).
    fn row_x(&self, r: usize) -> f64 {
        let x = self.light[0];
        let bumper = x + self.dir * LIGHT_INSET_M;
        match r {
            0 => bumper - self.dir * 0.06,
            1 => bumper,
            2..=4 => x,
            _ => x - self.dir * 0.08,
        }
    }

    /// How far the surface at `y` sits behind the light plane (0 up to the light).
    fn pullback(&self, y: f64, hw: f64) -> f64 {
        let y_light = self.light[1];
        let f = ((y - y_light) / (hw - y_light)).max(0.0);
        self.dir * self.corner * f * f
    }

    fn mean(a: &Self, b: &Self) -> Self {
        let m = |p: f64, q: f64| 0.5 * (p + q);
        Self {
            dir: a.dir,
            light: [
                m(a.light[0], b.light[0]),
                m(a.light[1], b.light[1]),
                m(a.light[2], b.light[2]),
            ],
            lw: m(a.lw, b.lw),
            lh: m(a.lh, b.lh),
            corner: m(a.corner, b.corner),
            z_bumper: m(a.z_bumper, b.z_bumper),
            z_top: m(a.z_top, b.z_top),
        }
    }
}

impl Shared {
    /// Height of the upper surface's side edge at station `x`.
    fn z_top(&self, x: f64, front: &Fascia, rear: &Fascia) -> f64 {
        let xf = front.row_x(5);
        let xr = rear.row_x(5);
        if x >= self.x_ws {
            lerp(
                self.z_belt,
                self.z_bonnet,
                ((x - self.x_ws) / (xf - self.x_ws)).clamp(0.0, 1.0),
            )
        } else if x <= self.x_rw {
            lerp(
                self.z_belt,
                self.z_deck,
                ((self.x_rw - x) / (self.x_rw - xr)).clamp(0.0, 1.0),
            )
        } else {
            self.z_belt
        }
    }

    /// The side wall's |y| at height `z`: widest a little below the middle, tucked in
    /// towards the sill and, more, towards the shoulder (the body's tumblehome).
    fn side_y(&self, z: f64) -> f64 {
        let zc = self.z0 + 0.45 * (self.z_belt - self.z0);
        let (t, k) = if z < zc {
            ((zc - z) / (zc - self.z0).max(0.05), 0.035)
        } else {
            ((z - zc) / (self.z_belt - zc).max(0.05), 0.05)
        };
        let t = t.clamp(0.0, 1.3);
        self.hw - k * t * t
    }

    fn crown_at(&self, y: f64) -> f64 {
        let f = y / self.hw;
        self.crown * (1.0 - f * f)
    }
}

impl Side {
    /// Height of the side wall's lower edge at station `x` (the wheel arches).
    fn z_lower(&self, x: f64, z0: f64) -> f64 {
        let mut z = z0;
        for w in &self.wheels {
            let dx = x - w.centre[0];
            if dx.abs() <= w.arch {
                z = z.max(w.centre[2] + (w.arch * w.arch - dx * dx).max(0.0).sqrt());
            }
        }
        z
    }
}

thread_local! {
    /// The last car meshed on this thread, and its mesh: a renderer meshes the same car
    /// frame after frame.
    static LAST_MESH: RefCell<Option<(CarModel, CarMesh)>> = const { RefCell::new(None) };
}

/// Builds the mesh of a car (car frame), subdivided to [`MAX_EDGE_M`], with its
/// smooth-shading attributes. The last car's mesh is kept per thread, so meshing the same
/// car again is a copy.
pub fn build_car_mesh(car: &CarModel) -> Result<CarMesh, CarMeshError> {
    let cached = LAST_MESH.with(|last| {
        last.borrow()
            .as_ref()
            .filter(|(c, _)| c == car)
            .map(|(_, m)| m.clone())
    });
    if let Some(m) = cached {
        return Ok(m);
    }
    let m = mesh_car(car)?;
    LAST_MESH.with(|last| *last.borrow_mut() = Some((car.clone(), m.clone())));
    Ok(m)
}

/// Builds the mesh of a car, as [`build_car_mesh`] without the cache.
fn mesh_car(car: &CarModel) -> Result<CarMesh, CarMeshError> {
    let bad = |problem: &'static str| CarMeshError::Layout {
        car: car.name.clone(),
        problem,
    };
    if !car
        .keypoints
        .iter()
        .all(|p| p.coords.iter().all(|v| v.is_finite()))
    {
        return Err(bad("a keypoint is not finite"));
    }
    let k = &car.keypoints;
    let abs_y = |p: &Point3<f64>| [p.x, p.y.abs(), p.z];
    // per side: wheels F, B, head, tail, mirror, roof F, roof B
    let side_points = |left: bool| -> [[f64; 3]; 7] {
        let o = usize::from(!left);
        [0, 2, 4, 6, 8, 10, 12].map(|i| abs_y(&k[i + o]))
    };
    let (lp, rp) = (side_points(true), side_points(false));
    for p in [&lp, &rp] {
        let (wf, wb, head, tail, _m, rf, rb) = (p[0], p[1], p[2], p[3], p[4], p[5], p[6]);
        if !(head[0] > wf[0] && wf[0] > wb[0] && wb[0] > tail[0]) {
            return Err(bad("expected headlights, front wheels, rear wheels and tail lights in that order along x"));
        }
        if !(rf[0] > rb[0] + 0.2 && rf[0] < head[0] && rb[0] > tail[0]) {
            return Err(bad("expected the roof's front corners ahead of its rear corners, both between the lights"));
        }
        if !(wf[2] > 0.05 && wb[2] > 0.05) {
            return Err(bad("wheel centres must be above the ground"));
        }
    }
    if !(0..7).all(|i| k[2 * i].y > 0.05 && k[2 * i + 1].y < -0.05) {
        return Err(bad(
            "left keypoints must have y > 0.05 m and right ones y < -0.05 m",
        ));
    }
    let d = car.dimensions;
    let mean = |i: usize, c: usize| 0.5 * (lp[i][c] + rp[i][c]);
    let wheel_r = |p: &[f64; 3]| d.wheel_radius_m.min(p[2]);
    let r_mean = 0.5 * (wheel_r(&lp[0]) + wheel_r(&lp[1]));
    // the body must hold the lights and roof and cover the tyres
    let tyre_w = (0.6 * r_mean).clamp(0.17, 0.26);
    let max_light_y = [lp[2][1], rp[2][1], lp[3][1], rp[3][1]]
        .into_iter()
        .fold(0.0, f64::max);
    let max_wheel_y = [lp[0][1], rp[0][1], lp[1][1], rp[1][1]]
        .into_iter()
        .fold(0.0, f64::max);
    let max_roof_y = [lp[5][1], rp[5][1], lp[6][1], rp[6][1]]
        .into_iter()
        .fold(0.0, f64::max);
    let hw = (0.5 * d.width_m)
        .max(max_light_y + 0.12)
        .max(max_wheel_y + 0.05)
        .max(max_roof_y + 0.08);
    let z0 = (0.45 * r_mean).clamp(0.12, 0.25);
    let roof_z = [lp[5][2], rp[5][2], lp[6][2], rp[6][2]]
        .into_iter()
        .fold(f64::INFINITY, f64::min);
    let lh = 0.06;
    let light_z = mean(2, 2).max(mean(3, 2));
    let z_bonnet = mean(2, 2) + lh + 0.05;
    let z_deck = mean(3, 2) + lh + 0.05;
    let z_belt = (mean(4, 2) - 0.05)
        .max(light_z + lh + 0.06)
        .max(z_bonnet)
        .max(z_deck);
    if z_belt > roof_z - 0.2 {
        return Err(bad(
            "the roof is less than 0.2 m above the lights' belt line",
        ));
    }
    let x_head = mean(2, 0);
    let x_tail = mean(3, 0);
    let front_top_x = x_head - 0.08;
    let rear_top_x = x_tail + 0.08;
    let mirror_x = lp[4][0].max(rp[4][0]);
    let rf_x = mean(5, 0);
    let rb_x = mean(6, 0);
    // windscreen rake about 35 degrees, behind the bonnet's first 0.3 m and ahead of the
    // mirrors; the rear window reaches down towards the tail, steeper on short tails
    let x_ws = (rf_x + 1.4 * (mean(5, 2) - z_belt))
        .max(mirror_x + 0.1)
        .min(front_top_x - 0.3)
        .max(rf_x);
    // a pickup's cab ends in a nearly upright rear window, in front of the bed
    let pickup = car.class.to_ascii_lowercase().contains("pickup");
    let rake = if pickup { 0.12 } else { 1.2 };
    let run = (rake * (mean(6, 2) - z_belt))
        .min(0.6 * (rb_x - x_tail))
        .max(0.0);
    let x_rw = (rb_x - run).max(rear_top_x + 0.05).min(rb_x);
    if x_ws <= x_rw + 0.3 {
        return Err(bad("the cabin is shorter than 0.3 m"));
    }

    let make_side = |p: &[[f64; 3]; 7], s: f64| -> Side {
        let wheel = |c: [f64; 3], dir: f64, limit: f64| {
            let radius = d.wheel_radius_m.min(c[2]);
            let y_outer = (hw - 0.03).clamp(c[1] + 0.02, c[1] + 0.06);
            // the arch must end before the fascia's rounded corner
            let arch = (radius + 0.06)
                .min(dir * (limit - c[0]) - 0.05)
                .max(radius + 0.01);
            Wheel {
                centre: c,
                radius,
                y_outer,
                y_inner: y_outer - tyre_w,
                arch,
            }
        };
        let fascia = |light: [f64; 3], dir: f64, wheel_x: f64, arch: f64, z_top: f64| {
            let lw = 0.15f64.min(light[1] - 0.05).min(hw - light[1] - 0.05);
            let z_bumper = (light[2] - lh - 0.1).max(0.5 * (z0 + light[2] - lh));
            // room between the wheel arch and the lights for the rounded corner
            let room = dir * (light[0] - dir * 0.08 - wheel_x) - arch - 0.05;
            Fascia {
                dir,
                light,
                lw,
                lh,
                corner: room.clamp(0.0, 0.2),
                z_bumper,
                z_top,
            }
        };
        let r_f = d.wheel_radius_m.min(p[0][2]);
        let r_b = d.wheel_radius_m.min(p[1][2]);
        let front = fascia(p[2], 1.0, p[0][0], r_f + 0.06, z_bonnet);
        let rear = fascia(p[3], -1.0, p[1][0], r_b + 0.06, z_deck);
        let front_limit = front.row_x(5) - front.dir * front.corner;
        let rear_limit = rear.row_x(5) - rear.dir * rear.corner;
        Side {
            s,
            front,
            rear,
            wheels: [wheel(p[0], 1.0, front_limit), wheel(p[1], -1.0, rear_limit)],
        }
    };
    let left = make_side(&lp, 1.0);
    let right = make_side(&rp, -1.0);

    // stations: around the arches, at the cabin's ends, and no gap over 0.3 m
    let front_limit = [&left, &right]
        .iter()
        .map(|s| s.front.row_x(5).min(s.front.row_x(0)) - s.front.corner)
        .fold(f64::INFINITY, f64::min)
        - 0.02;
    let rear_limit = [&left, &right]
        .iter()
        .map(|s| s.rear.row_x(5).max(s.rear.row_x(0)) + s.rear.corner)
        .fold(f64::NEG_INFINITY, f64::max)
        + 0.02;
    // a pickup's open bed between the cab and the tailgate, its floor above the wheels
    let bed = pickup
        .then(|| {
            let wheel_top = [&left, &right]
                .iter()
                .map(|s| s.wheels[1].centre[2] + s.wheels[1].radius)
                .fold(0.0, f64::max);
            Bed {
                x_front: x_rw - 0.06,
                x_back: rear_limit + 0.06,
                z_floor: (wheel_top + 0.06).max(z0 + 0.3),
            }
        })
        .filter(|b| b.x_front - b.x_back > 0.5 && b.z_floor < z_deck.min(z_belt) - 0.15);
    let mut xs = vec![x_ws, x_rw];
    if let Some(b) = &bed {
        // nearly upright walls at both ends of the bed
        xs.extend([b.x_front, b.x_front - 0.03, b.x_back, b.x_back + 0.03]);
    }
    for side in [&left, &right] {
        for w in &side.wheels {
            let n = 10;
            for j in 0..=n {
                let a = std::f64::consts::PI * j as f64 / n as f64;
                xs.push(w.centre[0] + w.arch * a.cos());
            }
            xs.push(w.centre[0] + w.arch + 0.02);
            xs.push(w.centre[0] - w.arch - 0.02);
        }
    }
    xs.push(front_limit);
    xs.push(rear_limit);
    xs.retain(|x| *x <= front_limit && *x >= rear_limit);
    xs.sort_by(|a, b| b.total_cmp(a));
    xs.dedup_by(|a, b| (*a - *b).abs() < 0.005);
    let mut stations = Vec::with_capacity(xs.len() * 2);
    for (i, &x) in xs.iter().enumerate() {
        stations.push(x);
        if let Some(&next) = xs.get(i + 1) {
            let gap = x - next;
            let n = (gap / 0.3).ceil() as usize;
            for j in 1..n {
                stations.push(x - gap * j as f64 / n as f64);
            }
        }
    }
    // a rounder shoulder where the lights leave room beside them
    let light_outer = [&left.front, &left.rear, &right.front, &right.rear]
        .iter()
        .map(|f| f.light[1] + f.lw)
        .fold(0.0, f64::max);
    let bevel = (hw - light_outer - 0.02).clamp(0.03, 0.07);
    let shared = Shared {
        hw,
        z0,
        z_belt,
        z_bonnet,
        z_deck,
        x_ws,
        x_rw,
        crown: 0.05,
        bevel,
        x_head,
        x_tail,
        stations,
        bed,
    };

    let mut mesh = Mesh::default();
    let mut keypoint_vertices = [0u32; CAR_KEYPOINTS];
    let mean_front = Fascia::mean(&left.front, &right.front);
    let mean_rear = Fascia::mean(&left.rear, &right.rear);
    let z_mid = 0.5 * (z0 + z_belt);
    for side in [&left, &right] {
        let o = usize::from(side.s < 0.0);
        let start = mesh.triangles.len();
        let lights = lower_body(&mut mesh, &shared, side, &mean_front, &mean_rear);
        // outward: away from the body's axis (the body is a tube around it)
        orient(&mut mesh, start, |c, n, m| match &shared.bed {
            // the bed is a recess: its lining faces the space above the floor
            Some(b) if b.lines(c, m) => {
                Point3::new(0.5 * (b.x_front + b.x_back), 0.0, b.z_floor + 0.6) - c
            }
            // a wheel well's end walls face the wheel
            _ if m == Material::Underbody && n.x.abs() > 0.5 => {
                let dx = side
                    .wheels
                    .iter()
                    .map(|w| w.centre[0] - c.x)
                    .min_by(|a, b| a.abs().total_cmp(&b.abs()))
                    .unwrap_or(0.0);
                Vector3::new(dx, 0.0, 0.0)
            }
            _ => {
                let x = c.x.clamp(x_tail + 0.25, x_head - 0.25);
                c - Point3::new(x, 0.0, z_mid)
            }
        });
        keypoint_vertices[4 + o] = lights[0];
        keypoint_vertices[6 + o] = lights[1];
        for (w, wheel) in side.wheels.iter().enumerate() {
            let start = mesh.triangles.len();
            keypoint_vertices[2 * w + o] = add_wheel(&mut mesh, wheel, side.s);
            orient(&mut mesh, start, |c, n, _| wheel.outward(c, n, side.s));
        }
    }
    let start = mesh.triangles.len();
    let roof = cabin(&mut mesh, &shared, k);
    let cabin_centre = Point3::new(0.5 * (x_ws + x_rw), 0.0, 0.5 * (z_belt + roof_z));
    orient(&mut mesh, start, |c, _, _| c - cabin_centre);
    keypoint_vertices[10..14].copy_from_slice(&roof);
    for (o, s) in [(0usize, 1.0), (1, -1.0)] {
        let start = mesh.triangles.len();
        keypoint_vertices[8 + o] = add_mirror(&mut mesh, &shared, &k[8 + o], s);
        let centre = mirror_centre(&shared, &k[8 + o], s);
        orient(&mut mesh, start, |c, _, _| c - centre);
    }
    mesh.subdivide(MAX_EDGE_M);
    let layout = DetailLayout {
        sides: [left, right],
        hw,
        z0,
        z_belt,
        roof_z,
        x_ws,
        x_rw,
        doors: doors_per_side(&car.class),
    };
    mesh.smooth_shading(CREASE_DEG, |t, p, n| layout.detail(t, p, n));
    let footprint = Footprint {
        x_min: x_tail - LIGHT_INSET_M,
        x_max: x_head + LIGHT_INSET_M,
        half_width: hw,
        height: roof_z,
    };
    Ok(CarMesh {
        mesh,
        keypoint_vertices,
        footprint,
    })
}

/// Edges between triangles of one smoothing group that bend by more than this stay
/// creased in the shading (the box edges of the cabin, the tyre's shoulders); gentler ones
/// are shaded smooth (the body's rounded shoulders, the bonnet's crown, the tread).
pub const CREASE_DEG: f64 = 50.0;

/// Reverses the triangles from `start` on whose right-hand normal points against
/// `outward(centroid, normal)`, so every part of the car winds outwards.
fn orient(
    mesh: &mut Mesh,
    start: usize,
    outward: impl Fn(&Point3<f64>, &Vector3<f64>, Material) -> Vector3<f64>,
) {
    for i in start..mesh.triangles.len() {
        let t = mesh.triangles[i];
        let p = mesh.corners(&t);
        let n = triangle_normal(&p);
        let c = Point3::from((p[0].coords + p[1].coords + p[2].coords) / 3.0);
        if n.dot(&outward(&c, &n, t.material)) < 0.0 {
            mesh.triangles[i].v.swap(1, 2);
        }
    }
}

/// Doors per side by body class: two-door bodies have one long door.
fn doors_per_side(class: &str) -> f32 {
    let c = class.to_ascii_lowercase();
    if c.contains("coupe") || c.contains("pickup") || c.contains("city") {
        1.0
    } else {
        2.0
    }
}

impl Wheel {
    /// The outward direction of the wheel's surface at `c` with face normal `n`: the
    /// tread out from the axle, the rim's barrel towards it, the faces along the axle.
    fn outward(&self, c: &Point3<f64>, n: &Vector3<f64>, s: f64) -> Vector3<f64> {
        let radial = Vector3::new(c.x - self.centre[0], 0.0, c.z - self.centre[2]);
        if n.y.abs() > 0.7 {
            let back = c.y.abs() < self.y_inner + 0.005;
            Vector3::new(0.0, if back { -s } else { s }, 0.0)
        } else if radial.norm() > 0.8 * self.radius {
            radial
        } else {
            -radial
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crossvs_world::cars::builtin_cars;

    #[test]
    fn every_keypoint_is_a_vertex_of_the_mesh() {
        for car in builtin_cars().unwrap() {
            let m = build_car_mesh(&car).unwrap();
            for (i, &v) in m.keypoint_vertices.iter().enumerate() {
                let p = m.mesh.vertices[v as usize];
                assert_eq!(p, car.keypoints[i], "{} keypoint {i}", car.name);
                // and some triangle uses it
                assert!(m.mesh.triangles.iter().any(|t| t.v.contains(&v)));
            }
            assert!(
                m.mesh.triangles.len() < 20_000,
                "{}",
                m.mesh.triangles.len()
            );
        }
    }

    #[test]
    fn the_mesh_fits_the_dimensions() {
        for car in builtin_cars().unwrap() {
            let m = build_car_mesh(&car).unwrap();
            let d = car.dimensions;
            let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
            for p in &m.mesh.vertices {
                for c in 0..3 {
                    lo[c] = lo[c].min(p[c]);
                    hi[c] = hi[c].max(p[c]);
                }
            }
            assert!(
                (hi[0] - lo[0] - d.length_m).abs() < 0.1,
                "{} length",
                car.name
            );
            assert!(hi[1] - lo[1] < d.width_m + 0.3, "{} width", car.name);
            assert!((hi[2] - d.height_m).abs() < 0.06, "{} height", car.name);
            assert!(lo[2].abs() < 1e-9, "{} wheels touch the ground", car.name);
        }
    }

    #[test]
    fn a_broken_layout_is_refused() {
        let mut car = crossvs_world::cars::builtin_car("sedan_compact").unwrap();
        car.keypoints.swap(4, 6);
        car.keypoints.swap(5, 7);
        assert!(build_car_mesh(&car).is_err());
    }
}
