//! The state machine one transition at a time, on scripted input sequences from a simulated
//! camera that flies the servo's own commands, and a property test on plausible sequences.

extern crate std;

use super::*;
use crate::category::CAR;
use nalgebra::{Translation3, UnitQuaternion};
use proptest::arbitrary::any;
use proptest::strategy::Strategy;
use proptest::test_runner::{Config as ProptestConfig, TestCaseError, TestRunner};
use proptest::{prop_assert, prop_assert_eq, prop_oneof};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use shm_schemas::{vehicle_flags, Keypoint};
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

#[test]
fn first_good_frame_starts_the_stereo_move_sideways_then_servoing() {
    let mut run = Run::new(
        servo_with(free_config(), &side_view()),
        FreeCamera::at(moved(&side_camera(), [1.0, -0.5, 0.2])),
    );
    let start = run.vehicle.camera();
    // no frame yet: waiting, holding
    let state = run.vehicle.state(run.now_ns);
    let out = run.step_with(Feed::Same, &state);
    assert_eq!(out.status.state, ServoState::WaitingForTarget);
    assert_eq!(out.status.hold_reason, HoldReason::NoFrame);
    // the first good frame: StereoInit at once
    let out = run.step(Feed::Fresh);
    assert_eq!(out.status.state, ServoState::StereoInit);
    assert_eq!(out.status.processed_frame, Some(0));

    let config = *run.servo.config();
    let x_cam = start.rotation * Vector3::x();
    // (the still vehicle's first view is this frame: the move may start on this tick)
    let mut moving_ticks = u32::from(out.command.hold == 0);
    let mut previous_speed = out.command.linear_m_s[0];
    let done = loop {
        let out = run.step(Feed::Fresh);
        if out.status.state != ServoState::StereoInit {
            break out;
        }
        assert!(moving_ticks < 1000, "the stereo move never ends");
        if out.command.hold == 0 {
            moving_ticks += 1;
            // along camera +x only (camera frame), at most the stereo speed, ramped
            let v = linear(&out.command);
            assert_eq!(out.command.frame, CommandFrame::Camera);
            assert!(v.x > 0.0 && v.y == 0.0 && v.z == 0.0, "{v:?}");
            assert!(angular(&out.command).norm() == 0.0);
            assert!(v.x <= config.stereo_speed_m_s + SLACK);
            assert!(v.x - previous_speed <= config.limits.max_linear_accel_m_s2 * DT_S + SLACK);
            previous_speed = v.x;
        } else {
            assert_eq!(out.status.hold_reason, HoldReason::Settling);
            previous_speed = 0.0;
        }
    };
    assert_eq!(done.status.state, ServoState::Servoing, "{:?}", done.status);
    // the move went the stereo baseline along the first view's camera +x, and reached the
    // stereo speed on the way
    let travel = run.vehicle.camera().translation.vector - start.translation.vector;
    assert!(travel.dot(&x_cam) >= config.stereo_baseline_m, "{travel:?}");
    assert!((travel - x_cam * travel.dot(&x_cam)).norm() < 1e-9);
    assert!(moving_ticks as f64 * DT_S * config.stereo_speed_m_s >= config.stereo_baseline_m);
    assert!(done.status.map_points >= config.reconstruction.min_init_points);
    std::eprintln!(
        "stereo: {moving_ticks} moving ticks, {} map points, servoing at {:.2} s",
        done.status.map_points,
        (run.now_ns - START_NS) as f64 * 1e-9
    );
}

#[test]
fn a_stereo_move_that_goes_nowhere_restarts_and_the_next_goes_the_other_way() {
    let config = ServoConfig {
        stereo_timeout_ns: 5_000_000_000,
        ..free_config()
    };
    let timeout = config.stereo_timeout_ns;
    let mut run = Run::new(
        servo_with(config, &side_view()),
        FreeCamera::at(side_camera()),
    );
    let x_cam = side_camera().rotation * Vector3::x();
    // The vehicle does not answer (stuck, or its odometry frozen): the move never gets
    // anywhere, twice; then it flies and the third move completes.
    run.frozen = true;
    let mut sides = Vec::new();
    for attempt in 0..3 {
        run.frozen = attempt < 2;
        let from = run.vehicle.camera().translation.vector;
        let start = run
            .until(100, |o| {
                o.status.state == ServoState::StereoInit && o.command.hold == 0
            })
            .expect("the stereo move starts");
        let started_ns = start.command.time_ns;
        let side = start.command.linear_m_s[0].signum();
        sides.push(side);
        let end = loop {
            let out = run.step(Feed::Fresh);
            if out.status.state != ServoState::StereoInit {
                break out;
            }
            let elapsed = out.command.time_ns - started_ns;
            assert!(
                elapsed <= timeout + TICK_NS,
                "no restart after {elapsed} ns"
            );
            if elapsed <= timeout && run.frozen {
                // still moving, the same way
                assert_eq!(out.command.hold, 0, "{:?}", out.status);
                assert_eq!(out.command.linear_m_s[0].signum(), side);
            }
        };
        if run.frozen {
            // restarted by the timeout: back to waiting, holding, nothing kept
            let elapsed = end.command.time_ns - started_ns;
            assert!(
                elapsed > timeout && elapsed <= timeout + TICK_NS,
                "{elapsed}"
            );
            assert_eq!(end.status.state, ServoState::WaitingForTarget);
            assert_eq!(end.status.hold_reason, HoldReason::Settling);
            assert_eq!(end.status.map_points, 0);
        } else {
            assert_eq!(end.status.state, ServoState::Servoing, "{:?}", end.status);
            let travel = run.vehicle.camera().translation.vector - from;
            assert!(travel.dot(&x_cam) * side >= run.servo.config().stereo_baseline_m);
        }
    }
    assert_eq!(sides, [1.0, -1.0, 1.0]);
}

#[test]
fn tracking_lost_for_max_failures_frames_restarts_and_counts_them() {
    let mut run = Run::new(
        servo_with(free_config(), &side_view()),
        FreeCamera::at(moved(&side_camera(), [0.5, -0.3, 0.0])),
    );
    let stereo_side = run
        .until(100, |o| o.command.hold == 0)
        .map(|o| o.command.linear_m_s[0].signum());
    run.initialise();
    let settled = run
        .until(100, |o| o.status.hold_reason == HoldReason::None)
        .expect("servoing");
    let failures0 = settled.status.tracking_failures;
    let max = run.servo.config().max_tracking_failures;
    // Keypoints everywhere in the image, valid and confident, where no car pose puts them.
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for k in 1..=max {
        let out = run.step(Feed::Given(scrambled_frame(&mut rng)));
        assert_eq!(out.status.frames_rejected, 0, "the frames are valid");
        if k < max {
            assert!(
                matches!(
                    out.status.state,
                    ServoState::Servoing | ServoState::Converged
                ),
                "failure {k}: {:?}",
                out.status
            );
            assert_eq!(
                out.status.tracking_failures,
                failures0 + u64::from(k),
                "failure {k}: {:?}",
                out.status
            );
        } else {
            assert_eq!(out.status.state, ServoState::WaitingForTarget);
            assert_eq!(out.status.hold_reason, HoldReason::TrackingLost);
            assert_eq!(out.status.tracking_failures, failures0 + u64::from(max));
            assert_eq!(out.status.map_points, 0);
        }
    }
    // The car again: a new stereo initialisation, the move the other way.
    let again = run
        .until(100, |o| {
            o.status.state == ServoState::StereoInit && o.command.hold == 0
        })
        .expect("a new stereo move");
    assert_eq!(
        Some(again.command.linear_m_s[0].signum()),
        stereo_side.map(|s| -s)
    );
    run.initialise();
}

/// A configuration that converges on noise-free frames without a long wait.
fn converging_config() -> ServoConfig {
    ServoConfig {
        gain: GainSchedule::Constant { lambda: 1.0 },
        ..free_config()
    }
}

#[test]
fn converged_only_after_the_dwell_under_threshold_and_back_on_a_disturbance() {
    let mut run = Run::new(
        servo_with(converging_config(), &side_view()),
        FreeCamera::at(moved(&side_camera(), [0.8, -0.6, 0.3])),
    );
    let dwell = run.servo.config().converged_dwell_ns;
    run.initialise();
    // (time, filtered error, threshold) of the ticks before Converged
    let mut under_since: Option<u64> = None;
    let mut converged = None;
    for _ in 0..2000 {
        let out = run.step(Feed::Fresh);
        let s = &out.status;
        if s.state == ServoState::Converged {
            converged = Some(out);
            break;
        }
        assert_eq!(s.state, ServoState::Servoing, "{s:?}");
        if s.filtered_position_error_m < s.converged_threshold_m {
            under_since.get_or_insert(out.command.time_ns);
        } else {
            under_since = None;
        }
    }
    let converged = converged.expect("converges");
    let s = converged.status;
    assert!(
        s.filtered_position_error_m < s.converged_threshold_m,
        "{s:?}"
    );
    let since = under_since.expect("under the threshold before Converged");
    assert!(
        converged.command.time_ns - since >= dwell,
        "Converged {} ns after the error went under the threshold, dwell {dwell}",
        converged.command.time_ns - since
    );
    // the camera truly is at the goal (target = source: the goal is the desired view)
    let truth = (run.vehicle.camera().translation.vector - side_camera().translation.vector).norm();
    assert!(truth < s.converged_threshold_m, "{truth} m from the goal");
    // Converged still servos (no hold), and stays Converged while nothing happens.
    for _ in 0..50 {
        let out = run.step(Feed::Fresh);
        assert_eq!(out.status.state, ServoState::Converged);
        assert_eq!(out.status.hold_reason, HoldReason::None);
    }

    // A gust: the camera is 1 m higher at once (the odometry sees it).
    run.vehicle.jump(&Vector3::new(0.0, 0.0, 1.0));
    let back = run
        .until(15, |o| o.status.state == ServoState::Servoing)
        .expect("back to Servoing on the disturbance");
    assert!(back.status.position_error_m > 0.5, "{:?}", back.status);
    // ... flies back down (world z of the commanded velocity), and converges again
    let out = run.until(30, |o| o.command.hold == 0).expect("flying");
    let down = run.vehicle.camera().rotation * linear(&out.command);
    assert!(down.z < 0.0, "{down:?}");
    let again = run
        .until(2000, |o| o.status.state == ServoState::Converged)
        .expect("converges again");
    std::eprintln!(
        "converged at {:.2} s, again {:.2} s after the gust",
        (converged.command.time_ns - START_NS) as f64 * 1e-9,
        (again.command.time_ns - back.command.time_ns) as f64 * 1e-9
    );
}

#[test]
fn commands_ramp_within_the_acceleration_limits_across_ticks() {
    let limits = VelocityLimits {
        max_linear_m_s: 0.6,
        max_angular_rad_s: 0.3,
        max_linear_accel_m_s2: 0.8,
        max_angular_accel_rad_s2: 0.6,
    };
    // Far from the goal and turned away from it: the speed limits bind, and gusts and
    // turns make the command change as fast as it may.
    let start = Pose::from_parts(
        Translation3::new(10.5, -1.5, 1.2),
        yaw_rotation(0.35) * side_camera().rotation,
    );
    let config = ServoConfig {
        limits,
        gain: GainSchedule::Constant { lambda: 1.5 },
        ..free_config()
    };
    let mut run = Run::new(servo_with(config, &side_view()), FreeCamera::at(start));
    let (mut at_linear_limit, mut at_angular_limit) = (0u32, 0u32);
    let (mut accel_bound, mut angular_accel_bound) = (0u32, 0u32);
    let mut previous = run.step(Feed::Fresh);
    for k in 0..1000u32 {
        if k == 400 {
            run.vehicle.jump(&Vector3::new(-0.8, 1.0, -0.5));
        }
        if k == 700 {
            // turned at once, by 17 deg about the vertical
            run.vehicle.pose.rotation = yaw_rotation(0.3) * run.vehicle.pose.rotation;
        }
        // irregular ticks: the limits scale with the time between them
        run.dt_ns = [TICK_NS, TICK_NS / 2, 3 * TICK_NS / 2, TICK_NS][k as usize % 4];
        let out = run.step(Feed::Fresh); // (Run checks every tick's limits)
        let dt = out.command.time_ns.saturating_sub(previous.command.time_ns) as f64 * 1e-9;
        if out.command.hold == 0 && previous.command.hold == 0 {
            let dv = (linear(&out.command) - linear(&previous.command)).norm();
            let dw = (angular(&out.command) - angular(&previous.command)).norm();
            accel_bound += u32::from(dv > 0.999 * limits.max_linear_accel_m_s2 * dt);
            angular_accel_bound += u32::from(dw > 0.999 * limits.max_angular_accel_rad_s2 * dt);
        }
        at_linear_limit += u32::from(linear(&out.command).norm() > 0.999 * limits.max_linear_m_s);
        at_angular_limit +=
            u32::from(angular(&out.command).norm() > 0.999 * limits.max_angular_rad_s);
        previous = out;
    }
    std::eprintln!(
        "limits: {at_linear_limit} ticks at the speed limit, {at_angular_limit} at the turn \
         limit, {accel_bound} on the linear ramp, {angular_accel_bound} on the angular ramp"
    );
    // the checks bit: the limiters were the binding constraint on some ticks
    assert!(at_linear_limit > 0 && accel_bound > 0);
    assert!(at_angular_limit > 0 && angular_accel_bound > 0);

    // The same through a quadcopter's 4-DOF body commands.
    let mount = tilted_mount();
    let config = ServoConfig {
        limits,
        mode: ControlMode::Quadcopter4Dof,
        body_from_camera: mount,
        ..ServoConfig::default()
    };
    let mut run = Run::new(servo_with(config, &side_view()), quad_facing_car(mount));
    run.vehicle.yaw += 0.3;
    run.vehicle.position += Vector3::new(2.0, -1.0, 0.8);
    let (mut ramped, mut yaw_ramped) = (0u32, 0u32);
    let mut previous = run.step(Feed::Fresh);
    for k in 0..800u32 {
        if k == 350 {
            run.vehicle.jump(&Vector3::new(0.7, 0.7, -0.6));
        }
        if k == 600 {
            run.vehicle.yaw -= 0.3;
        }
        let out = run.step(Feed::Fresh);
        assert_eq!(
            out.command.angular_rad_s[..2],
            [0.0, 0.0],
            "4-DOF: yaw rate only"
        );
        if out.command.hold == 0 && previous.command.hold == 0 {
            let dv = (linear(&out.command) - linear(&previous.command)).norm();
            let dw = (angular(&out.command) - angular(&previous.command)).norm();
            ramped += u32::from(dv > 0.999 * limits.max_linear_accel_m_s2 * DT_S);
            yaw_ramped += u32::from(dw > 0.999 * limits.max_angular_accel_rad_s2 * DT_S);
        }
        previous = out;
    }
    std::eprintln!("4-DOF limits: {ramped} ticks on the linear ramp, {yaw_ramped} on the yaw ramp");
    assert!(ramped > 0 && yaw_ramped > 0);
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

/// A quadcopter 8 m from the car's left side, facing it, high enough for the tilted camera
/// to centre it.
fn quad_facing_car(body_from_camera: Pose) -> Quadcopter {
    Quadcopter {
        position: Vector3::new(8.0, 0.0, 1.5),
        yaw: core::f64::consts::PI,
        body_from_camera,
        velocity: Vector3::zeros(),
        yaw_rate: 0.0,
        lag_s: 0.0,
    }
}

/// The first commands of a 4-DOF servo whose goal is `goal(body pose once servoing)`: a
/// probe run finds where the stereo initialisation leaves the drone (it does not depend on
/// the goal), the real run has its desired view there.
fn first_4dof_commands(goal: impl Fn(&Pose) -> Pose) -> Vec<VelocityCommand> {
    let mount = tilted_mount();
    let config = ServoConfig {
        mode: ControlMode::Quadcopter4Dof,
        body_from_camera: mount,
        ..ServoConfig::default()
    };
    let probe_goal = DesiredView {
        source_from_camera: quad_facing_car(mount).camera(),
    };
    let mut probe = Run::new(servo_with(config, &probe_goal), quad_facing_car(mount));
    probe.initialise();
    let there = probe.vehicle.world_from_body();
    // target car = source car, both at the origin: the induced pose is the desired view
    let desired = DesiredView {
        source_from_camera: goal(&there) * mount,
    };
    let mut run = Run::new(servo_with(config, &desired), quad_facing_car(mount));
    run.initialise();
    let here = run.vehicle.world_from_body();
    assert!((here.translation.vector - there.translation.vector).norm() < 1e-12);
    (0..10)
        .map(|_| run.step(Feed::Fresh))
        .inspect(|o| {
            assert_eq!(o.status.hold_reason, HoldReason::None, "{:?}", o.status);
            assert_eq!(o.command.frame, CommandFrame::Body);
        })
        .map(|o| o.command)
        .collect()
}

/// `body` moved by `offset` in its own level frame (FLU), and turned by `yaw` to the left.
fn body_goal(body: &Pose, offset: [f64; 3], yaw: f64) -> Pose {
    Pose::from_parts(
        Translation3::from(body.translation.vector + body.rotation * Vector3::from(offset)),
        yaw_rotation(yaw) * body.rotation,
    )
}

#[test]
fn quadcopter_command_signs_through_a_tilted_camera_mount() {
    // each goal 0.6 m (or 0.25 rad) from where the drone is once servoing
    let ahead = first_4dof_commands(|b| body_goal(b, [0.6, 0.0, 0.0], 0.0));
    let left = first_4dof_commands(|b| body_goal(b, [0.0, 0.6, 0.0], 0.0));
    let above = first_4dof_commands(|b| body_goal(b, [0.0, 0.0, 0.6], 0.0));
    let yawed_left = first_4dof_commands(|b| body_goal(b, [0.0, 0.0, 0.0], 0.25));
    for (name, commands, axis) in [
        ("ahead", &ahead, 0usize),
        ("left", &left, 1),
        ("above", &above, 2),
        ("yawed left", &yawed_left, 3),
    ] {
        let last = commands.last().unwrap();
        let v = [
            last.linear_m_s[0],
            last.linear_m_s[1],
            last.linear_m_s[2],
            last.angular_rad_s[2],
        ];
        std::eprintln!("goal {name}: (vx, vy, vz, yaw rate) {v:.4?}");
        for c in commands {
            let u = [
                c.linear_m_s[0],
                c.linear_m_s[1],
                c.linear_m_s[2],
                c.angular_rad_s[2],
            ];
            assert!(u[axis] > 0.0, "goal {name}: {u:?}");
        }
        // the other components stay small beside the one that the goal asks for
        for (i, x) in v.iter().enumerate() {
            if i != axis {
                assert!(x.abs() < 0.2 * v[axis], "goal {name}: {v:?}");
            }
        }
    }
}

#[test]
fn an_invalid_vehicle_state_holds_and_the_servo_resumes_once_it_is_valid() {
    let mut run = Run::new(
        servo_with(free_config(), &side_view()),
        FreeCamera::at(moved(&side_camera(), [0.5, -0.4, 0.2])),
    );
    let corruptions: [fn(&mut VehicleState); 5] = [
        |v| v.flags = 0,
        |v| v.flags = vehicle_flags::FLYING | vehicle_flags::LINK_UP,
        |v| v.position_m[1] = f64::NAN,
        |v| v.position_m[0] = f64::INFINITY,
        |v| v.orientation_wxyz = [0.0; 4],
    ];
    let corrupt = |run: &mut Run<FreeCamera>, which: usize, ticks: u32| {
        let before = run.servo.state();
        let points = run.servo.reconstruction().point_count();
        for _ in 0..ticks {
            let mut v = run.vehicle.state(run.now_ns);
            corruptions[which](&mut v);
            let out = run.step_with(Feed::Fresh, &v);
            assert_eq!(out.command.hold, 1);
            assert_eq!(out.status.hold_reason, HoldReason::InvalidVehicleState);
            // nothing else changes: no transition, the map kept
            assert_eq!(out.status.state, before);
            assert_eq!(out.status.map_points, points);
        }
    };
    // Waiting: the first frame with an invalid state does not start the stereo move.
    corrupt(&mut run, 0, 3);
    assert_eq!(run.servo.state(), ServoState::WaitingForTarget);
    let out = run.step(Feed::Fresh);
    assert_eq!(out.status.state, ServoState::StereoInit);
    // During the sideways move: a hold, then the move goes on.
    run.until(20, |o| o.command.hold == 0).expect("moving");
    for _ in 0..10 {
        run.step(Feed::Fresh);
    }
    corrupt(&mut run, 2, 5);
    let out = run.step(Feed::Fresh);
    assert_eq!(out.status.state, ServoState::StereoInit);
    assert_eq!(out.status.hold_reason, HoldReason::None, "{:?}", out.status);
    assert!(out.command.linear_m_s[0] > 0.0);
    // Servoing: each corruption holds, a valid state resumes at once, no restart.
    run.initialise();
    run.until(50, |o| o.status.hold_reason == HoldReason::None)
        .expect("servoing");
    let failures = run.last.unwrap().status.tracking_failures;
    for which in 0..corruptions.len() {
        for _ in 0..10 {
            let out = run.step(Feed::Fresh);
            assert_eq!(out.status.hold_reason, HoldReason::None, "{:?}", out.status);
        }
        corrupt(&mut run, which, 8);
        let out = run.step(Feed::Fresh);
        assert_eq!(out.status.state, ServoState::Servoing);
        assert_eq!(out.status.hold_reason, HoldReason::None, "{:?}", out.status);
        assert!(linear(&out.command).norm() > 0.0);
    }
    assert_eq!(run.last.unwrap().status.tracking_failures, failures);
}

#[test]
fn stale_frames_hold_keeping_the_map_and_fresh_ones_resume_without_a_new_stereo_start() {
    let mut run = Run::new(
        servo_with(free_config(), &side_view()),
        FreeCamera::at(moved(&side_camera(), [0.6, -0.4, 0.2])),
    );
    let stale_ns = run.servo.config().stale_timeout_ns;
    run.initialise();
    for _ in 0..50 {
        run.step(Feed::Fresh);
    }
    let last = run.step(Feed::Fresh);
    assert_eq!(last.status.hold_reason, HoldReason::None);
    let capture = last.command.time_ns;
    let points = last.status.map_points;
    let stale0 = last.status.stale_ticks;
    let mut stale_ticks = 0;
    // Perception stops: the last frame comes again (or nothing at all).
    for k in 0..100 {
        let feed = if k % 3 == 0 {
            Feed::Nothing
        } else {
            Feed::Same
        };
        let out = run.step(feed);
        let age = out.command.time_ns - capture;
        assert!(matches!(
            out.status.state,
            ServoState::Servoing | ServoState::Converged
        ));
        assert_eq!(out.status.map_points, points);
        if age > stale_ns {
            stale_ticks += 1;
            assert_eq!(out.status.hold_reason, HoldReason::StaleKeypoints);
            assert_eq!(out.status.stale_ticks, stale0 + stale_ticks);
        } else {
            // young enough: flying on odometry
            assert_eq!(out.status.hold_reason, HoldReason::None, "{age}");
        }
    }
    assert!(stale_ticks > 50);
    // Fresh frames: servoing at once, on the same map (never a stereo start again)
    for _ in 0..100 {
        let out = run.step(Feed::Fresh);
        assert_eq!(out.status.hold_reason, HoldReason::None, "{:?}", out.status);
        assert!(matches!(
            out.status.state,
            ServoState::Servoing | ServoState::Converged
        ));
        assert!(out.status.map_points >= points);
    }
}

#[test]
fn sparse_frames_while_servoing_keep_flying() {
    let mut run = Run::new(
        servo_with(free_config(), &side_view()),
        FreeCamera::at(moved(&side_camera(), [1.0, -0.8, 0.3])),
    );
    let min = run.servo.config().min_keypoints;
    run.initialise();
    for _ in 0..20 {
        run.step(Feed::Fresh);
    }
    let points = run.last.unwrap().status.map_points;
    let failures = run.last.unwrap().status.tracking_failures;
    assert!(points >= 6);
    // 3 to min_keypoints - 1 usable keypoints, all on map points, for 2 s
    for k in 0..100usize {
        let keep = 3 + k % (min as usize - 3);
        let mut f = frame_from(&run.vehicle.camera(), &car(), 0, 0);
        let mut kept = 0;
        for kp in f.keypoints.iter_mut() {
            if kp.is_usable() && kept < keep {
                kept += 1;
            } else {
                kp.flags = 0;
            }
        }
        let out = run.step(Feed::Given(f));
        assert_eq!(out.status.keypoints_used, keep as u32);
        assert_eq!(out.status.hold_reason, HoldReason::None, "{:?}", out.status);
        assert!(out.status.guidance != Guidance::None, "{:?}", out.status);
        assert!(linear(&out.command).norm() > 0.0 || out.status.position_error_m < 0.05);
        assert_eq!(out.status.state, ServoState::Servoing);
        assert!(out.status.map_points >= points, "the map is kept");
        assert_eq!(out.status.tracking_failures, failures);
    }
    // the odometry took it on towards the goal
    let out = run.step(Feed::Fresh);
    assert_eq!(out.status.hold_reason, HoldReason::None);
}

/// One plausible sequence: where the camera starts, how long it flies, how often each
/// thing goes wrong (per tick).
#[derive(Clone, Debug)]
struct Plan {
    seed: u64,
    ticks: u32,
    quadcopter: bool,
    /// Start offset from the goal, metres (world), and turn about the vertical, radians.
    offset: [f64; 3],
    yaw_rad: f64,
    noise_px: f64,
    /// The vehicle's velocity lag, seconds.
    lag_s: f64,
    /// No new frame this tick.
    drop: f64,
    /// Perception stops for 5 to 60 ticks.
    stale_spell: f64,
    /// A garbage frame.
    garbage: f64,
    /// Scrambled (valid, meaningless) frames for 5 to 40 ticks.
    garbage_spell: f64,
    /// The odometry is corrupt for 1 to 15 ticks.
    corrupt: f64,
    /// The vehicle does not answer its commands for 1 to 5 s.
    stuck: f64,
    /// Irregular tick times (sometimes twice at the same time, sometimes a 0.2 s gap).
    jitter: bool,
}

fn plans() -> impl Strategy<Value = Plan> {
    let start = (
        proptest::array::uniform3(-0.8f64..0.8),
        -0.15f64..0.15,
        any::<bool>(),
        any::<u64>(),
        0.0f64..0.25,
    );
    // long and clean enough to converge
    let clean = (start.clone(), 650u32..800, 0.0f64..0.5).prop_map(
        |((offset, yaw_rad, quadcopter, seed, lag_s), ticks, noise_px)| Plan {
            seed,
            ticks,
            quadcopter,
            offset,
            yaw_rad,
            noise_px,
            lag_s,
            drop: 0.0,
            stale_spell: 0.0,
            garbage: 0.0,
            garbage_spell: 0.0,
            corrupt: 0.0,
            stuck: 0.0,
            jitter: false,
        },
    );
    let rates = (
        0.0f64..0.3,
        0.0f64..0.02,
        0.0f64..0.06,
        0.0f64..0.01,
        0.0f64..0.02,
        0.0f64..0.004,
        any::<bool>(),
    );
    let messy = (start, 200u32..700, 0.0f64..1.5, rates).prop_map(
        |(
            (offset, yaw_rad, quadcopter, seed, lag_s),
            ticks,
            noise_px,
            (drop, stale_spell, garbage, garbage_spell, corrupt, stuck, jitter),
        )| Plan {
            seed,
            ticks,
            quadcopter,
            offset,
            yaw_rad,
            noise_px,
            lag_s,
            drop,
            stale_spell,
            garbage,
            garbage_spell,
            corrupt,
            stuck,
            jitter,
        },
    );
    prop_oneof![1 => clean, 3 => messy]
}

/// The property test's servo: a shorter stereo move, a looser convergence test, a quicker
/// tracking-loss restart, so that a few hundred ticks visit every state.
fn property_config(quadcopter: bool) -> ServoConfig {
    let (mode, body_from_camera) = if quadcopter {
        (ControlMode::Quadcopter4Dof, tilted_mount())
    } else {
        (ControlMode::FreeCamera6Dof, Pose::identity())
    };
    ServoConfig {
        mode,
        body_from_camera,
        gain: GainSchedule::Constant { lambda: 1.0 },
        stereo_baseline_m: 0.6,
        stereo_timeout_ns: 5_000_000_000,
        converged_position_m: 0.1,
        converged_rotation_rad: 0.06,
        converged_dwell_ns: 500_000_000,
        convergence_filter_ns: 250_000_000,
        max_tracking_failures: 15,
        ..ServoConfig::default()
    }
}

/// Ticks per state and per hold reason, over all the cases.
#[derive(Clone, Debug, Default)]
struct Counts {
    states: [u64; 4],
    holds: [u64; 11],
    ticks: u64,
    cases: u64,
    cases_converged: u64,
    restarts: u64,
}

/// A projection of the car with pixel noise, kept inside the image.
fn noisy_frame(camera: &Pose, noise: &Normal<f64>, rng: &mut ChaCha8Rng) -> KeypointFrame {
    let mut f = frame_from(camera, &car(), 0, 0);
    let (w, h) = (f64::from(f.image_width_px), f64::from(f.image_height_px));
    for kp in f.keypoints.iter_mut().filter(|k| k.is_usable()) {
        kp.u_px = (kp.u_px + noise.sample(rng)).clamp(0.0, w);
        kp.v_px = (kp.v_px + noise.sample(rng)).clamp(0.0, h);
    }
    f
}

/// Garbage of some kind, valid or not; stamped now unless its times are the garbage.
fn garbage_frame<V: Vehicle>(run: &mut Run<V>, rng: &mut ChaCha8Rng) -> KeypointFrame {
    let good = frame_from(&run.vehicle.camera(), &car(), 0, 0);
    match rng.random_range(0..6) {
        0 => run.stamp(scrambled_frame(rng)),
        1 => {
            // random finite values, random flags
            let mut f = good;
            for kp in f.keypoints.iter_mut() {
                *kp = Keypoint {
                    u_px: rng.random_range(-500.0..1500.0),
                    v_px: rng.random_range(-500.0..1000.0),
                    confidence: rng.random_range(-0.5..1.5),
                    flags: rng.random_range(0..4),
                };
            }
            f.keypoint_count = rng.random_range(0..20);
            run.stamp(f)
        }
        2 => {
            let mut f = good;
            let i = rng.random_range(0..14);
            if rng.random_bool(0.5) {
                f.keypoints[i].u_px = f64::NAN;
            } else {
                f.keypoints[i].confidence = f32::NAN;
            }
            f.keypoints[i].flags = shm_schemas::keypoint_flags::DETECTED;
            run.stamp(f)
        }
        3 => {
            // the detector's flags at random: some undetected, some low confidence
            let mut f = good;
            for kp in f.keypoints.iter_mut() {
                kp.flags = rng.random_range(0..4);
                kp.confidence = rng.random_range(0.0..1.0);
            }
            run.stamp(f)
        }
        4 => {
            // late: captured up to a second ago (maybe before the last frame)
            let mut f = run.stamp(good);
            f.capture_time_ns = f
                .capture_time_ns
                .saturating_sub(rng.random_range(0..1_000_000_000));
            f
        }
        _ => {
            let mut f = run.stamp(good);
            match rng.random_range(0..4) {
                0 => f.schema_version += 1,
                1 => f.image_width_px = 0,
                2 => f.keypoint_count = 17,
                _ => f.publish_time_ns = f.capture_time_ns.saturating_sub(1),
            }
            f
        }
    }
}

/// The odometry corrupted, and whether the corruption makes it invalid.
fn corrupt_state(v: &mut VehicleState, kind: u32) -> bool {
    match kind {
        0 => v.flags = 0,
        1 => v.position_m[1] = f64::NAN,
        2 => v.position_m[2] = f64::NEG_INFINITY,
        3 => v.orientation_wxyz = [0.0; 4],
        4 => v.orientation_wxyz = v.orientation_wxyz.map(|q| q * 3.0),
        // a bad velocity with a valid pose: not a reason to hold by itself
        _ => {
            v.velocity_m_s = [f64::NAN; 3];
            return false;
        }
    }
    true
}

/// The servo's frame acceptance as the schema defines it: which frame it holds, by key.
#[derive(Default)]
struct Accepted {
    key: Option<(u64, u64)>,
    rejected: Option<(u64, u64)>,
}

impl Accepted {
    fn offer(&mut self, f: &KeypointFrame) {
        let key = (f.sequence, f.capture_time_ns);
        if self.key == Some(key) || self.rejected == Some(key) {
            return;
        }
        if f.validate(self.key.map(|(_, t)| t)).is_ok() {
            self.key = Some(key);
        } else {
            self.rejected = Some(key);
        }
    }
}

fn legal(from: ServoState, to: ServoState) -> bool {
    use ServoState::*;
    matches!(
        (from, to),
        (WaitingForTarget, WaitingForTarget | StereoInit)
            | (StereoInit, StereoInit | Servoing | WaitingForTarget)
            | (Servoing, Servoing | Converged | WaitingForTarget)
            | (Converged, Converged | Servoing | WaitingForTarget)
    )
}

fn fly_plan<V: Vehicle>(
    plan: &Plan,
    mut run: Run<V>,
    counts: &mut Counts,
) -> Result<(), TestCaseError> {
    let mut rng = ChaCha8Rng::seed_from_u64(plan.seed);
    let noise = Normal::new(0.0, plan.noise_px.max(1e-9)).unwrap();
    let stale_ns = run.servo.config().stale_timeout_ns;
    let (mut stale_left, mut garbage_left, mut corrupt_left, mut stuck_left) =
        (0u32, 0u32, 0u32, 0u32);
    let mut corrupt_kind = 0u32;
    let mut accepted = Accepted::default();
    let mut state = ServoState::WaitingForTarget;
    let mut converged = false;
    for tick in 0..plan.ticks {
        run.dt_ns = match (plan.jitter, rng.random_range(0..100)) {
            (true, 0) => 0,
            (true, 1) => 200_000_000,
            (true, _) => rng.random_range(12_000_000..28_000_000),
            (false, _) => TICK_NS,
        };
        if stuck_left == 0 && rng.random_bool(plan.stuck) {
            stuck_left = rng.random_range(50..250);
        }
        run.frozen = stuck_left > 0;
        stuck_left = stuck_left.saturating_sub(1);

        let feed = if tick == 0 {
            Feed::Nothing
        } else if stale_left > 0 {
            stale_left -= 1;
            Feed::Same
        } else if rng.random_bool(plan.stale_spell) {
            stale_left = rng.random_range(5..60);
            Feed::Same
        } else if garbage_left > 0 || rng.random_bool(plan.garbage_spell) {
            if garbage_left == 0 {
                garbage_left = rng.random_range(5..40);
            }
            garbage_left -= 1;
            let f = scrambled_frame(&mut rng);
            Feed::Raw(run.stamp(f))
        } else if rng.random_bool(plan.drop) {
            if rng.random_bool(0.9) {
                Feed::Same
            } else {
                Feed::Nothing
            }
        } else if rng.random_bool(plan.garbage) {
            Feed::Raw(garbage_frame(&mut run, &mut rng))
        } else {
            let f = noisy_frame(&run.vehicle.camera(), &noise, &mut rng);
            Feed::Raw(run.stamp(f))
        };

        let mut vehicle = run.vehicle.state(run.now_ns);
        if corrupt_left == 0 && rng.random_bool(plan.corrupt) {
            corrupt_left = rng.random_range(1..15);
            corrupt_kind = rng.random_range(0..6);
        }
        let invalid = corrupt_left > 0 && corrupt_state(&mut vehicle, corrupt_kind);
        corrupt_left = corrupt_left.saturating_sub(1);

        let now = run.now_ns;
        let frame_after = match feed {
            Feed::Raw(f) => Some(f),
            Feed::Nothing => None,
            _ => run.frame,
        };
        // (Run checks the command against the limits and the previous command)
        let out = run.step_with(feed, &vehicle);
        let s = &out.status;
        if !invalid {
            if let Some(f) = &frame_after {
                accepted.offer(f);
            }
        }
        counts.ticks += 1;
        counts.states[s.state as usize] += 1;
        counts.holds[s.hold_reason as usize] += 1;
        prop_assert!(
            legal(state, s.state),
            "{:?} -> {:?} at tick {tick}",
            state,
            s.state
        );
        if s.state == ServoState::WaitingForTarget && state != ServoState::WaitingForTarget {
            counts.restarts += 1;
        }
        state = s.state;
        converged |= state == ServoState::Converged;
        if invalid {
            prop_assert_eq!(out.command.hold, 1);
            prop_assert_eq!(s.hold_reason, HoldReason::InvalidVehicleState);
            continue;
        }
        let stale = accepted
            .key
            .is_none_or(|(_, t)| now.saturating_sub(t) > stale_ns);
        prop_assert!(
            !stale || out.command.hold == 1,
            "no hold on stale keypoints at tick {tick}: {s:?}"
        );
    }
    counts.cases += 1;
    counts.cases_converged += u64::from(converged);
    Ok(())
}

#[test]
fn plausible_sequences_visit_every_state_within_the_limits() {
    let counts = RefCell::new(Counts::default());
    let started = std::time::Instant::now();
    let mut runner = TestRunner::new(ProptestConfig {
        cases: 128,
        failure_persistence: None,
        ..ProptestConfig::default()
    });
    let result = runner.run(&plans(), |plan| {
        let config = property_config(plan.quadcopter);
        let servo = servo_with(config, &side_view());
        let mut counts = counts.borrow_mut();
        if plan.quadcopter {
            let goal = LevelPose::from_camera(&side_camera(), &config.body_from_camera);
            let quad = Quadcopter {
                position: goal.position + Vector3::from(plan.offset),
                yaw: goal.yaw + plan.yaw_rad,
                body_from_camera: config.body_from_camera,
                velocity: Vector3::zeros(),
                yaw_rate: 0.0,
                lag_s: plan.lag_s,
            };
            fly_plan(&plan, Run::new(servo, quad), &mut counts)
        } else {
            let start = Pose::from_parts(
                Translation3::from(side_camera().translation.vector + Vector3::from(plan.offset)),
                yaw_rotation(plan.yaw_rad) * side_camera().rotation,
            );
            let camera = FreeCamera {
                lag_s: plan.lag_s,
                ..FreeCamera::at(start)
            };
            fly_plan(&plan, Run::new(servo, camera), &mut counts)
        }
    });
    let counts = counts.into_inner();
    let holds = [
        HoldReason::None,
        HoldReason::NoFrame,
        HoldReason::StaleKeypoints,
        HoldReason::TooFewKeypoints,
        HoldReason::InvalidFrame,
        HoldReason::InvalidVehicleState,
        HoldReason::Settling,
        HoldReason::TrackingLost,
        HoldReason::NoAlignment,
        HoldReason::NonFiniteCommand,
        HoldReason::Converged,
    ];
    std::eprintln!(
        "{} cases, {} ticks, {:.1} s; {} converged, {} restarts",
        counts.cases,
        counts.ticks,
        started.elapsed().as_secs_f64(),
        counts.cases_converged,
        counts.restarts
    );
    for (state, n) in [
        ServoState::WaitingForTarget,
        ServoState::StereoInit,
        ServoState::Servoing,
        ServoState::Converged,
    ]
    .iter()
    .zip(counts.states.iter())
    {
        std::eprintln!("  state {state:?}: {n} ticks");
    }
    for h in holds {
        std::eprintln!("  hold {h:?}: {} ticks", counts.holds[h as usize]);
    }
    result.unwrap();
    assert!(
        counts.states.iter().all(|n| *n > 0),
        "a state never reached: {:?}",
        counts.states
    );
}
