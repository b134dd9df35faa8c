//! The camera: vertex projection exactly as the core does it, the per-sample viewing rays,
//! and camera poses from view parameters.
//!
//! Pixel convention (OpenCV): pixel `(i, j)` covers `[i - 0.5, i + 0.5] x [j - 0.5, j + 0.5]`,
//! its centre at `(i, j)`. With `ss x ss` supersampling the sample `(I, J)` of the fine grid
//! sits at pixel coordinates `((I + 0.5) / ss - 0.5, (J + 0.5) / ss - 0.5)`.

use firmware_core::camera::CameraIntrinsics;
use firmware_core::geometry::Pose;
use firmware_core::nalgebra::{Point2, Point3, UnitQuaternion, Vector2, Vector3};

use crossvs_world::world::{look_at, spherical_position, ViewError};

/// Nearest depth a vertex may have, metres; triangles with a vertex nearer are dropped (the
/// scene keeps everything farther than this from the camera).
pub const NEAR_M: f64 = 0.2;

/// A vertex seen by the camera: its position on the sample grid and its inverse depth.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Projected {
    /// Sample-grid column coordinate.
    pub x: f64,
    /// Sample-grid row coordinate.
    pub y: f64,
    /// 1 / depth along the optical axis, 1/m.
    pub inv_z: f64,
}

/// Pixel coordinates to sample-grid coordinates.
pub fn pixel_to_sample(u: f64, ss: usize) -> f64 {
    (u + 0.5) * ss as f64 - 0.5
}

/// Sample-grid coordinates to pixel coordinates.
pub fn sample_to_pixel(x: f64, ss: usize) -> f64 {
    (x + 0.5) / ss as f64 - 0.5
}

/// The largest normalised radius up to which the lens model is monotonic (beyond it the
/// distortion polynomial folds back), capped at 3 (72 degrees off axis).
pub fn max_normalised_radius(cam: &CameraIntrinsics) -> f64 {
    let d = cam.distortion;
    let radial = |r: f64| {
        let r2 = r * r;
        r * (1.0 + r2 * (d.k1 + r2 * (d.k2 + r2 * d.k3)))
    };
    let mut r = 0.0;
    let step = 0.01;
    while r < 3.0 {
        if radial(r + step) - radial(r) < 0.2 * step {
            break;
        }
        r += step;
    }
    r
}

/// Projects camera-frame points with the core's model ([`CameraIntrinsics::project`]), onto
/// the sample grid.
#[derive(Clone, Copy, Debug)]
pub struct Projector {
    /// The intrinsics.
    pub camera: CameraIntrinsics,
    /// Supersampling factor per axis.
    pub ss: usize,
    /// Normalised radius beyond which a vertex is refused.
    pub max_radius: f64,
}

impl Projector {
    /// A projector for `camera` with `ss x ss` samples per pixel.
    pub fn new(camera: CameraIntrinsics, ss: usize) -> Self {
        Self {
            camera,
            ss,
            max_radius: max_normalised_radius(&camera),
        }
    }

    /// A camera-frame point's pixel (`None` behind the near plane or outside the lens
    /// model's monotonic range).
    pub fn pixel(&self, p: &Vector3<f64>) -> Option<Point2<f64>> {
        if p.z.is_nan() || p.z < NEAR_M {
            return None;
        }
        let (x, y) = (p.x / p.z, p.y / p.z);
        if x * x + y * y > self.max_radius * self.max_radius {
            return None;
        }
        self.camera.project(p)
    }

    /// A camera-frame point on the sample grid.
    pub fn project(&self, p: &Vector3<f64>) -> Option<Projected> {
        let px = self.pixel(p)?;
        Some(Projected {
            x: pixel_to_sample(px.x, self.ss),
            y: pixel_to_sample(px.y, self.ss),
            inv_z: 1.0 / p.z,
        })
    }
}

/// Undistorted viewing rays `(x, y)` (the ray `(x, y, 1)` in the camera frame) of every
/// sample of a grid, computed once per camera by inverting the lens model.
#[derive(Clone, Debug, PartialEq)]
pub struct RayTable {
    /// Grid width, samples.
    pub width: usize,
    /// Grid height, samples.
    pub height: usize,
    /// Row-major `(x, y)` per sample.
    pub rays: Vec<[f32; 2]>,
}

impl RayTable {
    /// The rays of the `ss x ss` supersampled grid of `camera`.
    pub fn new(camera: &CameraIntrinsics, ss: usize) -> Self {
        let width = camera.width_px as usize * ss;
        let height = camera.height_px as usize * ss;
        let mut rays = Vec::with_capacity(width * height);
        for j in 0..height {
            let v = sample_to_pixel(j as f64, ss);
            for i in 0..width {
                let u = sample_to_pixel(i as f64, ss);
                let px = Point2::new(u, v);
                // outside the calibrated field the distorted ray is a fine stand-in
                let x = camera.undistort(&px).unwrap_or_else(|_| {
                    Vector2::new((u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy)
                });
                rays.push([x.x as f32, x.y as f32]);
            }
        }
        Self {
            width,
            height,
            rays,
        }
    }
}

/// Where the camera is and how it is turned, relative to a car.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ViewParams {
    /// Distance from the look-at point, metres.
    pub distance_m: f64,
    /// Azimuth about the car's +z from its +x (0 = in front, 90 = on its left), degrees.
    pub azimuth_deg: f64,
    /// Elevation above the look-at point, degrees.
    pub elevation_deg: f64,
    /// Roll of the camera about its optical axis, degrees.
    pub roll_deg: f64,
    /// Extra pitch of the camera (positive looks up), degrees.
    pub pitch_deg: f64,
    /// Extra yaw of the camera (positive turns to the right in the image), degrees.
    pub yaw_deg: f64,
}

impl ViewParams {
    /// A view that looks straight at the point, no roll or offsets.
    pub fn centred(distance_m: f64, azimuth_deg: f64, elevation_deg: f64) -> Self {
        Self {
            distance_m,
            azimuth_deg,
            elevation_deg,
            roll_deg: 0.0,
            pitch_deg: 0.0,
            yaw_deg: 0.0,
        }
    }

    /// `world_from_camera` for a camera placed by these parameters about `look_at_point`
    /// (world = car frame): first a level camera looking at the point, then turned by yaw
    /// (about its y axis), pitch (about its x axis) and roll (about its z axis).
    pub fn pose(&self, look_at_point: &Point3<f64>) -> Result<Pose, ViewError> {
        let centre = spherical_position(
            look_at_point,
            self.azimuth_deg,
            self.elevation_deg,
            self.distance_m,
        );
        let base = look_at(&centre, look_at_point)?;
        let yaw = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), self.yaw_deg.to_radians());
        let pitch =
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), self.pitch_deg.to_radians());
        let roll = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.roll_deg.to_radians());
        let mut pose = base;
        pose.rotation = base.rotation * yaw * pitch * roll;
        Ok(pose)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sample_grid_round_trips_and_centres_align() {
        // 2x2: pixel 0 covers samples 0 and 1 at -0.25 and +0.25
        assert!((sample_to_pixel(0.0, 2) + 0.25).abs() < 1e-12);
        assert!((sample_to_pixel(1.0, 2) - 0.25).abs() < 1e-12);
        for u in [-0.5, 0.0, 3.7, 855.49] {
            assert!((sample_to_pixel(pixel_to_sample(u, 2), 2) - u).abs() < 1e-12);
        }
        assert_eq!(pixel_to_sample(5.0, 1), 5.0);
    }

    #[test]
    fn rays_invert_the_projection() {
        let cam = CameraIntrinsics::bebop2();
        let table = RayTable::new(&cam, 1);
        let proj = Projector::new(cam, 1);
        for &(i, j) in &[(0usize, 0usize), (855, 479), (428, 240), (100, 400)] {
            let r = table.rays[j * table.width + i];
            let p = Vector3::new(r[0] as f64, r[1] as f64, 1.0) * 7.0;
            let px = proj.pixel(&p).unwrap();
            assert!((px.x - i as f64).abs() < 1e-3 && (px.y - j as f64).abs() < 1e-3);
        }
        assert!(proj.max_radius > 1.5);
    }

    #[test]
    fn offsets_turn_the_camera_the_documented_way() {
        let target = Point3::new(0.0, 0.0, 0.7);
        let base = ViewParams::centred(8.0, 30.0, 10.0);
        let proj = Projector::new(CameraIntrinsics::bebop2(), 1);
        let px = |v: ViewParams| {
            let pose = v.pose(&target).unwrap();
            proj.pixel(&pose.inverse().transform_point(&target).coords)
                .unwrap()
        };
        let c = px(base);
        assert!((c.x - 427.33).abs() < 0.1 && (c.y - 240.23).abs() < 0.1);
        // turning right moves the car left in the image; pitching up moves it down
        assert!(
            px(ViewParams {
                yaw_deg: 5.0,
                ..base
            })
            .x < c.x - 30.0
        );
        assert!(
            px(ViewParams {
                pitch_deg: 5.0,
                ..base
            })
            .y > c.y + 30.0
        );
    }
}
