//! Simulated vehicles: a kinematic free 6-DOF camera and a 4-DOF quadcopter with a
//! first-order velocity lag. Both report exact odometry as `shm_schemas::VehicleState`.

use firmware_core::geometry::{exp_so3, yaw_of_x_axis, Pose};
use firmware_core::nalgebra::{Matrix3, Translation3, UnitQuaternion, Vector3};
use shm_schemas::{vehicle_flags, CommandFrame, CommandRefusal, VehicleState, VelocityCommand};

/// Why a command was not applied.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum VehicleError {
    /// The command is in another frame or not finite.
    #[error(transparent)]
    Refused(#[from] CommandRefusal),
    /// The step is negative or not finite.
    #[error("the time step is not finite and non-negative")]
    BadTimeStep,
}

fn skew(w: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0)
}

/// The SE(3) exponential of the twist `(v, w)` (body frame), held for one unit of time.
pub fn exp_se3(v: &Vector3<f64>, w: &Vector3<f64>) -> Pose {
    let theta = w.norm();
    let k = skew(w);
    let (a, b) = if theta < 1e-4 {
        let t2 = theta * theta;
        (0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0)
    } else {
        (
            (1.0 - theta.cos()) / (theta * theta),
            (theta - theta.sin()) / (theta * theta * theta),
        )
    };
    let v_matrix = Matrix3::identity() + k * a + k * k * b;
    Pose::from_parts(Translation3::from(v_matrix * v), exp_so3(w))
}

fn check_command(
    cmd: &VelocityCommand,
    expected: CommandFrame,
    dt_s: f64,
) -> Result<(), VehicleError> {
    if !(dt_s.is_finite() && dt_s >= 0.0) {
        return Err(VehicleError::BadTimeStep);
    }
    Ok(cmd.check_for(expected)?)
}

fn pose_state(
    time_ns: u64,
    pose: &Pose,
    velocity: Vector3<f64>,
    angular: Vector3<f64>,
) -> VehicleState {
    let q = pose.rotation.into_inner();
    let t = pose.translation.vector;
    VehicleState {
        time_ns,
        flags: vehicle_flags::POSE_VALID | vehicle_flags::FLYING | vehicle_flags::LINK_UP,
        battery_percent: 100,
        position_m: [t.x, t.y, t.z],
        orientation_wxyz: [q.w, q.i, q.j, q.k],
        velocity_m_s: [velocity.x, velocity.y, velocity.z],
        angular_velocity_rad_s: [angular.x, angular.y, angular.z],
    }
}

/// A kinematic camera that follows a camera-frame twist exactly: over a step the twist is
/// held constant and the pose moves by the SE(3) exponential.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FreeCamera {
    /// Maps camera coordinates into the world; the camera is its own body.
    pub world_from_camera: Pose,
    linear: Vector3<f64>,
    angular: Vector3<f64>,
}

impl FreeCamera {
    /// At rest at `world_from_camera`.
    pub fn new(world_from_camera: Pose) -> Self {
        Self {
            world_from_camera,
            linear: Vector3::zeros(),
            angular: Vector3::zeros(),
        }
    }

    /// Applies a [`CommandFrame::Camera`] twist for `dt_s` seconds (a hold stops at once).
    pub fn apply(&mut self, cmd: &VelocityCommand, dt_s: f64) -> Result<(), VehicleError> {
        check_command(cmd, CommandFrame::Camera, dt_s)?;
        self.linear = Vector3::from(cmd.linear_m_s);
        self.angular = Vector3::from(cmd.angular_rad_s);
        self.world_from_camera *= exp_se3(&(self.linear * dt_s), &(self.angular * dt_s));
        Ok(())
    }

    /// Odometry: pose of the camera, world-frame velocity of its centre, body angular rate.
    pub fn state(&self, time_ns: u64) -> VehicleState {
        pose_state(
            time_ns,
            &self.world_from_camera,
            self.world_from_camera.rotation * self.linear,
            self.angular,
        )
    }
}

/// A quadcopter flying level: position, heading, and a body velocity (in the level body
/// frame, FLU) and yaw rate that follow the command with a first-order lag.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Quadcopter {
    /// Body origin in the world, metres.
    pub position: Vector3<f64>,
    /// Heading about world +z, radians.
    pub yaw: f64,
    /// Velocity in the level body frame, m/s.
    pub body_velocity: Vector3<f64>,
    /// Yaw rate, rad/s.
    pub yaw_rate: f64,
    /// Time constant of the velocity response, seconds (0 = instantaneous).
    pub time_constant_s: f64,
    /// Camera mount: maps camera coordinates into the body frame.
    pub body_from_camera: Pose,
    command_linear: Vector3<f64>,
    command_yaw_rate: f64,
}

/// Integration sub-step of the quadcopter, seconds.
pub const QUAD_SUBSTEP_S: f64 = 0.001;

impl Quadcopter {
    /// Hovering at `position` with heading `yaw`.
    pub fn new(
        position: Vector3<f64>,
        yaw: f64,
        time_constant_s: f64,
        body_from_camera: Pose,
    ) -> Self {
        Self {
            position,
            yaw,
            body_velocity: Vector3::zeros(),
            yaw_rate: 0.0,
            time_constant_s: time_constant_s.max(0.0),
            body_from_camera,
            command_linear: Vector3::zeros(),
            command_yaw_rate: 0.0,
        }
    }

    /// Maps body coordinates into the world.
    pub fn world_from_body(&self) -> Pose {
        Pose::from_parts(
            Translation3::from(self.position),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.yaw),
        )
    }

    /// Maps camera coordinates into the world.
    pub fn world_from_camera(&self) -> Pose {
        self.world_from_body() * self.body_from_camera
    }

    /// Applies a [`CommandFrame::Body`] command (vx, vy, vz, yaw rate) for `dt_s` seconds.
    pub fn apply(&mut self, cmd: &VelocityCommand, dt_s: f64) -> Result<(), VehicleError> {
        check_command(cmd, CommandFrame::Body, dt_s)?;
        self.command_linear = Vector3::from(cmd.linear_m_s);
        self.command_yaw_rate = cmd.angular_rad_s[2];
        let steps = (dt_s / QUAD_SUBSTEP_S).ceil().max(1.0) as u64;
        let h = dt_s / steps as f64;
        for _ in 0..steps {
            self.substep(h);
        }
        Ok(())
    }

    fn substep(&mut self, h: f64) {
        // Exact response of the first-order lag over h; position by the midpoint heading.
        let (decay, integral) = if self.time_constant_s > 0.0 {
            let d = (-h / self.time_constant_s).exp();
            (d, self.time_constant_s * (1.0 - d))
        } else {
            (0.0, 0.0)
        };
        let c = self.command_linear;
        let cr = self.command_yaw_rate;
        let displacement_body = c * h + (self.body_velocity - c) * integral;
        let yaw_change = cr * h + (self.yaw_rate - cr) * integral;
        let yaw_mid = self.yaw + 0.5 * yaw_change;
        self.position +=
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_mid) * displacement_body;
        self.yaw = firmware_core::geometry::wrap_angle(self.yaw + yaw_change);
        self.body_velocity = c + (self.body_velocity - c) * decay;
        self.yaw_rate = cr + (self.yaw_rate - cr) * decay;
    }

    /// Odometry: body pose, world-frame velocity, body angular rate.
    pub fn state(&self, time_ns: u64) -> VehicleState {
        let pose = self.world_from_body();
        pose_state(
            time_ns,
            &pose,
            pose.rotation * self.body_velocity,
            Vector3::new(0.0, 0.0, self.yaw_rate),
        )
    }
}

pub use crossvs_config::camera::forward_camera_mount;

/// Downward pitch of a camera's optical axis below the horizontal, degrees.
pub fn camera_pitch_down_deg(world_from_camera: &Pose) -> f64 {
    let z = world_from_camera.rotation * Vector3::z();
    (-z.z).clamp(-1.0, 1.0).asin().to_degrees()
}

/// Roll of a camera about its optical axis, degrees (0 when its x axis is horizontal).
pub fn camera_roll_deg(world_from_camera: &Pose) -> f64 {
    let x = world_from_camera.rotation * Vector3::x();
    x.z.clamp(-1.0, 1.0).asin().to_degrees()
}

/// Heading of a camera's optical axis about world +z, radians.
pub fn camera_heading(world_from_camera: &Pose) -> f64 {
    let z = world_from_camera.rotation * Vector3::z();
    z.y.atan2(z.x)
}

/// Either vehicle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Vehicle {
    /// The free camera (6-DOF mode).
    Free(FreeCamera),
    /// The quadcopter (4-DOF mode).
    Quad(Quadcopter),
}

impl Vehicle {
    /// Applies a command for `dt_s` seconds.
    pub fn apply(&mut self, cmd: &VelocityCommand, dt_s: f64) -> Result<(), VehicleError> {
        match self {
            Self::Free(v) => v.apply(cmd, dt_s),
            Self::Quad(v) => v.apply(cmd, dt_s),
        }
    }

    /// The true camera pose.
    pub fn world_from_camera(&self) -> Pose {
        match self {
            Self::Free(v) => v.world_from_camera,
            Self::Quad(v) => v.world_from_camera(),
        }
    }

    /// The odometry the servo receives.
    pub fn state(&self, time_ns: u64) -> VehicleState {
        match self {
            Self::Free(v) => v.state(time_ns),
            Self::Quad(v) => v.state(time_ns),
        }
    }

    /// The camera mount the servo must be configured with.
    pub fn body_from_camera(&self) -> Pose {
        match self {
            Self::Free(_) => Pose::identity(),
            Self::Quad(v) => v.body_from_camera,
        }
    }

    /// Turns the vehicle by `yaw_rad` about the world's vertical through its body origin and
    /// moves it by `move_m` (world frame), at once: a gust or a pilot's input. Its velocity
    /// is kept (in its own frame).
    pub fn disturb(&mut self, yaw_rad: f64, move_m: &Vector3<f64>) {
        let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_rad);
        match self {
            Self::Free(v) => {
                let centre = v.world_from_camera.translation.vector;
                v.world_from_camera = Pose::from_parts(
                    Translation3::from(centre + move_m),
                    turn * v.world_from_camera.rotation,
                );
            }
            Self::Quad(v) => {
                v.yaw = firmware_core::geometry::wrap_angle(v.yaw + yaw_rad);
                v.position += move_m;
            }
        }
    }

    /// Heading of the body's x axis (the quadcopter's yaw; for the free camera, of its x axis).
    pub fn body_yaw(&self) -> f64 {
        match self {
            Self::Free(v) => yaw_of_x_axis(&v.world_from_camera.rotation),
            Self::Quad(v) => v.yaw,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use firmware_core::nalgebra::Point3;

    fn cmd(frame: CommandFrame, lin: [f64; 3], ang: [f64; 3]) -> VelocityCommand {
        VelocityCommand {
            time_ns: 0,
            frame: frame.code(),
            hold: 0,
            linear_m_s: lin,
            angular_rad_s: ang,
        }
    }

    #[test]
    fn the_free_camera_integrates_a_constant_twist_exactly() {
        // A constant twist traces a helix; many small steps and one big step agree.
        let start = Pose::from_parts(
            Translation3::new(1.0, 2.0, 3.0),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.2, -0.4, 1.0)),
        );
        let c = cmd(CommandFrame::Camera, [0.5, -0.2, 0.3], [0.1, 0.4, -0.3]);
        let mut fine = FreeCamera::new(start);
        for _ in 0..1000 {
            fine.apply(&c, 0.002).unwrap();
        }
        let mut coarse = FreeCamera::new(start);
        coarse.apply(&c, 2.0).unwrap();
        let d = fine.world_from_camera.inverse() * coarse.world_from_camera;
        assert!(d.translation.vector.norm() < 1e-12, "{d}");
        assert!(d.rotation.angle() < 1e-12);
        // pure translation in the camera frame moves along the camera's axes
        let mut cam = FreeCamera::new(start);
        cam.apply(&cmd(CommandFrame::Camera, [0.0, 0.0, 1.0], [0.0; 3]), 2.0)
            .unwrap();
        let moved = cam.world_from_camera.translation.vector - start.translation.vector;
        assert!((moved - start.rotation * Vector3::new(0.0, 0.0, 2.0)).norm() < 1e-12);
        let s = cam.state(5);
        assert!((Vector3::from(s.velocity_m_s) - start.rotation * Vector3::z()).norm() < 1e-12);
        // a rotation about the optical axis leaves the centre in place
        let mut cam = FreeCamera::new(start);
        cam.apply(&cmd(CommandFrame::Camera, [0.0; 3], [0.0, 0.0, 1.0]), 1.0)
            .unwrap();
        assert!(
            (cam.world_from_camera.translation.vector - start.translation.vector).norm() < 1e-12
        );
        assert_eq!(
            cam.apply(&cmd(CommandFrame::Body, [0.0; 3], [0.0; 3]), 0.1),
            Err(VehicleError::Refused(CommandRefusal::WrongFrame {
                expected: CommandFrame::Camera,
                found: CommandFrame::Body.code()
            }))
        );
        assert_eq!(
            cam.apply(
                &cmd(CommandFrame::Camera, [f64::NAN, 0.0, 0.0], [0.0; 3]),
                0.1
            ),
            Err(VehicleError::Refused(CommandRefusal::NonFinite))
        );
    }

    #[test]
    fn the_quadcopter_follows_with_a_first_order_lag() {
        let mount = forward_camera_mount(0.0, [0.1, 0.0, 0.0]);
        let mut q = Quadcopter::new(Vector3::new(0.0, 0.0, 2.0), 0.5, 0.4, mount);
        let c = cmd(CommandFrame::Body, [1.0, 0.0, 0.0], [0.0; 3]);
        q.apply(&c, 0.4).unwrap();
        // after one time constant: 1 - 1/e of the command
        assert!((q.body_velocity.x - (1.0 - (-1.0f64).exp())).abs() < 1e-9);
        // displacement: t - tau (1 - e^{-t/tau}) along the heading
        let expected = 0.4 - 0.4 * (1.0 - (-1.0f64).exp());
        let d = q.position - Vector3::new(0.0, 0.0, 2.0);
        assert!((d.norm() - expected).abs() < 1e-9);
        assert!((d.y.atan2(d.x) - 0.5).abs() < 1e-9);
        for _ in 0..100 {
            q.apply(&c, 0.1).unwrap();
        }
        assert!((q.body_velocity.x - 1.0).abs() < 1e-9);
        let s = q.state(1);
        assert!(
            (Vector3::from(s.velocity_m_s) - Vector3::new(0.5f64.cos(), 0.5f64.sin(), 0.0)).norm()
                < 1e-9
        );
        // a yaw rate turns the heading; a hold decays
        let mut q = Quadcopter::new(Vector3::zeros(), 0.0, 0.0, mount);
        q.apply(&cmd(CommandFrame::Body, [0.0; 3], [0.0, 0.0, 0.5]), 1.0)
            .unwrap();
        assert!((q.yaw - 0.5).abs() < 1e-12);
        assert!(q
            .apply(&cmd(CommandFrame::Camera, [0.0; 3], [0.0; 3]), 0.1)
            .is_err());
    }

    #[test]
    fn the_forward_mount_looks_along_the_body_x_axis_tilted_down() {
        let m = forward_camera_mount(0.0, [0.0; 3]);
        assert!((m.rotation * Vector3::z() - Vector3::x()).norm() < 1e-12);
        assert!((m.rotation * Vector3::x() + Vector3::y()).norm() < 1e-12);
        assert!((m.rotation * Vector3::y() + Vector3::z()).norm() < 1e-12);
        let m = forward_camera_mount(20.0, [0.1, 0.0, -0.05]);
        let q = Quadcopter::new(Vector3::new(1.0, 1.0, 1.0), 1.0, 0.3, m);
        let cam = q.world_from_camera();
        assert!((camera_pitch_down_deg(&cam) - 20.0).abs() < 1e-9);
        assert!(camera_roll_deg(&cam).abs() < 1e-9);
        assert!((camera_heading(&cam) - 1.0).abs() < 1e-12);
        let c = cam.transform_point(&Point3::origin());
        assert!((c.z - 0.95).abs() < 1e-12);
    }
}
