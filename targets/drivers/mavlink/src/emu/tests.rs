//! The emulated autopilot's rules, driven message by message on model time.

use super::*;
use crate::codec::dialect::{MavAutopilot, MavModeFlag};

const DT: f64 = 0.01;

fn cmd(command: MavCmd, params: [f32; 7]) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: params[0],
        param2: params[1],
        param3: params[2],
        param4: params[3],
        param5: params[4],
        param6: params[5],
        param7: params[6],
        command,
        target_system: 1,
        target_component: 1,
        confirmation: 0,
    })
}

fn result(v: &mut Vehicle, m: MavMessage) -> MavResult {
    let mut out = Vec::new();
    v.handle(&m, &mut out);
    out.iter()
        .find_map(|m| match m {
            MavMessage::COMMAND_ACK(a) => Some(a.result),
            _ => None,
        })
        .expect("an ack")
}

fn arm(v: &mut Vehicle) -> MavResult {
    result(
        v,
        cmd(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ),
    )
}

fn set_mode(v: &mut Vehicle, mode: u32) -> MavResult {
    let [p1, p2, p3] = v.config().autopilot.set_mode_params(mode);
    result(
        v,
        cmd(
            MavCmd::MAV_CMD_DO_SET_MODE,
            [p1, p2, p3, 0.0, 0.0, 0.0, 0.0],
        ),
    )
}

fn velocity(v: &mut Vehicle, sp: [f32; 4]) {
    let mut out = Vec::new();
    #[allow(deprecated)]
    v.handle(
        &MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: 0,
            x: 0.0,
            y: 0.0,
            z: 0.0,
            vx: sp[0],
            vy: sp[1],
            vz: sp[2],
            afx: 0.0,
            afy: 0.0,
            afz: 0.0,
            yaw: 0.0,
            yaw_rate: sp[3],
            type_mask: crate::session::VELOCITY_YAW_RATE_MASK,
            target_system: 1,
            target_component: 1,
            coordinate_frame: MavFrame::MAV_FRAME_BODY_NED,
        }),
        &mut out,
    );
}

fn texts(v: &mut Vehicle) -> String {
    v.take_texts()
        .iter()
        .filter_map(|m| match m {
            MavMessage::STATUSTEXT(t) => t.text.to_str().ok().map(str::to_string),
            _ => None,
        })
        .collect::<Vec<_>>()
        .join("\n")
}

fn run(v: &mut Vehicle, seconds: f64, mut each: impl FnMut(&mut Vehicle)) {
    for _ in 0..(seconds / DT).round() as usize {
        each(v);
        v.step(DT);
    }
}

fn px4(yaw_nwu: f64) -> Vehicle {
    Vehicle::new(
        EmuConfig::default(),
        ModelParams::default(),
        [0.0; 3],
        yaw_nwu,
        100.0,
    )
}

fn ardupilot() -> Vehicle {
    let config = EmuConfig {
        autopilot: Autopilot::ArduPilot,
        ..EmuConfig::default()
    };
    Vehicle::new(config, ModelParams::default(), [0.0; 3], 0.0, 100.0)
}

/// A PX4 vehicle hovering in Hold after its take-off.
fn px4_airborne(yaw_nwu: f64) -> Vehicle {
    let mut v = px4(yaw_nwu);
    assert_eq!(arm(&mut v), MavResult::MAV_RESULT_ACCEPTED);
    let r = result(&mut v, cmd(MavCmd::MAV_CMD_NAV_TAKEOFF, [f32::NAN; 7]));
    assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(v.custom_mode(), px4::AUTO_TAKEOFF);
    run(&mut v, 8.0, |_| {});
    v
}

#[test]
fn px4_takes_off_to_its_takeoff_altitude_and_holds() {
    let v = px4_airborne(0.0);
    assert_eq!(v.mode_name(), "AUTO_LOITER");
    assert!(v.flying_state().is_airborne());
    assert!((v.pose().position_m[2] - 2.5).abs() < 0.3, "{:?}", v.pose());
    let MavMessage::HEARTBEAT(h) = v.heartbeat() else {
        unreachable!()
    };
    assert_eq!(h.autopilot, MavAutopilot::MAV_AUTOPILOT_PX4);
    assert!(h
        .base_mode
        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
}

#[test]
fn px4_refuses_offboard_without_a_setpoint_stream_then_flies_body_velocity() {
    // Heading west (+90 deg counter-clockwise from north).
    let mut v = px4_airborne(std::f64::consts::FRAC_PI_2);
    assert_eq!(
        set_mode(&mut v, px4::OFFBOARD),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );
    assert!(texts(&mut v).contains("Offboard is currently not available"));
    // Forward 1 m/s, right 0.5 m/s (BODY_NED), for 6 s at 20 Hz.
    velocity(&mut v, [1.0, 0.5, 0.0, 0.0]);
    assert_eq!(
        set_mode(&mut v, px4::OFFBOARD),
        MavResult::MAV_RESULT_ACCEPTED
    );
    let mut k = 0;
    run(&mut v, 6.0, |v| {
        if k % 5 == 0 {
            velocity(v, [1.0, 0.5, 0.0, 0.0]);
        }
        k += 1;
    });
    // Forward is west (+y in NWU), right is north (+x).
    let vel = v.pose().velocity_m_s;
    assert!(
        (vel[1] - 1.0).abs() < 0.1 && (vel[0] - 0.5).abs() < 0.05,
        "{vel:?}"
    );
    assert_eq!(v.counts().setpoints, 1 + 120);
    // Up and a yaw rate: climbs, turns clockwise (negative FLU yaw rate).
    run(&mut v, 2.0, |v| velocity(v, [0.0, 0.0, -0.5, 0.3]));
    let p = v.pose();
    assert!((p.velocity_m_s[2] - 0.5).abs() < 0.05, "{p:?}");
    assert!((p.yaw_rate + 0.3).abs() < 0.03, "{p:?}");
}

#[test]
fn px4_offboard_loss_fails_safe_to_hold() {
    let mut v = px4_airborne(0.0);
    velocity(&mut v, [1.0, 0.0, 0.0, 0.0]);
    set_mode(&mut v, px4::OFFBOARD);
    run(&mut v, 2.0, |v| velocity(v, [1.0, 0.0, 0.0, 0.0]));
    assert_eq!(v.mode_name(), "OFFBOARD");
    // The stream stops: within COM_OF_LOSS_T (1 s) and a step, Hold.
    run(&mut v, 1.0, |_| {});
    assert_eq!(v.mode_name(), "OFFBOARD");
    run(&mut v, 0.05, |_| {});
    assert_eq!(v.mode_name(), "AUTO_LOITER");
    assert_eq!(v.counts().failsafes, 1);
    assert!(texts(&mut v).contains("offboard signal lost"));
    run(&mut v, 4.0, |_| {});
    assert!(
        v.pose().velocity_m_s[0].abs() < 0.05,
        "holds: {:?}",
        v.pose()
    );
    // Set-points while in Hold are not flown.
    run(&mut v, 1.0, |v| velocity(v, [1.0, 0.0, 0.0, 0.0]));
    assert!(v.pose().velocity_m_s[0].abs() < 0.05);
}

#[test]
fn px4_arming_and_landing_rules() {
    let mut v = px4(0.0);
    assert_eq!(
        set_mode(&mut v, px4::AUTO_LAND),
        MavResult::MAV_RESULT_DENIED,
        "on the ground"
    );
    let r = result(&mut v, cmd(MavCmd::MAV_CMD_NAV_TAKEOFF, [f32::NAN; 7]));
    assert_eq!(r, MavResult::MAV_RESULT_DENIED, "disarmed");
    assert_eq!(arm(&mut v), MavResult::MAV_RESULT_ACCEPTED);
    // Armed on the ground for 10 s without a take-off: disarms.
    run(&mut v, 10.1, |_| {});
    assert!(!v.armed());
    let mut v = px4_airborne(0.0);
    assert_eq!(
        result(&mut v, cmd(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [0.0; 7])),
        MavResult::MAV_RESULT_DENIED,
        "no disarming in the air"
    );
    let r = result(&mut v, cmd(MavCmd::MAV_CMD_NAV_LAND, [0.0; 7]));
    assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(v.mode_name(), "AUTO_LAND");
    run(&mut v, 8.0, |_| {});
    assert_eq!(v.flying_state(), FlyingState::Landed);
    assert!(!v.armed(), "disarmed 2 s after touch-down");
    assert_eq!(v.mode_name(), "AUTO_LOITER");
    let unknown = result(&mut v, cmd(MavCmd::MAV_CMD_DO_REPOSITION, [0.0; 7]));
    assert_eq!(unknown, MavResult::MAV_RESULT_UNSUPPORTED);
}

#[test]
fn ardupilot_takes_off_in_guided_and_stops_after_its_guided_timeout() {
    let mut v = ardupilot();
    assert_eq!(v.mode_name(), "STABILIZE");
    assert_eq!(arm(&mut v), MavResult::MAV_RESULT_ACCEPTED);
    let takeoff = cmd(
        MavCmd::MAV_CMD_NAV_TAKEOFF,
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 3.0],
    );
    assert_eq!(
        result(&mut v, takeoff.clone()),
        MavResult::MAV_RESULT_FAILED,
        "not GUIDED"
    );
    assert_eq!(
        set_mode(&mut v, 4),
        MavResult::MAV_RESULT_ACCEPTED,
        "GUIDED needs no stream"
    );
    assert_eq!(result(&mut v, takeoff), MavResult::MAV_RESULT_ACCEPTED);
    run(&mut v, 9.0, |_| {});
    assert_eq!(v.mode_name(), "GUIDED");
    assert!((v.pose().position_m[2] - 3.0).abs() < 0.3, "{:?}", v.pose());
    // One set-point, then silence: flown for 3 s, then a stop, still GUIDED.
    velocity(&mut v, [1.0, 0.0, 0.0, 0.0]);
    run(&mut v, 2.9, |_| {});
    assert!(v.pose().velocity_m_s[0] > 0.8, "{:?}", v.pose());
    run(&mut v, 4.0, |_| {});
    assert!(v.pose().velocity_m_s[0].abs() < 0.05, "{:?}", v.pose());
    assert_eq!(v.mode_name(), "GUIDED");
    assert_eq!(v.counts().failsafes, 1);
    // LAND lands and disarms; ArduPilot stays in LAND.
    assert_eq!(set_mode(&mut v, 9), MavResult::MAV_RESULT_ACCEPTED);
    run(&mut v, 10.0, |_| {});
    assert!(!v.armed());
    assert_eq!(v.mode_name(), "LAND");
}

#[test]
fn setpoints_with_other_masks_or_frames_are_ignored() {
    let mut v = px4_airborne(0.0);
    let mut out = Vec::new();
    let mut bad = SET_POSITION_TARGET_LOCAL_NED_DATA {
        type_mask: PositionTargetTypemask::empty(),
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        vx: 1.0,
        ..Default::default()
    };
    v.handle(
        &MavMessage::SET_POSITION_TARGET_LOCAL_NED(bad.clone()),
        &mut out,
    );
    bad.type_mask = crate::session::VELOCITY_YAW_RATE_MASK;
    bad.coordinate_frame = MavFrame::MAV_FRAME_GLOBAL;
    v.handle(
        &MavMessage::SET_POSITION_TARGET_LOCAL_NED(bad.clone()),
        &mut out,
    );
    bad.coordinate_frame = MavFrame::MAV_FRAME_LOCAL_NED;
    bad.target_system = 9;
    v.handle(
        &MavMessage::SET_POSITION_TARGET_LOCAL_NED(bad.clone()),
        &mut out,
    );
    assert_eq!(v.counts().setpoints_ignored, 3);
    assert_eq!(v.counts().setpoints, 0);
}

#[test]
fn streams_follow_set_message_interval() {
    let mut v = px4(0.0);
    let count = |v: &mut Vehicle, id: u32| {
        let mut n = 0;
        for _ in 0..100 {
            let mut out = Vec::new();
            v.telemetry(&mut out);
            n += out.iter().filter(|m| m.message_id() == id).count();
            v.step(DT);
        }
        n
    };
    use mavlink::Message as _;
    assert_eq!(count(&mut v, 32), 50, "LOCAL_POSITION_NED at 50 Hz");
    assert_eq!(count(&mut v, 0), 1, "HEARTBEAT at 1 Hz");
    let r = result(
        &mut v,
        cmd(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [32.0, 100_000.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ),
    );
    assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(count(&mut v, 32), 10);
    let off = cmd(
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [331.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(result(&mut v, off), MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(count(&mut v, 331), 0);
    let unknown = cmd(
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [9999.0, 1000.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(result(&mut v, unknown), MavResult::MAV_RESULT_UNSUPPORTED);
    let version = cmd(
        MavCmd::MAV_CMD_REQUEST_MESSAGE,
        [148.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    let mut out = Vec::new();
    v.handle(&version, &mut out);
    assert!(
        matches!(out[0], MavMessage::AUTOPILOT_VERSION(_)),
        "{out:?}"
    );
}
