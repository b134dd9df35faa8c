//! The meshes of scene objects: buildings with windows, trees, bins, posts, people, kerbs
//! and plain boxes, each inside its [`ClutterBox`]'s box (so the clearances checked on the
//! box hold for the mesh).

use firmware_core::nalgebra::Point3;

use super::mesh::{Material, Mesh};
use super::scene::{ClutterBox, ClutterKind};

/// Sides of the drums (bins, trunks) and segments around a tree's crown.
const ROUND_SIDES: usize = 8;

/// Adds the mesh of `b`, its parts with materials `Clutter(code + part)` (part 0 the main
/// colour, 1 and 2 the others).
pub fn add_clutter(mesh: &mut Mesh, b: &ClutterBox, code: u16) {
    let main = Material::Clutter(code);
    let second = Material::Clutter(code.saturating_add(1));
    let third = Material::Clutter(code.saturating_add(2));
    let [l, w, h] = b.size;
    let at = |lx: f64, ly: f64| -> [f64; 2] {
        let (s, c) = b.yaw_rad.sin_cos();
        [b.centre[0] + c * lx - s * ly, b.centre[1] + s * lx + c * ly]
    };
    match b.kind {
        ClutterKind::Box | ClutterKind::Post | ClutterKind::Kerb => {
            mesh.add_box(b.centre, 0.0, b.yaw_rad, b.size, main);
        }
        ClutterKind::Bin => {
            add_drum(mesh, b.centre, 0.0, 0.5 * l.min(w), h, main);
        }
        ClutterKind::Person => {
            // legs, torso, head, in proportion to the height
            let leg_h = 0.47 * h;
            let torso_h = 0.34 * h;
            let head = 0.13 * h;
            let leg_w = 0.3 * w;
            for side in [-1.0, 1.0] {
                mesh.add_box(
                    at(0.0, side * 0.25 * w),
                    0.0,
                    b.yaw_rad,
                    [0.6 * l, leg_w, leg_h],
                    second,
                );
            }
            mesh.add_box(b.centre, leg_h, b.yaw_rad, [0.8 * l, w, torso_h], main);
            mesh.add_box(
                b.centre,
                leg_h + torso_h + 0.02 * h,
                b.yaw_rad,
                [0.6 * l, 0.4 * w, head],
                third,
            );
        }
        ClutterKind::Tree => {
            let crown_r = 0.5 * l.min(w);
            let trunk_r = (0.06 * crown_r).clamp(0.08, 0.25);
            let crown_h = (1.2 * crown_r).min(0.7 * h);
            let crown_base = h - crown_h;
            add_drum(
                mesh,
                b.centre,
                0.0,
                trunk_r,
                crown_base + 0.3 * crown_h,
                second,
            );
            add_crown(
                mesh, b.centre, crown_base, crown_r, crown_h, b.yaw_rad, main,
            );
        }
        ClutterKind::Building => {
            mesh.add_box(b.centre, 0.0, b.yaw_rad, b.size, main);
            add_windows(mesh, b, second);
        }
    }
}

/// An eight-sided drum with a lid, standing on `base_z`.
fn add_drum(mesh: &mut Mesh, centre: [f64; 2], base_z: f64, r: f64, h: f64, m: Material) {
    let ring = |z: f64, mesh: &mut Mesh| -> Vec<u32> {
        (0..ROUND_SIDES)
            .map(|k| {
                let a = std::f64::consts::TAU * k as f64 / ROUND_SIDES as f64;
                mesh.vertex(Point3::new(
                    centre[0] + r * a.cos(),
                    centre[1] + r * a.sin(),
                    z,
                ))
            })
            .collect()
    };
    let bottom = ring(base_z, mesh);
    let top = ring(base_z + h, mesh);
    let lid = mesh.vertex(Point3::new(centre[0], centre[1], base_z + h));
    for k in 0..ROUND_SIDES {
        let j = (k + 1) % ROUND_SIDES;
        mesh.quad(bottom[k], bottom[j], top[j], top[k], m);
        mesh.tri(top[k], top[j], lid, m);
    }
}

/// A lumpy low-poly crown: an ellipsoid of rings whose radii vary a little per vertex (a
/// fixed pattern, so the same tree is the same mesh).
fn add_crown(
    mesh: &mut Mesh,
    centre: [f64; 2],
    base_z: f64,
    r: f64,
    h: f64,
    yaw: f64,
    m: Material,
) {
    const RINGS: usize = 5;
    let bottom = mesh.vertex(Point3::new(centre[0], centre[1], base_z));
    let top = mesh.vertex(Point3::new(centre[0], centre[1], base_z + h));
    let mut rings: Vec<Vec<u32>> = Vec::with_capacity(RINGS - 1);
    for i in 1..RINGS {
        let t = i as f64 / RINGS as f64;
        let polar = std::f64::consts::PI * t;
        let z = base_z + 0.5 * h * (1.0 - polar.cos());
        let ring: Vec<u32> = (0..ROUND_SIDES)
            .map(|k| {
                let a = yaw
                    + std::f64::consts::TAU * (k as f64 + 0.5 * (i % 2) as f64)
                        / ROUND_SIDES as f64;
                // lumps: the radius between 0.8 and 1.0 of the crown's
                let lump = 0.8 + 0.2 * (((k * 7 + i * 3) % 5) as f64 / 4.0);
                let rr = r * polar.sin() * lump;
                mesh.vertex(Point3::new(
                    centre[0] + rr * a.cos(),
                    centre[1] + rr * a.sin(),
                    z,
                ))
            })
            .collect();
        rings.push(ring);
    }
    let n = ROUND_SIDES;
    for k in 0..n {
        let j = (k + 1) % n;
        mesh.tri(bottom, rings[0][j], rings[0][k], m);
        mesh.tri(top, rings[RINGS - 2][k], rings[RINGS - 2][j], m);
    }
    for i in 0..RINGS - 2 {
        for k in 0..n {
            let j = (k + 1) % n;
            mesh.quad(
                rings[i][k],
                rings[i][j],
                rings[i + 1][j],
                rings[i + 1][k],
                m,
            );
        }
    }
}

/// Rows of windows on the four walls of a building, a few centimetres proud of them.
fn add_windows(mesh: &mut Mesh, b: &ClutterBox, m: Material) {
    const PROUD_M: f64 = 0.03;
    const FLOOR_M: f64 = 3.0;
    let [l, w, h] = b.size;
    let (s, c) = b.yaw_rad.sin_cos();
    let world = |lx: f64, ly: f64, z: f64| {
        Point3::new(
            b.centre[0] + c * lx - s * ly,
            b.centre[1] + s * lx + c * ly,
            z,
        )
    };
    // each wall: its centre offset (local), the direction along it, its length
    let walls = [
        ([0.5 * l + PROUD_M, 0.0], [0.0, 1.0], w),
        ([-0.5 * l - PROUD_M, 0.0], [0.0, -1.0], w),
        ([0.0, 0.5 * w + PROUD_M], [-1.0, 0.0], l),
        ([0.0, -0.5 * w - PROUD_M], [1.0, 0.0], l),
    ];
    let floors = ((h - 0.8) / FLOOR_M).floor().max(0.0) as usize;
    for (centre, along, length) in walls {
        let bays = (length / 2.6).floor() as usize;
        if bays == 0 {
            continue;
        }
        let pitch = length / bays as f64;
        let (win_w, win_h) = (0.55 * pitch, 1.4);
        for f in 0..floors {
            let z0 = 0.9 + FLOOR_M * f as f64;
            for k in 0..bays {
                let t = -0.5 * length + pitch * (k as f64 + 0.5);
                let corner = |a: f64, z: f64| {
                    let off = t + a * 0.5 * win_w;
                    world(centre[0] + along[0] * off, centre[1] + along[1] * off, z)
                };
                let v = [
                    mesh.vertex(corner(-1.0, z0)),
                    mesh.vertex(corner(1.0, z0)),
                    mesh.vertex(corner(1.0, z0 + win_h)),
                    mesh.vertex(corner(-1.0, z0 + win_h)),
                ];
                mesh.quad(v[0], v[1], v[2], v[3], m);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every object's mesh stays inside its box (the clearances are checked on the box).
    #[test]
    fn objects_stay_inside_their_boxes() {
        let kinds = [
            ClutterKind::Box,
            ClutterKind::Building,
            ClutterKind::Tree,
            ClutterKind::Bin,
            ClutterKind::Post,
            ClutterKind::Person,
            ClutterKind::Kerb,
        ];
        for (i, kind) in kinds.into_iter().enumerate() {
            let b = ClutterBox {
                centre: [3.0 + i as f64, -2.0],
                yaw_rad: 0.4 + 0.3 * i as f64,
                size: match kind {
                    ClutterKind::Building => [12.0, 8.0, 10.0],
                    ClutterKind::Tree => [4.0, 4.0, 7.0],
                    ClutterKind::Person => [0.32, 0.5, 1.8],
                    _ => [0.6, 0.5, 1.0],
                },
                colour: [0.5; 3],
                kind,
                colours: [[0.1; 3], [0.2; 3]],
            };
            let mut mesh = Mesh::default();
            add_clutter(&mut mesh, &b, 8);
            assert!(!mesh.triangles.is_empty());
            let r = b.rect();
            // windows are a few centimetres proud of the walls
            let slack = 0.05;
            for p in &mesh.vertices {
                assert!(r.distance_to([p.x, p.y]) <= slack, "{kind:?} at {p:?}");
                assert!(p.z >= 0.0 && p.z <= b.size[2] + 1e-9, "{kind:?} at {p:?}");
            }
            for t in &mesh.triangles {
                assert!(matches!(t.material, Material::Clutter(8..=10)));
            }
        }
    }
}
