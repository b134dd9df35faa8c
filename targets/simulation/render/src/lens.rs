//! The lens and the shutter: defocus around a focus distance and motion blur from the
//! camera's own motion during the exposure, both from the depth of every pixel.
//!
//! - **Depth** ([`pixel_inverse_depths`]): `1 / z` per pixel, the mean over its samples of
//!   the z-buffer's (a triangle) or of the ground plane's along the pixel's ray (the
//!   ground is shaded analytically, not rasterised); 0 for the sky;
//! - **defocus** ([`Defocus`]): the circle of confusion of a thin lens is proportional to
//!   `|1/z - 1/z_focus|`. One box-blurred copy of the frame (radius from the largest
//!   circle in view) is mixed in per pixel in proportion to its circle: exactly sharp at
//!   the focus distance, cheap (two running-sum passes);
//! - **motion blur** ([`CameraMotion`]): a static point `P` (camera frame) seen by a
//!   camera that moves by a small rotation `w` and translation `t` lands at
//!   `P - w x P - t`; divided by `z` this needs only the pixel's ray and `1 / z`, so the
//!   sky moves with the rotation alone and near things move most. Each pixel averages a
//!   few taps along its own flow, centred on it (the labels are at mid-exposure).
//!
//! Both are skipped when their largest blur in the frame is under half a pixel.

use rand::Rng;

use super::camera::RayTable;
use super::raster::{DepthBuffer, NO_TRIANGLE};
use firmware_core::camera::CameraIntrinsics;
use firmware_core::geometry::Pose;

/// Most taps along one pixel's flow.
pub const MAX_MOTION_TAPS: usize = 8;
/// Largest box radius of the defocus blur, pixels.
pub const MAX_DEFOCUS_RADIUS_PX: usize = 4;

/// A thin lens' depth of field.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Defocus {
    /// `1 / focus distance`, 1/m (0 = focused at infinity).
    pub focus_dioptres: f32,
    /// Diameter of the circle of confusion, pixels, per dioptre away from the focus
    /// (aperture diameter x focal length in pixels; 0 = a pinhole).
    pub blur_px_per_dioptre: f32,
}

impl Defocus {
    /// Everything sharp.
    pub const NONE: Self = Self {
        focus_dioptres: 0.0,
        blur_px_per_dioptre: 0.0,
    };

    /// The circle of confusion's diameter, pixels, at `1 / z = inv_z`.
    #[inline]
    pub fn circle_px(&self, inv_z: f32) -> f32 {
        self.blur_px_per_dioptre.max(0.0) * (inv_z - self.focus_dioptres).abs()
    }
}

/// The camera's motion while the shutter is open, in the camera's own frame (x right,
/// y down, z forward) at mid-exposure: from shutter open to shutter close.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraMotion {
    /// Translation, metres.
    pub translation_m: [f32; 3],
    /// Rotation vector (axis x angle), radians.
    pub rotation_rad: [f32; 3],
}

impl CameraMotion {
    /// A still camera.
    pub const NONE: Self = Self {
        translation_m: [0.0; 3],
        rotation_rad: [0.0; 3],
    };

    /// The motion during an exposure of `shutter_share` of the interval between two
    /// camera poses (`world_from_camera` at the previous and at this frame), as if the
    /// camera kept that velocity.
    pub fn between(previous: &Pose, current: &Pose, shutter_share: f64) -> Self {
        let delta = current.inverse() * previous;
        // previous seen from current: the camera moved by the inverse of that
        let step = delta.inverse();
        let t = step.translation.vector * shutter_share;
        let w = step.rotation.scaled_axis() * shutter_share;
        let finite = t.iter().chain(w.iter()).all(|v| v.is_finite());
        if !finite {
            return Self::NONE;
        }
        Self {
            translation_m: [t.x as f32, t.y as f32, t.z as f32],
            rotation_rad: [w.x as f32, w.y as f32, w.z as f32],
        }
    }

    /// A random hand-held-like motion for a still image: a drone drifting at up to
    /// `max_speed_m_s` and turning at up to `max_rate_rad_s` for an exposure of
    /// `exposure_s` (each axis uniform in its range).
    pub fn random<R: Rng>(
        rng: &mut R,
        max_speed_m_s: f32,
        max_rate_rad_s: f32,
        exposure_s: f32,
    ) -> Self {
        let mut axis = |m: f32| (2.0 * rng.random::<f32>() - 1.0) * m * exposure_s;
        Self {
            translation_m: [
                axis(max_speed_m_s),
                axis(max_speed_m_s),
                axis(max_speed_m_s),
            ],
            rotation_rad: [
                axis(max_rate_rad_s),
                axis(max_rate_rad_s),
                axis(max_rate_rad_s),
            ],
        }
    }

    /// Whether the camera moved at all.
    pub fn is_still(&self) -> bool {
        self.translation_m == [0.0; 3] && self.rotation_rad == [0.0; 3]
    }

    /// An upper bound of [`Self::flow_px`]'s length over a frame with camera rays
    /// `rays` and `1 / z` values `inv_z` (for `f` the larger focal length): to skip the
    /// per-pixel pass when nothing moves by half a pixel.
    pub fn flow_bound_px(&self, rays: &RayTable, inv_z: &[f32], f: f32) -> f32 {
        let norm = |v: [f32; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        let r2 = rays
            .rays
            .iter()
            .fold(0.0f32, |m, r| m.max(r[0] * r[0] + r[1] * r[1]));
        let max_inv_z = inv_z.iter().fold(0.0f32, |m, &v| m.max(v));
        let (w, t) = (norm(self.rotation_rad), norm(self.translation_m));
        // |w x d| <= |w| |d|, |d|^2 = 1 + r^2; the division by the new depth adds at most
        // (1 + r) again for small motions: a factor 2 of margin covers it
        let d = (1.0 + r2).sqrt();
        2.0 * f * (w * d + t * max_inv_z) * d
    }

    /// The image motion, pixels, over the exposure of the point on camera ray `ray`
    /// (`x/z, y/z`) at `1 / z = inv_z` (0 = at infinity), for focal lengths `fx, fy`.
    #[inline]
    pub fn flow_px(&self, ray: [f32; 2], inv_z: f32, fx: f32, fy: f32) -> [f32; 2] {
        let [wx, wy, wz] = self.rotation_rad;
        let [tx, ty, tz] = self.translation_m;
        let (x, y) = (ray[0], ray[1]);
        // (P - w x P - t) / z with P / z = (x, y, 1)
        let px = x - (wy - wz * y) - tx * inv_z;
        let py = y - (wz * x - wx) - ty * inv_z;
        let pz = 1.0 - (wx * y - wy * x) - tz * inv_z;
        if pz <= 1e-3 {
            return [0.0, 0.0];
        }
        let inv = 1.0 / pz;
        [fx * (px * inv - x), fy * (py * inv - y)]
    }
}

/// `1 / z` per pixel (z along the optical axis), the mean over the pixel's `ss x ss`
/// samples: the z-buffer's where a triangle was drawn, the ground plane's along the
/// pixel's ray elsewhere (0 towards the sky). `rotation` is `world_from_camera`'s, rows
/// first; `camera_height_m` the camera's height above the ground.
pub fn pixel_inverse_depths(
    buffer: &DepthBuffer,
    ss: usize,
    pixel_rays: &RayTable,
    rotation: &[[f32; 3]; 3],
    camera_height_m: f32,
    out: &mut Vec<f32>,
) {
    let (w, h) = (pixel_rays.width, pixel_rays.height);
    out.clear();
    out.resize(w * h, 0.0);
    if ss == 0 || buffer.width < w * ss || buffer.height < h * ss {
        return;
    }
    let inv_samples = 1.0 / (ss * ss) as f32;
    let up = rotation[2];
    let inv_height = 1.0 / camera_height_m.max(1e-3);
    for j in 0..h {
        for i in 0..w {
            let mut acc = 0.0f32;
            let mut missed = 0u32;
            for sy in 0..ss {
                let row = (j * ss + sy) * buffer.width + i * ss;
                for sx in 0..ss {
                    if buffer.id[row + sx] == NO_TRIANGLE {
                        missed += 1;
                    } else {
                        acc += buffer.inv_depth[row + sx];
                    }
                }
            }
            if missed > 0 {
                // the world ray of camera direction (x, y, 1) has camera-z 1: the ground
                // is at depth height / -(its world z)
                let r = pixel_rays.rays[j * w + i];
                let down = -(up[0] * r[0] + up[1] * r[1] + up[2]);
                acc += missed as f32 * (down * inv_height).max(0.0);
            }
            out[j * w + i] = acc * inv_samples;
        }
    }
}

/// Working buffers of [`apply`], kept between frames.
#[derive(Clone, Debug, Default)]
pub struct LensBuffers {
    inv_z: Vec<f32>,
    copy: Vec<f32>,
    tmp: Vec<f32>,
}

/// Defocus, then motion blur, of the interleaved linear RGB image `linear` (the camera's
/// size), from the z-buffer of the same frame.
#[allow(clippy::too_many_arguments)]
pub fn apply(
    linear: &mut [f32],
    buffers: &mut LensBuffers,
    depth: &DepthBuffer,
    ss: usize,
    pixel_rays: &RayTable,
    world_from_camera: &Pose,
    camera: &CameraIntrinsics,
    defocus: &Defocus,
    motion: &CameraMotion,
) {
    let (w, h) = (pixel_rays.width, pixel_rays.height);
    let blur_on = defocus.blur_px_per_dioptre > 0.0 && defocus.blur_px_per_dioptre.is_finite();
    let motion_on = !motion.is_still() && motion.translation_m.iter().all(|v| v.is_finite());
    if !(blur_on || motion_on) || linear.len() != w * h * 3 {
        return;
    }
    let m = world_from_camera.rotation.to_rotation_matrix().into_inner();
    let rotation: [[f32; 3]; 3] =
        std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)] as f32));
    let height = world_from_camera.translation.vector.z as f32;
    pixel_inverse_depths(depth, ss, pixel_rays, &rotation, height, &mut buffers.inv_z);
    if blur_on {
        apply_defocus(linear, buffers, w, h, defocus);
    }
    if motion_on {
        apply_motion(linear, buffers, pixel_rays, camera, motion);
    }
}

/// The defocus step of [`apply`] on `1 / z` already in `buffers`.
fn apply_defocus(
    linear: &mut [f32],
    buffers: &mut LensBuffers,
    w: usize,
    h: usize,
    defocus: &Defocus,
) {
    let max_circle = buffers
        .inv_z
        .iter()
        .fold(0.0f32, |m, &v| m.max(defocus.circle_px(v)));
    if max_circle < 0.5 {
        return;
    }
    let radius = ((max_circle * 0.5).ceil() as usize).clamp(1, MAX_DEFOCUS_RADIUS_PX);
    let LensBuffers { inv_z, copy, tmp } = buffers;
    copy.clear();
    copy.extend_from_slice(linear);
    box_blur(copy, tmp, w, h, radius);
    // a box of radius R stands for a circle of diameter 2R + 1
    let per_px = 1.0 / (2 * radius + 1) as f32;
    for (p, &iz) in inv_z.iter().enumerate() {
        let a = (defocus.circle_px(iz) * per_px).min(1.0);
        if a > 0.0 {
            for c in 0..3 {
                let o = p * 3 + c;
                linear[o] += a * (copy[o] - linear[o]);
            }
        }
    }
}

/// The motion-blur step of [`apply`] on `1 / z` already in `buffers`.
fn apply_motion(
    linear: &mut [f32],
    buffers: &mut LensBuffers,
    pixel_rays: &RayTable,
    camera: &CameraIntrinsics,
    motion: &CameraMotion,
) {
    let (w, h) = (pixel_rays.width, pixel_rays.height);
    let (fx, fy) = (camera.fx as f32, camera.fy as f32);
    let LensBuffers { inv_z, copy, .. } = buffers;
    if motion.flow_bound_px(pixel_rays, inv_z, fx.max(fy)) < 0.5 {
        return;
    }
    copy.clear();
    copy.extend_from_slice(linear);
    // tap positions in 16.16 fixed point: no float rounding (a libm call) per tap
    const ONE: f32 = 65536.0;
    let (x_max, y_max) = ((w as i32 - 1) << 16, (h as i32 - 1) << 16);
    for j in 0..h {
        for i in 0..w {
            let p = j * w + i;
            let [dx, dy] = motion.flow_px(pixel_rays.rays[p], inv_z[p], fx, fy);
            let length = dx.abs().max(dy.abs());
            if length.is_nan() || length < 0.5 {
                continue;
            }
            // one tap per pixel of flow, and both ends: the taps cover the streak
            let taps = ((length as usize) + 2).min(MAX_MOTION_TAPS);
            let step = 1.0 / (taps - 1) as f32;
            // + 0.5 px: truncating the fixed-point position rounds to the nearest pixel
            let mut x = ((i as f32 - 0.5 * dx + 0.5) * ONE) as i32;
            let mut y = ((j as f32 - 0.5 * dy + 0.5) * ONE) as i32;
            let (sx, sy) = ((dx * step * ONE) as i32, (dy * step * ONE) as i32);
            let mut acc = [0.0f32; 3];
            let (x_end, y_end) = (x + sx * (taps as i32 - 1), y + sy * (taps as i32 - 1));
            let inside = |v: i32, max: i32| (0..=max).contains(&v);
            if inside(x, x_max) && inside(y, y_max) && inside(x_end, x_max) && inside(y_end, y_max)
            {
                // the whole streak is in the image (a segment between two inside points)
                for _ in 0..taps {
                    let q = (((y >> 16) as usize) * w + (x >> 16) as usize) * 3;
                    if let Some(c) = copy.get(q..q + 3) {
                        acc[0] += c[0];
                        acc[1] += c[1];
                        acc[2] += c[2];
                    }
                    x += sx;
                    y += sy;
                }
            } else {
                for _ in 0..taps {
                    let xi = (x.clamp(0, x_max) >> 16) as usize;
                    let yi = (y.clamp(0, y_max) >> 16) as usize;
                    let q = (yi * w + xi) * 3;
                    if let Some(c) = copy.get(q..q + 3) {
                        acc[0] += c[0];
                        acc[1] += c[1];
                        acc[2] += c[2];
                    }
                    x += sx;
                    y += sy;
                }
            }
            let inv = 1.0 / taps as f32;
            linear[p * 3..p * 3 + 3].copy_from_slice(&acc.map(|v| v * inv));
        }
    }
}

/// Separable box blur of radius `radius` (edges clamped) of an interleaved RGB image, in
/// place, by running sums (cost independent of the radius).
pub fn box_blur(img: &mut [f32], tmp: &mut Vec<f32>, w: usize, h: usize, radius: usize) {
    if radius == 0 || w == 0 || h == 0 || img.len() != w * h * 3 {
        return;
    }
    tmp.clear();
    tmp.resize(img.len(), 0.0);
    let r = radius as isize;
    let norm = 1.0 / (2 * radius + 1) as f32;
    // horizontal: img -> tmp
    for y in 0..h {
        let row = y * w;
        let at = |x: isize| (row + x.clamp(0, w as isize - 1) as usize) * 3;
        let mut sum = [0.0f32; 3];
        for x in -r..=r {
            let q = at(x);
            for c in 0..3 {
                sum[c] += img[q + c];
            }
        }
        for x in 0..w as isize {
            let o = (row + x as usize) * 3;
            for c in 0..3 {
                tmp[o + c] = sum[c] * norm;
            }
            let (add, sub) = (at(x + r + 1), at(x - r));
            for c in 0..3 {
                sum[c] += img[add + c] - img[sub + c];
            }
        }
    }
    // vertical: tmp -> img, row by row with one running sum per column (sequential
    // memory access)
    let row_len = w * 3;
    let row = |y: isize| y.clamp(0, h as isize - 1) as usize * row_len;
    let mut sums = vec![0.0f32; row_len];
    for y in -r..=r {
        let q = row(y);
        for (s, v) in sums.iter_mut().zip(&tmp[q..q + row_len]) {
            *s += v;
        }
    }
    for y in 0..h as isize {
        let o = y as usize * row_len;
        for (out, s) in img[o..o + row_len].iter_mut().zip(&sums) {
            *out = s * norm;
        }
        let (add, sub) = (row(y + r + 1), row(y - r));
        for ((s, a), b) in sums
            .iter_mut()
            .zip(&tmp[add..add + row_len])
            .zip(&tmp[sub..sub + row_len])
        {
            *s += a - b;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use firmware_core::nalgebra::{Translation3, UnitQuaternion, Vector3};

    /// A camera looking straight down from `height` m: every ground point at depth
    /// `height`, rays from a pinhole.
    fn straight_down(height: f64) -> (CameraIntrinsics, Pose, RayTable, DepthBuffer) {
        let mut cam = CameraIntrinsics::bebop2();
        cam.distortion = firmware_core::camera::Distortion::default();
        // camera z (forward) along world -z: rotate by pi about x
        let rot = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let pose = Pose::from_parts(Translation3::new(0.0, 0.0, height), rot);
        let rays = RayTable::new(&cam, 1);
        let mut buffer = DepthBuffer::new(rays.width, rays.height);
        buffer.clear();
        (cam, pose, rays, buffer)
    }

    #[test]
    fn ground_depth_comes_from_the_ray() {
        let (cam, pose, rays, buffer) = straight_down(4.0);
        let m = pose.rotation.to_rotation_matrix().into_inner();
        let rot = std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)] as f32));
        let mut inv_z = Vec::new();
        pixel_inverse_depths(&buffer, 1, &rays, &rot, 4.0, &mut inv_z);
        let (w, h) = (cam.width_px as usize, cam.height_px as usize);
        for p in [0, w / 2 + h / 2 * w, w * h - 1] {
            assert!((inv_z[p] - 0.25).abs() < 1e-5, "{}", inv_z[p]);
        }
    }

    #[test]
    fn a_point_spreads_along_the_predicted_flow() {
        let (cam, pose, rays, buffer) = straight_down(5.0);
        let (w, h) = (cam.width_px as usize, cam.height_px as usize);
        let (i0, j0) = (400usize, 240usize);
        let mut img = vec![0.0f32; w * h * 3];
        img[(j0 * w + i0) * 3] = 1.0;
        // sideways 4 cm at 5 m: the ground moves by fx * 0.04 / 5 px against the camera
        let motion = CameraMotion {
            translation_m: [0.04, 0.0, 0.0],
            rotation_rad: [0.0; 3],
        };
        let expected = -cam.fx * 0.04 / 5.0;
        let flow = motion.flow_px(rays.rays[j0 * w + i0], 0.2, cam.fx as f32, cam.fy as f32);
        assert!((f64::from(flow[0]) - expected).abs() < 1e-3 && flow[1].abs() < 1e-4);
        let mut buffers = LensBuffers::default();
        apply(
            &mut img,
            &mut buffers,
            &buffer,
            1,
            &rays,
            &pose,
            &cam,
            &Defocus::NONE,
            &motion,
        );
        let lit: Vec<(usize, usize)> = (0..w * h)
            .filter(|&p| img[p * 3] > 1e-6)
            .map(|p| (p % w, p / w))
            .collect();
        assert!(lit.iter().all(|&(_, j)| j == j0), "a horizontal streak");
        let (lo, hi) = (
            lit.iter().map(|p| p.0).min().unwrap(),
            lit.iter().map(|p| p.0).max().unwrap(),
        );
        let length = (hi - lo) as f64;
        assert!(
            (length - expected.abs()).abs() <= 1.0,
            "{length} vs {expected}"
        );
        let centre = (hi + lo) as f64 / 2.0;
        assert!((centre - i0 as f64).abs() <= 0.5);
        let energy: f32 = img.iter().step_by(3).sum();
        assert!((energy - 1.0).abs() < 0.05, "{energy}");
    }

    #[test]
    fn rotation_moves_the_sky_and_translation_does_not() {
        let still = CameraMotion {
            translation_m: [1.0, 0.0, 0.0],
            rotation_rad: [0.0; 3],
        };
        assert_eq!(still.flow_px([0.1, 0.2], 0.0, 500.0, 500.0), [0.0, 0.0]);
        let pan = CameraMotion {
            translation_m: [0.0; 3],
            rotation_rad: [0.0, 0.01, 0.0],
        };
        // the frame's bound holds every pixel's flow
        let cam = CameraIntrinsics::bebop2();
        let rays = RayTable::new(&cam, 1);
        let inv_z: Vec<f32> = (0..rays.rays.len()).map(|p| (p % 7) as f32 * 0.1).collect();
        let mixed = CameraMotion {
            translation_m: [0.01, -0.02, 0.03],
            rotation_rad: [0.004, -0.002, 0.006],
        };
        let bound = mixed.flow_bound_px(&rays, &inv_z, cam.fx.max(cam.fy) as f32);
        let most = rays
            .rays
            .iter()
            .zip(&inv_z)
            .map(|(r, &iz)| {
                let f = mixed.flow_px(*r, iz, cam.fx as f32, cam.fy as f32);
                f[0].abs().max(f[1].abs())
            })
            .fold(0.0f32, f32::max);
        assert!(
            most > 1.0 && most <= bound && bound < 4.0 * most,
            "{most} vs {bound}"
        );
        // turning right (about +y, camera y down) moves the image left by ~ f * angle
        let f = pan.flow_px([0.0, 0.0], 0.0, 500.0, 500.0);
        assert!((f[0] + 5.0).abs() < 0.01 && f[1].abs() < 1e-4, "{f:?}");
    }

    #[test]
    fn motion_between_poses_is_the_velocity_over_the_shutter() {
        let a = Pose::from_parts(Translation3::new(1.0, 2.0, 3.0), UnitQuaternion::identity());
        let b = Pose::from_parts(Translation3::new(1.1, 2.0, 3.0), UnitQuaternion::identity());
        let m = CameraMotion::between(&a, &b, 0.5);
        assert!((m.translation_m[0] - 0.05).abs() < 1e-6 && m.rotation_rad == [0.0; 3]);
    }

    #[test]
    fn defocus_is_zero_at_the_focus_distance_and_grows_away_from_it() {
        let (cam, pose, rays, mut buffer) = straight_down(5.0);
        let (w, h) = (cam.width_px as usize, cam.height_px as usize);
        // a checkerboard: any blur changes it
        let sharp: Vec<f32> = (0..w * h * 3)
            .map(|o| (((o / 3) % w / 2 + (o / 3) / w / 2) % 2) as f32)
            .collect();
        let lens = Defocus {
            focus_dioptres: 0.2,
            blur_px_per_dioptre: 10.0,
        };
        assert_eq!(lens.circle_px(0.2), 0.0);
        // the ground at the focus distance, 5 m, and the top half of the image a
        // triangle at 2 m (circle 10 x 0.3 = 3 px)
        for s in 0..buffer.width * buffer.height / 2 {
            buffer.inv_depth[s] = 0.5;
            buffer.id[s] = 0;
        }
        let mut img = sharp.clone();
        let mut buffers = LensBuffers::default();
        apply(
            &mut img,
            &mut buffers,
            &buffer,
            1,
            &rays,
            &pose,
            &cam,
            &lens,
            &CameraMotion::NONE,
        );
        let diff = |rows: std::ops::Range<usize>| {
            rows.flat_map(|j| (0..w).map(move |i| j * w + i))
                .map(|p| (img[p * 3] - sharp[p * 3]).abs())
                .fold(0.0f32, f32::max)
        };
        assert!(diff(h / 2 + 1..h) < 1e-6, "in focus: unchanged");
        assert!(diff(0..h / 2 - 1) > 0.2, "out of focus: blurred");
    }

    #[test]
    fn box_blur_keeps_a_flat_image_and_the_mean() {
        let (w, h) = (13, 9);
        let mut flat = vec![0.5f32; w * h * 3];
        let mut tmp = Vec::new();
        box_blur(&mut flat, &mut tmp, w, h, 2);
        assert!(flat.iter().all(|v| (v - 0.5).abs() < 1e-6));
        let mut point = vec![0.0f32; w * h * 3];
        point[(4 * w + 6) * 3 + 1] = 1.0;
        box_blur(&mut point, &mut tmp, w, h, 2);
        let sum: f32 = point.iter().sum();
        assert!((sum - 1.0).abs() < 1e-5 && (point[(4 * w + 6) * 3 + 1] - 0.04).abs() < 1e-6);
    }
}

#[cfg(test)]
mod timing {
    use super::*;
    use crate::sensor::CameraEffects;
    use std::time::Instant;

    #[test]
    #[ignore = "prints timings"]
    fn time_the_steps() {
        let cam = CameraIntrinsics::bebop2();
        let rot = firmware_core::nalgebra::UnitQuaternion::from_euler_angles(-1.9, 0.0, 0.3);
        let pose = Pose::from_parts(
            firmware_core::nalgebra::Translation3::new(0.0, 0.0, 2.0),
            rot,
        );
        let rays = RayTable::new(&cam, 1);
        let mut buffer = DepthBuffer::new(rays.width * 2, rays.height * 2);
        buffer.clear();
        let (w, h) = (rays.width, rays.height);
        let mut img: Vec<f32> = (0..w * h * 3).map(|i| (i % 7) as f32 / 7.0).collect();
        let effects = CameraEffects::random(
            &mut <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(1),
        );
        // CROSSVS_TIMING_MOTION=typical: 3 m/s and 1 rad/s over 1/500 s; else 8 px flows
        let typical = std::env::var("CROSSVS_TIMING_MOTION").as_deref() == Ok("typical");
        let motion = if typical {
            CameraMotion {
                translation_m: [0.006, 0.0, 0.003],
                rotation_rad: [0.0, 0.002, 0.0],
            }
        } else {
            CameraMotion {
                translation_m: [0.01, 0.0, 0.02],
                rotation_rad: [0.002, 0.01, 0.001],
            }
        };
        let mut b = LensBuffers::default();
        let m = pose.rotation.to_rotation_matrix().into_inner();
        let r: [[f32; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)] as f32));
        for _ in 0..3 {
            let t = Instant::now();
            pixel_inverse_depths(&buffer, 2, &rays, &r, 2.0, &mut b.inv_z);
            let t1 = t.elapsed();
            let t = Instant::now();
            apply_defocus(
                &mut img,
                &mut b,
                w,
                h,
                &Defocus {
                    focus_dioptres: 0.1,
                    blur_px_per_dioptre: 8.0,
                },
            );
            let t2 = t.elapsed();
            let t = Instant::now();
            apply_motion(&mut img, &mut b, &rays, &cam, &motion);
            let t3 = t.elapsed();
            let lut = crate::post::GammaLut::new();
            let mut out = vec![0u8; w * h * 3];
            let post = crate::scene::PostFx {
                blur_sigma_px: 0.0,
                noise_sigma: 0.0,
                gain: [1.0; 3],
                noise_seed: 3,
            };
            let t = Instant::now();
            crate::post::encode_into(&img, &post, 1.0, &effects, &lut, &mut out);
            let t4 = t.elapsed();
            let t = Instant::now();
            crate::post::encode_into(&img, &post, 1.0, &CameraEffects::IDEAL, &lut, &mut out);
            let t5 = t.elapsed();
            println!(
                "depth {t1:?} defocus {t2:?} motion {t3:?} encode+noise {t4:?} encode ideal {t5:?}"
            );
        }
    }
}
