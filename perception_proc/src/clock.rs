//! The monotonic clock every crossvs timestamp uses.

/// Nanoseconds on CLOCK_MONOTONIC, the clock [`shm_schemas::KeypointFrame`] timestamps are
/// in (shared by all processes on the machine, never jumps, stops during suspend).
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    debug_assert_eq!(rc, 0);
    (ts.tv_sec as u64) * 1_000_000_000 + ts.tv_nsec as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn is_the_clock_std_instant_uses() {
        // std's Instant is CLOCK_MONOTONIC on Linux: an interval measured with it inside an
        // interval measured here cannot be longer (no timing tolerance needed).
        let a = monotonic_ns();
        let t = std::time::Instant::now();
        std::thread::sleep(std::time::Duration::from_millis(20));
        let inner = t.elapsed().as_nanos() as u64;
        let b = monotonic_ns();
        assert!(inner >= 20_000_000);
        assert!(b - a >= inner, "outer {} ns < inner {inner} ns", b - a);
        assert!(b - a < inner + 1_000_000_000);
    }
}
