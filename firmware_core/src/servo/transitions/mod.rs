//! The state machine one transition at a time, on scripted input sequences from a simulated
//! camera that flies the servo's own commands, and a property test on plausible sequences.

extern crate std;

use super::*;

mod properties;
mod scenarios;
use crate::category::CAR;
use nalgebra::{Translation3, UnitQuaternion};
use proptest::arbitrary::any;
use proptest::strategy::Strategy;
use proptest::test_runner::{Config as ProptestConfig, TestCaseError, TestRunner};
use proptest::{prop_assert, prop_assert_eq, prop_oneof};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use shm_schemas::{vehicle_flags, CommandFrame, Keypoint};
use std::cell::RefCell;
use std::vec::Vec;

/// Tick period of the scripted runs: 50 Hz.
const TICK_NS: u64 = 20_000_000;
const DT_S: f64 = TICK_NS as f64 * 1e-9;
/// The first tick's time (not zero: a zero capture time is nothing special, but a run
/// that starts later shows no clock assumption).
const START_NS: u64 = 1_000_000_000;

/// Tolerance on the limits: the limiter's own rounding.
const SLACK: f64 = 1e-9;

/// A vehicle the servo flies: its odometry and how it answers a command.
trait Vehicle {
    /// The camera's true pose in the world (odometry) frame.
    fn camera(&self) -> Pose;
    /// The odometry the servo reads.
    fn state(&self, t_ns: u64) -> VehicleState;
    /// Flies `command` for `dt_s` (exactly: no lag), a hold stops at once.
    fn apply(&mut self, command: &VelocityCommand, dt_s: f64);
    /// Moves the vehicle by `offset` (world frame) at once: a gust, an odometry jump.
    fn jump(&mut self, offset: &Vector3<f64>);
}

/// A free-flying camera: the odometry is the camera's pose, the command a camera-frame
/// twist that the velocity follows with a first-order lag.
#[derive(Clone, Copy, Debug)]
struct FreeCamera {
    pose: Pose,
    /// Camera-frame velocity and angular velocity.
    linear: Vector3<f64>,
    angular: Vector3<f64>,
    /// Time constant of the velocity response, seconds (0: it follows at once).
    lag_s: f64,
}

impl FreeCamera {
    fn at(pose: Pose) -> Self {
        Self {
            pose,
            linear: Vector3::zeros(),
            angular: Vector3::zeros(),
            lag_s: 0.0,
        }
    }
}

/// How far a first-order lag of time constant `lag_s` goes towards its input in `dt_s`.
fn lag_step(lag_s: f64, dt_s: f64) -> f64 {
    if lag_s > 0.0 {
        1.0 - libm::exp(-dt_s / lag_s)
    } else {
        1.0
    }
}

/// The command's linear and angular velocity, zero for a hold.
fn commanded(command: &VelocityCommand) -> (Vector3<f64>, Vector3<f64>) {
    if command.hold != 0 {
        (Vector3::zeros(), Vector3::zeros())
    } else {
        (
            Vector3::from(command.linear_m_s),
            Vector3::from(command.angular_rad_s),
        )
    }
}

impl Vehicle for FreeCamera {
    fn camera(&self) -> Pose {
        self.pose
    }

    fn state(&self, t_ns: u64) -> VehicleState {
        let mut v = vehicle_at(&self.pose, t_ns);
        v.velocity_m_s = (self.pose.rotation * self.linear).into();
        v.angular_velocity_rad_s = self.angular.into();
        v
    }

    fn apply(&mut self, command: &VelocityCommand, dt_s: f64) {
        let (linear, angular) = commanded(command);
        let a = lag_step(self.lag_s, dt_s);
        self.linear += (linear - self.linear) * a;
        self.angular += (angular - self.angular) * a;
        let r = self.pose.rotation;
        self.pose = Pose::from_parts(
            Translation3::from(self.pose.translation.vector + r * self.linear * dt_s),
            r * UnitQuaternion::from_scaled_axis(self.angular * dt_s),
        );
    }

    fn jump(&mut self, offset: &Vector3<f64>) {
        self.pose.translation.vector += offset;
    }
}

/// A level quadcopter with a fixed camera mount: the command is (vx, vy, vz) in the level
/// body frame (FLU) and a yaw rate, which the vehicle follows with a first-order lag.
#[derive(Clone, Copy, Debug)]
struct Quadcopter {
    position: Vector3<f64>,
    yaw: f64,
    body_from_camera: Pose,
    /// Level body frame velocity and yaw rate.
    velocity: Vector3<f64>,
    yaw_rate: f64,
    /// Time constant of the velocity response, seconds (0: it follows at once).
    lag_s: f64,
}

impl Quadcopter {
    fn world_from_body(&self) -> Pose {
        Pose::from_parts(Translation3::from(self.position), yaw_rotation(self.yaw))
    }
}

impl Vehicle for Quadcopter {
    fn camera(&self) -> Pose {
        self.world_from_body() * self.body_from_camera
    }

    fn state(&self, t_ns: u64) -> VehicleState {
        let mut v = vehicle_at(&self.world_from_body(), t_ns);
        v.velocity_m_s = (yaw_rotation(self.yaw) * self.velocity).into();
        v.angular_velocity_rad_s = [0.0, 0.0, self.yaw_rate];
        v
    }

    fn apply(&mut self, command: &VelocityCommand, dt_s: f64) {
        let (linear, angular) = commanded(command);
        let a = lag_step(self.lag_s, dt_s);
        self.velocity += (linear - self.velocity) * a;
        self.yaw_rate += (angular.z - self.yaw_rate) * a;
        self.position += yaw_rotation(self.yaw) * self.velocity * dt_s;
        self.yaw = wrap_angle(self.yaw + self.yaw_rate * dt_s);
    }

    fn jump(&mut self, offset: &Vector3<f64>) {
        self.position += offset;
    }
}

/// What the camera delivers on a tick.
#[derive(Clone, Copy, Debug)]
enum Feed {
    /// A new frame of the car from the vehicle's true pose, captured now.
    Fresh,
    /// The previous frame again (perception has stopped delivering).
    Same,
    /// This frame, captured now (its sequence and times are set by the run).
    Given(KeypointFrame),
    /// This frame as it is (garbage times included).
    Raw(KeypointFrame),
    /// No frame at all in the tick's input.
    Nothing,
}

/// A scripted closed loop: the servo, the vehicle it flies, the camera's last frame.
struct Run<V: Vehicle> {
    servo: Servo,
    vehicle: V,
    now_ns: u64,
    sequence: u64,
    frame: Option<KeypointFrame>,
    /// The vehicle ignores the commands (it never moves).
    frozen: bool,
    /// The next tick comes this long after this one.
    dt_ns: u64,
    last: Option<TickOutput>,
}

impl<V: Vehicle> Run<V> {
    fn new(servo: Servo, vehicle: V) -> Self {
        Self {
            servo,
            vehicle,
            now_ns: START_NS,
            sequence: 0,
            frame: None,
            frozen: false,
            dt_ns: TICK_NS,
            last: None,
        }
    }

    /// One tick with the vehicle's own odometry.
    fn step(&mut self, feed: Feed) -> TickOutput {
        let state = self.vehicle.state(self.now_ns);
        self.step_with(feed, &state)
    }

    /// One tick with the odometry given.
    fn step_with(&mut self, feed: Feed, vehicle: &VehicleState) -> TickOutput {
        let now = self.now_ns;
        match feed {
            Feed::Fresh => {
                self.frame = Some(frame_from(
                    &self.vehicle.camera(),
                    &car(),
                    self.sequence,
                    now,
                ));
                self.sequence += 1;
            }
            Feed::Same => {}
            Feed::Nothing => self.frame = None,
            Feed::Raw(f) => self.frame = Some(f),
            Feed::Given(f) => self.frame = Some(self.stamp(f)),
        }
        let out = self.servo.tick(&TickInput {
            now_ns: now,
            frame: self.frame.as_ref(),
            vehicle,
        });
        check_limits(self.servo.config(), self.last.as_ref(), &out);
        let flown = if self.frozen {
            VelocityCommand::hold(now, CommandFrame::Camera)
        } else {
            out.command
        };
        self.vehicle.apply(&flown, self.dt_ns as f64 * 1e-9);
        self.now_ns += self.dt_ns;
        self.last = Some(out);
        out
    }

    /// `f` with the next sequence number, captured and published now.
    fn stamp(&mut self, mut f: KeypointFrame) -> KeypointFrame {
        f.sequence = self.sequence;
        f.capture_time_ns = self.now_ns;
        f.publish_time_ns = self.now_ns;
        self.sequence += 1;
        f
    }

    /// Ticks with fresh frames until `done` holds (that tick's output), at most `max` ticks.
    fn until(&mut self, max: u32, done: impl Fn(&TickOutput) -> bool) -> Option<TickOutput> {
        (0..max).map(|_| self.step(Feed::Fresh)).find(|o| done(o))
    }

    /// Flies fresh frames until the servo is Servoing (the stereo initialisation done).
    fn initialise(&mut self) -> TickOutput {
        let out = self.until(1500, |o| o.status.state == ServoState::Servoing);
        out.unwrap_or_else(|| panic!("no Servoing: last {:?}", self.last.map(|o| o.status)))
    }
}

fn linear(c: &VelocityCommand) -> Vector3<f64> {
    Vector3::from(c.linear_m_s)
}

fn angular(c: &VelocityCommand) -> Vector3<f64> {
    Vector3::from(c.angular_rad_s)
}

/// The invariants of every tick: finite, within the speed limits, a hold is zero, and a
/// command changes from the previous one by at most the acceleration limits (a hold stops
/// at once; the ramp after it starts from zero).
fn limits_ok(
    config: &ServoConfig,
    previous: Option<&TickOutput>,
    out: &TickOutput,
) -> Result<(), std::string::String> {
    let c = &out.command;
    let limits = &config.limits;
    let (v, w) = (linear(c), angular(c));
    if !v.iter().chain(w.iter()).all(|x| x.is_finite()) {
        return Err(std::format!("non-finite command {c:?}"));
    }
    if v.norm() > limits.max_linear_m_s + SLACK || w.norm() > limits.max_angular_rad_s + SLACK {
        return Err(std::format!("command over the speed limits {c:?}"));
    }
    if (c.hold != 0) != (out.status.hold_reason != HoldReason::None) {
        return Err(std::format!(
            "hold flag {} with reason {:?}",
            c.hold,
            out.status.hold_reason
        ));
    }
    if c.hold != 0 {
        if v.norm() != 0.0 || w.norm() != 0.0 {
            return Err(std::format!("a hold that moves {c:?}"));
        }
        return Ok(());
    }
    let (pv, pw, dt_s) = match previous {
        Some(p) => (
            linear(&p.command),
            angular(&p.command),
            c.time_ns.saturating_sub(p.command.time_ns) as f64 * 1e-9,
        ),
        // The first tick starts from rest with no elapsed time.
        None => (Vector3::zeros(), Vector3::zeros(), 0.0),
    };
    let (dv, dw) = ((v - pv).norm(), (w - pw).norm());
    if dv > limits.max_linear_accel_m_s2 * dt_s + SLACK
        || dw > limits.max_angular_accel_rad_s2 * dt_s + SLACK
    {
        return Err(std::format!(
            "command jumps by {dv} m/s, {dw} rad/s in {dt_s} s: {:?} -> {c:?}",
            previous.map(|p| p.command)
        ));
    }
    Ok(())
}

fn check_limits(config: &ServoConfig, previous: Option<&TickOutput>, out: &TickOutput) {
    if let Err(e) = limits_ok(config, previous, out) {
        panic!("{e}");
    }
}

/// The desired view of the tests: the side view 8 m from the car's left.
fn side_view() -> DesiredView {
    DesiredView {
        source_from_camera: side_camera(),
    }
}

fn free_config() -> ServoConfig {
    ServoConfig {
        mode: ControlMode::FreeCamera6Dof,
        ..ServoConfig::default()
    }
}

fn servo_with(config: ServoConfig, desired: &DesiredView) -> Servo {
    // The test car is centred on the origin, not standing on z = 0: no ground to keep off
    // (the floor has tests of its own).
    let config = ServoConfig {
        min_altitude_m: f64::NEG_INFINITY,
        ..config
    };
    Servo::new(config, &CAR, &car(), desired).unwrap()
}

/// `pose` moved by `offset` in the world frame.
fn moved(pose: &Pose, offset: [f64; 3]) -> Pose {
    Pose::from_parts(
        Translation3::from(pose.translation.vector + Vector3::from(offset)),
        pose.rotation,
    )
}

/// A frame whose keypoints are all detected, valid and somewhere random in the image.
fn scrambled_frame(rng: &mut ChaCha8Rng) -> KeypointFrame {
    let cam = CameraIntrinsics::bebop2();
    let mut f = KeypointFrame {
        image_width_px: cam.width_px,
        image_height_px: cam.height_px,
        keypoint_count: 14,
        ..KeypointFrame::default()
    };
    for kp in f.keypoints.iter_mut().take(14) {
        *kp = Keypoint::detected(
            rng.random_range(0.0..f64::from(cam.width_px)),
            rng.random_range(0.0..f64::from(cam.height_px)),
            1.0,
        );
    }
    f
}

/// A forward camera tilted down 10 deg: camera x = body right (-y), camera z forward and
/// down, 10 cm ahead of and 5 cm below the body origin.
fn tilted_mount() -> Pose {
    let (s, c) = libm::sincos(10f64.to_radians());
    let x = Vector3::new(0.0, -1.0, 0.0);
    let z = Vector3::new(c, 0.0, -s);
    let y = z.cross(&x);
    Pose::from_parts(
        Translation3::new(0.1, 0.0, -0.05),
        rotation_from_matrix(&Matrix3::from_columns(&[x, y, z])),
    )
}
