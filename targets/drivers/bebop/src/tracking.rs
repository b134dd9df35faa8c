//! Velocity tracking: turns the servo's body-velocity set-point into PCMD.
//!
//! PCMD roll/pitch are tilt angles (percent of MaxTilt), not velocities. The tracker
//! closes a PI loop on the horizontal velocity error in the heading frame (FLU, yaw
//! only), on top of the tilt that holds the desired speed against linear drag
//! (feed-forward `atan(drag * v / g)`):
//!
//! `tilt = atan(drag * v_d / g) + kp * (v_d - v) + ki * integral(v_d - v)`
//!
//! Forward tilt is positive PCMD pitch (nose down); a leftward (+y) velocity needs a
//! negative PCMD roll. Tilts saturate at MaxTilt (±100 %); the integral only grows while
//! the output is not saturated in the direction of the error (conditional integration),
//! and only while the error is within `integral_band_m_s` (integral separation: the
//! feed-forward and P term do the transient, the integral only removes the steady error
//! left by a drag mismatch or wind); it is bounded so that its share alone never exceeds
//! MaxTilt. Vertical speed and yaw
//! rate are rates on the Bebop already: gaz = vz / MaxVerticalSpeed (plus a small P on
//! the vertical error), yaw = -yaw_rate / MaxRotationSpeed (PCMD yaw is clockwise).
//!
//! Safety limits ([`limit_command`]) are applied to the set-point before the tracker.

use crate::convert::{ned_velocity_to_heading_frame, rotate_z};
use crate::emu::GRAVITY;
use crate::message::Pcmd;
use crossvs_config::bebop::{SafetyLimits, TrackingGains};

/// A 4-DOF body set-point: FLU vx, vy, vz (m/s) and yaw rate (rad/s, counter-clockwise).
pub type BodySetpoint = [f64; 4];

/// What the tracker reads each tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackerInput {
    /// The set-point, or `None` (no command, stale, or invalid): hover.
    pub setpoint: Option<BodySetpoint>,
    /// The drone's last reported velocity, NED, m/s.
    pub speed_ned: [f64; 3],
    /// The drone's last reported heading (Bebop yaw, clockwise from north), rad.
    pub yaw_ned: f64,
    /// MaxTilt, degrees.
    pub max_tilt_deg: f64,
    /// MaxVerticalSpeed, m/s.
    pub max_vertical_speed_m_s: f64,
    /// MaxRotationSpeed, deg/s.
    pub max_rotation_speed_deg_s: f64,
}

/// The PI velocity loop with tilt feed-forward.
#[derive(Clone, Debug, PartialEq)]
pub struct VelocityTracker {
    gains: TrackingGains,
    integral: [f64; 2],
    saturated: [bool; 2],
}

fn percent(x: f64) -> i8 {
    (x * 100.0).round().clamp(-100.0, 100.0) as i8
}

impl VelocityTracker {
    /// A tracker with zero integral.
    pub fn new(gains: TrackingGains) -> Self {
        Self {
            gains,
            integral: [0.0; 2],
            saturated: [false; 2],
        }
    }

    /// Clears the integral (after a hover, a landing, a reconnection).
    pub fn reset(&mut self) {
        self.integral = [0.0; 2];
        self.saturated = [false; 2];
    }

    /// The integral state, m (forward, left).
    pub fn integral(&self) -> [f64; 2] {
        self.integral
    }

    /// Whether the last output saturated (forward, left).
    pub fn saturated(&self) -> [bool; 2] {
        self.saturated
    }

    /// One tick of `dt_s` seconds.
    pub fn update(&mut self, input: &TrackerInput, dt_s: f64) -> Pcmd {
        let Some(sp) = input.setpoint.filter(|s| s.iter().all(|v| v.is_finite())) else {
            self.reset();
            return Pcmd::HOVER;
        };
        let max_tilt = input.max_tilt_deg.to_radians();
        let max_vz = input.max_vertical_speed_m_s;
        let max_rot = input.max_rotation_speed_deg_s.to_radians();
        if !(max_tilt > 0.0 && max_vz > 0.0 && max_rot > 0.0 && input.yaw_ned.is_finite()) {
            self.reset();
            return Pcmd::HOVER;
        }
        let dt = if dt_s.is_finite() {
            dt_s.clamp(0.0, 0.2)
        } else {
            0.0
        };
        let speed = if input.speed_ned.iter().all(|v| v.is_finite()) {
            input.speed_ned
        } else {
            [0.0; 3]
        };
        let v = ned_velocity_to_heading_frame(speed, input.yaw_ned);
        let g = &self.gains;
        // tilt[0]: forward (pitch, nose down +); tilt[1]: towards +y (left) = -roll.
        let mut tilt = [0.0; 2];
        for i in 0..2 {
            let e = sp[i] - v[i];
            let ff = (g.drag_per_s * sp[i] / GRAVITY).atan();
            let unclamped = ff + g.kp_rad_per_m_s * e + g.ki_rad_per_m * self.integral[i];
            let sat_pos = unclamped >= max_tilt;
            let sat_neg = unclamped <= -max_tilt;
            // Conditional integration: not while saturated in the direction of the error.
            let winding = sat_pos && e > 0.0 || sat_neg && e < 0.0;
            if !winding && e.abs() <= g.integral_band_m_s && g.ki_rad_per_m > 0.0 {
                let bound = max_tilt / g.ki_rad_per_m;
                self.integral[i] = (self.integral[i] + e * dt).clamp(-bound, bound);
            }
            self.saturated[i] = sat_pos || sat_neg;
            tilt[i] = unclamped.clamp(-max_tilt, max_tilt);
        }
        let vz_err = sp[2] - v[2];
        let gaz = sp[2] / max_vz + g.kp_vertical * vz_err;
        let yaw = -sp[3] / max_rot;
        let pitch = percent(tilt[0] / max_tilt);
        let roll = percent(-tilt[1] / max_tilt);
        Pcmd {
            flag: u8::from(pitch != 0 || roll != 0),
            roll,
            pitch,
            yaw: percent(yaw),
            gaz: percent(gaz),
            timestamp_and_seq: 0,
        }
    }
}

/// Which safety limits changed a set-point.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LimitFlags {
    /// Horizontal speed was scaled down.
    pub speed: bool,
    /// Vertical speed or yaw rate was clamped.
    pub rate: bool,
    /// Climb removed at the altitude ceiling.
    pub altitude: bool,
    /// Outward motion removed at the geofence.
    pub geofence: bool,
}

impl LimitFlags {
    /// True when any limit acted.
    pub fn any(&self) -> bool {
        self.speed || self.rate || self.altitude || self.geofence
    }
}

/// Applies the safety limits to a body set-point, given the position in the odometry
/// frame (FLU at take-off, m) and the yaw in that frame (rad): horizontal speed scaled
/// to `max_speed_m_s`, vertical speed and yaw rate clamped, climb limited to
/// `(max_altitude - z) / boundary_lookahead_s` and outward speed to
/// `(geofence_radius - r) / boundary_lookahead_s` (zero at and beyond the boundary).
pub fn limit_command(
    sp: BodySetpoint,
    limits: &SafetyLimits,
    position_odom_m: [f64; 3],
    yaw_odom: f64,
) -> (BodySetpoint, LimitFlags) {
    let mut f = LimitFlags::default();
    let mut out = sp;
    let h = out[0].hypot(out[1]);
    if h > limits.max_speed_m_s {
        let k = if h > 0.0 {
            limits.max_speed_m_s / h
        } else {
            0.0
        };
        out[0] *= k;
        out[1] *= k;
        f.speed = true;
    }
    let vz = out[2].clamp(
        -limits.max_vertical_speed_m_s,
        limits.max_vertical_speed_m_s,
    );
    let wz = out[3].clamp(-limits.max_yaw_rate_rad_s, limits.max_yaw_rate_rad_s);
    f.rate = vz != out[2] || wz != out[3];
    out[2] = vz;
    out[3] = wz;
    // Near a boundary the speed towards it may not exceed distance / lookahead, so
    // the drone slows down smoothly and stops at the boundary.
    let t = limits.boundary_lookahead_s.max(1e-3);
    let climb_max = ((limits.max_altitude_m - position_odom_m[2]) / t).max(0.0);
    if out[2] > climb_max {
        out[2] = climb_max;
        f.altitude = true;
    }
    let r = position_odom_m[0].hypot(position_odom_m[1]);
    if r > 1e-6 && yaw_odom.is_finite() {
        let radial = [position_odom_m[0] / r, position_odom_m[1] / r];
        let v_odom = rotate_z([out[0], out[1], 0.0], yaw_odom);
        let outward = v_odom[0] * radial[0] + v_odom[1] * radial[1];
        let outward_max = ((limits.geofence_radius_m - r) / t).max(0.0);
        if outward > outward_max {
            let cut = outward - outward_max;
            let v = [
                v_odom[0] - cut * radial[0],
                v_odom[1] - cut * radial[1],
                0.0,
            ];
            let b = rotate_z(v, -yaw_odom);
            out[0] = b[0];
            out[1] = b[1];
            f.geofence = true;
        }
    }
    (out, f)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::emu::{Drone, ModelParams};
    use crate::message::{FlyingState, Message};

    fn input(sp: Option<BodySetpoint>, speed_ned: [f64; 3], yaw_ned: f64) -> TrackerInput {
        TrackerInput {
            setpoint: sp,
            speed_ned,
            yaw_ned,
            max_tilt_deg: 15.0,
            max_vertical_speed_m_s: 1.0,
            max_rotation_speed_deg_s: 100.0,
        }
    }

    #[test]
    fn signs() {
        let mut t = VelocityTracker::new(TrackingGains::default());
        // Forward -> nose down (+pitch).
        let p = t.update(&input(Some([1.0, 0.0, 0.0, 0.0]), [0.0; 3], 0.0), 0.025);
        assert!(p.pitch > 0 && p.roll == 0 && p.flag == 1, "{p:?}");
        // Left -> negative roll.
        let p = t.update(&input(Some([0.0, 1.0, 0.0, 0.0]), [0.0; 3], 0.0), 0.025);
        assert!(p.roll < 0 && p.pitch == 0, "{p:?}");
        // Up -> +gaz; counter-clockwise yaw rate -> negative PCMD yaw.
        let p = t.update(&input(Some([0.0, 0.0, 0.5, 0.5]), [0.0; 3], 0.0), 0.025);
        assert_eq!(p.gaz, 65); // 0.5 / 1.0 + 0.3 * 0.5
        assert_eq!(p.yaw, -29); // -0.5 rad/s / 100 deg/s
        assert_eq!((p.flag, p.roll, p.pitch), (0, 0, 0));
        // Heading east, moving east at the desired 1 m/s forward: only feed-forward left.
        t.reset();
        let p = t.update(
            &input(
                Some([1.0, 0.0, 0.0, 0.0]),
                [0.0, 1.0, 0.0],
                std::f64::consts::FRAC_PI_2,
            ),
            0.025,
        );
        let ff = (0.43f64 / GRAVITY).atan() / 15f64.to_radians() * 100.0;
        assert_eq!(p.pitch, ff.round() as i8);
        assert_eq!(p.roll, 0);
    }

    #[test]
    fn stale_or_invalid_is_hover_and_resets() {
        let mut t = VelocityTracker::new(TrackingGains::default());
        // Outside the integral band (0.3 m/s) nothing integrates; inside it does.
        t.update(&input(Some([1.0, 0.0, 0.0, 0.0]), [0.0; 3], 0.0), 0.025);
        assert_eq!(t.integral()[0], 0.0);
        for _ in 0..10 {
            t.update(&input(Some([0.2, 0.0, 0.0, 0.0]), [0.0; 3], 0.0), 0.025);
        }
        assert!((t.integral()[0] - 0.05).abs() < 1e-12, "{:?}", t.integral());
        assert_eq!(t.update(&input(None, [0.0; 3], 0.0), 0.025), Pcmd::HOVER);
        assert_eq!(t.integral(), [0.0; 2]);
        assert_eq!(
            t.update(
                &input(Some([f64::NAN, 0.0, 0.0, 0.0]), [0.0; 3], 0.0),
                0.025
            ),
            Pcmd::HOVER
        );
    }

    #[test]
    fn saturation_and_anti_windup() {
        let mut t = VelocityTracker::new(TrackingGains::default());
        // A huge error saturates at 100 % and the integral does not grow meanwhile.
        for _ in 0..400 {
            let p = t.update(&input(Some([10.0, 0.0, 0.0, 0.0]), [0.0; 3], 0.0), 0.025);
            assert_eq!(p.pitch, 100);
        }
        assert!(t.saturated()[0]);
        assert_eq!(t.integral()[0], 0.0);
        let p = t.update(&input(Some([0.0, 0.0, 5.0, -9.0]), [0.0; 3], 0.0), 0.025);
        assert_eq!((p.gaz, p.yaw), (100, 100));
    }

    #[test]
    fn limits() {
        let l = SafetyLimits::default();
        let (c, f) = limit_command([3.0, 4.0, 0.0, 0.0], &l, [0.0; 3], 0.0);
        assert!((c[0] - 1.2).abs() < 1e-12 && (c[1] - 1.6).abs() < 1e-12 && f.speed);
        let (c, f) = limit_command([0.0, 0.0, 0.5, 0.0], &l, [0.0, 0.0, 8.0], 0.0);
        assert_eq!(c[2], 0.0);
        assert!(f.altitude);
        // At the fence 20 m north-ish (odom +x), heading +90 deg (facing odom +y):
        // body forward = odom +y (tangential, kept), body right (-y) = odom +x (outward, removed).
        let yaw = std::f64::consts::FRAC_PI_2;
        let (c, f) = limit_command([1.0, -1.0, 0.0, 0.0], &l, [20.0, 0.0, 1.0], yaw);
        assert!(f.geofence);
        assert!((c[0] - 1.0).abs() < 1e-9 && c[1].abs() < 1e-9, "{c:?}");
        // Inward motion is untouched.
        let (c, f) = limit_command([0.0, 1.0, 0.0, 0.0], &l, [20.0, 0.0, 1.0], yaw);
        assert!(!f.geofence);
        assert_eq!(c, [0.0, 1.0, 0.0, 0.0]);
        // Approaching: 0.5 m from the fence and 0.2 m below the ceiling with a 1 s
        // lookahead, at most 0.5 m/s outward and 0.2 m/s up.
        let (c, f) = limit_command([1.0, 0.0, 0.5, 0.0], &l, [19.5, 0.0, 7.8], 0.0);
        assert!(f.geofence && f.altitude);
        assert!((c[0] - 0.5).abs() < 1e-9 && c[1].abs() < 1e-9, "{c:?}");
        assert!((c[2] - 0.2).abs() < 1e-9, "{c:?}");
    }

    /// Closed loop against the emulator's flight model with the Bebop's 5 Hz navdata:
    /// returns (settling time to 5 %, overshoot fraction) of a forward step.
    fn step_metrics(step: f64, gains: TrackingGains) -> (f64, f64) {
        let mut d = Drone::new(ModelParams::default(), [0.0; 3], 0.3, 100.0);
        d.handle(&Message::TakeOff);
        for _ in 0..600 {
            d.step(0.005);
        }
        assert_eq!(d.flying_state(), FlyingState::Hovering);
        let mut t = VelocityTracker::new(gains);
        let mut nav = d.navdata();
        let mut trace = Vec::new();
        for k in 0..1600 {
            // 5 ms physics, 25 ms control, 200 ms navdata.
            if k % 40 == 0 {
                nav = d.navdata();
            }
            if k % 5 == 0 {
                let (speed, yaw) = match (&nav[0], &nav[1]) {
                    (
                        Message::SpeedChanged {
                            speed_x,
                            speed_y,
                            speed_z,
                        },
                        Message::AttitudeChanged { yaw, .. },
                    ) => (
                        [*speed_x as f64, *speed_y as f64, *speed_z as f64],
                        *yaw as f64,
                    ),
                    _ => unreachable!(),
                };
                let p = t.update(&input(Some([step, 0.0, 0.0, 0.0]), speed, yaw), 0.025);
                d.handle(&Message::Pcmd(p));
            }
            d.step(0.005);
            let p = d.pose();
            let fwd = rotate_z(p.velocity_m_s, -p.yaw)[0];
            trace.push((k as f64 * 0.005, fwd));
        }
        let peak = trace.iter().map(|x| x.1).fold(f64::MIN, f64::max);
        let settle = trace
            .iter()
            .rev()
            .find(|x| (x.1 - step).abs() > 0.05 * step)
            .map_or(0.0, |x| x.0);
        (settle, (peak - step).max(0.0) / step)
    }

    #[test]
    fn forward_step_settles_without_large_overshoot() {
        let (settle, overshoot) = step_metrics(1.0, TrackingGains::default());
        println!(
            "1 m/s step: settling {settle:.2} s, overshoot {:.1} %",
            overshoot * 100.0
        );
        assert!(settle < 2.0, "settling {settle:.2} s");
        assert!(overshoot < 0.10, "overshoot {overshoot:.3}");
        // Feed-forward alone is slower (drag time constant ~2.3 s).
        let ff_only = TrackingGains {
            kp_rad_per_m_s: 0.0,
            ki_rad_per_m: 0.0,
            ..TrackingGains::default()
        };
        let (settle_ff, _) = step_metrics(1.0, ff_only);
        assert!(settle_ff > settle, "{settle_ff} vs {settle}");
    }

    #[test]
    fn integral_removes_the_error_of_a_wrong_drag_estimate() {
        // The tracker believes drag 0.3 / s, the airframe has 0.43 / s.
        let wrong = TrackingGains {
            drag_per_s: 0.3,
            ..TrackingGains::default()
        };
        let (settle, overshoot) = step_metrics(1.0, wrong);
        assert!(settle < 3.0 && overshoot < 0.10, "{settle} {overshoot}");
        let (settle_p, _) = step_metrics(
            1.0,
            TrackingGains {
                ki_rad_per_m: 0.0,
                ..wrong
            },
        );
        assert!(settle_p > 7.0, "P alone keeps a steady error: {settle_p}");
    }
}
