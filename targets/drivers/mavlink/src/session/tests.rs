//! The session against a scripted vehicle, message by message, on a manual clock.

use super::*;
use crate::autopilot::px4;
use crate::codec::dialect::{
    MavVtolState, ATTITUDE_DATA, COMMAND_ACK_DATA, EXTENDED_SYS_STATE_DATA, LOCAL_POSITION_NED_DATA,
};
use mavlink::{MavHeader, MavlinkVersion};

const MS: u64 = 1_000_000;

fn config() -> MavlinkLinkConfig {
    MavlinkLinkConfig::with_connection("udpout:127.0.0.1:14580").unwrap()
}

fn from(system_id: u32, component_id: u8, message: MavMessage) -> Frame {
    Frame {
        header: MavHeader {
            system_id,
            component_id,
            sequence: 0,
        },
        message,
        signed: false,
        version: MavlinkVersion::V2,
    }
}

fn heartbeat(autopilot: MavAutopilot, custom_mode: u32, armed: bool) -> MavMessage {
    let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    if armed {
        base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot,
        base_mode,
        system_status: if armed {
            MavState::MAV_STATE_ACTIVE
        } else {
            MavState::MAV_STATE_STANDBY
        },
        mavlink_version: 3,
    })
}

fn px4_heartbeat(custom_mode: u32, armed: bool) -> Frame {
    from(
        1,
        1,
        heartbeat(MavAutopilot::MAV_AUTOPILOT_PX4, custom_mode, armed),
    )
}

fn ack(command: MavCmd, result: MavResult) -> Frame {
    from(
        1,
        1,
        MavMessage::COMMAND_ACK(COMMAND_ACK_DATA { command, result }),
    )
}

fn commands(out: &[MavMessage]) -> Vec<(MavCmd, u8, f32)> {
    out.iter()
        .filter_map(|m| match m {
            MavMessage::COMMAND_LONG(c) => Some((c.command, c.confirmation, c.param1)),
            _ => None,
        })
        .collect()
}

fn setpoints(out: &[MavMessage]) -> Vec<SET_POSITION_TARGET_LOCAL_NED_DATA> {
    out.iter()
        .filter_map(|m| match m {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) => Some(s.clone()),
            _ => None,
        })
        .collect()
}

/// A session that found a PX4 vehicle at t = 0 and answered its stream requests.
fn connected() -> Session {
    let mut s = Session::new(&config());
    s.handle(0, &px4_heartbeat(px4::AUTO_LOITER, false));
    let mut out = Vec::new();
    for _ in 0..4 {
        s.poll(0, &mut out);
        s.handle(
            0,
            &ack(
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                MavResult::MAV_RESULT_ACCEPTED,
            ),
        );
    }
    s.handle(
        0,
        &ack(
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            MavResult::MAV_RESULT_ACCEPTED,
        ),
    );
    s.take_events();
    s
}

#[test]
fn heartbeats_go_out_at_1_hz_and_the_vehicle_is_found_lost_and_restored() {
    let mut s = Session::new(&config());
    let mut out = Vec::new();
    s.poll(0, &mut out);
    match &out[..] {
        [MavMessage::HEARTBEAT(h)] => {
            assert_eq!(h.mavtype, MavType::MAV_TYPE_ONBOARD_CONTROLLER);
            assert_eq!(h.autopilot, MavAutopilot::MAV_AUTOPILOT_INVALID);
        }
        other => panic!("{other:?}"),
    }
    out.clear();
    s.poll(500 * MS, &mut out);
    assert!(
        out.is_empty(),
        "nothing before a second, no vehicle: {out:?}"
    );
    // A ground station's heartbeat is not the vehicle.
    s.handle(
        600 * MS,
        &from(255, 190, {
            let MavMessage::HEARTBEAT(mut h) =
                heartbeat(MavAutopilot::MAV_AUTOPILOT_INVALID, 0, false)
            else {
                unreachable!()
            };
            h.mavtype = MavType::MAV_TYPE_GCS;
            MavMessage::HEARTBEAT(h)
        }),
    );
    assert!(s.status().ids.is_none());
    s.handle(700 * MS, &px4_heartbeat(px4::POSCTL, false));
    assert_eq!(
        s.take_events(),
        [
            LinkEvent::VehicleFound {
                system_id: 1,
                component_id: 1,
                autopilot: Autopilot::Px4
            },
            LinkEvent::ModeChanged {
                from: 0,
                to: px4::POSCTL
            }
        ]
    );
    assert!(s.status().link_up);
    assert_eq!(s.status().mode_name(), "POSCTL");
    // The streams are asked for, one SET_MESSAGE_INTERVAL at a time.
    out.clear();
    s.poll(1000 * MS, &mut out);
    assert_eq!(
        commands(&out),
        [
            (MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, 0, 331.0),
            (MavCmd::MAV_CMD_REQUEST_MESSAGE, 0, 242.0)
        ]
    );
    // 1.5 s of silence is still up; past it, lost.
    out.clear();
    s.poll(2200 * MS, &mut out);
    assert!(s.status().link_up);
    s.poll(2201 * MS, &mut out);
    assert!(!s.status().link_up);
    assert!(s.take_events().contains(&LinkEvent::Lost {
        silent_ns: 1501 * MS
    }));
    s.handle(3000 * MS, &px4_heartbeat(px4::AUTO_LOITER, false));
    assert_eq!(
        s.take_events()[0],
        LinkEvent::Restored { down_ns: 2300 * MS }
    );
    assert_eq!(s.status().link_losses, 1);
}

#[test]
fn commands_are_retried_then_end_with_their_named_result() {
    let mut s = connected();
    let mut out = Vec::new();
    s.command(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    s.poll(10 * MS, &mut out);
    assert_eq!(
        commands(&out),
        [(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 0, 1.0)]
    );
    out.clear();
    s.poll(400 * MS, &mut out);
    assert!(commands(&out).is_empty(), "not before the retry interval");
    s.poll(510 * MS, &mut out);
    assert_eq!(
        commands(&out),
        [(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1, 1.0)]
    );
    assert_eq!(
        s.outcome(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM),
        Some(CommandOutcome::Pending)
    );
    s.handle(
        520 * MS,
        &ack(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            MavResult::MAV_RESULT_DENIED,
        ),
    );
    assert_eq!(
        s.outcome(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM),
        Some(CommandOutcome::Done(MavResult::MAV_RESULT_DENIED))
    );
    assert_eq!(
        s.take_events(),
        [LinkEvent::CommandResult {
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            result: MavResult::MAV_RESULT_DENIED
        }]
    );
    assert_eq!(
        crate::autopilot::result_name(MavResult::MAV_RESULT_DENIED),
        "DENIED"
    );
    // IN_PROGRESS: no resend, then the final result.
    out.clear();
    s.command(MavCmd::MAV_CMD_NAV_TAKEOFF, [f32::NAN; 7]);
    s.poll(600 * MS, &mut out);
    s.handle(
        610 * MS,
        &ack(
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            MavResult::MAV_RESULT_IN_PROGRESS,
        ),
    );
    out.clear();
    s.poll(2000 * MS, &mut out);
    assert!(commands(&out).is_empty());
    assert_eq!(
        s.outcome(MavCmd::MAV_CMD_NAV_TAKEOFF),
        Some(CommandOutcome::InProgress)
    );
    s.handle(
        2100 * MS,
        &ack(MavCmd::MAV_CMD_NAV_TAKEOFF, MavResult::MAV_RESULT_ACCEPTED),
    );
    assert_eq!(
        s.outcome(MavCmd::MAV_CMD_NAV_TAKEOFF),
        Some(CommandOutcome::Done(MavResult::MAV_RESULT_ACCEPTED))
    );
    // No answer at all: 1 + 4 retries, then timed out.
    s.command(MavCmd::MAV_CMD_NAV_LAND, [0.0; 7]);
    let mut sent = 0;
    for i in 0..10 {
        out.clear();
        s.poll(3000 * MS + i * 500 * MS, &mut out);
        sent += commands(&out).len();
    }
    assert_eq!(sent, 5);
    assert_eq!(
        s.outcome(MavCmd::MAV_CMD_NAV_LAND),
        Some(CommandOutcome::TimedOut)
    );
    assert!(s.take_events().contains(&LinkEvent::CommandTimedOut {
        command: MavCmd::MAV_CMD_NAV_LAND
    }));
}

#[test]
fn setpoints_are_body_ned_velocity_and_yaw_rate_streamed_and_zero_when_stale() {
    let mut s = connected();
    let mut out = Vec::new();
    s.set_setpoint(0, Some([0.5, 0.2, 0.1, 0.3]), &mut out);
    assert!(out.is_empty(), "not streaming yet");
    s.set_streaming(true);
    s.set_setpoint(10 * MS, Some([0.5, 0.2, 0.1, 0.3]), &mut out);
    let sp = setpoints(&out);
    assert_eq!(sp.len(), 1);
    let p = &sp[0];
    assert_eq!(p.type_mask.bits(), 0x05C7);
    assert_eq!(p.type_mask, VELOCITY_YAW_RATE_MASK);
    #[allow(deprecated)]
    let body_ned = MavFrame::MAV_FRAME_BODY_NED;
    assert_eq!(p.coordinate_frame, body_ned);
    assert_eq!((p.target_system, p.target_component), (1, 1));
    // FLU forward, left, up, counter-clockwise -> forward, -right, -down, -clockwise.
    assert_eq!([p.vx, p.vy, p.vz, p.yaw_rate], [0.5, -0.2, -0.1, -0.3]);
    // The stream keeps the period: nothing new within 50 ms, then the same set-point.
    out.clear();
    s.poll(40 * MS, &mut out);
    assert!(setpoints(&out).is_empty());
    s.poll(60 * MS, &mut out);
    assert_eq!(setpoints(&out)[0].vx, 0.5);
    // Older than 200 ms: zero.
    out.clear();
    s.poll(300 * MS, &mut out);
    let z = setpoints(&out)[0].clone();
    assert_eq!([z.vx, z.vy, z.vz, z.yaw_rate], [0.0; 4]);
    // Hold (None) is zero at once.
    out.clear();
    s.set_setpoint(310 * MS, None, &mut out);
    assert_eq!(setpoints(&out)[0].vx, 0.0);
    assert!(s.status().zero_setpoints_sent >= 2);
    // The safety limits: 2 m/s forward becomes 1 m/s.
    out.clear();
    s.set_setpoint(320 * MS, Some([2.0, 0.0, 0.0, 0.0]), &mut out);
    assert_eq!(setpoints(&out)[0].vx, 1.0);
    assert_eq!(s.status().limited, 1);
}

#[test]
fn flags_follow_armed_in_air_and_the_servos_mode() {
    let mut s = connected();
    let t = 100 * MS;
    s.handle(
        t,
        &from(
            1,
            1,
            MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: 100,
                x: 1.0,
                y: 2.0,
                z: -0.0,
                vx: 0.0,
                vy: 0.0,
                vz: 0.0,
            }),
        ),
    );
    s.handle(
        t,
        &from(
            1,
            1,
            MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: 100,
                roll: 0.0,
                pitch: 0.0,
                yaw: 0.0,
                rollspeed: 0.0,
                pitchspeed: 0.0,
                yawspeed: 0.0,
            }),
        ),
    );
    let f = s.state(t).unwrap().flags;
    assert_eq!(f, vehicle_flags::POSE_VALID | vehicle_flags::LINK_UP);
    s.handle(t, &px4_heartbeat(px4::OFFBOARD, true));
    assert!(s.take_events().contains(&LinkEvent::Armed(true)));
    s.handle(
        t,
        &from(
            1,
            1,
            MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                landed_state: MavLandedState::MAV_LANDED_STATE_IN_AIR,
            }),
        ),
    );
    let f = s.state(t).unwrap().flags;
    assert_eq!(f & vehicle_flags::FLYING, vehicle_flags::FLYING);
    // Out of OFFBOARD (a failsafe's Hold): not the servo's to fly.
    s.handle(t, &px4_heartbeat(px4::AUTO_LOITER, true));
    assert_eq!(s.state(t).unwrap().flags & vehicle_flags::FLYING, 0);
    // Messages from another system are ignored.
    s.handle(
        t,
        &from(
            7,
            1,
            MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                landed_state: MavLandedState::MAV_LANDED_STATE_ON_GROUND,
            }),
        ),
    );
    assert_eq!(
        s.status().landed_state,
        Some(MavLandedState::MAV_LANDED_STATE_IN_AIR)
    );
}

#[test]
fn an_ardupilot_vehicle_is_flown_in_guided() {
    let mut s = Session::new(&config());
    s.handle(
        0,
        &from(
            1,
            1,
            heartbeat(MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA, 4, true),
        ),
    );
    let st = s.status();
    assert_eq!(st.autopilot, Some(Autopilot::ArduPilot));
    assert!(st.in_control_mode());
    assert_eq!(st.mode_name(), "GUIDED");
    // Without EXTENDED_SYS_STATE, armed and ACTIVE counts as airborne.
    assert!(st.in_air());
}

#[test]
fn the_limits_scale_clamp_and_stop_the_climb_at_the_ceiling() {
    let safety = config().safety;
    assert_eq!(
        limit([0.6, 0.8, 0.0, 0.0], &safety, None),
        [0.6, 0.8, 0.0, 0.0]
    );
    let l = limit([3.0, 4.0, 2.0, -3.0], &safety, None);
    assert!((l[0] - 0.6).abs() < 1e-12 && (l[1] - 0.8).abs() < 1e-12);
    assert_eq!((l[2], l[3]), (0.5, -0.5));
    assert!((limit([0.0, 0.0, 0.5, 0.0], &safety, Some(9.8))[2] - 0.2).abs() < 1e-9);
    assert_eq!(limit([0.0, 0.0, 0.5, 0.0], &safety, Some(10.5))[2], 0.0);
    assert_eq!(limit([0.0, 0.0, -0.5, 0.0], &safety, Some(10.5))[2], -0.5);
}
