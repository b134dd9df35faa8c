//! Cast shadows from the sun: a shadow map.
//!
//! The scene's triangles are drawn with the crate's own rasteriser ([`draw_triangle`]) onto
//! a depth buffer seen orthographically from the sun: light-space axes `e1`, `e2` across
//! the sun's direction `s`, and the height `h = p . s` towards the sun. The rasteriser
//! interpolates what it is given as the "inverse depth" linearly and keeps the greatest,
//! so each vertex is handed `h - h_min + 1`: that is affine across an orthographic view,
//! exactly interpolated, and the nearest surface to the sun (largest `h`) wins. A shaded point is in shadow when something in the map is higher towards the
//! sun than the point itself at the point's light-space position.
//!
//! Lookups are percentage-closer filtered: the four texels around the point compared and
//! the results blended bilinearly (a soft edge one texel wide), optionally four such taps
//! spread over a wider disc for the diffuse shadows of a hazy or overcast sky. The map
//! covers the light-space box of every caster (a point outside it is lit), at a texel size
//! chosen from that box and [`ShadowMap::MAX_SIDE`], never finer than
//! [`ShadowMap::MIN_TEXEL_M`].

use super::camera::Projected;
use super::mesh::Mesh;
use super::raster::{draw_triangle, DepthBuffer};
use super::texture::fast_floor;

/// One level of the map: a depth buffer over a light-space window.
#[derive(Clone, Debug)]
struct Level {
    buffer: DepthBuffer,
    /// Light-space coordinates of texel `(0, 0)`'s centre, metres.
    u0: f32,
    v0: f32,
    texel_m: f32,
    inv_texel: f32,
    /// Half the spread of the wide filter's taps, texels (0 = one bilinear tap).
    spread_texels: f32,
    /// Per tile of [`TILE`] x [`TILE`] texels, the greatest stored height over the tile
    /// and its eight neighbours (the highest caster any lookup in the tile can read): a
    /// point higher than that is lit without reading texels.
    tile_top: Vec<f32>,
    tiles_x: usize,
    active: bool,
}

/// Texels per side of a tile of [`Level::tile_top`] (at least the filter's reach).
const TILE: usize = 8;

impl Level {
    fn new() -> Self {
        Self {
            buffer: DepthBuffer::new(0, 0),
            u0: 0.0,
            v0: 0.0,
            texel_m: 1.0,
            inv_texel: 1.0,
            spread_texels: 0.0,
            tile_top: Vec::new(),
            tiles_x: 0,
            active: false,
        }
    }

    /// Fills [`Level::tile_top`] from the drawn buffer.
    fn build_tiles(&mut self) {
        let (w, h) = (self.buffer.width, self.buffer.height);
        let (tx, ty) = (w.div_ceil(TILE), h.div_ceil(TILE));
        let mut own = vec![0.0f32; tx * ty];
        for y in 0..h {
            let row = &self.buffer.inv_depth[y * w..(y + 1) * w];
            let trow = &mut own[(y / TILE) * tx..(y / TILE + 1) * tx];
            for (t, chunk) in trow.iter_mut().zip(row.chunks(TILE)) {
                *t = chunk.iter().copied().fold(*t, f32::max);
            }
        }
        self.tile_top.clear();
        self.tile_top.resize(tx * ty, 0.0);
        for j in 0..ty {
            for i in 0..tx {
                let mut m = 0.0f32;
                for jj in j.saturating_sub(1)..(j + 2).min(ty) {
                    for ii in i.saturating_sub(1)..(i + 2).min(tx) {
                        m = m.max(own[jj * tx + ii]);
                    }
                }
                self.tile_top[j * tx + i] = m;
            }
        }
        self.tiles_x = tx;
    }

    /// Draws the triangles over the light-space window `lo..hi` at no more than `side`
    /// texels a side.
    #[allow(clippy::too_many_arguments)]
    fn build(
        &mut self,
        mesh: &Mesh,
        light: &[[f64; 3]],
        lo: [f64; 2],
        hi: [f64; 2],
        h_base: f64,
        side: usize,
        softness_m: f32,
        skip_inside: Option<f64>,
    ) {
        let extent = (hi[0] - lo[0]).max(hi[1] - lo[1]) as f32;
        let texel = (extent / (side - 2) as f32).max(ShadowMap::MIN_TEXEL_M);
        // a texel of margin on each side: the filter's taps stay inside
        let w = (((hi[0] - lo[0]) as f32 / texel).ceil() as usize + 3).min(side);
        let ht = (((hi[1] - lo[1]) as f32 / texel).ceil() as usize + 3).min(side);
        self.u0 = lo[0] as f32 - texel;
        self.v0 = lo[1] as f32 - texel;
        self.texel_m = texel;
        self.inv_texel = 1.0 / texel;
        // the reach (spread plus the bilinear texel) stays inside a tile
        self.spread_texels = (softness_m.max(0.0) / texel).min((TILE - 2) as f32);
        let buf = &mut self.buffer;
        buf.width = w;
        buf.height = ht;
        buf.inv_depth.clear();
        buf.inv_depth.resize(w * ht, 0.0);
        buf.id.clear();
        buf.id.resize(w * ht, u32::MAX);
        let (u0, v0) = (self.u0 as f64, self.v0 as f64);
        let inv = 1.0 / texel as f64;
        let projected: Vec<Projected> = light
            .iter()
            .map(|l| Projected {
                x: (l[0] - u0) * inv,
                y: (l[1] - v0) * inv,
                inv_z: l[2] - h_base,
            })
            .collect();
        let inside = |i: u32| {
            skip_inside.is_some_and(|n| {
                let l = &light[i as usize];
                l[0].abs() < n && l[1].abs() < n
            })
        };
        for (id, t) in mesh.triangles.iter().enumerate() {
            if t.v.iter().all(|&i| inside(i)) {
                continue;
            }
            let [a, b, c] = t.v.map(|i| &projected[i as usize]);
            draw_triangle(buf, [a, b, c], id as u32);
        }
        self.build_tiles();
        self.active = true;
    }

    /// The lookup at light-space `(u, v)` and height `h` above the base, or `None` outside
    /// the window.
    #[inline]
    fn visibility(&self, u: f32, v: f32, h: f32) -> Option<f32> {
        let x = (u - self.u0) * self.inv_texel;
        let y = (v - self.v0) * self.inv_texel;
        let (w, ht) = (self.buffer.width as f32, self.buffer.height as f32);
        let r = self.spread_texels;
        if !(self.active && x >= r && y >= r && x < w - 1.0 - r && y < ht - 1.0 - r) {
            return None;
        }
        // nothing in reach is higher towards the sun: lit (the spread is under a tile)
        let tile = (y as usize / TILE) * self.tiles_x + x as usize / TILE;
        if h >= self.tile_top[tile] {
            return Some(1.0);
        }
        Some(if r <= 0.0 {
            self.bilinear(x, y, h)
        } else {
            0.25 * (self.bilinear(x - r, y - 0.5 * r, h)
                + self.bilinear(x + 0.5 * r, y - r, h)
                + self.bilinear(x + r, y + 0.5 * r, h)
                + self.bilinear(x - 0.5 * r, y + r, h))
        })
    }

    /// Bilinear percentage-closer filter at texel coordinates `(x, y)` (inside the map).
    /// The rasteriser keeps the greatest "inverse depth", here the caster's height: the
    /// point is lit when it is at least as high (0 where nothing was drawn: lit).
    #[inline]
    fn bilinear(&self, x: f32, y: f32, h: f32) -> f32 {
        let (ix, iy) = (fast_floor(x), fast_floor(y));
        let (tx, ty) = (x - ix as f32, y - iy as f32);
        let w = self.buffer.width;
        let i = iy as usize * w + ix as usize;
        let d = &self.buffer.inv_depth;
        let lit = |k: usize| if h >= d[k] { 1.0 } else { 0.0 };
        let (a, b, c, e) = (lit(i), lit(i + 1), lit(i + w), lit(i + w + 1));
        let top = a + (b - a) * tx;
        let bottom = c + (e - c) * tx;
        top + (bottom - top) * ty
    }
}

/// A sun shadow map in two levels, rebuilt per frame into buffers kept between frames: a
/// fine one over [`ShadowMap::NEAR_HALF_M`] about the target (the car's own shadow and its
/// neighbours'), and a coarse one over every caster (buildings and trees farther out).
#[derive(Clone, Debug)]
pub struct ShadowMap {
    near: Level,
    far: Level,
    /// Light-space axes across the sun and the unit vector towards the sun.
    e1: [f32; 3],
    e2: [f32; 3],
    sun: [f32; 3],
    /// Height of the stored value 1 (the lowest caster), metres.
    h_base: f32,
    active: bool,
}

impl Default for ShadowMap {
    fn default() -> Self {
        Self::new()
    }
}

#[inline]
fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline]
fn dot64(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

impl ShadowMap {
    /// Most texels along a side of the fine level.
    pub const MAX_SIDE: usize = 768;
    /// Most texels along a side of the coarse level.
    pub const FAR_SIDE: usize = 384;
    /// Half the side of the fine level's window about the world origin (the target),
    /// metres.
    pub const NEAR_HALF_M: f64 = 9.0;
    /// Finest texel, metres (a finer map would only cost clearing time).
    pub const MIN_TEXEL_M: f32 = 0.02;
    /// Height above the lit side of a caster under which a receiver still counts as lit,
    /// metres (with the normal offset below, it keeps flat surfaces free of acne).
    pub const BIAS_M: f32 = 0.02;
    /// Normal offset of a receiver before the lookup, texels.
    pub const NORMAL_OFFSET_TEXELS: f32 = 1.5;

    /// An empty map (everything lit until [`ShadowMap::build`]).
    pub fn new() -> Self {
        Self {
            near: Level::new(),
            far: Level::new(),
            e1: [1.0, 0.0, 0.0],
            e2: [0.0, 1.0, 0.0],
            sun: [0.0, 0.0, 1.0],
            h_base: 0.0,
            active: false,
        }
    }

    /// Whether the map holds any caster (otherwise every lookup is 1).
    pub fn is_active(&self) -> bool {
        self.active
    }

    /// Texel size of the fine level, metres.
    pub fn texel_m(&self) -> f32 {
        self.near.texel_m
    }

    /// Draws `mesh` (world frame) as seen from the sun along `sun_dir` (towards the sun,
    /// need not be unit), with a filter spread of `softness_m` metres (0 = the sharpest
    /// edge the texels allow). A sun at or below the horizon, or a non-finite direction,
    /// leaves the map inactive: nothing is shadowed by it.
    pub fn build(&mut self, mesh: &Mesh, sun_dir: [f64; 3], softness_m: f32) {
        self.active = false;
        self.near.active = false;
        self.far.active = false;
        let len = dot64(sun_dir, sun_dir).sqrt();
        if !len.is_finite() || len == 0.0 || mesh.triangles.is_empty() {
            return;
        }
        let s = sun_dir.map(|v| v / len);
        if s[2] <= 0.01 {
            return;
        }
        // e1 horizontal across the sun, e2 completing a right-handed frame
        let h = (s[0] * s[0] + s[1] * s[1]).sqrt();
        let e1 = if h > 1e-9 {
            [-s[1] / h, s[0] / h, 0.0]
        } else {
            [1.0, 0.0, 0.0]
        };
        let e2 = [
            s[1] * e1[2] - s[2] * e1[1],
            s[2] * e1[0] - s[0] * e1[2],
            s[0] * e1[1] - s[1] * e1[0],
        ];
        let light: Vec<[f64; 3]> = mesh
            .vertices
            .iter()
            .map(|p| {
                let p = [p.x, p.y, p.z];
                [dot64(p, e1), dot64(p, e2), dot64(p, s)]
            })
            .collect();
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for l in &light {
            for k in 0..3 {
                lo[k] = lo[k].min(l[k]);
                hi[k] = hi[k].max(l[k]);
            }
        }
        if !(lo.iter().chain(hi.iter()).all(|v| v.is_finite())) {
            return;
        }
        self.e1 = e1.map(|v| v as f32);
        self.e2 = e2.map(|v| v as f32);
        self.sun = s.map(|v| v as f32);
        let h_base = lo[2] - 1.0;
        self.h_base = h_base as f32;
        // the fine window: the casters' box cut to the square about the origin
        let n = Self::NEAR_HALF_M;
        let near_lo = [lo[0].max(-n), lo[1].max(-n)];
        let near_hi = [hi[0].min(n), hi[1].min(n)];
        if near_lo[0] < near_hi[0] && near_lo[1] < near_hi[1] {
            self.near.build(
                mesh,
                &light,
                near_lo,
                near_hi,
                h_base,
                Self::MAX_SIDE,
                softness_m,
                None,
            );
        }
        let reaches_out = lo[0] < -n || lo[1] < -n || hi[0] > n || hi[1] > n;
        if reaches_out {
            self.far.build(
                mesh,
                &light,
                [lo[0], lo[1]],
                [hi[0], hi[1]],
                h_base,
                Self::FAR_SIDE,
                softness_m,
                // a lookup reaches the coarse level only outside the fine window (less
                // the filter's reach): casters wholly inside it are the fine level's
                Some(n - 1.0),
            );
        }
        self.active = self.near.active || self.far.active;
    }

    /// The share of the sun seen from world point `p` on a surface with unit normal `n`
    /// (facing the sun side; `None` for the ground, which casts nothing itself), in
    /// `[0, 1]`.
    #[inline]
    pub fn visibility(&self, p: [f32; 3], n: Option<[f32; 3]>) -> f32 {
        if !self.active {
            return 1.0;
        }
        let at = |level: &Level| {
            let p = match n {
                Some(n) => {
                    let k = Self::NORMAL_OFFSET_TEXELS * level.texel_m;
                    [p[0] + n[0] * k, p[1] + n[1] * k, p[2] + n[2] * k]
                }
                None => p,
            };
            let h = dot(p, self.sun) - self.h_base + Self::BIAS_M;
            level.visibility(dot(p, self.e1), dot(p, self.e2), h)
        };
        at(&self.near).or_else(|| at(&self.far)).unwrap_or(1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::Material;

    /// A box on the ground under a known sun: the shadow's far edge on the ground lies
    /// where the top edge's shadow ray meets `z = 0`.
    #[test]
    fn a_box_casts_its_shadow_where_geometry_says() {
        let mut mesh = Mesh::default();
        // 2 m cube centred at the origin, no yaw
        mesh.add_box([0.0, 0.0], 0.0, 0.0, [2.0, 2.0, 2.0], Material::Clutter(0));
        mesh.subdivide(0.3);
        // sun towards -x, 30 degrees up: the shadow falls along +x
        let el = 30f64.to_radians();
        let sun = [-el.cos(), 0.0, el.sin()];
        let mut map = ShadowMap::new();
        map.build(&mesh, sun, 0.0);
        assert!(map.is_active());
        // the top edge x = +1 (far side from the sun) at z = 2 casts to x = 1 + 2 / tan(el)
        let edge = 1.0 + 2.0 / el.tan();
        let tol = 2.0 * map.texel_m() as f64 / el.sin() + 0.05;
        for y in [-0.8f64, 0.0, 0.7] {
            for dx in [0.2f64, 0.5, 1.0] {
                let inside = map.visibility([(edge - tol - dx) as f32, y as f32, 0.0], None);
                let outside = map.visibility([(edge + tol + dx) as f32, y as f32, 0.0], None);
                assert!(inside < 0.01, "x = {} should be shadowed", edge - tol - dx);
                assert!(outside > 0.99, "x = {} should be lit", edge + tol + dx);
            }
            // the side of the shadow: |y| > 1 is lit, on the sunward side (x < -1) too
            assert!(map.visibility([2.0, 1.0 + tol as f32 + 0.1, 0.0], None) > 0.99);
            assert!(map.visibility([-1.0 - tol as f32 - 0.1, y as f32, 0.0], None) > 0.99);
        }
        // the box's sunlit top and sunward face are not in their own shadow
        assert!(map.visibility([0.3, 0.2, 2.0], Some([0.0, 0.0, 1.0])) > 0.99);
        assert!(map.visibility([-1.0, 0.1, 1.0], Some([-1.0, 0.0, 0.0])) > 0.99);
        // a point on the ground under a raised plate is shadowed only beneath its shadow
        let mut plate = Mesh::default();
        plate.add_box([0.0, 0.0], 1.0, 0.0, [1.0, 1.0, 0.1], Material::Clutter(0));
        let mut map = ShadowMap::new();
        map.build(&plate, [0.0, 0.0, 1.0], 0.0);
        assert!(map.visibility([0.0, 0.0, 0.0], None) < 0.01);
        assert!(map.visibility([0.6, 0.0, 0.0], None) > 0.99);
        assert!(map.visibility([0.0, 0.0, 1.2], None) > 0.99);
    }

    /// A tall block far from the target falls in the coarse level; its shadow is still
    /// where geometry says (within the coarse texels), and the fine level keeps a small box
    /// at the origin sharp.
    #[test]
    fn a_far_building_shadows_through_the_coarse_level() {
        let mut mesh = Mesh::default();
        mesh.add_box([0.0, 0.0], 0.0, 0.0, [1.0, 1.0, 1.0], Material::Clutter(0));
        mesh.add_box(
            [25.0, 0.0],
            0.0,
            0.0,
            [4.0, 4.0, 10.0],
            Material::Clutter(0),
        );
        // sun towards -x, 45 degrees up: the block's shadow spans x = 27 .. 37 on the ground
        let sun = [-1.0, 0.0, 1.0];
        let mut map = ShadowMap::new();
        map.build(&mesh, sun, 0.0);
        assert!(map.texel_m() < 0.03);
        for x in [28.0f32, 32.0, 36.0] {
            assert!(map.visibility([x, 0.5, 0.0], None) < 0.01, "x = {x}");
        }
        for x in [38.0f32, 45.0] {
            assert!(map.visibility([x, 0.5, 0.0], None) > 0.99, "x = {x}");
        }
        assert!(map.visibility([32.0, 3.0, 0.0], None) > 0.99);
        // the small box: shadow from x = 0.5 to 1.5, edge within a few fine texels
        assert!(map.visibility([1.4, 0.0, 0.0], None) < 0.01);
        assert!(map.visibility([1.6, 0.0, 0.0], None) > 0.99);
    }

    #[test]
    fn a_sun_below_the_horizon_or_bad_input_shadows_nothing() {
        let mut mesh = Mesh::default();
        mesh.add_box([0.0, 0.0], 0.0, 0.0, [1.0, 1.0, 1.0], Material::Clutter(0));
        let mut map = ShadowMap::new();
        for sun in [[1.0, 0.0, -0.1], [0.0, 0.0, 0.0], [f64::NAN, 0.0, 1.0]] {
            map.build(&mesh, sun, 0.0);
            assert!(!map.is_active());
            assert_eq!(map.visibility([0.0, 0.0, 0.0], None), 1.0);
        }
        // soft filtering stays within [0, 1] and is 0 deep inside the shadow
        map.build(&mesh, [0.0, 0.0, 1.0], 0.05);
        let v = map.visibility([0.0, 0.0, 0.0], None);
        assert!(v < 0.01);
        for k in 0..40 {
            let x = 0.3 + 0.01 * k as f32;
            let v = map.visibility([x, 0.0, 0.0], None);
            assert!((0.0..=1.0).contains(&v));
        }
    }
}
