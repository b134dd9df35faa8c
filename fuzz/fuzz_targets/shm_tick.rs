//! `KeypointFrame` and `VehicleState` samples as raw shared-memory bytes through the servo
//! process's own path into the core: `ServoHost::offer_frame` (the frame's validation) and
//! `ServoHost::tick` (the link's state, the core's `tick`, the command to the link), with
//! the fixed configuration of `crossvs_fuzz::fixed_config`. Every command must be valid and
//! within the configured limits; the samples and the tick records round-trip through their
//! byte forms (shared memory and the flight log's record).
#![no_main]

use crossvs_fuzz::{
    encode_steps, fixed_config, fresh_servo, parse_steps, FixedLink, FRAME_BYTES, START_NS,
    VEHICLE_BYTES,
};
use crossvs_servo_host::{ServoHost, TickTiming};
use crossvs_tick_record::{TickRecord, RECORD_SIZE};
use libfuzzer_sys::fuzz_target;

/// Ticks per input (the core at its slowest with sanitizers is ~1 ms a tick).
const MAX_TICKS: usize = 256;

fuzz_target!(|data: &[u8]| {
    let steps = parse_steps(data);
    // The samples' byte form is canonical: what was read writes back as it was (but for
    // the flags' unused bits) and reads back the same, bit for bit.
    let bytes = encode_steps(&steps);
    let mut at = 0;
    for s in &steps {
        let len = 5
            + usize::from(s.frame.is_some()) * FRAME_BYTES
            + usize::from(s.vehicle.is_some()) * VEHICLE_BYTES;
        assert_eq!(bytes[at], data[at] & 7);
        assert_eq!(bytes[at + 1..at + len], data[at + 1..at + len]);
        at += len;
    }
    assert_eq!(at, bytes.len());
    assert_eq!(encode_steps(&parse_steps(&bytes)), bytes);
    let mut host = ServoHost::new(fresh_servo());
    let mut link = FixedLink::new(fixed_config());
    let mut now = START_NS;
    let mut buf = [0u8; RECORD_SIZE];
    for step in steps.iter().take(MAX_TICKS) {
        now = now.saturating_add(u64::from(step.dt_us) * 1000);
        if let Some(mut v) = step.vehicle {
            if step.restamp {
                v.time_ns = now;
            }
            link.vehicle = v;
        }
        if let Some(mut f) = step.frame {
            if step.restamp {
                f.capture_time_ns = now.saturating_sub(20_000_000);
                f.publish_time_ns = now;
            }
            host.offer_frame(&f);
        }
        let record = host.tick(now, &mut link, &TickTiming::default());
        record.encode(&mut buf);
        let back = TickRecord::decode(&buf).expect("a record decodes");
        let mut again = [0u8; RECORD_SIZE];
        back.encode(&mut again);
        assert!(buf == again, "a tick record must round-trip bit for bit");
    }
    assert_eq!(link.sent, host.ticks());
});
