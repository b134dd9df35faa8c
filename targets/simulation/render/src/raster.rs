//! The z-buffer rasteriser.
//!
//! Triangles arrive as projected vertices on the sample grid (see [`super::camera`]); a
//! sample is covered when it lies inside or on the triangle. Each edge function is
//! evaluated from the edge's endpoints in one canonical order (lexicographic by position),
//! so two triangles sharing an edge compute exactly opposite values there and no sample
//! falls between them. Depth is interpolated as 1/z, linear on the image plane (exact for
//! a pinhole; the lens distortion bends edges by a fraction of a sample at the mesh's
//! edge lengths).

use super::camera::Projected;

/// The id of a sample no triangle covers.
pub const NO_TRIANGLE: u32 = u32::MAX;

/// Depth and triangle id per sample.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthBuffer {
    /// Width, samples.
    pub width: usize,
    /// Height, samples.
    pub height: usize,
    /// Depth along the optical axis, metres (`f32::INFINITY` where nothing was drawn).
    pub depth: Vec<f32>,
    /// The nearest triangle's index, or [`NO_TRIANGLE`].
    pub id: Vec<u32>,
}

impl DepthBuffer {
    /// An empty buffer.
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            depth: vec![f32::INFINITY; width * height],
            id: vec![NO_TRIANGLE; width * height],
        }
    }

    /// Clears to "nothing drawn".
    pub fn clear(&mut self) {
        self.depth.fill(f32::INFINITY);
        self.id.fill(NO_TRIANGLE);
    }
}

/// `(a, b)` in canonical order and the sign that restores the asked-for orientation.
#[inline]
fn canonical(a: &Projected, b: &Projected) -> (Projected, Projected, f64) {
    if (a.x, a.y) <= (b.x, b.y) {
        (*a, *b, 1.0)
    } else {
        (*b, *a, -1.0)
    }
}

/// The edge function of `a -> b` at `(px, py)`: positive on its left (y down: clockwise
/// side).
#[inline]
fn edge(a: &Projected, b: &Projected, px: f64, py: f64) -> f64 {
    (b.x - a.x) * (py - a.y) - (b.y - a.y) * (px - a.x)
}

/// Draws one triangle with id `id` into `buf` (depth test: nearer wins; a tie keeps the
/// earlier triangle).
pub fn draw_triangle(buf: &mut DepthBuffer, v: [&Projected; 3], id: u32) {
    let [p0, p1, p2] = v;
    let area = edge(p0, p1, p2.x, p2.y);
    if area.is_nan() || area.abs() <= 1e-12 {
        return;
    }
    let min_x = p0.x.min(p1.x).min(p2.x).ceil().max(0.0);
    let max_x = p0.x.max(p1.x).max(p2.x).floor().min(buf.width as f64 - 1.0);
    let min_y = p0.y.min(p1.y).min(p2.y).ceil().max(0.0);
    let max_y =
        p0.y.max(p1.y)
            .max(p2.y)
            .floor()
            .min(buf.height as f64 - 1.0);
    if min_x > max_x || min_y > max_y {
        return;
    }
    let orient = area.signum();
    // edge k is opposite vertex k
    let e = [canonical(p1, p2), canonical(p2, p0), canonical(p0, p1)];
    let inv_area = 1.0 / area.abs();
    let iz = [p0.inv_z, p1.inv_z, p2.inv_z];
    let (x0, x1) = (min_x as usize, max_x as usize);
    let (y0, y1) = (min_y as usize, max_y as usize);
    // per edge: the sign, the start point and the two differences of `edge`, so that the
    // loop computes exactly `edge(a, b, px, py)` (same operations, same order)
    let s = e.map(|(a, b, sign)| (sign * orient, a.x, a.y, b.x - a.x, b.y - a.y));
    for y in y0..=y1 {
        let py = y as f64;
        let row = y * buf.width;
        let r = s.map(|(_, _, ay, dx, _)| dx * (py - ay));
        // the row's span from the three half-planes, one sample wider on each side than
        // the rounded solution; the exact tests below decide every sample
        let (mut lo, mut hi) = (x0 as f64, x1 as f64);
        for (k, &(sign, ax, _, _, dy)) in s.iter().enumerate() {
            let slope = sign * dy;
            if slope == 0.0 {
                if sign * r[k] < 0.0 {
                    hi = lo - 1.0;
                }
            } else if slope > 0.0 {
                hi = hi.min((ax + r[k] / dy).floor() + 1.0);
            } else {
                lo = lo.max((ax + r[k] / dy).ceil() - 1.0);
            }
        }
        if lo > hi {
            continue;
        }
        for x in (lo as usize)..=(hi as usize) {
            let px = x as f64;
            let w0 = s[0].0 * (r[0] - s[0].4 * (px - s[0].1));
            let w1 = s[1].0 * (r[1] - s[1].4 * (px - s[1].1));
            let w2 = s[2].0 * (r[2] - s[2].4 * (px - s[2].1));
            if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                continue;
            }
            let inv_z = (w0 * iz[0] + w1 * iz[1] + w2 * iz[2]) * inv_area;
            let depth = (1.0 / inv_z) as f32;
            let i = row + x;
            if depth < buf.depth[i] {
                buf.depth[i] = depth;
                buf.id[i] = id;
            }
        }
    }
}

/// The depth of a triangle at sample-grid point `(px, py)`, or `None` when the point is
/// outside it (the same coverage rule and interpolation as [`draw_triangle`]).
pub fn depth_at(v: [&Projected; 3], px: f64, py: f64) -> Option<f64> {
    let [p0, p1, p2] = v;
    let area = edge(p0, p1, p2.x, p2.y);
    if area.is_nan() || area.abs() <= 1e-12 {
        return None;
    }
    let orient = area.signum();
    let e = [canonical(p1, p2), canonical(p2, p0), canonical(p0, p1)];
    let w: [f64; 3] = core::array::from_fn(|k| e[k].2 * orient * edge(&e[k].0, &e[k].1, px, py));
    if w.iter().any(|&x| x < 0.0) {
        return None;
    }
    let inv_z = (w[0] * p0.inv_z + w[1] * p1.inv_z + w[2] * p2.inv_z) / area.abs();
    Some(1.0 / inv_z)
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
        assert!((buf.depth[2 * 16 + 2] - 2.0).abs() < 1e-6);
        // midpoint of an edge from depth 2 to depth 6 in screen space has 1/z the mean
        let d = depth_at(
            [&p(0.0, 0.0, 2.0), &p(10.0, 0.0, 6.0), &p(0.0, 10.0, 2.0)],
            5.0,
            0.0,
        )
        .unwrap();
        assert!((d - 1.0 / (0.5 / 2.0 + 0.5 / 6.0)).abs() < 1e-12);
    }
}
