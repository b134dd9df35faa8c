//! Faults against the emulator, measured: the radio lost mid-flight (the emulator's
//! offboard-loss failsafe holds, the link says it is down, then comes back), the link
//! gone without a word (a killed servo: the failsafe again), forged commands refused,
//! garbage counted and dropped. Each prints its times (`fault ...` lines).

mod common;

use std::net::UdpSocket;
use std::time::{Duration, Instant};

use common::{clock, link_config, signing, Emu, Truth};
use crossvs_mavlink::codec::dialect::{MavCmd, COMMAND_LONG_DATA};
use crossvs_mavlink::codec::{Encoder, MavMessage, SigningKey};
use crossvs_mavlink::vehicle::MavlinkVehicle;
use crossvs_servo_host::{LinkError, VehicleLink};
use shm_schemas::{vehicle_flags, CommandFrame, VelocityCommand};

fn send(vehicle: &mut MavlinkVehicle, v: [f64; 3]) -> Result<(), LinkError> {
    let now = crossvs_clock::monotonic_ns();
    vehicle.send(&VelocityCommand::new(now, CommandFrame::Body, v, [0.0; 3]))
}

/// Flies forward at 0.5 m/s for 3 s (the state at 30 Hz, as the servo does).
fn cruise(vehicle: &mut MavlinkVehicle) {
    for _ in 0..90 {
        send(vehicle, [0.5, 0.0, 0.0]).unwrap();
        vehicle.state(crossvs_clock::monotonic_ns()).unwrap();
        std::thread::sleep(Duration::from_millis(33));
    }
}

fn speed(t: &Truth) -> f64 {
    t.velocity_m_s.iter().map(|v| v * v).sum::<f64>().sqrt()
}

fn airborne(
    emu: &Emu,
    edit: impl FnOnce(&mut crossvs_config::mavlink::MavlinkLinkToml),
) -> MavlinkVehicle {
    let config = link_config(emu.addr(), edit);
    MavlinkVehicle::start(&config, clock(), &|| false).expect("start")
}

#[test]
fn radio_lost_mid_flight_the_failsafe_holds_the_link_says_so_and_comes_back() {
    let emu = Emu::start(&[]);
    let mut vehicle = airborne(&emu, |_| {});
    cruise(&mut vehicle);
    assert!(speed(&emu.truth()) > 0.4);
    let t0 = Instant::now();
    emu.signal("-USR1");
    // The servo's loop goes on: it sees the link go down and holds.
    let mut down_s = None;
    while t0.elapsed() < Duration::from_secs(4) {
        let r = send(&mut vehicle, [0.5, 0.0, 0.0])
            .and(vehicle.state(crossvs_clock::monotonic_ns()).map(|_| ()));
        if r == Err(LinkError::Down) && down_s.is_none() {
            down_s = Some(t0.elapsed().as_secs_f64());
        }
        std::thread::sleep(Duration::from_millis(33));
    }
    let down_s = down_s.expect("the link reported down");
    let log = common::read_truth(&emu.truth_log);
    let off_ns = log.iter().find(|t| !t.radio).expect("radio off").mono_ns;
    let hold = log
        .iter()
        .find(|t| t.mono_ns > off_ns && t.mode == "AUTO_LOITER")
        .expect("the failsafe's Hold");
    let hover = log
        .iter()
        .find(|t| t.mono_ns > hold.mono_ns && speed(t) < 0.1)
        .expect("hovering");
    let to_hold = (hold.mono_ns - off_ns) as f64 * 1e-9;
    let to_hover = (hover.mono_ns - off_ns) as f64 * 1e-9;
    println!("fault radio-loss: to hold {to_hold:.2} s, to hover {to_hover:.2} s, link down after {down_s:.2} s");
    assert!(
        (0.9..1.3).contains(&to_hold),
        "COM_OF_LOSS_T is 1 s: {to_hold}"
    );
    assert!(to_hover < 4.0);
    // heartbeat_timeout is 1.5 s after the last heartbeat heard, which came (at 1 Hz) up
    // to 1 s before the radio went off; the test's loop looks every 33 ms.
    assert!(
        (0.45..1.6).contains(&down_s),
        "heartbeat_timeout is 1.5 s after the last heartbeat: {down_s}"
    );
    assert_eq!(hold.count("failsafes"), 1);
    // The radio comes back: the link is up again, the vehicle hovers in Hold, which is not
    // the servo's to fly: the pose is not valid, the core holds.
    let t1 = Instant::now();
    emu.signal("-USR1");
    let back = loop {
        if let Ok(s) = vehicle.state(crossvs_clock::monotonic_ns()) {
            break s;
        }
        assert!(t1.elapsed() < Duration::from_secs(3), "the link came back");
        std::thread::sleep(Duration::from_millis(20));
    };
    println!(
        "fault radio-loss: link back {:.2} s after the radio",
        t1.elapsed().as_secs_f64()
    );
    assert_eq!(back.flags & vehicle_flags::LINK_UP, vehicle_flags::LINK_UP);
    assert_eq!(
        back.flags & (vehicle_flags::POSE_VALID | vehicle_flags::FLYING),
        0
    );
    assert_eq!(vehicle.status().vehicle.link_losses, 1);
    vehicle.finish().expect("land");
    emu.wait_truth("disarmed", Duration::from_secs(10), |t| !t.armed);
}

#[test]
fn a_killed_servo_stops_the_stream_and_the_offboard_loss_failsafe_holds() {
    let emu = Emu::start(&[]);
    let mut vehicle = airborne(&emu, |_| {});
    cruise(&mut vehicle);
    // Dropped without finish: the I/O thread ends, nothing more is sent, as when the
    // process dies.
    let t_kill = crossvs_clock::monotonic_ns();
    drop(vehicle);
    let hold = emu.wait_truth("Hold", Duration::from_secs(3), |t| t.mode == "AUTO_LOITER");
    let hover = emu.wait_truth("hover", Duration::from_secs(6), |t| speed(t) < 0.1);
    let to_hold = (hold.mono_ns - t_kill) as f64 * 1e-9;
    let to_hover = (hover.mono_ns - t_kill) as f64 * 1e-9;
    println!("fault servo-killed: to hold {to_hold:.2} s, to hover {to_hover:.2} s");
    assert!((0.9..1.3).contains(&to_hold), "{to_hold}");
    assert!(
        hover.armed && hover.flying_state != "Landed",
        "still flying, in Hold"
    );
}

#[test]
fn with_signing_forged_commands_are_refused_and_counted() {
    let key = common::key_file(0x42);
    let emu = Emu::start(&["--signing-key", key.to_str().unwrap()]);
    let mut vehicle = airborne(&emu, |t| t.signing = Some(signing(0x42)));
    cruise(&mut vehicle);
    assert_eq!(emu.truth().mode, "OFFBOARD");
    // A forged LAND: unsigned, then signed with another key, then a replay of nothing
    // the attacker could sign.
    let land = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_NAV_LAND,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    });
    let attacker = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut bytes = Vec::new();
    Encoder::new(1, 191, None).encode(&land, &mut bytes);
    attacker.send_to(&bytes, emu.addr()).unwrap();
    bytes.clear();
    let wrong = SigningKey {
        key: [0x24; 32],
        link_id: 1,
        allow_unsigned: false,
    };
    Encoder::new(1, 191, Some(wrong)).encode(&land, &mut bytes);
    attacker.send_to(&bytes, emu.addr()).unwrap();
    cruise(&mut vehicle);
    let t = emu.truth();
    println!(
        "fault forged-command: unsigned refused {}, bad signature {}, mode {}",
        t.count("unsigned_refused"),
        t.count("bad_signature"),
        t.mode
    );
    assert_eq!(t.count("unsigned_refused"), 1);
    assert_eq!(t.count("bad_signature"), 1);
    assert_eq!(t.mode, "OFFBOARD", "the forged LAND did nothing");
    assert!(speed(&t) > 0.4, "still flying the servo's set-points");
    // The link's side: it refuses unsigned frames too.
    assert_eq!(vehicle.status().decode.unsigned_refused, 0);
    vehicle.finish().expect("land");
}

#[test]
fn garbage_datagrams_are_counted_and_dropped_on_both_sides() {
    let emu = Emu::start(&[]);
    let mut vehicle = airborne(&emu, |_| {});
    let link_addr = vehicle.link().local_addr().expect("udp");
    let noise = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut x: u32 = 0x1234_5678;
    for i in 0..200 {
        let len = 1 + (i * 37) % 280;
        let mut d = vec![0u8; len];
        for b in d.iter_mut() {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            *b = x as u8;
        }
        if i % 3 == 0 {
            d[0] = 0xFD; // a start marker, as a truncated frame would have
        }
        noise.send_to(&d, emu.addr()).unwrap();
        noise.send_to(&d, link_addr).unwrap();
        if i % 20 == 0 {
            send(&mut vehicle, [0.5, 0.0, 0.0]).unwrap();
        }
    }
    cruise(&mut vehicle);
    let t = emu.truth();
    let link = vehicle.status().decode;
    println!(
        "fault garbage: emulator counted {} garbage datagrams, the link {}",
        t.count("garbage_datagrams"),
        link.garbage_datagrams
    );
    assert_eq!(t.count("garbage_datagrams"), 200);
    assert_eq!(link.garbage_datagrams, 200);
    assert_eq!(t.mode, "OFFBOARD");
    assert!(speed(&t) > 0.4);
    vehicle.finish().expect("land");
}
