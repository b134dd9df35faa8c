//! The emulated autopilot's rules, driven message by message on model time.

use super::*;
use crate::codec::dialect::{
    MavAutopilot, MavModeFlag, MavParamType, MavSysStatusSensor, MISSION_CLEAR_ALL_DATA,
    MISSION_REQUEST_LIST_DATA, PARAM_REQUEST_LIST_DATA, PARAM_REQUEST_READ_DATA, PARAM_SET_DATA,
    PARAM_VALUE_DATA,
};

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
    v.handle(Source::default(), &m, &mut out);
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
        Source::default(),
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
        Source::default(),
        &MavMessage::SET_POSITION_TARGET_LOCAL_NED(bad.clone()),
        &mut out,
    );
    bad.type_mask = crate::session::VELOCITY_YAW_RATE_MASK;
    bad.coordinate_frame = MavFrame::MAV_FRAME_GLOBAL;
    v.handle(
        Source::default(),
        &MavMessage::SET_POSITION_TARGET_LOCAL_NED(bad.clone()),
        &mut out,
    );
    bad.coordinate_frame = MavFrame::MAV_FRAME_LOCAL_NED;
    bad.target_system = 9;
    v.handle(
        Source::default(),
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
    v.handle(Source::default(), &version, &mut out);
    assert!(
        matches!(out[0], MavMessage::AUTOPILOT_VERSION(_)),
        "{out:?}"
    );
}

fn param_messages(v: &mut Vehicle, m: MavMessage) -> Vec<PARAM_VALUE_DATA> {
    let mut out = Vec::new();
    v.handle(Source::default(), &m, &mut out);
    out.into_iter()
        .filter_map(|m| match m {
            MavMessage::PARAM_VALUE(p) => Some(p),
            _ => None,
        })
        .collect()
}

fn param_set(name: &str, kind: MavParamType, value: f32) -> MavMessage {
    MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: value,
        target_system: 1,
        target_component: 1,
        param_id: name.into(),
        param_type: kind,
    })
}

fn param_read(name: &str, index: i16) -> MavMessage {
    MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: index,
        target_system: 1,
        target_component: 1,
        param_id: name.into(),
    })
}

#[test]
fn px4_parameters_read_list_and_set_change_the_rules() {
    let mut v = px4(0.0);
    let list = param_messages(
        &mut v,
        MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
        }),
    );
    let names: Vec<&str> = list.iter().map(|p| p.param_id.to_str().unwrap()).collect();
    assert_eq!(names, Params::names(Autopilot::Px4));
    assert!(list
        .iter()
        .enumerate()
        .all(|(i, p)| usize::from(p.param_index) == i && usize::from(p.param_count) == list.len()));
    // By name and by index.
    let alt = param_messages(&mut v, param_read("MIS_TAKEOFF_ALT", -1));
    assert_eq!(alt.len(), 1);
    assert_eq!(alt[0].param_value, 2.5);
    assert_eq!(alt[0].param_type, MavParamType::MAV_PARAM_TYPE_REAL32);
    let by_index = param_messages(&mut v, param_read("", alt[0].param_index as i16));
    assert_eq!(by_index[0].param_id, alt[0].param_id);
    assert!(param_messages(&mut v, param_read("NO_SUCH_PARAM", -1)).is_empty());
    // An integer goes bytewise: the int32's bits in the float.
    let act = param_messages(&mut v, param_read("COM_OBL_RC_ACT", -1));
    assert_eq!(act[0].param_type, MavParamType::MAV_PARAM_TYPE_INT32);
    assert_eq!(act[0].param_value.to_bits(), 0);
    let sysid = param_messages(&mut v, param_read("MAV_SYS_ID", -1));
    assert_eq!(sysid[0].param_value.to_bits(), 1);

    // Set: the echo carries the new value; out of range or read only: the old one.
    let set = param_messages(
        &mut v,
        param_set("MIS_TAKEOFF_ALT", MavParamType::MAV_PARAM_TYPE_REAL32, 4.0),
    );
    assert_eq!(set[0].param_value, 4.0);
    assert_eq!(v.config().takeoff_altitude_m, 4.0);
    let refused = param_messages(
        &mut v,
        param_set("MIS_TAKEOFF_ALT", MavParamType::MAV_PARAM_TYPE_REAL32, -3.0),
    );
    assert_eq!(refused[0].param_value, 4.0);
    let read_only = param_messages(
        &mut v,
        param_set(
            "MAV_SYS_ID",
            MavParamType::MAV_PARAM_TYPE_INT32,
            f32::from_bits(7),
        ),
    );
    assert_eq!(read_only[0].param_value.to_bits(), 1);
    let not_emulated = param_messages(
        &mut v,
        param_set(
            "COM_OBL_RC_ACT",
            MavParamType::MAV_PARAM_TYPE_INT32,
            f32::from_bits(3),
        ),
    );
    assert_eq!(
        not_emulated[0].param_value.to_bits(),
        0,
        "Return is not emulated"
    );
    assert_eq!(v.counts().params_set, 1);
    assert_eq!(v.counts().params_refused, 3);
    // MIS_TAKEOFF_ALT is the take-off's altitude.
    assert_eq!(arm(&mut v), MavResult::MAV_RESULT_ACCEPTED);
    let r = result(&mut v, cmd(MavCmd::MAV_CMD_NAV_TAKEOFF, [f32::NAN; 7]));
    assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED);
    run(&mut v, 10.0, |_| {});
    assert!((v.pose().position_m[2] - 4.0).abs() < 0.1, "{:?}", v.pose());
}

#[test]
fn px4_offboard_loss_action_land_lands() {
    let mut v = px4_airborne(0.0);
    let set = param_messages(
        &mut v,
        param_set(
            "COM_OBL_RC_ACT",
            MavParamType::MAV_PARAM_TYPE_INT32,
            f32::from_bits(4),
        ),
    );
    assert_eq!(set[0].param_value.to_bits(), 4);
    assert_eq!(v.config().offboard_loss_action, OffboardLossAction::Land);
    velocity(&mut v, [0.5, 0.0, 0.0, 0.0]);
    set_mode(&mut v, px4::OFFBOARD);
    run(&mut v, 1.0, |v| velocity(v, [0.5, 0.0, 0.0, 0.0]));
    run(&mut v, 1.1, |_| {});
    assert_eq!(v.mode_name(), "AUTO_LAND");
    assert!(texts(&mut v).contains("offboard signal lost, landing"));
    run(&mut v, 15.0, |_| {});
    assert_eq!(v.flying_state(), FlyingState::Landed);
    assert!(!v.armed(), "disarmed after touch-down");
}

#[test]
fn ardupilot_parameters_cast_integers() {
    let mut v = ardupilot();
    let sysid = param_messages(&mut v, param_read("SYSID_THISMAV", -1));
    assert_eq!(sysid[0].param_value, 1.0, "C cast, not bytewise");
    assert_eq!(sysid[0].param_type, MavParamType::MAV_PARAM_TYPE_INT16);
    let set = param_messages(
        &mut v,
        param_set("GUID_TIMEOUT", MavParamType::MAV_PARAM_TYPE_REAL32, 1.5),
    );
    assert_eq!(set[0].param_value, 1.5);
    assert_eq!(v.config().guided_timeout_s, 1.5);
    assert!(param_messages(&mut v, param_read("COM_OF_LOSS_T", -1)).is_empty());
}

#[test]
fn missions_are_empty_and_the_prearm_check_follows_the_rules() {
    let mut v = px4(0.0);
    let mut out = Vec::new();
    let from = Source {
        system_id: 245,
        component_id: 190,
    };
    v.handle(
        from,
        &MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
        }),
        &mut out,
    );
    match &out[..] {
        [MavMessage::MISSION_COUNT(c)] => {
            assert_eq!(
                (c.count, c.target_system, c.target_component),
                (0, 245, 190)
            )
        }
        other => panic!("{other:?}"),
    }
    out.clear();
    v.handle(
        from,
        &MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
            target_system: 1,
            target_component: 1,
        }),
        &mut out,
    );
    assert!(
        matches!(&out[..], [MavMessage::MISSION_ACK(a)] if a.mavtype == MavMissionResult::MAV_MISSION_ACCEPTED)
    );
    // SYS_STATUS: the pre-arm check healthy in Hold on the ground, not in Land.
    let prearm = |v: &mut Vehicle| {
        let mut out = Vec::new();
        v.telemetry(&mut out);
        out.iter().find_map(|m| match m {
            MavMessage::SYS_STATUS(s) => Some(
                s.onboard_control_sensors_health
                    .contains(MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK),
            ),
            _ => None,
        })
    };
    assert_eq!(prearm(&mut v), Some(true));
    v.custom_mode = px4::AUTO_LAND;
    run(&mut v, 1.0, |_| {});
    assert_eq!(prearm(&mut v), Some(false));
}
