//! Pinhole camera with plumb_bob (Brown-Conrady) distortion.

use core::fmt;
use nalgebra::{Point2, Vector2, Vector3};

/// plumb_bob distortion coefficients, as in OpenCV and ROS `CameraInfo` (`D = [k1, k2, p1, p2, k3]`).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Distortion {
    /// Radial r^2 coefficient.
    pub k1: f64,
    /// Radial r^4 coefficient.
    pub k2: f64,
    /// Tangential coefficient p1.
    pub p1: f64,
    /// Tangential coefficient p2.
    pub p2: f64,
    /// Radial r^6 coefficient.
    pub k3: f64,
}

impl Distortion {
    /// True when every coefficient is zero.
    pub fn is_zero(&self) -> bool {
        self.k1 == 0.0 && self.k2 == 0.0 && self.p1 == 0.0 && self.p2 == 0.0 && self.k3 == 0.0
    }

    /// Applies the distortion to normalised image coordinates.
    pub fn distort(&self, x: Vector2<f64>) -> Vector2<f64> {
        let (xu, yu) = (x.x, x.y);
        let r2 = xu * xu + yu * yu;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let xd = xu * radial + 2.0 * self.p1 * xu * yu + self.p2 * (r2 + 2.0 * xu * xu);
        let yd = yu * radial + self.p1 * (r2 + 2.0 * yu * yu) + 2.0 * self.p2 * xu * yu;
        Vector2::new(xd, yd)
    }
}

/// Why a pixel could not be turned into a normalised ray.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UndistortError {
    /// The pixel is NaN or infinite.
    NonFinite,
    /// The fixed-point iteration did not settle (pixel far outside the calibrated field).
    NotConverged,
}

impl fmt::Display for UndistortError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NonFinite => f.write_str("pixel coordinates are not finite"),
            Self::NotConverged => f.write_str("undistortion did not converge"),
        }
    }
}

impl core::error::Error for UndistortError {}

/// Why camera intrinsics were rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum IntrinsicsError {
    /// A focal length is not finite and positive.
    BadFocalLength,
    /// The principal point or a distortion coefficient is not finite.
    NonFinite,
    /// Width or height is zero.
    EmptyImage,
}

impl fmt::Display for IntrinsicsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::BadFocalLength => f.write_str("focal lengths must be finite and positive"),
            Self::NonFinite => f.write_str("principal point and distortion must be finite"),
            Self::EmptyImage => f.write_str("image width and height must be positive"),
        }
    }
}

impl core::error::Error for IntrinsicsError {}

/// Pinhole intrinsics in pixels plus distortion and image size.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraIntrinsics {
    /// Focal length along u, pixels.
    pub fx: f64,
    /// Focal length along v, pixels.
    pub fy: f64,
    /// Principal point u, pixels.
    pub cx: f64,
    /// Principal point v, pixels.
    pub cy: f64,
    /// Image width, pixels.
    pub width_px: u32,
    /// Image height, pixels.
    pub height_px: u32,
    /// Lens distortion.
    pub distortion: Distortion,
}

impl Default for CameraIntrinsics {
    /// The Bebop 2's public calibration (856 x 480 stream).
    fn default() -> Self {
        Self::bebop2()
    }
}

impl CameraIntrinsics {
    /// Parrot Bebop 2 stream (856 x 480), public calibration.
    pub const fn bebop2() -> Self {
        Self {
            fx: 537.292878,
            fy: 527.000348,
            cx: 427.331854,
            cy: 240.226888,
            width_px: 856,
            height_px: 480,
            distortion: Distortion {
                k1: 0.004974,
                k2: -0.000130,
                p1: -0.001212,
                p2: 0.002192,
                k3: 0.0,
            },
        }
    }

    /// Parrot Bebop 1 stream (640 x 368), no distortion model.
    pub const fn bebop1() -> Self {
        Self {
            fx: 396.178,
            fy: 399.798,
            cx: 322.453,
            cy: 174.243,
            width_px: 640,
            height_px: 368,
            distortion: Distortion {
                k1: 0.0,
                k2: 0.0,
                p1: 0.0,
                p2: 0.0,
                k3: 0.0,
            },
        }
    }

    /// Checks that every field is usable.
    pub fn validate(&self) -> Result<(), IntrinsicsError> {
        if !(self.fx.is_finite() && self.fy.is_finite() && self.fx > 0.0 && self.fy > 0.0) {
            return Err(IntrinsicsError::BadFocalLength);
        }
        let d = &self.distortion;
        let all = [self.cx, self.cy, d.k1, d.k2, d.p1, d.p2, d.k3];
        if all.iter().any(|v| !v.is_finite()) {
            return Err(IntrinsicsError::NonFinite);
        }
        if self.width_px == 0 || self.height_px == 0 {
            return Err(IntrinsicsError::EmptyImage);
        }
        Ok(())
    }

    /// Projects a point in the camera frame to distorted pixels; `None` if it is not in front
    /// of the camera.
    pub fn project(&self, p_camera: &Vector3<f64>) -> Option<Point2<f64>> {
        if p_camera.z.is_nan() || p_camera.z <= 0.0 {
            return None;
        }
        let x = Vector2::new(p_camera.x / p_camera.z, p_camera.y / p_camera.z);
        Some(self.normalized_to_pixel(self.distortion.distort(x)))
    }

    /// True when the pixel lies inside the image rectangle.
    pub fn contains(&self, px: &Point2<f64>) -> bool {
        px.x >= 0.0 && px.y >= 0.0 && px.x <= self.width_px as f64 && px.y <= self.height_px as f64
    }

    /// Distorted normalised coordinates to pixels.
    pub fn normalized_to_pixel(&self, x: Vector2<f64>) -> Point2<f64> {
        Point2::new(self.fx * x.x + self.cx, self.fy * x.y + self.cy)
    }

    /// Pixels to undistorted normalised image coordinates (the ray `(x, y, 1)`).
    pub fn undistort(&self, px: &Point2<f64>) -> Result<Vector2<f64>, UndistortError> {
        if !px.x.is_finite() || !px.y.is_finite() {
            return Err(UndistortError::NonFinite);
        }
        let xd = Vector2::new((px.x - self.cx) / self.fx, (px.y - self.cy) / self.fy);
        if self.distortion.is_zero() {
            return Ok(xd);
        }
        // Newton iteration on distort(x) = xd with a numeric 2x2 Jacobian; plumb_bob is
        // smooth and close to identity over the calibrated field, so a few steps suffice.
        let mut x = xd;
        for _ in 0..20 {
            let residual = self.distortion.distort(x) - xd;
            if residual.norm_squared() < 1e-30 {
                return Ok(x);
            }
            let h = 1e-7;
            let jx = (self.distortion.distort(x + Vector2::new(h, 0.0))
                - self.distortion.distort(x))
                / h;
            let jy = (self.distortion.distort(x + Vector2::new(0.0, h))
                - self.distortion.distort(x))
                / h;
            let det = jx.x * jy.y - jy.x * jx.y;
            if !det.is_finite() || libm::fabs(det) < 1e-12 {
                return Err(UndistortError::NotConverged);
            }
            let step = Vector2::new(
                (jy.y * residual.x - jy.x * residual.y) / det,
                (-jx.y * residual.x + jx.x * residual.y) / det,
            );
            x -= step;
            if !x.x.is_finite() || !x.y.is_finite() {
                return Err(UndistortError::NotConverged);
            }
        }
        if (self.distortion.distort(x) - xd).norm_squared() < 1e-20 {
            Ok(x)
        } else {
            Err(UndistortError::NotConverged)
        }
    }

    /// Mean focal length, pixels per unit of normalised coordinate (to turn normalised
    /// residuals into pixels).
    pub fn mean_focal_px(&self) -> f64 {
        0.5 * (self.fx + self.fy)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn undistort_inverts_projection_over_the_image() {
        let cam = CameraIntrinsics::bebop2();
        for i in 0..20 {
            for j in 0..12 {
                let p = Vector3::new(-0.8 + 0.08 * i as f64, -0.45 + 0.075 * j as f64, 1.0);
                let px = cam.project(&p).unwrap();
                let x = cam.undistort(&px).unwrap();
                assert!((x - p.xy()).norm() < 1e-12, "{i} {j}: {x:?} vs {p:?}");
            }
        }
    }

    #[test]
    fn points_behind_the_camera_do_not_project() {
        let cam = CameraIntrinsics::bebop1();
        assert!(cam.project(&Vector3::new(0.0, 0.0, -1.0)).is_none());
        assert!(cam.project(&Vector3::new(0.0, 0.0, f64::NAN)).is_none());
    }

    #[test]
    fn rejects_bad_intrinsics_and_pixels() {
        let mut cam = CameraIntrinsics::bebop2();
        assert_eq!(cam.validate(), Ok(()));
        cam.fx = 0.0;
        assert_eq!(cam.validate(), Err(IntrinsicsError::BadFocalLength));
        let cam = CameraIntrinsics::bebop2();
        assert_eq!(
            cam.undistort(&Point2::new(f64::NAN, 1.0)),
            Err(UndistortError::NonFinite)
        );
    }

    /// Extreme finite pixels (1e150, 1e-150, zero, mixed) and strong distortion: the Newton
    /// undistortion (capped at 20 steps) gives a finite point or a typed error.
    #[test]
    fn extreme_finite_pixels_undistort_or_fail_cleanly() {
        let mut strong = CameraIntrinsics::bebop2();
        strong.distortion.k1 = -0.9;
        strong.distortion.k3 = 0.5;
        let pixels = [
            Point2::new(1e150, 1e150),
            Point2::new(1e-150, -1e-150),
            Point2::new(0.0, 0.0),
            Point2::new(1e150, 1e-150),
            Point2::new(-1e150, 3.0),
            Point2::new(5e3, -4e3),
        ];
        for cam in [
            CameraIntrinsics::bebop2(),
            CameraIntrinsics::bebop1(),
            strong,
        ] {
            for px in &pixels {
                if let Ok(x) = cam.undistort(px) {
                    assert!(x.x.is_finite() && x.y.is_finite(), "{px}: {x}");
                }
            }
        }
    }
}
