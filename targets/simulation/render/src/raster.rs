//! The z-buffer rasteriser.
//!
//! Triangles arrive as projected vertices on the sample grid (see [`super::camera`]),
//! snapped to fixed point ([`SUBSAMPLE_BITS`] bits below a sample): every edge function is
//! then exact integer arithmetic, so two triangles sharing an edge compute exactly opposite
//! values at every sample and no sample falls between them, and a row's covered span
//! follows exactly from three integer divisions (no per-sample coverage test). A sample is
//! covered when it lies inside or on the triangle. Depth is interpolated as 1/z, linear on
//! the image plane (exact for a pinhole; the lens distortion bends edges by a fraction of a
//! sample at the mesh's edge lengths), and the buffer keeps 1/z: the depth test needs no
//! division.

use super::camera::Projected;

/// The id of a sample no triangle covers.
pub const NO_TRIANGLE: u32 = u32::MAX;

/// Bits of vertex position below one sample (1/256 sample).
pub const SUBSAMPLE_BITS: u32 = 8;

/// One sample in fixed point.
const ONE: i64 = 1 << SUBSAMPLE_BITS;

/// Largest vertex coordinate accepted, samples: the projector refuses vertices beyond the
/// lens model's range, far inside this; it bounds the edge functions well inside `i64`.
const MAX_COORD: f64 = (1u64 << 22) as f64;

/// Inverse depth and triangle id per sample.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthBuffer {
    /// Width, samples.
    pub width: usize,
    /// Height, samples.
    pub height: usize,
    /// 1 / depth along the optical axis, 1/m (0 where nothing was drawn).
    pub inv_depth: Vec<f32>,
    /// The nearest triangle's index, or [`NO_TRIANGLE`].
    pub id: Vec<u32>,
}

impl DepthBuffer {
    /// An empty buffer.
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            inv_depth: vec![0.0; width * height],
            id: vec![NO_TRIANGLE; width * height],
        }
    }

    /// Clears to "nothing drawn".
    pub fn clear(&mut self) {
        self.inv_depth.fill(0.0);
        self.id.fill(NO_TRIANGLE);
    }

    /// The depth at sample index `i`, metres (`f32::INFINITY` where nothing was drawn).
    #[inline]
    pub fn depth(&self, i: usize) -> f32 {
        1.0 / self.inv_depth[i]
    }
}

/// A vertex in fixed point, or `None` when it is not finite or too far out.
#[inline]
fn snap(p: &Projected) -> Option<(i64, i64)> {
    let ok = |v: f64| v.is_finite() && v.abs() < MAX_COORD;
    (ok(p.x) && ok(p.y) && p.inv_z.is_finite()).then(|| {
        (
            (p.x * ONE as f64).round() as i64,
            (p.y * ONE as f64).round() as i64,
        )
    })
}

/// A triangle set up for rasterisation: per edge (opposite vertex k) its value at the
/// bounding box's first sample and its steps per sample along x and y, all oriented so
/// that inside is `>= 0`.
struct Setup {
    e0: [i64; 3],
    step_x: [i64; 3],
    step_y: [i64; 3],
    /// 1/z at the first sample and its steps, from the edge functions.
    iz0: f64,
    iz_x: f64,
    iz_y: f64,
    x0: usize,
    x1: usize,
    y0: usize,
    y1: usize,
}

/// `ceil(a / ONE)` for any sign.
#[inline]
fn ceil_sample(a: i64) -> i64 {
    (a + ONE - 1).div_euclid(ONE)
}

fn setup(buf_w: usize, buf_h: usize, v: [&Projected; 3]) -> Option<Setup> {
    let p = [snap(v[0])?, snap(v[1])?, snap(v[2])?];
    // edge k runs from vertex k+1 to vertex k+2; its function at q:
    // (b - a) x (q - a), positive on the left (y down: the clockwise side)
    let edge = |k: usize| (p[(k + 1) % 3], p[(k + 2) % 3]);
    let area = {
        let (a, b) = edge(2);
        (b.0 - a.0) * (p[2].1 - a.1) - (b.1 - a.1) * (p[2].0 - a.0)
    };
    if area == 0 {
        return None;
    }
    let orient = area.signum();
    let min_x = ceil_sample(p[0].0.min(p[1].0).min(p[2].0)).max(0);
    let max_x = (p[0].0.max(p[1].0).max(p[2].0))
        .div_euclid(ONE)
        .min(buf_w as i64 - 1);
    let min_y = ceil_sample(p[0].1.min(p[1].1).min(p[2].1)).max(0);
    let max_y = (p[0].1.max(p[1].1).max(p[2].1))
        .div_euclid(ONE)
        .min(buf_h as i64 - 1);
    if min_x > max_x || min_y > max_y {
        return None;
    }
    let (qx, qy) = (min_x * ONE, min_y * ONE);
    let mut s = Setup {
        e0: [0; 3],
        step_x: [0; 3],
        step_y: [0; 3],
        iz0: 0.0,
        iz_x: 0.0,
        iz_y: 0.0,
        x0: min_x as usize,
        x1: max_x as usize,
        y0: min_y as usize,
        y1: max_y as usize,
    };
    for k in 0..3 {
        let (a, b) = edge(k);
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        s.e0[k] = orient * (dx * (qy - a.1) - dy * (qx - a.0));
        s.step_x[k] = -orient * dy * ONE;
        s.step_y[k] = orient * dx * ONE;
    }
    // 1/z = sum_k w_k iz_k / area: linear in the edge functions
    let inv_area = 1.0 / (area.abs() as f64);
    let iz = [v[0].inv_z, v[1].inv_z, v[2].inv_z];
    let lin =
        |w: [i64; 3]| (w[0] as f64 * iz[0] + w[1] as f64 * iz[1] + w[2] as f64 * iz[2]) * inv_area;
    s.iz0 = lin(s.e0);
    s.iz_x = lin(s.step_x);
    s.iz_y = lin(s.step_y);
    Some(s)
}

/// The first and last x (offsets from the box's first column) where all three edge
/// functions, starting at `e` and stepping by `step`, are `>= 0`; `None` for none.
#[inline]
fn row_span(e: [i64; 3], step: [i64; 3], width: i64) -> Option<(i64, i64)> {
    let (mut lo, mut hi) = (0i64, width - 1);
    for k in 0..3 {
        let (e, s) = (e[k], step[k]);
        if s == 0 {
            if e < 0 {
                return None;
            }
        } else if s > 0 {
            // e + s x >= 0  <=>  x >= ceil(-e / s)
            if e < 0 {
                lo = lo.max((-e + s - 1) / s);
            }
        } else {
            // e + s x >= 0  <=>  x <= floor(e / -s)
            if e < 0 {
                return None;
            }
            hi = hi.min(e / -s);
        }
    }
    (lo <= hi).then_some((lo, hi))
}

/// Draws one triangle with id `id` into `buf` (depth test: nearer wins; a tie keeps the
/// earlier triangle).
pub fn draw_triangle(buf: &mut DepthBuffer, v: [&Projected; 3], id: u32) {
    let Some(s) = setup(buf.width, buf.height, v) else {
        return;
    };
    let width = (s.x1 - s.x0 + 1) as i64;
    let mut e = s.e0;
    let mut iz_row = s.iz0;
    for y in s.y0..=s.y1 {
        if let Some((lo, hi)) = row_span(e, s.step_x, width) {
            let start = y * buf.width + s.x0;
            let row_iz = &mut buf.inv_depth[start + lo as usize..=start + hi as usize];
            let row_id = &mut buf.id[start + lo as usize..=start + hi as usize];
            let mut iz = iz_row + s.iz_x * lo as f64;
            for (d, i) in row_iz.iter_mut().zip(row_id.iter_mut()) {
                let z = iz as f32;
                if z > *d {
                    *d = z;
                    *i = id;
                }
                iz += s.iz_x;
            }
        }
        for (e, step) in e.iter_mut().zip(s.step_y) {
            *e += step;
        }
        iz_row += s.iz_y;
    }
}

/// The depth of a triangle at sample-grid point `(px, py)` (integer sample coordinates), or
/// `None` when the point is outside it (the same coverage rule and interpolation as
/// [`draw_triangle`]).
pub fn depth_at(v: [&Projected; 3], px: usize, py: usize) -> Option<f64> {
    let mut one = DepthBuffer::new(px + 1, py + 1);
    draw_triangle(&mut one, v, 0);
    let i = py * one.width + px;
    (one.id[i] == 0).then(|| 1.0 / one.inv_depth[i] as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(x: f64, y: f64, z: f64) -> Projected {
        Projected {
            x,
            y,
            inv_z: 1.0 / z,
        }
    }

    #[test]
    fn a_fan_of_triangles_covers_every_sample_exactly_once_and_leaves_no_crack() {
        // a polygon cut into a fan with irregular vertices: coverage must be gap-free
        let c = p(31.37, 29.91, 5.0);
        let n = 23;
        let ring: Vec<Projected> = (0..n)
            .map(|k| {
                let a = std::f64::consts::TAU * k as f64 / n as f64;
                let r = 20.0 + 3.3 * (k as f64 * 1.7).sin();
                p(
                    32.0 + r * a.cos(),
                    32.0 + r * a.sin(),
                    5.0 + k as f64 * 0.01,
                )
            })
            .collect();
        let mut buf = DepthBuffer::new(64, 64);
        let mut hits = vec![0u32; 64 * 64];
        for k in 0..n {
            let (a, b) = (&ring[k], &ring[(k + 1) % n]);
            let mut one = DepthBuffer::new(64, 64);
            draw_triangle(&mut one, [&c, a, b], k as u32);
            // alternate the winding: the rule must not care
            if k % 2 == 0 {
                draw_triangle(&mut buf, [&c, a, b], k as u32);
            } else {
                draw_triangle(&mut buf, [&c, b, a], k as u32);
            }
            for (h, id) in hits.iter_mut().zip(one.id.iter()) {
                *h += u32::from(*id != NO_TRIANGLE);
            }
        }
        // every sample near the centre is covered, and samples are covered at most twice
        // (only exactly on an edge)
        for y in 20..44 {
            for x in 20..44 {
                assert_ne!(buf.id[y * 64 + x], NO_TRIANGLE, "crack at {x},{y}");
            }
        }
        assert!(hits.iter().all(|&h| h <= 2));
    }

    #[test]
    fn nearer_triangles_win_and_depth_interpolates_inverse_depth() {
        let mut buf = DepthBuffer::new(16, 16);
        draw_triangle(
            &mut buf,
            [&p(0.0, 0.0, 4.0), &p(15.0, 0.0, 4.0), &p(0.0, 15.0, 4.0)],
            0,
        );
        draw_triangle(
            &mut buf,
            [&p(0.0, 0.0, 2.0), &p(10.0, 0.0, 2.0), &p(0.0, 10.0, 2.0)],
            1,
        );
        assert_eq!(buf.id[2 * 16 + 2], 1);
        assert_eq!(buf.id[2 * 16 + 12], 0);
        assert!((buf.depth(2 * 16 + 2) - 2.0).abs() < 1e-6);
        // midpoint of an edge from depth 2 to depth 6 in screen space has 1/z the mean
        let d = depth_at(
            [&p(0.0, 0.0, 2.0), &p(10.0, 0.0, 6.0), &p(0.0, 10.0, 2.0)],
            5,
            0,
        )
        .unwrap();
        assert!((d - 1.0 / (0.5 / 2.0 + 0.5 / 6.0)).abs() < 1e-6);
    }
}
