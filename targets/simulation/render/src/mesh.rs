//! Triangle meshes and the few primitives the scene is made of.

use std::collections::HashMap;

use firmware_core::nalgebra::{Isometry3, Point3, Vector3};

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

/// Which procedural detail the shader paints on a triangle, in the triangle's own 2-D
/// detail coordinates ([`CornerShading::uv`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Detail {
    /// Plain material.
    #[default]
    None,
    /// A body side: door seams and handles; uv = (0 at the windscreen base to 1 at the
    /// rear window base along x, 0 at the sill to 1 at the belt line).
    DoorPanel,
    /// A tyre's tread; uv = (arc length around the wheel, |y| across it), metres.
    Tread,
    /// A tyre's sidewall; uv = (angle, radius over the tyre radius).
    Sidewall,
    /// A wheel's face; uv = (angle in turns, radius over the rim radius).
    RimFace,
    /// A head-light lens; uv = (across, up) from the light keypoint over the lens
    /// half-width and half-height, the inner edge at negative u.
    HeadLens,
    /// A tail-light lens; uv as for [`Detail::HeadLens`].
    TailLens,
    /// A number plate area; uv = (y, z) from the plate's centre, metres.
    Plate,
    /// A grille; uv = (y, z), metres.
    Grille,
    /// A windscreen; uv = (y over the cabin half-width, 0 at its base to 1 at the roof).
    Windscreen,
    /// A side window; uv = (0 at the rear window base to 1 at the windscreen base along
    /// x, 0 at the belt line to 1 at the roof).
    SideWindow,
}

/// The smooth-shading attributes of one triangle: a normal and detail coordinates at each
/// corner (interpolated across it by the shader), and the detail painted on it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CornerShading {
    /// Unit normals at the corners, on the side of the triangle's own right-hand normal.
    pub normals: [[f32; 3]; 3],
    /// Detail coordinates at the corners (their meaning depends on `detail`).
    pub uv: [[f32; 2]; 3],
    /// The detail painted.
    pub detail: Detail,
}

impl CornerShading {
    /// Flat shading: the face normal at every corner, no detail.
    pub fn flat(normal: &Vector3<f64>) -> Self {
        let n = [normal.x as f32, normal.y as f32, normal.z as f32];
        Self {
            normals: [n; 3],
            uv: [[0.0; 2]; 3],
            detail: Detail::None,
        }
    }
}

impl Material {
    /// The smoothing group: normals are averaged only between triangles of one group, so
    /// the shading creases where materials meet (glass and paint, paint and wheel well).
    pub fn smoothing_group(self) -> u32 {
        match self {
            Material::Paint | Material::DistractorPaint(_) => 0,
            Material::Underbody => 1,
            Material::Trim => 2,
            Material::Glass => 3,
            Material::Tyre => 4,
            Material::Rim | Material::RimDark => 5,
            Material::HeadLight => 6,
            Material::TailLight => 7,
            Material::Clutter(i) => 8 + u32::from(i),
        }
    }
}

/// An indexed triangle mesh in world (or car) coordinates, metres.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub vertices: Vec<Point3<f64>>,
    /// Triangles.
    pub triangles: Vec<Triangle>,
    /// Smooth-shading attributes, one per triangle, or empty (flat shading throughout).
    pub shading: Vec<CornerShading>,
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

    /// Appends another mesh (a flat-shaded part gets flat [`CornerShading`] where the
    /// other part is smooth-shaded).
    pub fn append(&mut self, other: &Mesh) {
        if !(self.shading.is_empty() && other.shading.is_empty()) {
            self.fill_flat_shading();
            let mut o = other.clone();
            o.fill_flat_shading();
            self.shading.extend_from_slice(&o.shading);
        }
        let base = self.vertices.len() as u32;
        self.vertices.extend_from_slice(&other.vertices);
        self.triangles
            .extend(other.triangles.iter().map(|t| Triangle {
                v: t.v.map(|i| i + base),
                material: t.material,
            }));
    }

    /// Moves the mesh by `pose` (e.g. a car from its own frame to its place in the world):
    /// the vertices, and the smooth-shading normals with them.
    pub fn transform(&mut self, pose: &Isometry3<f64>) {
        for p in &mut self.vertices {
            *p = pose.transform_point(p);
        }
        let r = pose.rotation.to_rotation_matrix();
        for s in &mut self.shading {
            for n in &mut s.normals {
                let v = r * Vector3::new(f64::from(n[0]), f64::from(n[1]), f64::from(n[2]));
                *n = [v.x as f32, v.y as f32, v.z as f32];
            }
        }
    }

    /// The triangle's corners.
    pub fn corners(&self, t: &Triangle) -> [Point3<f64>; 3] {
        t.v.map(|i| self.vertices[i as usize])
    }

    /// Gives every triangle without smooth-shading attributes flat ones.
    fn fill_flat_shading(&mut self) {
        for t in self.triangles.iter().skip(self.shading.len()) {
            let n = triangle_normal(&t.v.map(|i| self.vertices[i as usize]));
            self.shading.push(CornerShading::flat(&n));
        }
    }

    /// Computes smooth normals: at each corner, the area-weighted mean of the normals of
    /// the triangles that share the corner's position (welded to a micrometre), belong to
    /// the same smoothing group ([`Material::smoothing_group`]) and lean less than
    /// `crease_deg` from this triangle (sharper edges stay creased). Normals are taken on
    /// the side of each triangle's own right-hand normal, so the result does not depend on
    /// the winding of the neighbours. `detail` gives each triangle its detail and corner
    /// coordinates from its corners and face normal.
    pub fn smooth_shading(
        &mut self,
        crease_deg: f64,
        detail: impl Fn(&Triangle, &[Point3<f64>; 3], &Vector3<f64>) -> (Detail, [[f32; 2]; 3]),
    ) {
        let cos_crease = crease_deg.to_radians().cos();
        let key = |p: &Point3<f64>| {
            let q = |v: f64| (v * 1e6).round() as i64;
            (q(p.x), q(p.y), q(p.z))
        };
        // area-weighted face normals (the cross product's length is twice the area) and
        // unit ones
        let faces: Vec<Vector3<f64>> = self
            .triangles
            .iter()
            .map(|t| {
                let p = self.corners(t);
                (p[1] - p[0]).cross(&(p[2] - p[0]))
            })
            .collect();
        let units: Vec<Vector3<f64>> = faces
            .iter()
            .map(|f| {
                let len = f.norm();
                if len > 0.0 {
                    f / len
                } else {
                    Vector3::zeros()
                }
            })
            .collect();
        // weld the vertices, then sort the corners by (welded vertex, group): the
        // triangles around one position in one group are a contiguous run
        let mut weld: HashMap<(i64, i64, i64), u32> = HashMap::with_capacity(self.vertices.len());
        let welded: Vec<u32> = self
            .vertices
            .iter()
            .map(|p| {
                let next = weld.len() as u32;
                *weld.entry(key(p)).or_insert(next)
            })
            .collect();
        let mut corners: Vec<(u64, u32)> = self
            .triangles
            .iter()
            .enumerate()
            .flat_map(|(i, t)| {
                let group = u64::from(t.material.smoothing_group());
                t.v.map(|v| ((u64::from(welded[v as usize]) << 32) | group, i as u32))
            })
            .collect();
        corners.sort_unstable();
        // each corner's normal is the sum over its run, so walk the runs
        let mut normals = vec![[[0.0f32; 3]; 3]; self.triangles.len()];
        let mut lo = 0;
        while lo < corners.len() {
            let k = corners[lo].0;
            let hi = lo + corners[lo..].partition_point(|c| c.0 == k);
            let run = &corners[lo..hi];
            for &(_, i) in run {
                let unit = units[i as usize];
                let mut sum = Vector3::zeros();
                for &(_, j) in run {
                    let c = units[j as usize].dot(&unit);
                    if c.abs() >= cos_crease {
                        let f = faces[j as usize];
                        sum += if c < 0.0 { -f } else { f };
                    }
                }
                let len = sum.norm();
                let n = if len > 0.0 { sum / len } else { unit };
                // the corner of triangle i at this welded vertex
                let t = &self.triangles[i as usize];
                for (slot, &v) in t.v.iter().enumerate() {
                    if u64::from(welded[v as usize]) == k >> 32 {
                        normals[i as usize][slot] = [n.x as f32, n.y as f32, n.z as f32];
                    }
                }
            }
            lo = hi;
        }
        let mut shading = Vec::with_capacity(self.triangles.len());
        for (i, t) in self.triangles.iter().enumerate() {
            let unit = units[i];
            let normals = normals[i];
            let corners = self.corners(t);
            let (detail, uv) = detail(t, &corners, &unit);
            shading.push(CornerShading {
                normals,
                uv,
                detail,
            });
        }
        self.shading = shading;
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
        // corner attributes belong to the triangles before the split: shading is computed
        // on the final mesh
        self.shading.clear();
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
    fn a_moved_mesh_keeps_its_normals_on_its_faces() {
        let mut m = Mesh::default();
        m.add_box([0.0, 0.0], 0.0, 0.0, [2.0, 1.0, 1.0], Material::Paint);
        m.smooth_shading(30.0, |_, _, _| (Detail::None, [[0.0; 2]; 3]));
        let pose = Isometry3::new(Vector3::new(3.0, -2.0, 0.5), Vector3::new(0.1, -0.2, 0.9));
        let mut moved = m.clone();
        moved.transform(&pose);
        for (t, s) in moved.triangles.iter().zip(&moved.shading) {
            // a box's edges are all creased at 30 degrees: each corner normal is its face's
            let face = triangle_normal(&moved.corners(t));
            for n in &s.normals {
                let n = Vector3::new(f64::from(n[0]), f64::from(n[1]), f64::from(n[2]));
                assert!((n - face).norm() < 1e-5, "{n:?} {face:?}");
            }
        }
        assert_eq!(moved.vertices[0], pose.transform_point(&m.vertices[0]));
    }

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
