//! Triangle meshes and the few primitives the scene is made of.

use std::collections::HashMap;

use firmware_core::nalgebra::{Point3, Vector3};

/// What a triangle is made of; the shader takes its colour and response from the
/// instance's palette.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Material {
    /// Body paint.
    Paint,
    /// Underside and wheel wells.
    Underbody,
    /// Black plastic: bumper skirts, grille.
    Trim,
    /// Windows and mirror glass: dark, specular, reflects the sky.
    Glass,
    /// Tyre rubber.
    Tyre,
    /// Wheel rim, light part.
    Rim,
    /// Wheel rim, dark part (spoke gaps, barrel).
    RimDark,
    /// Headlight lens.
    HeadLight,
    /// Tail light lens.
    TailLight,
    /// A clutter box; the index picks its colour.
    Clutter(u16),
    /// The body paint of another parked car; the index picks its paint
    /// (`scene::Look::distractor_paint`).
    DistractorPaint(u8),
}

/// One triangle: three vertex indices and a material.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Triangle {
    /// Vertex indices into [`Mesh::vertices`].
    pub v: [u32; 3],
    /// What it is made of.
    pub material: Material,
}

/// An indexed triangle mesh in world (or car) coordinates, metres.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub vertices: Vec<Point3<f64>>,
    /// Triangles.
    pub triangles: Vec<Triangle>,
}

impl Mesh {
    /// Adds a vertex and returns its index.
    pub fn vertex(&mut self, p: Point3<f64>) -> u32 {
        self.vertices.push(p);
        (self.vertices.len() - 1) as u32
    }

    /// Adds a triangle.
    pub fn tri(&mut self, a: u32, b: u32, c: u32, material: Material) {
        self.triangles.push(Triangle {
            v: [a, b, c],
            material,
        });
    }

    /// Adds a quad `a b c d` (in order around it) as two triangles.
    pub fn quad(&mut self, a: u32, b: u32, c: u32, d: u32, material: Material) {
        self.tri(a, b, c, material);
        self.tri(a, c, d, material);
    }

    /// Adds a bilinear patch through the corners `p00, p10, p11, p01` (u along p00 -> p10,
    /// v along p00 -> p01), cut at the parameters `us` and `vs` (each from 0 to 1); cell
    /// `(i, j)` (between `us[i], us[i+1]` and `vs[j], vs[j+1]`) gets `material(i, j)`.
    /// Returns the vertex grid, indexed `[i][j]`.
    pub fn patch(
        &mut self,
        corners: [Point3<f64>; 4],
        us: &[f64],
        vs: &[f64],
        material: impl Fn(usize, usize) -> Material,
    ) -> Vec<Vec<u32>> {
        let [p00, p10, p11, p01] = corners;
        let grid: Vec<Vec<u32>> = us
            .iter()
            .map(|&u| {
                vs.iter()
                    .map(|&v| {
                        let p = p00.coords * ((1.0 - u) * (1.0 - v))
                            + p10.coords * (u * (1.0 - v))
                            + p11.coords * (u * v)
                            + p01.coords * ((1.0 - u) * v);
                        self.vertex(Point3::from(p))
                    })
                    .collect()
            })
            .collect();
        for i in 0..us.len().saturating_sub(1) {
            for j in 0..vs.len().saturating_sub(1) {
                self.quad(
                    grid[i][j],
                    grid[i + 1][j],
                    grid[i + 1][j + 1],
                    grid[i][j + 1],
                    material(i, j),
                );
            }
        }
        grid
    }

    /// Adds a box standing on `z = base_z`: centre `(cx, cy)`, heading `yaw_rad`, extents
    /// `size = [length, width, height]`; the bottom face is left out (it rests on the
    /// ground).
    pub fn add_box(
        &mut self,
        centre: [f64; 2],
        base_z: f64,
        yaw_rad: f64,
        size: [f64; 3],
        material: Material,
    ) {
        let (s, c) = yaw_rad.sin_cos();
        let corner = |sx: f64, sy: f64, top: bool| {
            let (lx, ly) = (0.5 * size[0] * sx, 0.5 * size[1] * sy);
            Point3::new(
                centre[0] + c * lx - s * ly,
                centre[1] + s * lx + c * ly,
                base_z + if top { size[2] } else { 0.0 },
            )
        };
        let signs = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)];
        let bottom: Vec<u32> = signs
            .iter()
            .map(|&(a, b)| self.vertex(corner(a, b, false)))
            .collect();
        let top: Vec<u32> = signs
            .iter()
            .map(|&(a, b)| self.vertex(corner(a, b, true)))
            .collect();
        for i in 0..4 {
            let j = (i + 1) % 4;
            self.quad(bottom[i], bottom[j], top[j], top[i], material);
        }
        self.quad(top[0], top[1], top[2], top[3], material);
    }

    /// Appends another mesh.
    pub fn append(&mut self, other: &Mesh) {
        let base = self.vertices.len() as u32;
        self.vertices.extend_from_slice(&other.vertices);
        self.triangles
            .extend(other.triangles.iter().map(|t| Triangle {
                v: t.v.map(|i| i + base),
                material: t.material,
            }));
    }

    /// The triangle's corners.
    pub fn corners(&self, t: &Triangle) -> [Point3<f64>; 3] {
        t.v.map(|i| self.vertices[i as usize])
    }

    /// Splits every edge longer than `max_edge_m` at its midpoint until none is, keeping
    /// every original vertex (and its index). The decision depends on the edge alone, so
    /// two triangles sharing an edge split it alike and the mesh stays free of T-junctions
    /// (a rasteriser would show them as pinholes). Short edges keep straight lines nearly
    /// straight after a distorting projection of the vertices alone.
    pub fn subdivide(&mut self, max_edge_m: f64) {
        if max_edge_m.is_nan() || max_edge_m <= 0.0 {
            return;
        }
        let max2 = max_edge_m * max_edge_m;
        for _ in 0..12 {
            let mut midpoints: HashMap<(u32, u32), u32> = HashMap::new();
            let mut changed = false;
            let mut out = Vec::with_capacity(self.triangles.len() * 2);
            let triangles = std::mem::take(&mut self.triangles);
            for t in triangles {
                let [a, b, c] = t.v;
                let mut mid = |i: u32, j: u32, verts: &mut Vec<Point3<f64>>| -> Option<u32> {
                    let (pi, pj) = (verts[i as usize], verts[j as usize]);
                    if (pi - pj).norm_squared() <= max2 {
                        return None;
                    }
                    let key = if i < j { (i, j) } else { (j, i) };
                    Some(*midpoints.entry(key).or_insert_with(|| {
                        // the same expression for both orders: a shared edge's midpoint is
                        // one point
                        let (lo, hi) = if key.0 == i { (pi, pj) } else { (pj, pi) };
                        verts.push(Point3::from((lo.coords + hi.coords) * 0.5));
                        (verts.len() - 1) as u32
                    }))
                };
                let ab = mid(a, b, &mut self.vertices);
                let bc = mid(b, c, &mut self.vertices);
                let ca = mid(c, a, &mut self.vertices);
                let m = t.material;
                let mut push = |v: [u32; 3]| out.push(Triangle { v, material: m });
                match (ab, bc, ca) {
                    (None, None, None) => push([a, b, c]),
                    (Some(x), None, None) => {
                        push([a, x, c]);
                        push([x, b, c]);
                    }
                    (None, Some(y), None) => {
                        push([a, b, y]);
                        push([a, y, c]);
                    }
                    (None, None, Some(z)) => {
                        push([a, b, z]);
                        push([z, b, c]);
                    }
                    (Some(x), Some(y), None) => {
                        push([x, b, y]);
                        push([a, x, y]);
                        push([a, y, c]);
                    }
                    (None, Some(y), Some(z)) => {
                        push([z, y, c]);
                        push([a, b, y]);
                        push([a, y, z]);
                    }
                    (Some(x), None, Some(z)) => {
                        push([a, x, z]);
                        push([x, b, c]);
                        push([x, c, z]);
                    }
                    (Some(x), Some(y), Some(z)) => {
                        push([a, x, z]);
                        push([x, b, y]);
                        push([z, y, c]);
                        push([x, y, z]);
                    }
                }
                changed |= ab.is_some() || bc.is_some() || ca.is_some();
            }
            self.triangles = out;
            if !changed {
                break;
            }
        }
    }
}

/// Unit normal of a triangle (zero for a degenerate one), by the right-hand rule.
pub fn triangle_normal(p: &[Point3<f64>; 3]) -> Vector3<f64> {
    let n = (p[1] - p[0]).cross(&(p[2] - p[0]));
    let len = n.norm();
    if len > 0.0 {
        n / len
    } else {
        Vector3::zeros()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subdivision_keeps_vertices_area_and_leaves_no_long_edge() {
        let mut m = Mesh::default();
        m.add_box([1.0, 2.0], 0.0, 0.3, [2.0, 1.0, 1.5], Material::Clutter(0));
        let area = |m: &Mesh| -> f64 {
            m.triangles
                .iter()
                .map(|t| {
                    let p = m.corners(t);
                    0.5 * (p[1] - p[0]).cross(&(p[2] - p[0])).norm()
                })
                .sum()
        };
        let before = m.vertices.clone();
        let a0 = area(&m);
        m.subdivide(0.3);
        assert_eq!(&m.vertices[..before.len()], &before[..]);
        assert!((area(&m) - a0).abs() < 1e-9);
        for t in &m.triangles {
            let p = m.corners(t);
            for k in 0..3 {
                assert!((p[k] - p[(k + 1) % 3]).norm() <= 0.3 + 1e-12);
            }
        }
        // watertight: every edge is shared by exactly two triangles
        let mut edges: HashMap<(u32, u32), usize> = HashMap::new();
        for t in &m.triangles {
            for k in 0..3 {
                let (a, b) = (t.v[k], t.v[(k + 1) % 3]);
                *edges.entry((a.min(b), a.max(b))).or_default() += 1;
            }
        }
        // the open bottom of the box has edges used once
        let once = edges.values().filter(|&&n| n == 1).count();
        assert!(edges.values().all(|&n| n <= 2));
        assert!(once > 0 && once < edges.len() / 4);
    }
}
