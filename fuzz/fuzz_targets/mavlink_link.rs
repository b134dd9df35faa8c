//! The MAVLink link's receive path as its I/O thread runs it, without the socket: bytes
//! from the vehicle's side through the decoders (UDP datagrams, a serial byte stream whose
//! frames span chunks, datagrams checked against a signing key) into the session
//! (heartbeats, presence and loss, mode and armed state, command acknowledgements and
//! retries, odometry and its time sync), the session's timers and set-point stream, and
//! the servo's state out. Input: `u8 op, u16 len (LE), len bytes` per chunk; `op & 3`: 0
//! an unsigned datagram, 1 a serial chunk, 2 a datagram to the signed decoder, 3 a servo
//! set-point (four LE f32, or hold when shorter); `op >> 2` advances the time by that many
//! 5 ms steps.
//!
//! Asserts: every accepted frame re-encodes, decodes again to one frame and re-encodes to
//! the same bytes; the signed decoder accepts only signed frames; the decoders' counters
//! add up; what the session sends is bounded, its set-points are finite, in the body frame
//! with the velocity mask and within the safety limits; the servo's state is finite with
//! a unit quaternion.
#![no_main]

use crossvs_config::mavlink::MavlinkLinkToml;
use crossvs_mavlink::codec::dialect::MavCmd;
use crossvs_mavlink::codec::{Decoder, Encoder, Frame, MavMessage, SigningKey};
use crossvs_mavlink::session::{Session, VELOCITY_YAW_RATE_MASK};
use libfuzzer_sys::fuzz_target;

/// The key of the signed decoder (the seeds' signed datagrams use it).
const KEY: [u8; 32] = [0x42; 32];

fn round_trip(frame: &Frame) {
    let mut once = Vec::new();
    let n = Encoder::new(1, 1, None).encode(&frame.message, &mut once);
    assert!(n == once.len() && n <= 280, "{n} bytes");
    let mut again = Vec::new();
    Decoder::new(None).datagram(&once, &mut again);
    assert_eq!(again.len(), 1, "{:?}", frame.message);
    let mut twice = Vec::new();
    Encoder::new(1, 1, None).encode(&again[0].message, &mut twice);
    assert_eq!(once, twice, "{:?}", frame.message);
}

fuzz_target!(|data: &[u8]| {
    let toml = MavlinkLinkToml {
        connection: "udpout:127.0.0.1:14580".into(),
        ..MavlinkLinkToml::default()
    };
    let config = toml
        .resolve("link.mavlink", 200_000_000)
        .expect("the fixed link config resolves");
    let safety = config.safety;
    let mut session = Session::new(&config);
    // A command in flight (its acknowledgement and retries are reachable) and the
    // set-point stream on.
    session.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    session.set_streaming(true);
    let key = SigningKey {
        key: KEY,
        link_id: 0,
        allow_unsigned: false,
    };
    let mut datagrams = Decoder::new(None);
    let mut serial = Decoder::new(None);
    let mut signed = Decoder::new(Some(key));
    let (mut fed_bytes, mut accepted) = (0u64, 0u64);
    let mut now = 1_000_000_000u64;
    let mut frames = Vec::new();
    let mut out = Vec::new();
    let mut rest = data;
    while let Some((&op, tail)) = rest.split_first() {
        let Some((len, tail)) = tail.split_first_chunk::<2>() else {
            break;
        };
        let len = usize::from(u16::from_le_bytes(*len)).min(tail.len());
        let (chunk, tail) = tail.split_at(len);
        rest = tail;
        now += u64::from(op >> 2) * 5_000_000;
        frames.clear();
        out.clear();
        match op & 3 {
            0 => datagrams.datagram(chunk, &mut frames),
            1 => serial.stream(chunk, &mut frames),
            2 => {
                signed.datagram(chunk, &mut frames);
                assert!(frames.iter().all(|f| f.signed), "the key's decoder took an unsigned frame");
            }
            _ => {
                let sp = (chunk.len() >= 16).then(|| {
                    let f = |i: usize| {
                        f64::from(f32::from_le_bytes([chunk[i], chunk[i + 1], chunk[i + 2], chunk[i + 3]]))
                    };
                    [f(0), f(4), f(8), f(12)]
                });
                session.set_setpoint(now, sp, &mut out);
            }
        }
        if op & 3 != 3 {
            fed_bytes += chunk.len() as u64;
            accepted += frames.len() as u64;
        }
        for f in &frames {
            round_trip(f);
            session.handle(now, f);
        }
        session.poll(now, &mut out);
        // Our heartbeat, one COMMAND_LONG per command id in flight (arming, the stream
        // intervals, the home request), the servo's set-point and the stream's: six at most.
        assert!(out.len() <= 6, "{} messages out", out.len());
        for m in &out {
            if let MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) = m {
                let v = [s.vx, s.vy, s.vz, s.yaw_rate];
                assert!(v.iter().all(|x| x.is_finite()), "{s:?}");
                assert_eq!(s.type_mask, VELOCITY_YAW_RATE_MASK);
                let h = f64::from(s.vx).hypot(f64::from(s.vy));
                assert!(h <= safety.max_speed_m_s * (1.0 + 1e-6) + 1e-6, "{s:?}");
                assert!(f64::from(s.vz.abs()) <= safety.max_vertical_speed_m_s + 1e-6, "{s:?}");
                assert!(f64::from(s.yaw_rate.abs()) <= safety.max_yaw_rate_rad_s + 1e-6, "{s:?}");
            }
        }
        if let Some(s) = session.state(now) {
            let floats = s
                .position_m
                .iter()
                .chain(&s.orientation_wxyz)
                .chain(&s.velocity_m_s)
                .chain(&s.angular_velocity_rad_s);
            assert!(floats.clone().all(|x| x.is_finite()), "{s:?}");
            let q = s.orientation_wxyz;
            let norm = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
            assert!((norm - 1.0).abs() < 1e-6, "{s:?}");
        }
        // At most four events per frame (a heartbeat: found, restored, mode, armed) and
        // four of the timers (the loss, three commands timed out).
        assert!(session.take_events().len() <= 4 + 4 * frames.len());
        let _ = (session.status(), session.odometry().counts());
    }
    let stats = [datagrams.stats(), serial.stats(), signed.stats()];
    assert_eq!(stats.iter().map(|s| s.bytes).sum::<u64>(), fed_bytes);
    assert_eq!(stats.iter().map(|s| s.frames).sum::<u64>(), accepted);
    assert!(stats.iter().all(|s| s.garbage_bytes <= s.bytes));
});
