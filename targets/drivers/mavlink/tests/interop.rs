//! Real MAVLink peers from PyPI against this crate (scripts/setup.sh installs them into
//! the project's venv, `$CROSSVS_PYTHON`; without it a venv under target/ is filled on
//! first use): pymavlink decodes every frame of a captured, signed flight of the link
//! through the emulator, each way, and its fields are compared with what the link
//! encoded; MAVSDK flies the emulator as PX4 (connect, parameters, arm, take off, four
//! offboard velocity legs, land), checked against the emulator's truth log.

mod common;

use std::collections::HashMap;
use std::time::Duration;

use common::{
    clock, fly, link_config, read_truth, result_line, run_python, temp_path, Emu, Tap, Truth,
};
use crossvs_config::mavlink::MavlinkSigningToml;
use crossvs_mavlink::codec::{load_key, Decoder, Frame, MavMessage, SigningKey};
use crossvs_mavlink::vehicle::MavlinkVehicle;
use crossvs_servo_host::VehicleLink;
use mavlink::Message as _;
use serde_json::Value;

/// A JSON number (pymavlink's non-finite floats come as the strings "nan", "inf", "-inf").
fn num(v: &Value) -> f64 {
    match v {
        Value::Number(n) => n.as_f64().unwrap(),
        Value::String(s) => s.parse().unwrap_or_else(|_| panic!("not a number: {s}")),
        _ => panic!("not a number: {v}"),
    }
}

/// The same f32, NaN included (pymavlink's double of the f32, through JSON, back to f32:
/// serde_json may parse a double 1 ULP off, never an f32's worth).
fn same(a: f32, b: f64) -> bool {
    (a.is_nan() && b.is_nan()) || a.to_bits() == (b as f32).to_bits()
}

/// Compares pymavlink's fields of one frame with the message the link encoded: every field
/// of the three messages the link sends. Returns how many fields were compared.
fn compare_fields(ours: &MavMessage, theirs: &serde_json::Map<String, Value>) -> usize {
    let f = |k: &str| -> f64 {
        num(theirs
            .get(k)
            .unwrap_or_else(|| panic!("no field {k}: {theirs:?}")))
    };
    let mut n = 0;
    let mut eq = |k: &str, ours: f64| {
        assert_eq!(f(k), ours, "field {k}: pymavlink {theirs:?}");
        n += 1;
    };
    match ours {
        MavMessage::HEARTBEAT(h) => {
            eq("type", h.mavtype as u32 as f64);
            eq("autopilot", h.autopilot as u32 as f64);
            eq("base_mode", f64::from(h.base_mode.bits()));
            eq("custom_mode", f64::from(h.custom_mode));
            eq("system_status", h.system_status as u32 as f64);
            eq("mavlink_version", f64::from(h.mavlink_version));
        }
        MavMessage::COMMAND_LONG(c) => {
            eq("target_system", f64::from(c.target_system));
            eq("target_component", f64::from(c.target_component));
            eq("command", c.command as u32 as f64);
            eq("confirmation", f64::from(c.confirmation));
            let params = [
                c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
            ];
            for (i, p) in params.iter().enumerate() {
                let k = format!("param{}", i + 1);
                assert!(same(*p, f(&k)), "{k}: ours {p}, pymavlink {theirs:?}");
                n += 1;
            }
        }
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) => {
            eq("time_boot_ms", f64::from(s.time_boot_ms));
            eq("target_system", f64::from(s.target_system));
            eq("target_component", f64::from(s.target_component));
            eq("coordinate_frame", s.coordinate_frame as u32 as f64);
            eq("type_mask", f64::from(s.type_mask.bits()));
            let floats = [
                ("x", s.x),
                ("y", s.y),
                ("z", s.z),
                ("vx", s.vx),
                ("vy", s.vy),
                ("vz", s.vz),
                ("afx", s.afx),
                ("afy", s.afy),
                ("afz", s.afz),
                ("yaw", s.yaw),
                ("yaw_rate", s.yaw_rate),
            ];
            for (k, v) in floats {
                assert!(same(v, f(k)), "{k}: ours {v}, pymavlink {theirs:?}");
                n += 1;
            }
        }
        other => panic!("the link sent a message it should not: {other:?}"),
    }
    n
}

fn decode_all(
    captured: &[common::Captured],
    from_link: bool,
    key: SigningKey,
) -> (Vec<Frame>, Decoder) {
    let mut decoder = Decoder::new(Some(key));
    let mut frames = Vec::new();
    for c in captured.iter().filter(|c| c.from_link == from_link) {
        decoder.datagram(&c.bytes, &mut frames);
    }
    (frames, decoder)
}

#[test]
fn pymavlink_decodes_every_frame_of_a_signed_flight_each_way_with_the_links_fields() {
    let key_path = common::key_file(0x5A);
    let emu = Emu::start(&["--signing-key", key_path.to_str().unwrap()]);
    let tap = Tap::new(emu.addr());
    let config = link_config(tap.addr(), |t| {
        t.climb_to_m = Some(2.0);
        t.signing = Some(MavlinkSigningToml {
            key_file: key_path.display().to_string(),
            link_id: 3,
            allow_unsigned: false,
        });
    });
    let mut vehicle = MavlinkVehicle::start(&config, clock(), &|| false).expect("start");
    fly(&mut vehicle, [0.5, 0.0, 0.0, 0.0], 2.0);
    fly(&mut vehicle, [0.0, 0.4, 0.2, -0.3], 2.0);
    vehicle.hold(crossvs_clock::monotonic_ns()).unwrap();
    fly(&mut vehicle, [0.0; 4], 1.0);
    vehicle.finish().expect("land");
    emu.wait_truth("disarmed", Duration::from_secs(10), |t| !t.armed);
    let captured = tap.finish();

    let key = SigningKey {
        key: load_key(&key_path).unwrap(),
        link_id: 0,
        allow_unsigned: false,
    };
    let (ours, link_stats) = decode_all(&captured, true, key);
    let (theirs_vehicle, vehicle_stats) = decode_all(&captured, false, key);
    assert_eq!(link_stats.stats().garbage_datagrams, 0);
    assert_eq!(vehicle_stats.stats().garbage_datagrams, 0);
    let capture = temp_path("capture.jsonl");
    common::write_capture(&capture, &captured);
    let decoded = temp_path("pymavlink.jsonl");
    let (status, lines) = run_python(
        "pymavlink_decode.py",
        &[
            capture.display().to_string(),
            key_path.display().to_string(),
            decoded.display().to_string(),
        ],
        Duration::from_secs(120),
    );
    assert!(status.success(), "pymavlink_decode.py: {status}");

    // 100 % each way: every datagram framed to its last byte, every frame's id known, its
    // CRC (with the id's CRC extra) right and its signature good with the key.
    for (dir, frames, datagrams) in [
        (
            "link",
            ours.len(),
            captured.iter().filter(|c| c.from_link).count(),
        ),
        (
            "vehicle",
            theirs_vehicle.len(),
            captured.iter().filter(|c| !c.from_link).count(),
        ),
    ] {
        let r = result_line(&lines, &format!("dir={dir}"))
            .unwrap_or_else(|| panic!("no RESULT dir={dir}"));
        let get = |k: &str| r[k].parse::<usize>().unwrap();
        println!(
            "pymavlink {dir}: {} datagrams, {} bytes, {} frames decoded, {} signatures good, {} bad, {} bytes unframed",
            get("datagrams"),
            get("bytes"),
            get("frames"),
            get("signatures_good"),
            get("bad"),
            get("unframed_bytes")
        );
        assert_eq!(get("datagrams"), datagrams, "{dir}");
        assert!(frames > 100, "{dir}: a flight's worth of frames: {frames}");
        assert_eq!(
            get("frames"),
            frames,
            "{dir}: pymavlink decoded every frame"
        );
        assert_eq!(
            get("signatures_good"),
            frames,
            "{dir}: every signature verified"
        );
        assert_eq!(get("bad"), 0, "{dir}");
        assert_eq!(get("unframed_bytes"), 0, "{dir}");
    }
    let wrong = result_line(&lines, "wrong_key_accepted").expect("the wrong key's line");
    assert_eq!(
        wrong["wrong_key_accepted"], "0",
        "a wrong key verifies nothing"
    );

    // Frame by frame, the link's direction: ids, sequence, sender, signing, every field.
    let records: Vec<Value> = std::fs::read_to_string(&decoded)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let link_records: Vec<&Value> = records.iter().filter(|r| r["dir"] == "link").collect();
    assert_eq!(link_records.len(), ours.len());
    let mut fields = 0;
    let mut by_name: HashMap<String, usize> = HashMap::new();
    for (frame, r) in ours.iter().zip(&link_records) {
        assert_eq!(
            r["msgid"].as_u64().unwrap(),
            u64::from(frame.message.message_id()),
            "{r}"
        );
        assert_eq!(
            r["seq"].as_u64().unwrap(),
            u64::from(frame.header.sequence),
            "{r}"
        );
        assert_eq!(
            r["sysid"].as_u64().unwrap(),
            u64::from(frame.header.system_id),
            "{r}"
        );
        assert_eq!(
            r["compid"].as_u64().unwrap(),
            u64::from(frame.header.component_id),
            "{r}"
        );
        assert_eq!(r["signed"], true, "{r}");
        assert_eq!(r["link_id"].as_u64(), Some(3), "{r}");
        fields += compare_fields(&frame.message, r["fields"].as_object().unwrap());
        *by_name
            .entry(r["name"].as_str().unwrap().to_string())
            .or_default() += 1;
        if r["name"] == "SET_POSITION_TARGET_LOCAL_NED" {
            assert_eq!(r["fields"]["coordinate_frame"], 8, "MAV_FRAME_BODY_NED");
            assert_eq!(r["fields"]["type_mask"], 0x05C7, "velocity and yaw rate");
        }
    }
    println!("pymavlink link frames by message: {by_name:?}; {fields} fields compared");
    for name in ["HEARTBEAT", "COMMAND_LONG", "SET_POSITION_TARGET_LOCAL_NED"] {
        assert!(
            by_name.get(name).is_some_and(|&n| n > 0),
            "{name} in the capture"
        );
    }
    // The vehicle's direction: the same ids in the same order.
    let vehicle_ids: Vec<u64> = records
        .iter()
        .filter(|r| r["dir"] == "vehicle")
        .map(|r| r["msgid"].as_u64().unwrap())
        .collect();
    let ours_ids: Vec<u64> = theirs_vehicle
        .iter()
        .map(|f| u64::from(f.message.message_id()))
        .collect();
    assert_eq!(vehicle_ids, ours_ids);
}

/// Mean of `f` over the truth records in [from, to] (ns).
fn mean(truth: &[Truth], from: u64, to: u64, f: impl Fn(&Truth) -> f64) -> f64 {
    let w: Vec<f64> = truth
        .iter()
        .filter(|t| (from..=to).contains(&t.mono_ns))
        .map(f)
        .collect();
    assert!(w.len() > 50, "truth records in the window: {}", w.len());
    w.iter().sum::<f64>() / w.len() as f64
}

#[test]
fn mavsdk_flies_the_px4_emulator_four_offboard_legs_within_ten_percent_and_lands() {
    let emu = Emu::start(&[]);
    let (status, lines) = run_python(
        "mavsdk_fly.py",
        &[emu.port.to_string()],
        Duration::from_secs(150),
    );
    let truth = read_truth(&emu.truth_log);
    assert!(status.success(), "mavsdk_fly.py: {status}");
    let connected = result_line(&lines, "connected").expect("connected");
    assert!(
        connected["autopilot"].to_ascii_lowercase().contains("px4"),
        "{connected:?}"
    );
    assert_eq!(
        result_line(&lines, "param")
            .unwrap()
            .get("COM_OF_LOSS_T")
            .map(String::as_str),
        Some("1.00")
    );
    // MIS_TAKEOFF_ALT set by MAVSDK's set_takeoff_altitude, then flown.
    let took_off = result_line(&lines, "took_off").expect("took off");
    let t_ns: u64 = took_off["t_ns"].parse().unwrap();
    let at = truth.iter().rev().find(|t| t.mono_ns <= t_ns).unwrap();
    println!(
        "took off: truth altitude {:.3} m, mode {}",
        at.position_m[2], at.mode
    );
    assert!((at.position_m[2] - 3.0).abs() < 0.15, "{at:?}");

    let legs: Vec<HashMap<String, String>> = lines
        .iter()
        .filter(|l| l.starts_with("RESULT leg="))
        .map(|l| {
            l["RESULT ".len()..]
                .split_whitespace()
                .filter_map(|w| w.split_once('='))
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect()
        })
        .collect();
    assert_eq!(legs.len(), 4, "four legs");
    for leg in &legs {
        let g = |k: &str| leg[k].parse::<f64>().unwrap();
        let (from, to) = (g("from_ns") as u64, g("to_ns") as u64);
        // The set-point in the heading frame (FLU) and the yaw rate (counter-clockwise).
        let want = [
            g("forward"),
            -g("right"),
            -g("down"),
            -g("yawspeed_deg_s").to_radians(),
        ];
        let got = [
            mean(&truth, from, to, |t| t.heading_velocity()[0]),
            mean(&truth, from, to, |t| t.heading_velocity()[1]),
            mean(&truth, from, to, |t| t.heading_velocity()[2]),
            mean(&truth, from, to, |t| t.yaw_rate_rad_s),
        ];
        let speed = want[..3].iter().map(|v| v * v).sum::<f64>().sqrt();
        println!(
            "leg {}: set-point forward {:.2} left {:.2} up {:.2} m/s, yaw rate {:.3} rad/s; \
             truth {:.3} {:.3} {:.3} m/s, {:.3} rad/s",
            leg["leg"], want[0], want[1], want[2], want[3], got[0], got[1], got[2], got[3]
        );
        for i in 0..4 {
            if want[i] != 0.0 {
                assert!(
                    (got[i] - want[i]).abs() <= 0.1 * want[i].abs(),
                    "leg {}: axis {i} {:.3} vs set-point {:.3}",
                    leg["leg"],
                    got[i],
                    want[i]
                );
            } else {
                let limit = if i < 3 { 0.1 * speed } else { 0.02 };
                assert!(
                    got[i].abs() <= limit,
                    "leg {}: axis {i} {:.3}, set-point 0",
                    leg["leg"],
                    got[i]
                );
            }
        }
        // MAVSDK's own velocity (NED) against the truth in the same window.
        let truth_ned = [
            mean(&truth, from, to, |t| t.velocity_m_s[0]),
            mean(&truth, from, to, |t| -t.velocity_m_s[1]),
            mean(&truth, from, to, |t| -t.velocity_m_s[2]),
        ];
        let mavsdk = [g("mavsdk_vn"), g("mavsdk_ve"), g("mavsdk_vd")];
        println!(
            "leg {}: MAVSDK NED {mavsdk:?}, truth NED {truth_ned:?}",
            leg["leg"]
        );
        assert!(g("mavsdk_samples") >= 10.0);
        for i in 0..3 {
            assert!(
                (mavsdk[i] - truth_ned[i]).abs() < 0.05,
                "leg {}: MAVSDK {mavsdk:?} truth {truth_ned:?}",
                leg["leg"]
            );
        }
        assert_eq!(leg["mode"], "OFFBOARD");
        assert!(
            truth
                .iter()
                .filter(|t| (from..=to).contains(&t.mono_ns))
                .all(|t| t.mode == "OFFBOARD"),
            "OFFBOARD throughout the leg"
        );
    }
    result_line(&lines, "disarmed").expect("landed and disarmed");
    let last = truth.last().unwrap();
    assert!(!last.armed && last.flying_state == "Landed", "{last:?}");
    assert!(last.position_m[2].abs() < 0.01, "{last:?}");
    println!(
        "emulator counts: setpoints {} ignored {}, commands {} refused {}, params set {}",
        last.count("setpoints"),
        last.count("setpoints_ignored"),
        last.count("commands"),
        last.count("refused"),
        last.count("params_set"),
    );
    assert_eq!(
        last.count("setpoints_ignored"),
        0,
        "MAVSDK's set-points all flown"
    );
    assert_eq!(last.count("failsafes"), 0);
    assert!(last.count("params_set") >= 1, "MIS_TAKEOFF_ALT");
}
