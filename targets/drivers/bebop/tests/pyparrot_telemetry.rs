//! The emulator's telemetry checked against a peer that shares no code with crossvs:
//! pyparrot (PyPI) flies the emulator through single-axis PCMD segments (pitch, roll,
//! yaw, gaz, each with both signs) and records every datagram it handled with the values
//! its own parser decoded from it (`tests/pyparrot/telemetry.py`); the emulator writes
//! its true state (`--truth-log`). Both are stamped with CLOCK_MONOTONIC. Checked:
//!
//! 1. pyparrot's SpeedChanged, AttitudeChanged, AltitudeChanged and PositionChanged equal
//!    the true state the emulator sent (the `"navdata"` truth record), converted here
//!    from the emulator's world frame (NWU, FLU angles) by the ARSDK definitions below,
//!    to f32 rounding;
//! 2. pyparrot's latest values against the true state at every physics step while
//!    airborne: within the change the flight model allows over their age;
//! 3. the PCMD signs, in pyparrot's telemetry and in the true state;
//! 4. crossvs's own decoder (`Session::receive` -> `Message::decode`, what `BebopLink`
//!    runs) on the very datagrams pyparrot handled: the same values, bit for bit.
//!
//! The ARSDK definitions (arsdk-xml `ardrone3.xml`, as shipped in pyparrot 1.5.20:
//! `pyparrot/commandsandsensors/ardrone3.xml`; summarised in
//! /work/shared/reference/bebop-arsdk3.md, section 3):
//! - SpeedChanged: "Expressed in the NED referential (North-East-Down)"; speedX "when
//!   drone moves to the north, speed is > 0", speedY "when drone moves to the east, speed
//!   is > 0", speedZ "when drone moves down, speed is > 0" (m/s).
//! - AttitudeChanged: roll, pitch, yaw "in radian" (the reference: aerospace convention,
//!   + roll right wing down, + pitch nose up, yaw the heading clockwise from north).
//! - AltitudeChanged: "the altitude above the take off point", m.
//! - PositionChanged: latitude, longitude "500.0 if not available" (the emulator has no
//!   GPS: it always sends 500).
//! - PCMD: roll "100 corresponds to a roll angle of max pitch/roll to the right (drone
//!   will fly right)"; pitch "100 corresponds to a pitch angle of max pitch/roll towards
//!   ground (drone will fly forward)"; yaw "100 corresponds to a clockwise rotation of max
//!   yaw rotation speed"; gaz "100 corresponds to a max vertical speed towards sky".
//!   (bebop-arsdk3.md: "+roll tilts right, +pitch is nose down = forward; yaw ... +
//!   clockwise seen from above; gaz ... + up".)
//!
//! pyparrot hard-codes TCP 44444; this test runs the emulator on 127.0.0.2 so it does not
//! contend with `tests/pyparrot.rs` (127.0.0.1).

mod common;

use std::collections::HashMap;
use std::f64::consts::PI;
use std::path::Path;
use std::time::Duration;

use crossvs_bebop::frame::{FrameIter, FrameType};
use crossvs_bebop::message::{Message, SettingRange};
use crossvs_bebop::session::{Role, Session, SessionEvent};
use serde::Deserialize;
use serde_json::Value;

use common::pyparrot::{free_udp_port, run_script, start_emu_on_44444};
use common::temp_path;

const G: f64 = 9.806_65;
/// The emulator's defaults, which the flight keeps (`emu::DroneSettings`, `ModelParams`).
const MAX_TILT_RAD: f64 = 15.0 * PI / 180.0;
const MAX_VZ_M_S: f64 = 1.0;
const MAX_YAW_RATE_RAD_S: f64 = 100.0 * PI / 180.0;
const TILT_TAU_S: f64 = 0.15;
const VZ_TAU_S: f64 = 0.3;
const DRAG_PER_S: f64 = 0.43;
/// The start heading: 30 deg left of north (NWU), ARSDK yaw -30 deg.
const START_YAW_DEG: f64 = 30.0;

/// Largest change per second the flight model allows while hovering or flying, with the
/// settings above and the PCMD segments flown (at most 50 %):
/// - horizontal speed components: |a| <= sqrt(2) g tan(MaxTilt) + drag |v|, |v| < 2 m/s;
/// - vertical speed: first-order lag, |vz_target - vz| <= 0.5 + 0.5 m/s over VZ_TAU_S
///   (take-off and landing are outside the window);
/// - roll, pitch: first-order lag, |target - angle| <= 2 MaxTilt over TILT_TAU_S;
/// - yaw: at most MaxRotationSpeed; altitude: at most |vz| <= MaxVerticalSpeed.
fn max_rates() -> Navdata {
    let a_h = 2f64.sqrt() * G * MAX_TILT_RAD.tan() + DRAG_PER_S * 2.0;
    let a_z = 1.0 / VZ_TAU_S;
    let tilt = 2.0 * MAX_TILT_RAD / TILT_TAU_S;
    Navdata {
        speed: [a_h, a_h, a_z],
        attitude: [tilt, tilt, MAX_YAW_RATE_RAD_S],
        altitude: MAX_VZ_M_S,
    }
}

/// One truth-log record (see `truth_record` in the emulator binary).
#[derive(Clone, Debug, Deserialize)]
struct Truth {
    kind: String,
    mono_ns: u64,
    position_m: [f64; 3],
    velocity_m_s: [f64; 3],
    roll_rad: f64,
    pitch_rad: f64,
    yaw_rad: f64,
    flying_state: String,
}

/// Navdata values in the ARSDK frames.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Navdata {
    /// NED, m/s.
    speed: [f64; 3],
    /// Roll, pitch, yaw, rad (aerospace).
    attitude: [f64; 3],
    /// Above take-off, m.
    altitude: f64,
}

const NAMES: [&str; 7] = [
    "speed north",
    "speed east",
    "speed down",
    "roll",
    "pitch",
    "yaw",
    "altitude",
];

impl Navdata {
    fn values(&self) -> [f64; 7] {
        let [a, b, c] = self.speed;
        let [r, p, y] = self.attitude;
        [a, b, c, r, p, y, self.altitude]
    }
}

fn wrap(a: f64) -> f64 {
    let mut r = a % (2.0 * PI);
    if r > PI {
        r -= 2.0 * PI;
    } else if r <= -PI {
        r += 2.0 * PI;
    }
    r
}

/// The differences `a - b`, angles wrapped.
fn diff(a: &Navdata, b: &Navdata) -> [f64; 7] {
    let (x, y) = (a.values(), b.values());
    let mut d = [0.0; 7];
    for i in 0..7 {
        d[i] = if (3..6).contains(&i) {
            wrap(x[i] - y[i])
        } else {
            x[i] - y[i]
        };
    }
    d
}

/// What an ARSDK drone reports for the emulator's true state, by the definitions quoted
/// at the top (written here, not taken from `crossvs_bebop::convert`, which the emulator
/// itself uses): world NWU to NED is (n, w, u) -> (n, -w, -u); the FLU roll (about
/// forward, positive right side down) is the aerospace roll; the FLU pitch (about left,
/// positive nose down) is minus the aerospace pitch; the FLU yaw (counter-clockwise from
/// north) is minus the heading.
fn expected(t: &Truth, takeoff_z_m: f64) -> Navdata {
    let v = t.velocity_m_s;
    Navdata {
        speed: [v[0], -v[1], -v[2]],
        attitude: [t.roll_rad, -t.pitch_rad, wrap(-t.yaw_rad)],
        altitude: t.position_m[2] - takeoff_z_m,
    }
}

/// One datagram pyparrot handled.
struct Datagram {
    t_ns: u64,
    bytes: Vec<u8>,
    /// pyparrot's decoded (name, value, f64 bits of a float value).
    sensors: Vec<(String, Value, Option<u64>)>,
}

/// A navdata burst as pyparrot decoded it.
#[derive(Clone, Debug)]
struct Sample {
    t_ns: u64,
    nav: Navdata,
    position: [f64; 3],
}

struct Segment {
    name: String,
    /// roll, pitch, yaw, gaz, percent.
    pcmd: [i64; 4],
    t0_ns: u64,
    t1_ns: u64,
}

fn hex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

fn read_capture(path: &Path) -> (Vec<Datagram>, Vec<Segment>) {
    let (mut datagrams, mut segments) = (Vec::new(), Vec::new());
    for line in std::fs::read_to_string(path).expect("capture").lines() {
        let v: Value = serde_json::from_str(line).expect("capture line");
        if let Some(h) = v["datagram"].as_str() {
            let sensors = v["sensors"]
                .as_array()
                .unwrap()
                .iter()
                .map(|s| {
                    (
                        s[0].as_str().unwrap().to_string(),
                        s[1].clone(),
                        s[2].as_u64(),
                    )
                })
                .collect();
            datagrams.push(Datagram {
                t_ns: v["t_ns"].as_u64().unwrap(),
                bytes: hex(h),
                sensors,
            });
        } else {
            let p = |k: &str| v[k].as_i64().unwrap();
            segments.push(Segment {
                name: v["segment"].as_str().unwrap().to_string(),
                pcmd: [p("roll"), p("pitch"), p("yaw"), p("gaz")],
                t0_ns: v["t0_ns"].as_u64().unwrap(),
                t1_ns: v["t1_ns"].as_u64().unwrap(),
            });
        }
    }
    (datagrams, segments)
}

/// A value as pyparrot's parser reads it (arsdk-xml types; pyparrot reads every enum as
/// ONE byte, `<B`).
#[derive(Clone, Copy, Debug, PartialEq)]
enum Py {
    Float(f32),
    Double(f64),
    Int(i64),
    /// An argument-less state: pyparrot stores `True` under the command's name.
    Flag,
}

/// How pyparrot must read `m`: (sensor name, value), in wire order.
fn pyparrot_view(m: &Message) -> Vec<(String, Py)> {
    let range = |name: &str, r: &SettingRange| {
        vec![
            (format!("{name}_current"), Py::Float(r.current)),
            (format!("{name}_min"), Py::Float(r.min)),
            (format!("{name}_max"), Py::Float(r.max)),
        ]
    };
    let one = |name: &str, v: Py| vec![(name.to_string(), v)];
    // An enum (i32 on the wire) read as its first byte.
    let enum_byte = |v: i32| Py::Int(i64::from(v.to_le_bytes()[0]));
    match m {
        Message::MaxAltitudeChanged(r) => range("MaxAltitudeChanged", r),
        Message::MaxTiltChanged(r) => range("MaxTiltChanged", r),
        Message::MaxVerticalSpeedChanged(r) => range("MaxVerticalSpeedChanged", r),
        Message::MaxRotationSpeedChanged(r) => range("MaxRotationSpeedChanged", r),
        Message::MaxPitchRollRotationSpeedChanged(r) => {
            range("MaxPitchRollRotationSpeedChanged", r)
        }
        Message::HullProtectionChanged(b) => {
            one("HullProtectionChanged_present", Py::Int(i64::from(*b)))
        }
        Message::FlatTrimChanged => one("FlatTrimChanged", Py::Flag),
        Message::FlyingStateChanged(s) => {
            let raw = match s {
                Ok(s) => *s as i32,
                Err(raw) => *raw,
            };
            one("FlyingStateChanged_state", enum_byte(raw))
        }
        // Two enums: pyparrot reads `state` from byte 0 and `reason` from byte 1 (of the
        // 4-byte state), a pyparrot bug that is harmless while state < 256 and reason 0.
        Message::NavigateHomeStateChanged { state, .. } => vec![
            ("NavigateHomeStateChanged_state".into(), enum_byte(*state)),
            (
                "NavigateHomeStateChanged_reason".into(),
                Py::Int(i64::from(state.to_le_bytes()[1])),
            ),
        ],
        Message::PositionChanged {
            latitude,
            longitude,
            altitude,
        } => vec![
            ("PositionChanged_latitude".into(), Py::Double(*latitude)),
            ("PositionChanged_longitude".into(), Py::Double(*longitude)),
            ("PositionChanged_altitude".into(), Py::Double(*altitude)),
        ],
        Message::SpeedChanged {
            speed_x,
            speed_y,
            speed_z,
        } => vec![
            ("SpeedChanged_speedX".into(), Py::Float(*speed_x)),
            ("SpeedChanged_speedY".into(), Py::Float(*speed_y)),
            ("SpeedChanged_speedZ".into(), Py::Float(*speed_z)),
        ],
        Message::AttitudeChanged { roll, pitch, yaw } => vec![
            ("AttitudeChanged_roll".into(), Py::Float(*roll)),
            ("AttitudeChanged_pitch".into(), Py::Float(*pitch)),
            ("AttitudeChanged_yaw".into(), Py::Float(*yaw)),
        ],
        Message::AltitudeChanged(a) => one("AltitudeChanged_altitude", Py::Double(*a)),
        Message::MoveByEnd {
            dx,
            dy,
            dz,
            dpsi,
            error,
        } => vec![
            ("moveByEnd_dX".into(), Py::Float(*dx)),
            ("moveByEnd_dY".into(), Py::Float(*dy)),
            ("moveByEnd_dZ".into(), Py::Float(*dz)),
            ("moveByEnd_dPsi".into(), Py::Float(*dpsi)),
            ("moveByEnd_error".into(), enum_byte(*error)),
        ],
        Message::VideoEnableChanged(v) => one("VideoEnableChanged_enabled", enum_byte(*v)),
        Message::AllSettingsChanged => one("AllSettingsChanged", Py::Flag),
        Message::AllStatesChanged => one("AllStatesChanged", Py::Flag),
        Message::BatteryStateChanged(b) => one(
            "BatteryStateChanged_battery_percent",
            Py::Int(i64::from(*b)),
        ),
        Message::WifiSignalChanged(r) => one("WifiSignalChanged_rssi", Py::Int(i64::from(*r))),
        other => panic!("the emulator sent {other:?}, which this test does not map"),
    }
}

/// pyparrot's (value, bits) equals `want` exactly (floats bit for bit, after widening an
/// f32 to the f64 Python holds).
fn same(value: &Value, bits: Option<u64>, want: Py) -> bool {
    match want {
        Py::Float(f) => bits == Some(f64::from(f).to_bits()),
        Py::Double(d) => bits == Some(d.to_bits()),
        Py::Int(i) => value.as_i64() == Some(i),
        Py::Flag => value.as_bool() == Some(true),
    }
}

/// pyparrot's f64 value of sensor `name` in `d`.
fn float_of(d: &Datagram, name: &str) -> Option<f64> {
    d.sensors
        .iter()
        .find(|s| s.0 == name)
        .and_then(|s| s.2)
        .map(f64::from_bits)
}

fn sample_of(d: &Datagram) -> Option<Sample> {
    let f = |n: &str| float_of(d, n);
    Some(Sample {
        t_ns: d.t_ns,
        nav: Navdata {
            speed: [
                f("SpeedChanged_speedX")?,
                f("SpeedChanged_speedY")?,
                f("SpeedChanged_speedZ")?,
            ],
            attitude: [
                f("AttitudeChanged_roll")?,
                f("AttitudeChanged_pitch")?,
                f("AttitudeChanged_yaw")?,
            ],
            altitude: f("AltitudeChanged_altitude")?,
        },
        position: [
            f("PositionChanged_latitude")?,
            f("PositionChanged_longitude")?,
            f("PositionChanged_altitude")?,
        ],
    })
}

/// Forward and right speed in the heading frame from an ARSDK NED speed and heading
/// (clockwise from north): forward = (cos psi, sin psi), right = (-sin psi, cos psi) in
/// (north, east).
fn heading_frame(nav: &Navdata) -> [f64; 2] {
    let (s, c) = nav.attitude[2].sin_cos();
    let [n, e, _] = nav.speed;
    [n * c + e * s, -n * s + e * c]
}

fn max_abs(v: impl IntoIterator<Item = f64>) -> f64 {
    v.into_iter().fold(0.0, |m, x| m.max(x.abs()))
}

#[test]
fn pyparrot_telemetry_matches_truth_and_crossvs_decoding() {
    let pose_log = temp_path("pyparrot-telemetry-pose.csv");
    let truth_log = temp_path("pyparrot-telemetry-truth.jsonl");
    let capture = temp_path("pyparrot-telemetry-capture.jsonl");
    let truth_arg = truth_log.to_str().unwrap().to_string();
    let yaw_arg = START_YAW_DEG.to_string();
    let emu = start_emu_on_44444(
        &pose_log,
        &[
            "--bind",
            "127.0.0.2",
            "--start-yaw-deg",
            &yaw_arg,
            "--truth-log",
            &truth_arg,
        ],
    );
    let (status, results) = run_script(
        "telemetry.py",
        &[
            "127.0.0.2".to_string(),
            free_udp_port().to_string(),
            capture.to_str().unwrap().to_string(),
        ],
        Duration::from_secs(90),
    );
    assert!(
        status.success(),
        "pyparrot script failed: {status}, {results:?}"
    );
    drop(emu);
    for r in ["connect=ok", "max_tilt=15.0", "max_vertical_speed=1.0"] {
        assert!(results.contains(&r.to_string()), "{r}: {results:?}");
    }

    let truth: Vec<Truth> = std::fs::read_to_string(&truth_log)
        .expect("truth log")
        .lines()
        .map(|l| serde_json::from_str(l).expect("truth line"))
        .collect();
    let (datagrams, segments) = read_capture(&capture);
    assert_eq!(segments.len(), 8, "segments flown");
    let takeoff_z_m = truth[0].position_m[2];
    let navdata_records: Vec<&Truth> = truth.iter().filter(|t| t.kind == "navdata").collect();
    let steps: Vec<&Truth> = truth.iter().filter(|t| t.kind == "step").collect();
    let airborne = |s: &str| s == "hovering" || s == "flying";

    // 4. crossvs's decoder on every datagram pyparrot handled, through a controller
    // session as BebopLink runs it. pyparrot re-handles its previous datagram after a 5 s
    // receive timeout; the session rightly drops such a repeat as a duplicate.
    let mut session = Session::new(Role::Controller);
    let (mut reply, mut events) = (Vec::new(), Vec::new());
    let (mut compared, mut repeats) = (0usize, 0usize);
    let mut last_bytes: Option<&[u8]> = None;
    for (k, d) in datagrams.iter().enumerate() {
        let repeat = last_bytes == Some(&d.bytes[..]);
        last_bytes = Some(&d.bytes);
        repeats += usize::from(repeat);
        events.clear();
        session.receive(d.t_ns, &d.bytes, &mut reply, &mut events);
        let mut ours = Vec::new();
        for ev in &events {
            match ev {
                SessionEvent::Message { buffer_id, message } if *buffer_id >= 126 => {
                    ours.extend(pyparrot_view(message))
                }
                SessionEvent::BadFrame(e) => panic!("datagram {k}: bad frame {e}"),
                SessionEvent::BadMessage { error, .. } => {
                    panic!("datagram {k}: bad message {error}")
                }
                _ => {}
            }
        }
        if repeat {
            assert!(
                ours.is_empty(),
                "datagram {k}: a repeat was delivered again"
            );
            continue;
        }
        // pyparrot decodes DATA (2) and DATA_WITH_ACK (4) frames on buffers 126 and 127.
        let data_frames = FrameIter::new(&d.bytes)
            .filter_map(Result::ok)
            .filter(|f| {
                matches!(f.frame_type, FrameType::Data | FrameType::DataWithAck)
                    && f.buffer_id >= 126
            })
            .count();
        assert_eq!(
            d.sensors.len(),
            ours.len(),
            "datagram {k} ({data_frames} frames): pyparrot {:?}, crossvs {ours:?}",
            d.sensors
        );
        for ((name, value, bits), (our_name, want)) in d.sensors.iter().zip(&ours) {
            assert_eq!(name, our_name, "datagram {k}");
            assert!(
                same(value, *bits, *want),
                "datagram {k} {name}: pyparrot {value} ({bits:?}), crossvs {want:?}"
            );
            compared += 1;
        }
    }
    let kinds: HashMap<&str, usize> =
        datagrams
            .iter()
            .flat_map(|d| d.sensors.iter())
            .fold(HashMap::new(), |mut m, s| {
                *m.entry(s.0.split('_').next().unwrap()).or_default() += 1;
                m
            });
    println!(
        "decoding: {} datagrams, {compared} values equal bit for bit ({repeats} repeats), \
         values per state: {kinds:?}",
        datagrams.len()
    );
    for k in [
        "SpeedChanged",
        "AttitudeChanged",
        "AltitudeChanged",
        "PositionChanged",
        "FlyingStateChanged",
        "MaxTiltChanged",
        "MaxVerticalSpeedChanged",
        "BatteryStateChanged",
        "NavigateHomeStateChanged",
        "VideoEnableChanged",
        "WifiSignalChanged",
        "AllStatesChanged",
    ] {
        assert!(kinds.get(k).copied().unwrap_or(0) > 0, "no {k} compared");
    }
    assert_eq!(session.stats().malformed, 0);

    // 1. pyparrot's navdata against the state each burst carried: the emulator's last
    // "navdata" record before pyparrot received it (bursts are 200 ms apart; one more than
    // 50 ms old is not this datagram's).
    let mut samples: Vec<(Sample, Option<&Truth>)> = Vec::new();
    let mut last_bytes: Option<&[u8]> = None;
    for d in &datagrams {
        let repeat = last_bytes == Some(&d.bytes[..]);
        last_bytes = Some(&d.bytes);
        if repeat {
            continue;
        }
        if let Some(s) = sample_of(d) {
            let i = navdata_records.partition_point(|t| t.mono_ns <= s.t_ns);
            let rec = i
                .checked_sub(1)
                .map(|i| navdata_records[i])
                .filter(|t| s.t_ns - t.mono_ns < 50_000_000);
            samples.push((s, rec));
        }
    }
    let mut exact_err = [0.0f64; 7];
    let mut latencies_ms = Vec::new();
    for (s, rec) in &samples {
        // No GPS: "500.0 if not available".
        assert_eq!(s.position, [500.0; 3], "PositionChanged");
        let Some(t) = rec else { continue };
        latencies_ms.push((s.t_ns - t.mono_ns) as f64 * 1e-6);
        let d = diff(&s.nav, &expected(t, takeoff_z_m));
        for i in 0..7 {
            exact_err[i] = exact_err[i].max(d[i].abs());
        }
        // f32 rounding of values below 10 (|x| 2^-24 < 1e-6); the altitude is an f64.
        let tol = [1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-9];
        for i in 0..7 {
            assert!(
                d[i].abs() <= tol[i],
                "{}: pyparrot {:?} vs truth {:?} ({} off by {:.3e})",
                NAMES[i],
                s.nav,
                expected(t, takeoff_z_m),
                NAMES[i],
                d[i]
            );
        }
    }
    let matched = latencies_ms.len();
    latencies_ms.sort_by(f64::total_cmp);
    let airborne_s = steps.iter().filter(|t| airborne(&t.flying_state)).count() as f64 / 100.0;
    println!(
        "navdata: {} samples, {matched} matched to their burst (receive - send: median {:.2} \
         ms, max {:.2} ms); largest differences to the truth sent: {:?}",
        samples.len(),
        latencies_ms.get(matched / 2).copied().unwrap_or(f64::NAN),
        latencies_ms.last().copied().unwrap_or(f64::NAN),
        NAMES.iter().zip(exact_err).collect::<Vec<_>>()
    );
    // 5 Hz for the >= 12 s flown: at least 4 per airborne second.
    assert!(
        matched as f64 >= 4.0 * airborne_s.max(12.0),
        "{matched} navdata samples matched over {airborne_s:.1} s airborne"
    );

    // 2. What a pyparrot user holds between bursts: at every physics step while airborne,
    // pyparrot's latest values (received before the step) against the true state, within
    // the most the model can change over their age (step time - the burst's send time).
    let rates = max_rates().values();
    let mut hold_err = [0.0f64; 7];
    let mut worst_ratio = [0.0f64; 7];
    let mut max_age_ms = 0.0f64;
    let mut checked = 0usize;
    for t in steps.iter().filter(|t| airborne(&t.flying_state)) {
        let i = samples.partition_point(|(s, _)| s.t_ns <= t.mono_ns);
        let Some((s, Some(sent))) = i.checked_sub(1).map(|i| &samples[i]) else {
            continue;
        };
        if !airborne(&sent.flying_state) {
            continue;
        }
        // The burst carried the state of the last physics step before it was sent.
        let j = steps.partition_point(|u| u.mono_ns <= sent.mono_ns);
        let state_ns = steps[j.checked_sub(1).expect("a step before a burst")].mono_ns;
        let age_s = (t.mono_ns - state_ns) as f64 * 1e-9;
        max_age_ms = max_age_ms.max(age_s * 1e3);
        let d = diff(&s.nav, &expected(t, takeoff_z_m));
        for k in 0..7 {
            let bound = rates[k] * age_s + 1e-6;
            hold_err[k] = hold_err[k].max(d[k].abs());
            worst_ratio[k] = worst_ratio[k].max(d[k].abs() / bound);
            assert!(
                d[k].abs() <= bound,
                "{} held {age_s:.3} s: off by {:.4}, the model allows {bound:.4}",
                NAMES[k],
                d[k]
            );
        }
        checked += 1;
    }
    println!(
        "held values at {checked} airborne steps (age up to {max_age_ms:.0} ms): largest \
         error {:?}, largest fraction of the model's bound {:?}",
        NAMES.iter().zip(hold_err).collect::<Vec<_>>(),
        worst_ratio.map(|r| (r * 100.0).round() / 100.0)
    );
    // ~13 s airborne at 100 Hz; fewer steps when the machine is loaded.
    assert!(checked > 500, "{checked} airborne steps checked");

    // 3. PCMD signs. In pyparrot's telemetry, by the ARSDK definitions alone: the change
    // over the segment (last burst before its end minus last before its start) and the
    // bursts of its last 0.4 s (tilt, climb rate and yaw rate have settled: lags 0.15 s,
    // 0.3 s, 0.2 s).
    let tilt = 0.5 * MAX_TILT_RAD; // 50 % of MaxTilt
    let vz = 0.5 * MAX_VZ_M_S;
    let yaw_rate = 0.5 * MAX_YAW_RATE_RAD_S;
    let nav = |t_ns: u64| -> &Sample {
        let i = samples.partition_point(|(s, _)| s.t_ns <= t_ns);
        &samples[i.checked_sub(1).expect("a burst before")].0
    };
    let truth_at = |t_ns: u64| -> &Truth {
        let i = steps.partition_point(|t| t.mono_ns <= t_ns);
        steps[i.checked_sub(1).expect("a step before")]
    };
    for seg in &segments {
        let (a, b) = (nav(seg.t0_ns), nav(seg.t1_ns));
        let late: Vec<&Sample> = samples
            .iter()
            .map(|(s, _)| s)
            .filter(|s| s.t_ns >= seg.t0_ns + 600_000_000 && s.t_ns <= seg.t1_ns)
            .collect();
        assert!(!late.is_empty(), "{}: no burst in its last 0.4 s", seg.name);
        let [roll, pitch, yaw, gaz] = seg.pcmd;
        let sign = (roll + pitch + yaw + gaz).signum() as f64;
        let (ha, hb) = (heading_frame(&a.nav), heading_frame(&b.nav));
        let (d_fwd, d_right) = (hb[0] - ha[0], hb[1] - ha[1]);
        let d_yaw = wrap(b.nav.attitude[2] - a.nav.attitude[2]);
        let d_alt = b.nav.altitude - a.nav.altitude;
        let late_roll: Vec<f64> = late.iter().map(|s| s.nav.attitude[0]).collect();
        let late_pitch: Vec<f64> = late.iter().map(|s| s.nav.attitude[1]).collect();
        let late_vz: Vec<f64> = late.iter().map(|s| s.nav.speed[2]).collect();
        println!(
            "{}: pyparrot saw forward {d_fwd:+.2} m/s, right {d_right:+.2} m/s, yaw {d_yaw:+.3} \
             rad, altitude {d_alt:+.2} m; last 0.4 s roll {late_roll:.3?}, pitch \
             {late_pitch:.3?}, speedZ {late_vz:.2?}",
            seg.name
        );
        let near = |x: f64, want: f64| (x - want).abs() <= 0.25 * want.abs();
        if pitch != 0 {
            // "towards ground (drone will fly forward)": aerospace pitch < 0 (nose down).
            assert!(sign * d_fwd > 0.5, "{}: forward {d_fwd:+.2}", seg.name);
            assert!(
                late_pitch.iter().all(|&p| near(p, -sign * tilt)),
                "{}: pitch {late_pitch:?}, want {:.3}",
                seg.name,
                -sign * tilt
            );
            assert!(
                max_abs(late_roll.clone()) < 0.25 * tilt,
                "{}: roll",
                seg.name
            );
        }
        if roll != 0 {
            // "to the right (drone will fly right)": roll > 0 (right wing down).
            assert!(sign * d_right > 0.5, "{}: right {d_right:+.2}", seg.name);
            assert!(
                late_roll.iter().all(|&r| near(r, sign * tilt)),
                "{}: roll {late_roll:?}, want {:.3}",
                seg.name,
                sign * tilt
            );
            assert!(
                max_abs(late_pitch.clone()) < 0.25 * tilt,
                "{}: pitch",
                seg.name
            );
        }
        if yaw != 0 {
            // "clockwise rotation": the heading (clockwise from north) grows.
            assert!(sign * d_yaw > 0.5, "{}: yaw {d_yaw:+.3}", seg.name);
            let (c, d) = (nav(seg.t0_ns + 400_000_000), b);
            let rate =
                wrap(d.nav.attitude[2] - c.nav.attitude[2]) / ((d.t_ns - c.t_ns) as f64 * 1e-9);
            assert!(
                near(rate, sign * yaw_rate),
                "{}: yaw rate {rate:.3} rad/s, want {:.3}",
                seg.name,
                sign * yaw_rate
            );
        }
        if gaz != 0 {
            // "towards sky": speedZ < 0 (NED, down positive), altitude grows.
            assert!(sign * d_alt > 0.2, "{}: altitude {d_alt:+.2}", seg.name);
            assert!(
                late_vz.iter().all(|&v| near(v, -sign * vz)),
                "{}: speedZ {late_vz:?}, want {:.2}",
                seg.name,
                -sign * vz
            );
        }
        if yaw == 0 {
            // (a turn before ends within its 0.2 s lag, mostly during the hover.)
            assert!(d_yaw.abs() < 0.1, "{}: yaw moved {d_yaw:+.3}", seg.name);
        }
        if gaz == 0 {
            assert!(
                d_alt.abs() < 0.05,
                "{}: altitude moved {d_alt:+.2}",
                seg.name
            );
        }

        // In the emulator's true state (NWU, FLU): the change of the velocity along the
        // heading and to its right, of the FLU yaw (clockwise is negative), of the height.
        let (ta, tb) = (truth_at(seg.t0_ns), truth_at(seg.t1_ns));
        let (s, c) = ta.yaw_rad.sin_cos();
        let (s1, c1) = tb.yaw_rad.sin_cos();
        let (va, vb) = (ta.velocity_m_s, tb.velocity_m_s);
        let fwd = (vb[0] * c1 + vb[1] * s1) - (va[0] * c + va[1] * s);
        let right = (vb[0] * s1 - vb[1] * c1) - (va[0] * s - va[1] * c);
        let up = tb.position_m[2] - ta.position_m[2];
        let turn = wrap(tb.yaw_rad - ta.yaw_rad);
        println!(
            "{}: truth forward {fwd:+.2} m/s, right {right:+.2} m/s, up {up:+.2} m, FLU yaw \
             {turn:+.3} rad",
            seg.name
        );
        if pitch != 0 {
            assert!(sign * fwd > 0.5, "{}: truth forward {fwd:+.2}", seg.name);
        }
        if roll != 0 {
            assert!(sign * right > 0.5, "{}: truth right {right:+.2}", seg.name);
        }
        if yaw != 0 {
            assert!(-sign * turn > 0.5, "{}: truth FLU yaw {turn:+.3}", seg.name);
        }
        if gaz != 0 {
            assert!(sign * up > 0.2, "{}: truth up {up:+.2}", seg.name);
        }
    }
    // The flight started at ARSDK heading -30 deg and pyparrot saw it.
    let first = &samples[0].0;
    assert!(
        (first.nav.attitude[2] + START_YAW_DEG.to_radians()).abs() < 1e-6,
        "start heading {}",
        first.nav.attitude[2]
    );
    assert!(
        results.contains(&"after_land=landed".to_string()),
        "{results:?}"
    );
}
