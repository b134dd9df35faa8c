//! Seeded random harness over the datagram decoder (frames, sessions on both sides,
//! typed messages) and the handshake parsers: no panic, and no allocation larger than a
//! fixed bound, whatever the bytes.
//!
//! Default: 10^6 datagrams and 10^6 handshake inputs (a few seconds). Longer runs:
//! `CROSSVS_FUZZ_ITERS=100000000 CROSSVS_FUZZ_SEED=7 cargo nextest run -p crossvs-bebop --test fuzz --release`.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use crossvs_bebop::frame::{encode_frame, FrameIter, FrameType};
use crossvs_bebop::handshake::{object_end, parse_response, ConnectRequest, ConnectResponse};
use crossvs_bebop::message::{FlyingState, Message, Pcmd};
use crossvs_bebop::session::{Role, Session, SessionEvent};

/// Tracks the largest single allocation (this test binary only).
struct Counting;
static LARGEST: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards to the system allocator unchanged; only records sizes.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        LARGEST.fetch_max(layout.size(), Ordering::Relaxed);
        // SAFETY: same layout contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: ptr was allocated by System with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LARGEST.fetch_max(new_size, Ordering::Relaxed);
        // SAFETY: forwarded unchanged.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// xorshift64*: deterministic, fast, no dependency.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        let mut x = self.0;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.0 = x;
        x.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
    fn byte(&mut self) -> u8 {
        self.next() as u8
    }
}

fn iters() -> u64 {
    std::env::var("CROSSVS_FUZZ_ITERS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1_000_000)
}

fn seed() -> u64 {
    std::env::var("CROSSVS_FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0x00c0_55e5)
        | 1
}

/// Valid payloads to start mutations from.
fn corpus() -> Vec<Vec<u8>> {
    let msgs = [
        Message::Pcmd(Pcmd {
            flag: 1,
            roll: 3,
            pitch: -4,
            yaw: 5,
            gaz: 6,
            timestamp_and_seq: 0,
        }),
        Message::TakeOff,
        Message::SetMaxTilt(10.0),
        Message::CurrentDate("2026-12-14".into()),
        Message::SpeedChanged {
            speed_x: 1.0,
            speed_y: 2.0,
            speed_z: 3.0,
        },
        Message::AltitudeChanged(1.0),
        Message::PositionChanged {
            latitude: 1.0,
            longitude: 2.0,
            altitude: 3.0,
        },
        Message::MoveByEnd {
            dx: 0.0,
            dy: 0.0,
            dz: 0.0,
            dpsi: 0.0,
            error: 0,
        },
        Message::MaxTiltChanged(Default::default()),
    ];
    msgs.iter().map(Message::to_bytes).collect()
}

fn datagram(rng: &mut Rng, corpus: &[Vec<u8>], out: &mut Vec<u8>) {
    out.clear();
    match rng.below(4) {
        // Pure noise.
        0 => {
            let n = rng.below(96) as usize;
            out.extend((0..n).map(|_| rng.byte()));
        }
        // Well-formed frames of random types/buffers, then a few byte flips.
        _ => {
            for _ in 0..1 + rng.below(4) {
                let p = &corpus[rng.below(corpus.len() as u64) as usize];
                let cut = rng.below(p.len() as u64 + 1) as usize;
                let ty = [
                    FrameType::Ack,
                    FrameType::Data,
                    FrameType::DataLowLatency,
                    FrameType::DataWithAck,
                ][rng.below(4) as usize];
                let buf = [0u8, 1, 10, 11, 12, 125, 126, 127, 139, 254, rng.byte()]
                    [rng.below(11) as usize];
                encode_frame(out, ty, buf, rng.byte(), &p[..cut]).unwrap();
            }
            for _ in 0..rng.below(4) {
                if out.is_empty() {
                    break;
                }
                let i = rng.below(out.len() as u64) as usize;
                out[i] = rng.byte();
            }
        }
    }
}

#[test]
fn datagram_decoder_never_panics_or_allocates_without_bound() {
    let mut rng = Rng(seed());
    let corpus = corpus();
    let mut controller = Session::new(Role::Controller);
    let mut drone = Session::new(Role::Drone);
    let mut dg = Vec::with_capacity(1024);
    let mut reply = Vec::with_capacity(1024);
    let mut events = Vec::with_capacity(64);
    let baseline = LARGEST.load(Ordering::Relaxed);
    let n = iters();
    let mut delivered = 0u64;
    for i in 0..n {
        datagram(&mut rng, &corpus, &mut dg);
        for f in FrameIter::new(&dg).flatten() {
            let _ = Message::decode(f.payload);
        }
        reply.clear();
        events.clear();
        controller.receive(i, &dg, &mut reply, &mut events);
        drone.receive(i, &dg, &mut reply, &mut events);
        delivered += events
            .iter()
            .filter(|e| matches!(e, SessionEvent::Message { .. }))
            .count() as u64;
        assert!(events.len() <= 2 * (dg.len() / 7 + 1));
        assert!(reply.len() <= 2 * (dg.len() + 8 * (dg.len() / 7 + 1)));
        if i % 64 == 0 {
            controller.poll(i * 40_000_000, &mut reply, &mut events);
        }
    }
    assert!(
        delivered > n / 10,
        "the harness must reach the message decoder"
    );
    let largest = LARGEST.load(Ordering::Relaxed);
    assert!(
        largest <= baseline.max(16 * 1024),
        "largest allocation {largest} bytes"
    );
    println!("{n} datagrams, {delivered} messages delivered, largest allocation {largest} B");
}

#[test]
fn handshake_parsers_never_panic_or_allocate_without_bound() {
    let mut rng = Rng(seed() ^ 0x5555);
    let seeds: Vec<Vec<u8>> = vec![
        ConnectRequest::new(43210, "crossvs").to_bytes(),
        br#"{"d2c_port": "43210", "controller_type": "computer", "controller_name": "x",}"#
            .to_vec(),
        ConnectResponse::new(0, 54321).to_bytes(),
        br#"{"status": -3999, "c2d_port": 54321}"#.to_vec(),
    ];
    let alphabet = b"{}[]\",:0123456789-.eE \\truefalsnul\0";
    let baseline = LARGEST.load(Ordering::Relaxed);
    let mut buf = Vec::with_capacity(8192);
    let n = iters();
    let mut accepted = 0u64;
    for _ in 0..n {
        buf.clear();
        match rng.below(3) {
            0 => {
                let len = rng.below(64) as usize;
                buf.extend((0..len).map(|_| alphabet[rng.below(alphabet.len() as u64) as usize]));
            }
            1 => {
                let len = rng.below(48) as usize;
                buf.extend((0..len).map(|_| rng.byte()));
            }
            _ => {
                buf.extend_from_slice(&seeds[rng.below(seeds.len() as u64) as usize]);
                for _ in 0..1 + rng.below(3) {
                    let i = rng.below(buf.len() as u64) as usize;
                    match rng.below(3) {
                        0 => buf[i] = alphabet[rng.below(alphabet.len() as u64) as usize],
                        1 => {
                            buf.remove(i);
                        }
                        _ => buf.insert(i, alphabet[rng.below(alphabet.len() as u64) as usize]),
                    }
                }
            }
        }
        let _ = object_end(&buf);
        if ConnectRequest::parse(&buf).is_ok() {
            accepted += 1;
        }
        let _ = parse_response(&buf);
    }
    // Deep nesting and oversized input: typed errors, bounded work.
    let deep = "[".repeat(4000);
    assert!(ConnectRequest::parse(deep.as_bytes()).is_err());
    let deep = "{\"a\":".repeat(600);
    assert!(ConnectRequest::parse(deep.as_bytes()).is_err());
    assert!(accepted > 0, "mutations must keep some inputs valid");
    let largest = LARGEST.load(Ordering::Relaxed);
    // Inputs are at most MAX_HANDSHAKE_LEN (4 KiB) bytes before anything is parsed.
    assert!(
        largest <= baseline.max(64 * 1024),
        "largest allocation {largest} bytes"
    );
    println!("{n} handshake inputs, {accepted} accepted, largest allocation {largest} B");
}

#[test]
fn emulated_drone_stays_finite_on_any_command() {
    use crossvs_bebop::emu::{Drone, ModelParams};
    let mut rng = Rng(seed() ^ 0xabcd);
    let corpus = corpus();
    let mut drone = Drone::new(ModelParams::default(), [0.0; 3], 0.0, 100.0);
    let n = iters() / 10;
    let mut handled = 0u64;
    let mut airborne = 0u64;
    for i in 0..n {
        // Mostly take-off / PCMD / settings with random arguments, sometimes noise.
        let mut p = match rng.below(6) {
            0 => Message::TakeOff.to_bytes(),
            1 => Message::SetMaxTilt(0.0).to_bytes(),
            2 => Message::SetMaxAltitude(0.0).to_bytes(),
            3 => Message::SetMaxVerticalSpeed(0.0).to_bytes(),
            _ => corpus[rng.below(corpus.len() as u64) as usize].clone(),
        };
        for b in p.iter_mut().skip(4) {
            *b = rng.byte();
        }
        if let Ok(m) = Message::decode(&p) {
            drone.handle(&m);
            handled += 1;
        }
        if i % 16 == 0 {
            let dt = f64::from_bits(rng.next()); // any f64: NaN, infinities, huge
            drone.step(dt);
            drone.step(0.01);
            airborne += u64::from(drone.flying_state().is_airborne());
        }
        if i % 5000 == 0 && drone.flying_state() == FlyingState::Landed {
            drone.handle(&Message::TakeOff);
        }
        let p = drone.pose();
        assert!(
            p.position_m
                .iter()
                .chain(&p.velocity_m_s)
                .all(|v| v.is_finite())
                && p.roll.is_finite()
                && p.pitch.is_finite()
                && p.yaw.is_finite(),
            "{p:?} after {i} commands"
        );
    }
    assert!(handled > n / 2);
    assert!(
        airborne > n / 100,
        "the drone must fly during the run: {airborne}"
    );
}
