#![doc = include_str!("../README.md")]
#![warn(missing_docs)]

use std::sync::atomic::{AtomicU64, Ordering};

/// Nanoseconds per second: the unit of every crossvs time.
pub const NS_PER_S: u64 = 1_000_000_000;

/// A monotonic clock in nanoseconds. Every crossvs process reads time only through one, so
/// the loop, the links and the tests can run on [`Monotonic`] or on a [`ManualClock`].
pub trait Clock: Send + Sync {
    /// Now, ns.
    fn now_ns(&self) -> u64;

    /// Returns once the clock reads at least `deadline_ns` (at once when it already does).
    /// The default spins on [`Clock::now_ns`].
    fn sleep_until_ns(&self, deadline_ns: u64) {
        self.spin_until_ns(deadline_ns);
    }

    /// Busy-waits until the clock reads at least `deadline_ns`; returns the last reading.
    fn spin_until_ns(&self, deadline_ns: u64) -> u64 {
        loop {
            let now = self.now_ns();
            if now >= deadline_ns {
                return now;
            }
            std::hint::spin_loop();
        }
    }
}

/// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns` (absolute, `clock_nanosleep` with
/// `TIMER_ABSTIME`), resuming after signals; returns at once when it has passed.
pub fn sleep_until_monotonic_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / NS_PER_S) as libc::time_t,
        tv_nsec: (deadline_ns % NS_PER_S) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; the remaining-time pointer may be null with
        // TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        // The error number itself; EINTR: a signal arrived, the deadline is absolute so
        // sleeping again is exact.
        if rc != libc::EINTR {
            return;
        }
    }
}

/// CLOCK_MONOTONIC now, nanoseconds: one clock with one zero for every process on the
/// machine (never jumps, stops during suspend), so a frame's capture time taken in one
/// process compares with a tick time taken in another. std's `Instant` reads the same
/// clock on Linux.
#[inline]
pub fn monotonic_ns() -> u64 {
    clock_ns(libc::CLOCK_MONOTONIC)
}

/// CLOCK_THREAD_CPUTIME_ID now, nanoseconds: the CPU time the calling thread has used (what a
/// single-threaded piece of work costs on one core, whatever else the machine runs).
pub fn thread_cpu_ns() -> u64 {
    clock_ns(libc::CLOCK_THREAD_CPUTIME_ID)
}

/// A clock that always exists on Linux, nanoseconds.
#[inline]
fn clock_ns(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; both callers' clocks exist on Linux.
    let rc = unsafe { libc::clock_gettime(clock, &mut ts) };
    debug_assert_eq!(rc, 0);
    (ts.tv_sec as u64)
        .saturating_mul(NS_PER_S)
        .saturating_add(ts.tv_nsec as u64)
}

/// The machine's CLOCK_MONOTONIC ([`monotonic_ns`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Monotonic;

impl Clock for Monotonic {
    fn now_ns(&self) -> u64 {
        monotonic_ns()
    }

    fn sleep_until_ns(&self, deadline_ns: u64) {
        sleep_until_monotonic_ns(deadline_ns);
    }
}

/// A clock that moves only when told to (tests, replay, simulated time). Shareable: `set`
/// and `advance` take `&self`.
#[derive(Debug, Default)]
pub struct ManualClock(AtomicU64);

impl ManualClock {
    /// A clock reading `start_ns`.
    pub fn new(start_ns: u64) -> Self {
        Self(AtomicU64::new(start_ns))
    }

    /// Sets the time; it may go backwards only if the caller wants it to (tests of the
    /// code that must survive that).
    pub fn set(&self, now_ns: u64) {
        self.0.store(now_ns, Ordering::SeqCst);
    }

    /// Moves the time forward by `dt_ns` (saturating); returns the new time.
    pub fn advance(&self, dt_ns: u64) -> u64 {
        let mut now = self.0.load(Ordering::SeqCst);
        loop {
            let next = now.saturating_add(dt_ns);
            match self
                .0
                .compare_exchange(now, next, Ordering::SeqCst, Ordering::SeqCst)
            {
                Ok(_) => return next,
                Err(seen) => now = seen,
            }
        }
    }
}

impl Clock for ManualClock {
    fn now_ns(&self) -> u64 {
        self.0.load(Ordering::SeqCst)
    }

    /// Simulated time: waiting moves the clock to the deadline (never back).
    fn sleep_until_ns(&self, deadline_ns: u64) {
        self.0.fetch_max(deadline_ns, Ordering::SeqCst);
    }

    fn spin_until_ns(&self, deadline_ns: u64) -> u64 {
        self.sleep_until_ns(deadline_ns);
        self.now_ns()
    }
}

impl<C: Clock + ?Sized> Clock for &C {
    fn now_ns(&self) -> u64 {
        (**self).now_ns()
    }
    fn sleep_until_ns(&self, deadline_ns: u64) {
        (**self).sleep_until_ns(deadline_ns)
    }
    fn spin_until_ns(&self, deadline_ns: u64) -> u64 {
        (**self).spin_until_ns(deadline_ns)
    }
}

impl<C: Clock + ?Sized> Clock for std::sync::Arc<C> {
    fn now_ns(&self) -> u64 {
        (**self).now_ns()
    }
    fn sleep_until_ns(&self, deadline_ns: u64) {
        (**self).sleep_until_ns(deadline_ns)
    }
    fn spin_until_ns(&self, deadline_ns: u64) -> u64 {
        (**self).spin_until_ns(deadline_ns)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_is_the_clock_std_instant_uses() {
        // An interval measured with Instant inside an interval measured here cannot be
        // longer if both read CLOCK_MONOTONIC (no timing tolerance needed).
        let a = Monotonic.now_ns();
        let t = std::time::Instant::now();
        std::thread::sleep(std::time::Duration::from_millis(20));
        let inner = t.elapsed().as_nanos() as u64;
        let b = Monotonic.now_ns();
        assert!(inner >= 20_000_000);
        assert!(b - a >= inner, "outer {} ns < inner {inner} ns", b - a);
        assert!(b - a < inner + 1_000_000_000);
    }

    #[test]
    fn monotonic_sleeps_to_an_absolute_deadline() {
        let deadline = Monotonic.now_ns() + 5_000_000;
        Monotonic.sleep_until_ns(deadline);
        assert!(Monotonic.now_ns() >= deadline);
        // A passed deadline returns at once.
        Monotonic.sleep_until_ns(0);
    }

    #[test]
    fn monotonic_has_the_system_wide_zero() {
        // Another process's reading (the kernel's uptime clock, /proc/uptime, counts from
        // the same boot zero as CLOCK_MONOTONIC, suspend aside) is close to ours: the zero
        // is not this process's start.
        let ours = monotonic_ns() as f64 * 1e-9;
        let uptime: f64 = std::fs::read_to_string("/proc/uptime")
            .ok()
            .and_then(|s| s.split_whitespace().next()?.parse().ok())
            .unwrap_or(ours);
        assert!(ours > 1.0, "{ours} s: a per-process zero");
        assert!(
            ours <= uptime + 1.0,
            "monotonic {ours} s > uptime {uptime} s"
        );
    }

    #[test]
    fn manual_moves_only_when_told() {
        let c = ManualClock::new(5);
        assert_eq!(c.now_ns(), 5);
        assert_eq!(c.now_ns(), 5);
        assert_eq!(c.advance(10), 15);
        c.set(100);
        let by_ref: &dyn Clock = &&c;
        assert_eq!(by_ref.now_ns(), 100);
        assert_eq!(c.advance(u64::MAX), u64::MAX);
        let shared: std::sync::Arc<dyn Clock> = std::sync::Arc::new(ManualClock::new(7));
        assert_eq!(shared.now_ns(), 7);
        // Waiting is simulated: the clock jumps to the deadline, never back.
        shared.sleep_until_ns(50);
        assert_eq!(shared.now_ns(), 50);
        shared.sleep_until_ns(20);
        assert_eq!(shared.spin_until_ns(60), 60);
    }
}
