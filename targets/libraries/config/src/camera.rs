//! The camera: intrinsics (`[camera]` / `[camera.intrinsics]`, a preset with fields
//! overridden) and its mount on the vehicle (`[mount]`, the camera-to-body transform).

use firmware_core::camera::{CameraIntrinsics, Distortion};
use firmware_core::geometry::{rotation_from_matrix, Pose};
use firmware_core::nalgebra::{Matrix3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::{finite_in, unit_quaternion, ConfigError};

/// `[camera.intrinsics]`: a preset, optionally with fields overridden.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize, Default)]
#[serde(deny_unknown_fields)]
pub struct IntrinsicsToml {
    /// `"bebop2"` (default, 856 x 480) or `"bebop1"` (640 x 368).
    pub preset: Option<String>,
    /// Focal length u, pixels.
    pub fx: Option<f64>,
    /// Focal length v, pixels.
    pub fy: Option<f64>,
    /// Principal point u, pixels.
    pub cx: Option<f64>,
    /// Principal point v, pixels.
    pub cy: Option<f64>,
    /// Image width, pixels.
    pub width_px: Option<u32>,
    /// Image height, pixels.
    pub height_px: Option<u32>,
    /// plumb_bob coefficients `[k1, k2, p1, p2, k3]`.
    pub distortion: Option<[f64; 5]>,
}

impl IntrinsicsToml {
    /// The intrinsics described; errors name the field under `section` (the table that
    /// holds these keys: `camera.intrinsics` in a scenario, `camera` in a servo config).
    pub fn resolve(&self, section: &str) -> Result<CameraIntrinsics, ConfigError> {
        let mut k = match self.preset.as_deref() {
            None | Some("bebop2") => CameraIntrinsics::bebop2(),
            Some("bebop1") => CameraIntrinsics::bebop1(),
            Some(other) => {
                return Err(ConfigError::field(
                    format!("{section}.preset"),
                    format!("unknown preset `{other}` (known: bebop2, bebop1)"),
                ))
            }
        };
        k.fx = self.fx.unwrap_or(k.fx);
        k.fy = self.fy.unwrap_or(k.fy);
        k.cx = self.cx.unwrap_or(k.cx);
        k.cy = self.cy.unwrap_or(k.cy);
        k.width_px = self.width_px.unwrap_or(k.width_px);
        k.height_px = self.height_px.unwrap_or(k.height_px);
        if let Some([k1, k2, p1, p2, k3]) = self.distortion {
            k.distortion = Distortion { k1, k2, p1, p2, k3 };
        }
        k.validate().map_err(|e| {
            let key = match e {
                firmware_core::camera::IntrinsicsError::BadFocalLength => "fx",
                firmware_core::camera::IntrinsicsError::NonFinite => "cx",
                firmware_core::camera::IntrinsicsError::EmptyImage => "width_px",
            };
            ConfigError::field(format!("{section}.{key}"), e.to_string())
        })?;
        Ok(k)
    }
}

/// `[mount]`: the camera-to-body transform (`body_from_camera`). Give either
/// `forward_tilt_deg` (a forward-looking camera tilted down, centre at `offset_m`) or
/// `orientation_wxyz` (with `offset_m`); neither: identity (the free camera).
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize, Default)]
#[serde(deny_unknown_fields)]
pub struct MountToml {
    /// Downward tilt of a forward-looking camera, degrees.
    pub forward_tilt_deg: Option<f64>,
    /// `body_from_camera` rotation, unit quaternion w, x, y, z.
    pub orientation_wxyz: Option<[f64; 4]>,
    /// Camera centre in the body frame (FLU), metres (default 0).
    #[serde(default)]
    pub offset_m: [f64; 3],
}

impl MountToml {
    /// `body_from_camera`; errors name the field under `section` (`mount`).
    pub fn resolve(&self, section: &str) -> Result<Pose, ConfigError> {
        let f = |key: &str| format!("{section}.{key}");
        let o = self.offset_m;
        for (i, v) in o.iter().enumerate() {
            if !(v.is_finite() && v.abs() <= 2.0) {
                return Err(ConfigError::field(
                    format!("{}[{i}]", f("offset_m")),
                    "must be finite and within 2 m",
                ));
            }
        }
        let offset = Translation3::new(o[0], o[1], o[2]);
        Ok(match (self.forward_tilt_deg, self.orientation_wxyz) {
            (Some(_), Some(_)) => {
                return Err(ConfigError::field(
                    f("orientation_wxyz"),
                    "give either forward_tilt_deg or orientation_wxyz, not both",
                ))
            }
            (Some(t), None) => {
                let t = finite_in(&f("forward_tilt_deg"), t, -89.0, 89.0, "degrees")?;
                forward_camera_mount(t, o)
            }
            (None, Some(q)) => {
                Pose::from_parts(offset, unit_quaternion(&f("orientation_wxyz"), q)?)
            }
            (None, None) => Pose::from_parts(offset, UnitQuaternion::identity()),
        })
    }
}

/// The camera mount of a forward-looking camera tilted down by `tilt_deg`, its centre at
/// `offset_m` in the body frame (FLU).
pub fn forward_camera_mount(tilt_deg: f64, offset_m: [f64; 3]) -> Pose {
    // Columns: camera x, y, z in body coordinates (x right = -y body, y down = -z body,
    // z optical axis = +x body).
    let forward = Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0);
    let tilt = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), tilt_deg.to_radians());
    Pose::from_parts(
        Translation3::new(offset_m[0], offset_m[1], offset_m[2]),
        tilt * rotation_from_matrix(&forward),
    )
}
