//! The car's parts as mesh: the fascias (lights, grille, bumper), the lower body's loft,
//! the cabin, the wheels and the mirrors.

use super::*;

/// How far the roof's middle rises above the plane of its corners, metres.
pub(super) const ROOF_CROWN_M: f64 = 0.03;

/// The rim's radius over the tyre's.
pub(super) const RIM_FRACTION: f64 = 0.62;

/// The centre of a mirror's housing (inside it).
pub(super) fn mirror_centre(shared: &Shared, kp: &Point3<f64>, s: f64) -> Point3<f64> {
    let y_out = kp.y.abs();
    let y_in = (shared.hw - 0.25).min(y_out - 0.08);
    Point3::new(kp.x - 0.01, s * 0.5 * (y_in + y_out - 0.035), kp.z)
}

/// Ring vertices per side: 5 along the bottom (the last one the side wall's lower edge),
/// 4 up the side, 5 across the top (the first one the shoulder).
pub(super) const RING: usize = 14;

/// The material of the loft segment between ring vertices `i` and `i + 1`.
pub(super) fn ring_material(i: usize) -> Material {
    if i < 4 {
        Material::Underbody
    } else {
        Material::Paint
    }
}

/// Builds one fascia's 5 x 6 grid; returns the grid `[col][row]` of vertex indices.
pub(super) fn fascia_grid(
    mesh: &mut Mesh,
    shared: &Shared,
    f: &Fascia,
    centre: &Fascia,
    s: f64,
) -> [[u32; 6]; 5] {
    let cols = f.cols(shared.hw);
    let rows = f.rows(shared.z0);
    let centre_rows = centre.rows(shared.z0);
    let mut g = [[0u32; 6]; 5];
    for (c, col) in g.iter_mut().enumerate() {
        for (r, slot) in col.iter_mut().enumerate() {
            // the centre column comes from both sides' mean so the halves meet exactly
            let (fa, rows) = if c == 0 {
                (centre, &centre_rows)
            } else {
                (f, &rows)
            };
            let y = if r == 5 && c == 4 {
                shared.hw - shared.bevel
            } else if c == 4 {
                shared.side_y(rows[r])
            } else {
                cols[c]
            };
            let z = if r == 5 {
                rows[5] + shared.crown_at(y)
            } else {
                rows[r]
            };
            let x = fa.row_x(r) - fa.pullback(y, shared.hw);
            *slot = mesh.vertex(Point3::new(x, s * y, z));
        }
    }
    g
}

pub(super) fn fascia_cells(mesh: &mut Mesh, g: &[[u32; 6]; 5], light: Material, grille: bool) {
    for c in 0..4 {
        for r in 0..5 {
            // lens around the light vertex; at the front a grille between the lights and
            // an air intake below it
            let m = if (1..=2).contains(&c) && (2..=3).contains(&r) {
                light
            } else if grille && c == 0 && (2..=3).contains(&r) {
                Material::Trim
            } else {
                Material::Paint
            };
            mesh.quad(g[c][r], g[c + 1][r], g[c + 1][r + 1], g[c][r + 1], m);
        }
    }
}

pub(super) fn boundary(g: &[[u32; 6]; 5]) -> [u32; RING] {
    let mut ring = [0u32; RING];
    for c in 0..5 {
        ring[c] = g[c][0];
    }
    ring[5..9].copy_from_slice(&g[4][1..5]);
    for (i, c) in (0..5).rev().enumerate() {
        ring[9 + i] = g[c][5];
    }
    ring
}

/// The lower body of one side; returns the head and tail light vertices.
pub(super) fn lower_body(
    mesh: &mut Mesh,
    shared: &Shared,
    side: &Side,
    mean_front: &Fascia,
    mean_rear: &Fascia,
) -> [u32; 2] {
    let s = side.s;
    let gf = fascia_grid(mesh, shared, &side.front, mean_front, s);
    let gr = fascia_grid(mesh, shared, &side.rear, mean_rear, s);
    fascia_cells(mesh, &gf, Material::HeadLight, true);
    fascia_cells(mesh, &gr, Material::TailLight, false);
    let (cf, cr) = (side.front.cols(shared.hw), side.rear.cols(shared.hw));
    let (zf, zr) = (side.front.rows(shared.z0), side.rear.rows(shared.z0));
    let wheel_inner = side
        .wheels
        .iter()
        .map(|w| w.y_inner)
        .fold(f64::INFINITY, f64::min)
        - 0.03;
    let mut rings = vec![(boundary(&gf), false)];
    for &x in &shared.stations {
        let t = ((x - shared.x_tail) / (shared.x_head - shared.x_tail)).clamp(0.0, 1.0);
        let z_top = shared.z_top(x, mean_front, mean_rear);
        let mut z_low = side.z_lower(x, shared.z0);
        let mut zs = [0.0; 5];
        for (k, z) in zs.iter_mut().enumerate().skip(1) {
            *z = lerp(zr[k], zf[k], t);
        }
        zs[1] = zs[1].max(z_low + 0.03);
        for k in 2..5 {
            zs[k] = zs[k].max(zs[k - 1] + 0.01);
        }
        zs[4] = zs[4].min(z_top - 0.02);
        for k in (1..4).rev() {
            zs[k] = zs[k].min(zs[k + 1] - 0.01);
        }
        z_low = z_low.min(zs[1] - 0.01);
        let yb3 = lerp(cr[3], cf[3], t).min(wheel_inner).max(0.06);
        let bottom = [0.0, yb3 / 3.0, 2.0 * yb3 / 3.0, yb3];
        let top: [f64; 4] = core::array::from_fn(|c| lerp(cr[c], cf[c], t));
        let mut ring = [0u32; RING];
        for c in 0..4 {
            ring[c] = mesh.vertex(Point3::new(x, s * bottom[c], shared.z0));
        }
        ring[4] = mesh.vertex(Point3::new(x, s * shared.side_y(z_low), z_low));
        for k in 1..5 {
            ring[4 + k] = mesh.vertex(Point3::new(x, s * shared.side_y(zs[k]), zs[k]));
        }
        let y_sh = shared.hw - shared.bevel;
        ring[9] = mesh.vertex(Point3::new(x, s * y_sh, z_top + shared.crown_at(y_sh)));
        let in_bed = shared.bed.filter(|b| b.holds(x));
        for (i, c) in (0..4).rev().enumerate() {
            let y = top[c];
            let z = match in_bed {
                Some(b) => b.z_floor,
                None => z_top + shared.crown_at(y),
            };
            ring[10 + i] = mesh.vertex(Point3::new(x, s * y, z));
        }
        rings.push((ring, in_bed.is_some()));
    }
    rings.push((boundary(&gr), false));
    for pair in rings.windows(2) {
        let ((a, a_bed), (b, b_bed)) = (&pair[0], &pair[1]);
        for i in 0..RING - 1 {
            // the bed's floor and inner walls are lined in black plastic
            let m = if (*a_bed || *b_bed) && i >= 9 {
                Material::Trim
            } else {
                ring_material(i)
            };
            mesh.quad(a[i], a[i + 1], b[i + 1], b[i], m);
        }
    }
    [gf[2][3], gr[2][3]]
}

/// The greenhouse; returns the vertices of the four roof corners (keypoints 10-13).
pub(super) fn cabin(
    mesh: &mut Mesh,
    shared: &Shared,
    k: &[Point3<f64>; CAR_KEYPOINTS],
) -> [u32; 4] {
    let z = shared.z_belt - 0.01;
    let y = shared.hw - 0.07;
    let base_fl = Point3::new(shared.x_ws, y, z);
    let base_fr = Point3::new(shared.x_ws, -y, z);
    let base_rl = Point3::new(shared.x_rw, y, z);
    let base_rr = Point3::new(shared.x_rw, -y, z);
    let (rf_l, rf_r, rb_l, rb_r) = (k[10], k[11], k[12], k[13]);
    // the same cuts up every vertical face, so shared edges get the same vertices
    let vs = [0.0, 0.07, 0.9, 1.0];
    let glass_centre = |i: usize, j: usize| {
        if i == 1 && j == 1 {
            Material::Glass
        } else {
            Material::Paint
        }
    };
    let us = [0.0, 0.05, 0.95, 1.0];
    mesh.patch([base_fr, base_fl, rf_l, rf_r], &us, &vs, glass_centre);
    mesh.patch([base_rr, base_rl, rb_l, rb_r], &us, &vs, glass_centre);
    let side_us = [0.0, 0.06, 0.45, 0.52, 0.93, 1.0];
    let side_glass = |i: usize, j: usize| {
        if (i == 1 || i == 3) && j == 1 {
            Material::Glass
        } else {
            Material::Paint
        }
    };
    mesh.patch([base_fl, base_rl, rb_l, rf_l], &side_us, &vs, side_glass);
    mesh.patch([base_fr, base_rr, rb_r, rf_r], &side_us, &vs, side_glass);
    // the roof takes the windscreen's cuts across and the side windows' cuts along
    let g = mesh.patch([rf_r, rf_l, rb_l, rb_r], &us, &side_us, |_, _| {
        Material::Paint
    });
    // a crowned roof: the inner vertices rise, the edges (and the corner keypoints) stay
    for row in &g[1..g.len() - 1] {
        for &v in &row[1..row.len() - 1] {
            mesh.vertices[v as usize].z += ROOF_CROWN_M;
        }
    }
    let (last_u, last_v) = (us.len() - 1, side_us.len() - 1);
    [g[last_u][0], g[0][0], g[last_u][last_v], g[0][last_v]]
}

/// One wheel; returns the hub-centre vertex (the keypoint).
pub(super) fn add_wheel(mesh: &mut Mesh, w: &Wheel, s: f64) -> u32 {
    let [cx, cy, cz] = w.centre;
    let r_rim = RIM_FRACTION * w.radius;
    let ring = |mesh: &mut Mesh, radius: f64, y: f64| -> Vec<u32> {
        (0..WHEEL_SEGMENTS)
            .map(|j| {
                // vertex 0 at the bottom, so the tyre touches the ground
                let a = std::f64::consts::TAU * j as f64 / WHEEL_SEGMENTS as f64
                    - std::f64::consts::FRAC_PI_2;
                mesh.vertex(Point3::new(
                    cx + radius * a.cos(),
                    s * y,
                    cz + radius * a.sin(),
                ))
            })
            .collect()
    };
    let tread_out = ring(mesh, w.radius, w.y_outer);
    let tread_in = ring(mesh, w.radius, w.y_inner);
    let rim_out = ring(mesh, r_rim, w.y_outer);
    let rim_in = ring(mesh, r_rim, cy);
    let hub = mesh.vertex(Point3::new(cx, s * cy, cz));
    let back = mesh.vertex(Point3::new(cx, s * w.y_inner, cz));
    let n = WHEEL_SEGMENTS;
    for j in 0..n {
        let i = (j + 1) % n;
        mesh.quad(
            tread_out[j],
            tread_out[i],
            tread_in[i],
            tread_in[j],
            Material::Tyre,
        );
        mesh.quad(
            tread_out[j],
            tread_out[i],
            rim_out[i],
            rim_out[j],
            Material::Tyre,
        );
        mesh.quad(
            rim_out[j],
            rim_out[i],
            rim_in[i],
            rim_in[j],
            Material::RimDark,
        );
        // the spokes are painted by the shader (Detail::RimFace)
        mesh.tri(hub, rim_in[j], rim_in[i], Material::Rim);
        mesh.tri(back, tread_in[j], tread_in[i], Material::Tyre);
    }
    hub
}

/// One mirror; returns the apex vertex (the keypoint).
pub(super) fn add_mirror(mesh: &mut Mesh, shared: &Shared, kp: &Point3<f64>, s: f64) -> u32 {
    let (x, y_out, z) = (kp.x, kp.y.abs(), kp.z);
    // the housing's open inner end lies well inside the cabin wall
    let y_in = (shared.hw - 0.25).min(y_out - 0.08);
    let y_face = y_out - 0.035;
    let (x0, x1) = (x - 0.07, x + 0.05);
    let (z0, z1) = (z - 0.06, z + 0.06);
    let v = |mesh: &mut Mesh, x: f64, y: f64, z: f64| mesh.vertex(Point3::new(x, s * y, z));
    let inner = [
        v(mesh, x0, y_in, z0),
        v(mesh, x1, y_in, z0),
        v(mesh, x1, y_in, z1),
        v(mesh, x0, y_in, z1),
    ];
    let outer = [
        v(mesh, x0, y_face, z0),
        v(mesh, x1, y_face, z0),
        v(mesh, x1, y_face, z1),
        v(mesh, x0, y_face, z1),
    ];
    // faces: bottom, front, top, back (mirror glass faces rearward)
    let materials = [
        Material::Paint,
        Material::Paint,
        Material::Paint,
        Material::Glass,
    ];
    for i in 0..4 {
        let j = (i + 1) % 4;
        mesh.quad(inner[i], inner[j], outer[j], outer[i], materials[i]);
    }
    let apex = v(mesh, x, y_out, z);
    for i in 0..4 {
        mesh.tri(outer[i], outer[(i + 1) % 4], apex, Material::Paint);
    }
    apex
}
