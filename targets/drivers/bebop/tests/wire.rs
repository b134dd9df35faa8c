//! Wire-level tests: every typed command and state against the byte layouts of the
//! ARSDK3 reference (little-endian; header `u8 type, u8 buffer, u8 seq, u32 size`;
//! payload `u8 project, u8 class, u16 command`, then arguments), written out by hand.

use crossvs_bebop::frame::{buffer, FrameIter, FrameType};
use crossvs_bebop::message::{FlyingState, Message, Pcmd, SettingRange};
use crossvs_bebop::session::{Role, Session, SessionEvent};

/// The first frame a fresh session of `role` builds for `m`.
fn first_frame(role: Role, m: &Message) -> Vec<u8> {
    let mut s = Session::new(role);
    let mut dg = Vec::new();
    s.send_message(0, m, &mut dg).unwrap();
    dg
}

fn f32b(v: f32) -> [u8; 4] {
    v.to_le_bytes()
}

fn cat(parts: &[&[u8]]) -> Vec<u8> {
    parts.concat()
}

#[test]
fn pcmd_frame_is_20_bytes_on_buffer_10() {
    let m = Message::Pcmd(Pcmd {
        flag: 1,
        roll: -20,
        pitch: 50,
        yaw: 100,
        gaz: -100,
        timestamp_and_seq: 0,
    });
    let dg = first_frame(Role::Controller, &m);
    assert_eq!(
        dg,
        [
            2, 10, 0, 20, 0, 0, 0, // DATA, buffer 10, seq 0, size 20
            1, 0, 2, 0, // ardrone3.Piloting.PCMD
            1, 0xec, 50, 100, 0x9c, // flag, roll -20, pitch 50, yaw 100, gaz -100
            0, 0, 0, 0, // timestampAndSeqNum
        ]
    );
    assert_eq!(dg.len(), 20);
}

#[test]
fn pcmd_seq_counts_per_buffer() {
    let mut s = Session::new(Role::Controller);
    let mut dg = Vec::new();
    for _ in 0..3 {
        s.send_message(0, &Message::Pcmd(Pcmd::HOVER), &mut dg)
            .unwrap();
    }
    s.send_message(0, &Message::TakeOff, &mut dg).unwrap();
    let seqs: Vec<_> = FrameIter::new(&dg)
        .map(|f| {
            let f = f.unwrap();
            (f.buffer_id, f.seq)
        })
        .collect();
    assert_eq!(seqs, [(10, 0), (10, 1), (10, 2), (11, 0)]);
}

#[test]
fn acked_commands_on_buffer_11() {
    let cases: Vec<(Message, Vec<u8>)> = vec![
        (Message::FlatTrim, vec![1, 0, 0, 0]),
        (Message::TakeOff, vec![1, 0, 1, 0]),
        (Message::Landing, vec![1, 0, 3, 0]),
        (Message::NavigateHome(true), vec![1, 0, 5, 0, 1]),
        (
            Message::MoveBy {
                dx: 1.0,
                dy: -2.0,
                dz: 0.5,
                dpsi: 0.25,
            },
            cat(&[
                &[1, 0, 7, 0],
                &f32b(1.0),
                &f32b(-2.0),
                &f32b(0.5),
                &f32b(0.25),
            ]),
        ),
        (
            Message::SetMaxAltitude(3.5),
            cat(&[&[1, 2, 0, 0], &f32b(3.5)]),
        ),
        (
            Message::SetMaxTilt(12.0),
            cat(&[&[1, 2, 1, 0], &f32b(12.0)]),
        ),
        (
            Message::SetMaxVerticalSpeed(1.25),
            cat(&[&[1, 11, 0, 0], &f32b(1.25)]),
        ),
        (
            Message::SetMaxRotationSpeed(90.0),
            cat(&[&[1, 11, 1, 0], &f32b(90.0)]),
        ),
        (Message::SetHullProtection(true), vec![1, 11, 2, 0, 1]),
        (
            Message::SetMaxPitchRollRotationSpeed(200.0),
            cat(&[&[1, 11, 4, 0], &f32b(200.0)]),
        ),
        (Message::VideoEnable(true), vec![1, 21, 0, 0, 1]),
        (
            Message::SetReturnHomeDelay(300),
            vec![1, 23, 4, 0, 0x2c, 0x01],
        ),
        (Message::AllSettings, vec![0, 2, 0, 0]),
        (Message::AllStates, vec![0, 4, 0, 0]),
        (
            Message::CurrentDate("2026-12-14".into()),
            cat(&[&[0, 4, 1, 0], b"2026-12-14", &[0]]),
        ),
        (
            Message::CurrentTime("T180000+0000".into()),
            cat(&[&[0, 4, 2, 0], b"T180000+0000", &[0]]),
        ),
    ];
    for (m, payload) in cases {
        let dg = first_frame(Role::Controller, &m);
        let size = (7 + payload.len()) as u32;
        let mut expect = vec![4, 11, 0];
        expect.extend_from_slice(&size.to_le_bytes());
        expect.extend_from_slice(&payload);
        assert_eq!(dg, expect, "{m:?}");
        assert_eq!(Message::decode(&payload), Ok(m.clone()), "{m:?} round trip");
    }
}

#[test]
fn emergency_on_buffer_12() {
    assert_eq!(
        first_frame(Role::Controller, &Message::Emergency),
        [4, 12, 0, 11, 0, 0, 0, 1, 0, 4, 0]
    );
}

#[test]
fn states_layouts_and_buffers() {
    let range = |c: f32, lo: f32, hi: f32| SettingRange {
        current: c,
        min: lo,
        max: hi,
    };
    let r3 = |a: f32, b: f32, c: f32| cat(&[&f32b(a), &f32b(b), &f32b(c)]);
    let cases: Vec<(Message, u8, Vec<u8>)> = vec![
        (
            Message::MaxAltitudeChanged(range(3.0, 0.5, 150.0)),
            126,
            cat(&[&[1, 6, 0, 0], &r3(3.0, 0.5, 150.0)]),
        ),
        (
            Message::MaxTiltChanged(range(10.0, 5.0, 35.0)),
            126,
            cat(&[&[1, 6, 1, 0], &r3(10.0, 5.0, 35.0)]),
        ),
        (
            Message::MaxVerticalSpeedChanged(range(1.0, 0.5, 6.0)),
            126,
            cat(&[&[1, 12, 0, 0], &r3(1.0, 0.5, 6.0)]),
        ),
        (
            Message::MaxRotationSpeedChanged(range(100.0, 10.0, 200.0)),
            126,
            cat(&[&[1, 12, 1, 0], &r3(100.0, 10.0, 200.0)]),
        ),
        (
            Message::HullProtectionChanged(false),
            126,
            vec![1, 12, 2, 0, 0],
        ),
        (
            Message::MaxPitchRollRotationSpeedChanged(range(200.0, 40.0, 300.0)),
            126,
            cat(&[&[1, 12, 4, 0], &r3(200.0, 40.0, 300.0)]),
        ),
        (Message::FlatTrimChanged, 126, vec![1, 4, 0, 0]),
        (
            Message::FlyingStateChanged(Ok(FlyingState::Hovering)),
            126,
            vec![1, 4, 1, 0, 2, 0, 0, 0],
        ),
        (
            Message::FlyingStateChanged(Err(77)),
            126,
            vec![1, 4, 1, 0, 77, 0, 0, 0],
        ),
        (
            Message::NavigateHomeStateChanged {
                state: 2,
                reason: 5,
            },
            126,
            vec![1, 4, 3, 0, 2, 0, 0, 0, 5, 0, 0, 0],
        ),
        (
            Message::PositionChanged {
                latitude: 500.0,
                longitude: 500.0,
                altitude: 500.0,
            },
            127,
            cat(&[
                &[1, 4, 4, 0],
                &500.0f64.to_le_bytes(),
                &500.0f64.to_le_bytes(),
                &500.0f64.to_le_bytes(),
            ]),
        ),
        (
            Message::SpeedChanged {
                speed_x: 1.0,
                speed_y: -0.5,
                speed_z: 0.25,
            },
            127,
            cat(&[&[1, 4, 5, 0], &r3(1.0, -0.5, 0.25)]),
        ),
        (
            Message::AttitudeChanged {
                roll: 0.1,
                pitch: -0.2,
                yaw: 3.0,
            },
            127,
            cat(&[&[1, 4, 6, 0], &r3(0.1, -0.2, 3.0)]),
        ),
        (
            Message::AltitudeChanged(1.5),
            127,
            cat(&[&[1, 4, 8, 0], &1.5f64.to_le_bytes()]),
        ),
        (
            Message::MoveByEnd {
                dx: 1.0,
                dy: 0.0,
                dz: 0.0,
                dpsi: 0.0,
                error: 0,
            },
            126,
            cat(&[
                &[1, 34, 0, 0],
                &r3(1.0, 0.0, 0.0),
                &f32b(0.0),
                &[0, 0, 0, 0],
            ]),
        ),
        (
            Message::VideoEnableChanged(1),
            126,
            vec![1, 22, 0, 0, 1, 0, 0, 0],
        ),
        (Message::AllSettingsChanged, 126, vec![0, 3, 0, 0]),
        (Message::AllStatesChanged, 126, vec![0, 5, 0, 0]),
        (Message::BatteryStateChanged(87), 127, vec![0, 5, 1, 0, 87]),
        (
            Message::WifiSignalChanged(-42),
            127,
            vec![0, 5, 7, 0, 0xd6, 0xff],
        ),
    ];
    for (m, buf, payload) in cases {
        let dg = first_frame(Role::Drone, &m);
        let ty = if buf == 126 { 4 } else { 2 };
        let size = (7 + payload.len()) as u32;
        let mut expect = vec![ty, buf, 0];
        expect.extend_from_slice(&size.to_le_bytes());
        expect.extend_from_slice(&payload);
        assert_eq!(dg, expect, "{m:?}");
        assert_eq!(Message::decode(&payload), Ok(m.clone()), "{m:?} round trip");
    }
}

#[test]
fn acks_go_on_buffer_plus_128_with_the_seq_as_payload() {
    // Drone event seq 7 on 126 -> controller acks on 254.
    let mut c = Session::new(Role::Controller);
    let mut reply = Vec::new();
    let mut ev = Vec::new();
    let event = [4, 126, 7, 11, 0, 0, 0, 0, 5, 0, 0];
    c.receive(0, &event, &mut reply, &mut ev);
    assert_eq!(reply, [1, 254, 0, 8, 0, 0, 0, 7]);
    assert_eq!(
        ev,
        [SessionEvent::Message {
            buffer_id: 126,
            message: Message::AllStatesChanged
        }]
    );
    // A duplicate is acked again (next ack seq) but not delivered.
    reply.clear();
    ev.clear();
    c.receive(1, &event, &mut reply, &mut ev);
    assert_eq!(reply, [1, 254, 1, 8, 0, 0, 0, 7]);
    assert!(ev.is_empty());

    // Controller commands on 11 and 12 -> drone acks on 139 and 140.
    let mut d = Session::new(Role::Drone);
    for (buf, ack) in [(11u8, 139u8), (12, 140)] {
        let cmd = [4, buf, 42, 11, 0, 0, 0, 1, 0, 3, 0];
        let mut reply = Vec::new();
        d.receive(0, &cmd, &mut reply, &mut ev);
        assert_eq!(reply, [1, ack, 0, 8, 0, 0, 0, 42]);
    }
    assert_eq!(buffer::ack_of(126), 254);
}

#[test]
fn non_ack_frames_are_not_acked() {
    let mut d = Session::new(Role::Drone);
    let mut reply = Vec::new();
    let mut ev = Vec::new();
    let pcmd = first_frame(Role::Controller, &Message::Pcmd(Pcmd::HOVER));
    d.receive(0, &pcmd, &mut reply, &mut ev);
    assert!(reply.is_empty());
    // pyparrot's emergency landing: Landing as DATA_LOW_LATENCY on 12, no ack expected.
    let low = [3, 12, 0, 11, 0, 0, 0, 1, 0, 3, 0];
    d.receive(0, &low, &mut reply, &mut ev);
    assert!(reply.is_empty());
    assert_eq!(
        ev.last(),
        Some(&SessionEvent::Message {
            buffer_id: 12,
            message: Message::Landing
        })
    );
}

#[test]
fn ping_payload_is_a_timespec_and_pong_echoes_it() {
    let mut c = Session::new(Role::Controller);
    let mut dg = Vec::new();
    let mut ev = Vec::new();
    c.poll(3_250_000_000, &mut dg, &mut ev);
    let mut expect = vec![2, 0, 0, 23, 0, 0, 0];
    expect.extend_from_slice(&3i64.to_le_bytes());
    expect.extend_from_slice(&250_000_000i64.to_le_bytes());
    assert_eq!(dg, expect);
    let mut d = Session::new(Role::Drone);
    let mut pong = Vec::new();
    d.receive(0, &dg, &mut pong, &mut ev);
    let f: Vec<_> = FrameIter::new(&pong).map(|f| f.unwrap()).collect();
    assert_eq!(f.len(), 1);
    assert_eq!(
        (f[0].frame_type, f[0].buffer_id, f[0].payload),
        (FrameType::Data, 1, &dg[7..])
    );
}
