//! The link against a scripted vehicle over loopback UDP: each step waits for the
//! message it expects, so the test is deterministic up to the socket.

mod common;

use std::time::Duration;

use common::{clock, link_config, signing, Peer};
use crossvs_mavlink::autopilot::px4;
use crossvs_mavlink::codec::dialect::{
    MavAutopilot, MavCmd, MavLandedState, MavModeFlag, MavResult, MavState, MavType, MavVtolState,
    ATTITUDE_DATA, COMMAND_ACK_DATA, EXTENDED_SYS_STATE_DATA, HEARTBEAT_DATA,
    LOCAL_POSITION_NED_DATA,
};
use crossvs_mavlink::codec::{MavMessage, SigningKey};
use crossvs_mavlink::link::{MavlinkError, MavlinkLink};
use crossvs_mavlink::session::VELOCITY_YAW_RATE_MASK;
use shm_schemas::vehicle_flags;

const S: Duration = Duration::from_secs(3);

fn heartbeat(custom_mode: u32, armed: bool) -> MavMessage {
    let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    if armed {
        base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode,
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// The peer answers the link's first heartbeat with its own, on another thread while
/// `connect` waits; returns the link and the peer.
fn connect(
    key: Option<SigningKey>,
    edit: impl FnOnce(&mut crossvs_config::mavlink::MavlinkLinkToml),
) -> (MavlinkLink, Peer) {
    let mut peer = Peer::new(key);
    let config = link_config(peer.addr(), edit);
    let answer = std::thread::spawn(move || {
        let hb = peer.recv_until(S, |f| matches!(f.message, MavMessage::HEARTBEAT(_)));
        let hb = hb.expect("the link's heartbeat");
        assert_eq!((hb.header.system_id, hb.header.component_id), (1, 191));
        peer.send(&heartbeat(px4::AUTO_LOITER, false));
        peer
    });
    let link = MavlinkLink::connect(&config, clock()).expect("connect");
    (link, answer.join().unwrap())
}

#[test]
fn the_link_finds_the_vehicle_asks_for_streams_and_reads_odometry() {
    let (link, mut peer) = connect(None, |_| {});
    let st = link.status();
    assert!(st.vehicle.link_up);
    assert_eq!(st.vehicle.mode_name(), "AUTO_LOITER");
    // It asks for ODOMETRY first (auto), as a COMMAND_LONG to the vehicle.
    let ask = peer
        .recv_until(S, |f| matches!(&f.message, MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL))
        .expect("SET_MESSAGE_INTERVAL");
    let MavMessage::COMMAND_LONG(c) = ask.message else {
        unreachable!()
    };
    assert_eq!(
        (c.param1, c.param2, c.target_system, c.target_component),
        (331.0, 20_000.0, 1, 1)
    );
    // LOCAL_POSITION_NED + ATTITUDE become odometry, FLU at the first sample.
    peer.send(&MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        time_boot_ms: 5_000,
        x: 1.0,
        y: 2.0,
        z: -3.0,
        vx: 0.0,
        vy: 1.0,
        vz: 0.0,
    }));
    peer.send(&MavMessage::ATTITUDE(ATTITUDE_DATA {
        time_boot_ms: 5_000,
        roll: 0.0,
        pitch: 0.0,
        yaw: std::f32::consts::FRAC_PI_2,
        rollspeed: 0.0,
        pitchspeed: 0.0,
        yawspeed: 0.0,
    }));
    std::thread::sleep(Duration::from_millis(100));
    let s = link.state().expect("odometry");
    assert_eq!(s.flags, vehicle_flags::POSE_VALID | vehicle_flags::LINK_UP);
    assert!(
        (s.velocity_m_s[0] - 1.0).abs() < 1e-6,
        "east is forward: {s:?}"
    );
    assert!(s.time_ns > 0 && s.time_ns <= crossvs_clock::monotonic_ns());
    // Airborne in OFFBOARD: FLYING.
    peer.send(&heartbeat(px4::OFFBOARD, true));
    peer.send(&MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
        vtol_state: MavVtolState::MAV_VTOL_STATE_MC,
        landed_state: MavLandedState::MAV_LANDED_STATE_IN_AIR,
    }));
    std::thread::sleep(Duration::from_millis(100));
    assert_ne!(link.state().unwrap().flags & vehicle_flags::FLYING, 0);
}

#[test]
fn setpoints_stream_with_the_velocity_mask_and_refusals_are_named() {
    let (link, mut peer) = connect(None, |_| {});
    link.set_streaming(true);
    link.send_setpoint(Some([0.4, 0.3, -0.2, 0.1]), 42);
    let sp = peer
        .recv_until(
            S,
            |f| matches!(&f.message, MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) if s.vx != 0.0),
        )
        .expect("a set-point");
    let MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) = sp.message else {
        unreachable!()
    };
    assert_eq!(s.type_mask, VELOCITY_YAW_RATE_MASK);
    assert_eq!([s.vx, s.vy, s.vz, s.yaw_rate], [0.4, -0.3, 0.2, -0.1]);
    let d = link.last_delivery().expect("a delivery");
    assert_eq!(d.command_time_ns, 42);
    // Without new set-points the stream goes on at 20 Hz, zero after 200 ms.
    let t0 = std::time::Instant::now();
    peer.recv_until(
        S,
        |f| matches!(&f.message, MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) if s.vx == 0.0),
    )
    .expect("a zero set-point");
    assert!(
        t0.elapsed() < Duration::from_millis(400),
        "{:?}",
        t0.elapsed()
    );
    // A refusal comes back by name.
    let arm = std::thread::scope(|scope| {
        let h = scope.spawn(|| {
            link.command(
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                &|| false,
            )
        });
        peer.recv_until(S, |f| matches!(&f.message, MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM))
            .expect("the arm command");
        peer.send(&MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            result: MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
        }));
        h.join().unwrap()
    });
    match arm {
        Err(MavlinkError::Refused { command, result }) => {
            assert_eq!(command, "MAV_CMD_COMPONENT_ARM_DISARM");
            assert_eq!(result, "TEMPORARILY_REJECTED");
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn heartbeats_stopping_is_a_named_loss_and_garbage_is_counted() {
    let (link, mut peer) = connect(None, |t| t.heartbeat_timeout_s = 0.5);
    peer.send_raw(b"\xfd\x05garbage that is not mavlink");
    peer.send_raw(&[0u8; 300]);
    std::thread::sleep(Duration::from_millis(800));
    let st = link.status();
    assert!(!st.vehicle.link_up, "no heartbeat for 0.8 s");
    assert_eq!(st.vehicle.link_losses, 1);
    assert_eq!(st.decode.garbage_datagrams, 2);
    peer.send(&heartbeat(px4::AUTO_LOITER, false));
    std::thread::sleep(Duration::from_millis(100));
    assert!(link.status().vehicle.link_up, "restored");
}

#[test]
fn with_signing_unsigned_and_wrongly_signed_frames_are_refused_and_counted() {
    let file_key = |byte: u8| SigningKey {
        key: [byte; 32],
        link_id: 0,
        allow_unsigned: false,
    };
    let (link, mut peer) = connect(Some(file_key(0x5a)), |t| t.signing = Some(signing(0x5a)));
    // The link signs what it sends (the peer verifies, or it would not have answered).
    let hb = peer
        .recv_until(S, |f| matches!(f.message, MavMessage::HEARTBEAT(_)))
        .expect("a heartbeat");
    assert!(hb.signed);
    let mut plain = crossvs_mavlink::codec::Encoder::new(1, 1, None);
    let mut forged = crossvs_mavlink::codec::Encoder::new(1, 1, Some(file_key(0x11)));
    let mut b = Vec::new();
    plain.encode(&heartbeat(px4::OFFBOARD, true), &mut b);
    peer.send_raw(&b);
    b.clear();
    forged.encode(&heartbeat(px4::OFFBOARD, true), &mut b);
    peer.send_raw(&b);
    std::thread::sleep(Duration::from_millis(100));
    let st = link.status();
    assert_eq!(st.decode.unsigned_refused, 1);
    assert_eq!(st.decode.bad_signature, 1);
    assert!(!st.vehicle.armed, "neither was believed");
    // With another key, no heartbeat is believed: no vehicle.
    let mut peer = Peer::new(Some(file_key(0x5a)));
    let config = link_config(peer.addr(), |t| {
        t.connect_timeout_s = 1.0;
        t.signing = Some(signing(0x11));
    });
    let answer = std::thread::spawn(move || {
        for _ in 0..10 {
            if peer
                .recv_until(Duration::from_millis(200), |_| true)
                .is_some()
            {
                peer.send(&heartbeat(px4::AUTO_LOITER, false));
            }
        }
    });
    match MavlinkLink::connect(&config, clock()) {
        Err(MavlinkError::NoHeartbeat { .. }) => {}
        other => panic!("{other:?}"),
    }
    answer.join().unwrap();
}
