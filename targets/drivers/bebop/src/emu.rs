//! The emulated drone, sans-IO: a Bebop-like flight model and the drone side of ARSDK3
//! (what it answers to each command, navdata, events). The `crossvs-bebop-emu` binary
//! wraps it with the TCP handshake listener, the UDP socket, a clock and the pose log.
//!
//! **Frames.** The emulator's world frame `W` is z-up with x = north and y = west (NWU,
//! see [`crate::convert`]); the drone starts at a configurable pose in `W`. It reports
//! what a Bebop reports: NED speed, aerospace attitude (yaw clockwise from north) and
//! altitude above the take-off point.
//!
//! **Flight model** (per step of `dt`):
//! - Tilt target from PCMD: pitch% and roll% of MaxTilt (flag 1 needed); with centred
//!   sticks (or no PCMD for [`ModelParams::watchdog_s`]) the drone's own loop brakes to
//!   zero velocity (target acceleration `-v / brake_tau_s`), as a Bebop holds position.
//! - Roll and pitch follow their targets with a first-order lag (`tilt_tau_s`), within
//!   MaxTilt.
//! - Horizontal acceleration in the heading frame: `(g tan(pitch), -g tan(roll))` minus
//!   linear drag `drag_per_s * v`, so the terminal speed at tilt `t` is `g tan(t) / drag`.
//! - Vertical speed and yaw rate follow gaz% of MaxVerticalSpeed and -yaw% of
//!   MaxRotationSpeed (FLU: positive PCMD yaw is clockwise) with first-order lags.
//! - Flying states: landed -> takingoff (climb to `takeoff_altitude_m` in `takeoff_s`)
//!   -> hovering <-> flying (horizontal speed above 0.1 m/s, vertical above 0.2 m/s, or
//!   a non-zero PCMD) -> landing
//!   (descend at `landing_speed_m_s`) -> landed; emergency cuts the motors (free fall to
//!   the ground, then landed). MaxAltitude caps the climb. An empty battery lands.

use crate::convert::{attitude_flu_to_ned, nwu_to_ned, quat_from_rpy, rotate_z, wrap_pi};
use crate::message::{FlyingState, Message, Pcmd, SettingRange};

/// Standard gravity, m/s^2.
pub const GRAVITY: f64 = 9.806_65;

/// Flight model constants.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModelParams {
    /// Attitude lag time constant, s.
    pub tilt_tau_s: f64,
    /// Linear drag, 1/s (Bebop 2: ~16 m/s at 35 deg gives ~0.43).
    pub drag_per_s: f64,
    /// Time constant of the drone's own braking when the sticks are centred, s.
    pub brake_tau_s: f64,
    /// Vertical speed lag time constant, s.
    pub vz_tau_s: f64,
    /// Yaw rate lag time constant, s.
    pub yaw_tau_s: f64,
    /// Take-off duration, s (pyparrot needs >= 1.5 s of `takingoff`).
    pub takeoff_s: f64,
    /// Altitude reached at the end of the take-off, m.
    pub takeoff_altitude_m: f64,
    /// Descent speed while landing, m/s.
    pub landing_speed_m_s: f64,
    /// The last PCMD is applied for this long, then the drone hovers, s.
    pub watchdog_s: f64,
    /// Battery drain while the motors run, percent per minute.
    pub battery_drain_pct_per_min: f64,
}

impl Default for ModelParams {
    fn default() -> Self {
        Self {
            tilt_tau_s: 0.15,
            drag_per_s: 0.43,
            brake_tau_s: 0.6,
            vz_tau_s: 0.3,
            yaw_tau_s: 0.2,
            takeoff_s: 2.0,
            takeoff_altitude_m: 1.0,
            landing_speed_m_s: 0.6,
            watchdog_s: 0.5,
            battery_drain_pct_per_min: 4.0,
        }
    }
}

/// The drone's settings (what `*Changed` reports), with their allowed ranges.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DroneSettings {
    /// Max tilt, degrees (5..35).
    pub max_tilt_deg: SettingRange,
    /// Max altitude above take-off, m (0.5..150).
    pub max_altitude_m: SettingRange,
    /// Max vertical speed, m/s (0.5..6).
    pub max_vertical_speed_m_s: SettingRange,
    /// Max yaw rate, deg/s (10..200).
    pub max_rotation_speed_deg_s: SettingRange,
    /// Max pitch/roll rate, deg/s (40..300).
    pub max_pitch_roll_rotation_speed_deg_s: SettingRange,
    /// Hull protection fitted.
    pub hull_protection: bool,
}

impl Default for DroneSettings {
    fn default() -> Self {
        let r = |current, min, max| SettingRange { current, min, max };
        Self {
            max_tilt_deg: r(15.0, 5.0, 35.0),
            max_altitude_m: r(20.0, 0.5, 150.0),
            max_vertical_speed_m_s: r(1.0, 0.5, 6.0),
            max_rotation_speed_deg_s: r(100.0, 10.0, 200.0),
            max_pitch_roll_rotation_speed_deg_s: r(200.0, 40.0, 300.0),
            hull_protection: false,
        }
    }
}

fn set(range: &mut SettingRange, v: f32) -> SettingRange {
    if v.is_finite() {
        range.current = v.clamp(range.min, range.max);
    }
    *range
}

/// The true state of the emulated drone in the world frame `W` (NWU, z up).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TruePose {
    /// Position, m.
    pub position_m: [f64; 3],
    /// Velocity, m/s.
    pub velocity_m_s: [f64; 3],
    /// FLU roll, rad (positive: right side down).
    pub roll: f64,
    /// FLU pitch, rad (positive: nose down).
    pub pitch: f64,
    /// FLU yaw in `W`, rad (counter-clockwise from north).
    pub yaw: f64,
    /// Yaw rate, rad/s (counter-clockwise positive).
    pub yaw_rate: f64,
}

impl TruePose {
    /// Orientation as a unit quaternion `[w, x, y, z]`.
    pub fn orientation_wxyz(&self) -> [f64; 4] {
        quat_from_rpy(self.roll, self.pitch, self.yaw)
    }
}

/// The emulated drone: flight model and command handling. Time is an input.
#[derive(Clone, Debug)]
pub struct Drone {
    /// Flight model constants.
    pub params: ModelParams,
    /// Current settings.
    pub settings: DroneSettings,
    pose: TruePose,
    state: FlyingState,
    state_time_s: f64,
    takeoff_z_m: f64,
    battery_pct: f64,
    last_pcmd: Pcmd,
    last_pcmd_t_s: Option<f64>,
    t_s: f64,
    events: Vec<Message>,
}

impl Drone {
    /// A landed drone at `position_m` with FLU heading `yaw` in `W`.
    pub fn new(params: ModelParams, position_m: [f64; 3], yaw: f64, battery_pct: f64) -> Self {
        Self {
            params,
            settings: DroneSettings::default(),
            pose: TruePose {
                position_m,
                velocity_m_s: [0.0; 3],
                roll: 0.0,
                pitch: 0.0,
                yaw: wrap_pi(yaw),
                yaw_rate: 0.0,
            },
            state: FlyingState::Landed,
            state_time_s: 0.0,
            takeoff_z_m: position_m[2],
            battery_pct: battery_pct.clamp(0.0, 100.0),
            last_pcmd: Pcmd::HOVER,
            last_pcmd_t_s: None,
            t_s: 0.0,
            events: Vec::new(),
        }
    }

    /// True pose in `W`.
    pub fn pose(&self) -> TruePose {
        self.pose
    }

    /// Flying state.
    pub fn flying_state(&self) -> FlyingState {
        self.state
    }

    /// Battery, percent.
    pub fn battery_pct(&self) -> f64 {
        self.battery_pct
    }

    /// Model time, s.
    pub fn time_s(&self) -> f64 {
        self.t_s
    }

    /// The PCMD in force (hover once the watchdog expired).
    pub fn active_pcmd(&self) -> Pcmd {
        match self.last_pcmd_t_s {
            Some(t) if self.t_s - t <= self.params.watchdog_s => self.last_pcmd,
            _ => Pcmd::HOVER,
        }
    }

    /// Events (flying-state changes) produced by [`Drone::step`] since the last call.
    pub fn take_events(&mut self) -> Vec<Message> {
        std::mem::take(&mut self.events)
    }

    fn enter(&mut self, s: FlyingState) {
        if s != self.state {
            self.state = s;
            self.state_time_s = 0.0;
            self.events.push(Message::FlyingStateChanged(Ok(s)));
        }
    }

    /// Handles one command; returns the states to send back (in order).
    pub fn handle(&mut self, m: &Message) -> Vec<Message> {
        use Message as M;
        let s = &mut self.settings;
        match m {
            M::TakeOff => {
                if self.state == FlyingState::Landed && self.battery_pct > 0.0 {
                    self.takeoff_z_m = self.pose.position_m[2];
                    self.enter(FlyingState::TakingOff);
                }
                self.take_events()
            }
            M::Landing => {
                if matches!(
                    self.state,
                    FlyingState::TakingOff | FlyingState::Hovering | FlyingState::Flying
                ) {
                    self.enter(FlyingState::Landing);
                }
                self.take_events()
            }
            M::Emergency => {
                if self.state != FlyingState::Landed {
                    self.enter(FlyingState::Emergency);
                }
                self.take_events()
            }
            M::Pcmd(p) => {
                self.last_pcmd = *p;
                self.last_pcmd_t_s = Some(self.t_s);
                vec![]
            }
            M::SetMaxTilt(v) => vec![M::MaxTiltChanged(set(&mut s.max_tilt_deg, *v))],
            M::SetMaxAltitude(v) => vec![M::MaxAltitudeChanged(set(&mut s.max_altitude_m, *v))],
            M::SetMaxVerticalSpeed(v) => vec![M::MaxVerticalSpeedChanged(set(
                &mut s.max_vertical_speed_m_s,
                *v,
            ))],
            M::SetMaxRotationSpeed(v) => vec![M::MaxRotationSpeedChanged(set(
                &mut s.max_rotation_speed_deg_s,
                *v,
            ))],
            M::SetMaxPitchRollRotationSpeed(v) => vec![M::MaxPitchRollRotationSpeedChanged(set(
                &mut s.max_pitch_roll_rotation_speed_deg_s,
                *v,
            ))],
            M::SetHullProtection(b) => {
                s.hull_protection = *b;
                vec![M::HullProtectionChanged(*b)]
            }
            M::FlatTrim => vec![M::FlatTrimChanged],
            M::NavigateHome(_) => vec![M::NavigateHomeStateChanged {
                state: 2, // unavailable: the emulator has no GPS
                reason: 0,
            }],
            M::MoveBy { .. } => vec![M::MoveByEnd {
                dx: 0.0,
                dy: 0.0,
                dz: 0.0,
                dpsi: 0.0,
                error: 3, // notAvailable
            }],
            M::VideoEnable(_) => vec![M::VideoEnableChanged(2)], // no video: error
            M::AllSettings => {
                let mut v = self.all_settings();
                v.push(M::AllSettingsChanged);
                v
            }
            M::AllStates => {
                let mut v = vec![
                    M::FlyingStateChanged(Ok(self.state)),
                    M::NavigateHomeStateChanged {
                        state: 2,
                        reason: 0,
                    },
                    M::VideoEnableChanged(1),
                    M::WifiSignalChanged(-40),
                ];
                v.extend(self.navdata());
                v.push(M::BatteryStateChanged(self.battery_pct.round() as u8));
                v.push(M::AllStatesChanged);
                v
            }
            _ => vec![],
        }
    }

    /// Every setting state.
    pub fn all_settings(&self) -> Vec<Message> {
        let s = &self.settings;
        vec![
            Message::MaxAltitudeChanged(s.max_altitude_m),
            Message::MaxTiltChanged(s.max_tilt_deg),
            Message::MaxVerticalSpeedChanged(s.max_vertical_speed_m_s),
            Message::MaxRotationSpeedChanged(s.max_rotation_speed_deg_s),
            Message::MaxPitchRollRotationSpeedChanged(s.max_pitch_roll_rotation_speed_deg_s),
            Message::HullProtectionChanged(s.hull_protection),
        ]
    }

    /// The frequent states a Bebop sends at ~5 Hz on buffer 127: speed (NED), attitude
    /// (aerospace, yaw = heading), altitude above take-off, position (500: no GPS fix).
    pub fn navdata(&self) -> Vec<Message> {
        let v = nwu_to_ned(self.pose.velocity_m_s);
        let [roll, pitch, yaw] =
            attitude_flu_to_ned(self.pose.roll, self.pose.pitch, self.pose.yaw);
        vec![
            Message::SpeedChanged {
                speed_x: v[0] as f32,
                speed_y: v[1] as f32,
                speed_z: v[2] as f32,
            },
            Message::AttitudeChanged {
                roll: roll as f32,
                pitch: pitch as f32,
                yaw: yaw as f32,
            },
            Message::AltitudeChanged(self.pose.position_m[2] - self.takeoff_z_m),
            Message::PositionChanged {
                latitude: 500.0,
                longitude: 500.0,
                altitude: 500.0,
            },
        ]
    }

    /// Advances the model by `dt_s` (clamped to 0..=0.1 s).
    pub fn step(&mut self, dt_s: f64) {
        let dt = if dt_s.is_finite() {
            dt_s.clamp(0.0, 0.1)
        } else {
            0.0
        };
        self.t_s += dt;
        self.state_time_s += dt;
        let p = self.params;
        let motors_on = !matches!(self.state, FlyingState::Landed | FlyingState::Emergency);
        if motors_on {
            self.battery_pct =
                (self.battery_pct - p.battery_drain_pct_per_min * dt / 60.0).max(0.0);
            if self.battery_pct <= 0.0 && self.state != FlyingState::Landing {
                self.enter(FlyingState::Landing);
            }
        }
        let max_tilt = f64::from(self.settings.max_tilt_deg.current).to_radians();
        let max_vz = f64::from(self.settings.max_vertical_speed_m_s.current);
        let max_rot = f64::from(self.settings.max_rotation_speed_deg_s.current).to_radians();
        let z_rel = self.pose.position_m[2] - self.takeoff_z_m;
        // Heading-frame velocity.
        let vh = rotate_z(self.pose.velocity_m_s, -self.pose.yaw);
        let brake = |v: f64| -> f64 {
            let a = -v / p.brake_tau_s + p.drag_per_s * v;
            (a / GRAVITY).atan().clamp(-max_tilt, max_tilt)
        };
        let pcmd = self.active_pcmd();
        let (mut pitch_t, mut roll_t, mut vz_t, mut yaw_rate_t) = (0.0, 0.0, 0.0, 0.0);
        match self.state {
            FlyingState::Hovering | FlyingState::Flying => {
                if pcmd.flag != 0 && (pcmd.roll != 0 || pcmd.pitch != 0) {
                    pitch_t = f64::from(pcmd.pitch.clamp(-100, 100)) / 100.0 * max_tilt;
                    roll_t = f64::from(pcmd.roll.clamp(-100, 100)) / 100.0 * max_tilt;
                } else {
                    pitch_t = brake(vh[0]);
                    roll_t = -brake(vh[1]);
                }
                vz_t = f64::from(pcmd.gaz.clamp(-100, 100)) / 100.0 * max_vz;
                yaw_rate_t = -f64::from(pcmd.yaw.clamp(-100, 100)) / 100.0 * max_rot;
                let moving = vh[0].hypot(vh[1]) > 0.1 || vh[2].abs() > 0.2;
                let next = if !pcmd.is_hover() || moving {
                    FlyingState::Flying
                } else {
                    FlyingState::Hovering
                };
                self.enter(next);
            }
            FlyingState::TakingOff => {
                pitch_t = brake(vh[0]);
                roll_t = -brake(vh[1]);
                // Climb towards the take-off altitude, arriving nearly still.
                let remaining = p.takeoff_altitude_m - z_rel;
                vz_t = (remaining / (0.25 * p.takeoff_s)).clamp(0.0, 1.0);
                if self.state_time_s >= p.takeoff_s {
                    self.enter(FlyingState::Hovering);
                }
            }
            FlyingState::Landing => {
                pitch_t = brake(vh[0]);
                roll_t = -brake(vh[1]);
                vz_t = -p.landing_speed_m_s;
            }
            _ => {}
        }
        let lag = |x: f64, target: f64, tau: f64| x + (target - x) * (dt / (tau + dt));
        if motors_on {
            self.pose.pitch =
                lag(self.pose.pitch, pitch_t, p.tilt_tau_s).clamp(-max_tilt, max_tilt);
            self.pose.roll = lag(self.pose.roll, roll_t, p.tilt_tau_s).clamp(-max_tilt, max_tilt);
            self.pose.yaw_rate = lag(self.pose.yaw_rate, yaw_rate_t, p.yaw_tau_s);
            let vz = lag(self.pose.velocity_m_s[2], vz_t, p.vz_tau_s);
            // Horizontal acceleration in the heading frame, then in W.
            let ah = [
                GRAVITY * self.pose.pitch.tan() - p.drag_per_s * vh[0],
                -GRAVITY * self.pose.roll.tan() - p.drag_per_s * vh[1],
                0.0,
            ];
            let aw = rotate_z(ah, self.pose.yaw);
            let v = &mut self.pose.velocity_m_s;
            v[0] += aw[0] * dt;
            v[1] += aw[1] * dt;
            v[2] = vz;
            if z_rel >= f64::from(self.settings.max_altitude_m.current) && v[2] > 0.0 {
                v[2] = 0.0;
            }
        } else if self.state == FlyingState::Emergency {
            self.pose.velocity_m_s[2] -= GRAVITY * dt;
            self.pose.yaw_rate = 0.0;
        } else {
            self.pose.velocity_m_s = [0.0; 3];
            self.pose.roll = 0.0;
            self.pose.pitch = 0.0;
            self.pose.yaw_rate = 0.0;
        }
        self.pose.yaw = wrap_pi(self.pose.yaw + self.pose.yaw_rate * dt);
        for i in 0..3 {
            self.pose.position_m[i] += self.pose.velocity_m_s[i] * dt;
        }
        // The ground.
        if self.pose.position_m[2] <= self.takeoff_z_m && self.state != FlyingState::TakingOff {
            self.pose.position_m[2] = self.takeoff_z_m;
            if matches!(self.state, FlyingState::Landing | FlyingState::Emergency) {
                self.pose.velocity_m_s = [0.0; 3];
                self.pose.roll = 0.0;
                self.pose.pitch = 0.0;
                self.pose.yaw_rate = 0.0;
                self.enter(FlyingState::Landed);
            } else if self.pose.velocity_m_s[2] < 0.0 {
                self.pose.velocity_m_s[2] = 0.0;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flying() -> Drone {
        let mut d = Drone::new(ModelParams::default(), [0.0; 3], 0.0, 100.0);
        d.handle(&Message::TakeOff);
        for _ in 0..300 {
            d.step(0.01);
        }
        assert_eq!(d.flying_state(), FlyingState::Hovering);
        d.take_events();
        d
    }

    fn pcmd(roll: i8, pitch: i8, yaw: i8, gaz: i8) -> Message {
        Message::Pcmd(Pcmd {
            flag: 1,
            roll,
            pitch,
            yaw,
            gaz,
            timestamp_and_seq: 0,
        })
    }

    #[test]
    fn takeoff_sequence_and_altitude() {
        let mut d = Drone::new(ModelParams::default(), [1.0, 2.0, 0.0], 0.5, 100.0);
        assert_eq!(
            d.handle(&Message::TakeOff),
            [Message::FlyingStateChanged(Ok(FlyingState::TakingOff))]
        );
        assert!(
            d.handle(&Message::TakeOff).is_empty(),
            "ignored unless landed"
        );
        for _ in 0..150 {
            d.step(0.01);
        }
        assert_eq!(d.flying_state(), FlyingState::TakingOff, "at 1.5 s");
        for _ in 0..60 {
            d.step(0.01);
        }
        assert_eq!(d.flying_state(), FlyingState::Hovering);
        assert!((d.pose().position_m[2] - 1.0).abs() < 0.1);
    }

    #[test]
    fn pitch_forward_moves_along_heading_to_terminal_speed() {
        let mut d = flying();
        // Heading 90 deg left of north (west, +y in W).
        d.pose.yaw = std::f64::consts::FRAC_PI_2;
        for _ in 0..1500 {
            d.handle(&pcmd(0, 100, 0, 0));
            d.step(0.01);
        }
        let v = d.pose().velocity_m_s;
        let terminal = GRAVITY * 15f64.to_radians().tan() / d.params.drag_per_s;
        assert!(v[0].abs() < 0.05 && (v[1] - terminal).abs() < 0.1, "{v:?}");
        assert_eq!(d.flying_state(), FlyingState::Flying);
        // Navdata reports NED: moving west means speed_y (east) negative.
        match d.navdata()[0] {
            Message::SpeedChanged { speed_y, .. } => assert!(speed_y < -5.0),
            ref m => panic!("{m:?}"),
        }
    }

    #[test]
    fn roll_right_gaz_up_yaw_clockwise() {
        let mut d = flying();
        for _ in 0..200 {
            d.handle(&pcmd(50, 0, 50, 50));
            d.step(0.01);
        }
        let p = d.pose();
        assert!(p.velocity_m_s[1] < -0.5, "right is -y: {p:?}");
        assert!(p.velocity_m_s[2] > 0.4, "up: {p:?}");
        assert!(
            p.yaw_rate < -0.5,
            "clockwise is negative FLU yaw rate: {p:?}"
        );
    }

    #[test]
    fn watchdog_hovers_after_half_a_second() {
        let mut d = flying();
        d.handle(&pcmd(0, 100, 0, 0));
        for _ in 0..40 {
            d.step(0.01);
        }
        assert_eq!(d.active_pcmd().pitch, 100);
        for _ in 0..20 {
            d.step(0.01);
        }
        assert!(d.active_pcmd().is_hover());
        for _ in 0..500 {
            d.step(0.01);
        }
        assert!(d.pose().velocity_m_s[0].abs() < 0.05);
        assert_eq!(d.flying_state(), FlyingState::Hovering);
    }

    #[test]
    fn settings_are_clamped_and_confirmed() {
        let mut d = flying();
        assert_eq!(
            d.handle(&Message::SetMaxTilt(50.0)),
            [Message::MaxTiltChanged(SettingRange {
                current: 35.0,
                min: 5.0,
                max: 35.0
            })]
        );
        d.handle(&Message::SetMaxAltitude(2.0));
        for _ in 0..1000 {
            d.handle(&pcmd(0, 0, 0, 100));
            d.step(0.01);
        }
        assert!(d.pose().position_m[2] < 2.05);
        let all = d.handle(&Message::AllSettings);
        assert_eq!(all.last(), Some(&Message::AllSettingsChanged));
        assert_eq!(all.len(), 7);
    }

    #[test]
    fn landing_and_emergency_end_landed() {
        let mut d = flying();
        d.handle(&Message::Landing);
        for _ in 0..300 {
            d.step(0.01);
        }
        assert_eq!(d.flying_state(), FlyingState::Landed);
        assert_eq!(d.pose().position_m[2], 0.0);
        let mut d = flying();
        d.handle(&Message::Emergency);
        for _ in 0..100 {
            d.step(0.01);
        }
        assert_eq!(d.flying_state(), FlyingState::Landed);
        let ev = d.take_events();
        assert_eq!(
            ev.last(),
            Some(&Message::FlyingStateChanged(Ok(FlyingState::Landed)))
        );
    }

    #[test]
    fn empty_battery_lands() {
        let mut d = Drone::new(ModelParams::default(), [0.0; 3], 0.0, 0.05);
        d.handle(&Message::TakeOff);
        for _ in 0..1000 {
            d.step(0.01);
        }
        assert_eq!(d.flying_state(), FlyingState::Landed);
    }
}
