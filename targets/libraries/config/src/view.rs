//! Viewpoints w.r.t. a car (`[desired]`, `[initial]`, `[desired.view]`): the TOML forms and
//! the geometry that turns them into a camera pose, no roll, world z up.

use firmware_core::geometry::{rotation_from_matrix, Pose};
use firmware_core::nalgebra::{Matrix3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::cars::CarModel;
use crate::error::ConfigError;

/// Why a viewpoint could not be built.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum ViewError {
    /// The camera looks straight up or down: the camera's right axis is undefined.
    #[error("the line of sight is vertical, so the camera's roll is undefined")]
    VerticalLineOfSight,
    /// The camera sits on the point it looks at.
    #[error("the camera position coincides with the point it looks at")]
    ZeroDistance,
    /// A number is not finite.
    #[error("a view coordinate is not finite")]
    NonFinite,
}

/// A camera looking from `position` at `target` with no roll (its x axis horizontal), world
/// z up; returns `world_from_camera`.
pub fn look_at(position: &Point3<f64>, target: &Point3<f64>) -> Result<Pose, ViewError> {
    if !position
        .coords
        .iter()
        .chain(target.coords.iter())
        .all(|v| v.is_finite())
    {
        return Err(ViewError::NonFinite);
    }
    let d = target - position;
    let n = d.norm();
    if n < 1e-9 {
        return Err(ViewError::ZeroDistance);
    }
    let z = d / n;
    let x_raw = z.cross(&Vector3::z());
    if x_raw.norm() < 1e-9 {
        return Err(ViewError::VerticalLineOfSight);
    }
    let x = x_raw.normalize();
    let y = z.cross(&x);
    let r = Matrix3::from_columns(&[x, y, z]);
    Ok(Pose::from_parts(
        Translation3::from(position.coords),
        rotation_from_matrix(&r),
    ))
}

/// Camera position on a sphere around `centre`: azimuth about +z from +x (0 = in front of a
/// car, 90 = on its left, 180 = behind), elevation above the horizontal, in degrees.
pub fn spherical_position(
    centre: &Point3<f64>,
    azimuth_deg: f64,
    elevation_deg: f64,
    distance_m: f64,
) -> Point3<f64> {
    let (az, el) = (azimuth_deg.to_radians(), elevation_deg.to_radians());
    centre + Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin()) * distance_m
}

/// A viewpoint w.r.t. a car, in one of three forms (all in the car frame, metres/degrees):
/// - `azimuth_deg`, `elevation_deg`, `distance_m` (and optionally `look_at_m`, default the
///   keypoint centroid): on a sphere around the look-at point, looking at it, no roll;
/// - `position_m` and `look_at_m`: looking from a point at a point, no roll;
/// - `position_m` and `orientation_wxyz`: a full pose (`car_from_camera` rotation, camera
///   axes x right, y down, z optical axis).
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize, Default)]
#[serde(deny_unknown_fields)]
pub struct ViewToml {
    /// Azimuth about the car's +z from its +x (0 = front, 90 = left, 180 = back), degrees.
    pub azimuth_deg: Option<f64>,
    /// Elevation above the look-at point, degrees.
    pub elevation_deg: Option<f64>,
    /// Distance from the look-at point, metres.
    pub distance_m: Option<f64>,
    /// The point looked at, car frame, metres.
    pub look_at_m: Option<[f64; 3]>,
    /// Camera centre, car frame, metres.
    pub position_m: Option<[f64; 3]>,
    /// Camera orientation (`car_from_camera`), unit quaternion w, x, y, z.
    pub orientation_wxyz: Option<[f64; 4]>,
}

impl ViewToml {
    /// A spherical view looking at the car's keypoint centroid.
    pub fn spherical(azimuth_deg: f64, elevation_deg: f64, distance_m: f64) -> Self {
        Self {
            azimuth_deg: Some(azimuth_deg),
            elevation_deg: Some(elevation_deg),
            distance_m: Some(distance_m),
            ..Self::default()
        }
    }

    /// `car_from_camera` for this view of `car`; `section` names the table in errors.
    pub fn resolve(&self, car: &CarModel, section: &str) -> Result<Pose, ConfigError> {
        let f = |name: &str| format!("{section}.{name}");
        let finite3 = |v: [f64; 3], name: &str| {
            if v.iter().all(|x| x.is_finite()) {
                Ok(Point3::new(v[0], v[1], v[2]))
            } else {
                Err(ConfigError::field(f(name), "must be three finite numbers"))
            }
        };
        let look = match self.look_at_m {
            Some(v) => finite3(v, "look_at_m")?,
            None => car.centroid(),
        };
        let spherical = [self.azimuth_deg, self.elevation_deg, self.distance_m];
        let any_spherical = spherical.iter().any(Option::is_some);
        let pose = if any_spherical {
            if self.position_m.is_some() || self.orientation_wxyz.is_some() {
                return Err(ConfigError::field(
                    f("position_m"),
                    "give either azimuth_deg/elevation_deg/distance_m or position_m, not both",
                ));
            }
            let names = ["azimuth_deg", "elevation_deg", "distance_m"];
            let mut vals = [0.0; 3];
            for ((v, name), out) in spherical.iter().zip(names).zip(vals.iter_mut()) {
                *out = v.ok_or_else(|| {
                    ConfigError::field(f(name), "missing (a spherical view needs azimuth_deg, elevation_deg and distance_m)")
                })?;
                if !out.is_finite() {
                    return Err(ConfigError::field(f(name), "must be finite"));
                }
            }
            let [az, el, d] = vals;
            if !(-89.0..=89.0).contains(&el) {
                return Err(ConfigError::field(
                    f("elevation_deg"),
                    format!("must be within [-89, 89] degrees (got {el})"),
                ));
            }
            if !(d > 0.0 && d <= 1000.0) {
                return Err(ConfigError::field(
                    f("distance_m"),
                    format!("must be in (0, 1000] metres (got {d})"),
                ));
            }
            let position = spherical_position(&look, az, el, d);
            look_at(&position, &look)
                .map_err(|e| ConfigError::field(f("distance_m"), e.to_string()))?
        } else {
            let position = finite3(
                self.position_m.ok_or_else(|| {
                    ConfigError::field(
                        f("position_m"),
                        "missing: give azimuth_deg/elevation_deg/distance_m, or position_m with look_at_m or orientation_wxyz",
                    )
                })?,
                "position_m",
            )?;
            match (self.orientation_wxyz, self.look_at_m) {
                (Some(_), Some(_)) => {
                    return Err(ConfigError::field(
                        f("orientation_wxyz"),
                        "give either orientation_wxyz or look_at_m, not both",
                    ));
                }
                (Some(q), None) => {
                    let quat = Quaternion::new(q[0], q[1], q[2], q[3]);
                    let n = quat.norm();
                    if !q.iter().all(|v| v.is_finite()) || (n - 1.0).abs() > 1e-6 {
                        return Err(ConfigError::field(
                            f("orientation_wxyz"),
                            format!("must be a unit quaternion w, x, y, z (norm {n})"),
                        ));
                    }
                    Pose::from_parts(
                        Translation3::from(position.coords),
                        UnitQuaternion::from_quaternion(quat),
                    )
                }
                (None, _) => look_at(&position, &look)
                    .map_err(|e| ConfigError::field(f("look_at_m"), e.to_string()))?,
            }
        };
        Ok(pose)
    }
}
