//! Fixed-rate loop timing on absolute deadlines, and real-time process settings.
//!
//! [`RateLoop`] sleeps on a [`Clock`] (`clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)` for
//! [`Monotonic`]; simulated time for `crossvs_clock::ManualClock`) until the next
//! deadline and advances it by exactly one period (`next += period`), so the loop keeps its
//! phase whatever the work or the wake-up latency; a deadline that passes while the work
//! still runs is an overrun, and whole periods that pass are skipped and counted as misses
//! (the loop never tries to "catch up" with a burst of ticks).
//!
//! [`apply_realtime`] asks for SCHED_FIFO, a CPU and locked memory, and lowers the thread's
//! timer slack (no privilege needed); each refusal is a warning in the returned report,
//! never an error: the loop still runs, with worse jitter.
//!
//! Without real-time privileges the wake-up itself is late by tens of microseconds (timer
//! slack, the hypervisor's timer path, the scheduler). A loop with a spin margin
//! ([`RateLoop::with_spin_margin_ns`]) sleeps until that margin before the deadline and
//! spins on the clock for the rest, trading `margin / period` of one CPU for a wake-up that
//! is late only when the thread is preempted during the margin.
//!
//! Nothing here allocates after construction.

use std::fmt;

use crossvs_clock::{monotonic_ns, Clock, Monotonic, NS_PER_S};
use crossvs_config::realtime::RealtimeOptions;

/// Spins on CLOCK_MONOTONIC until it reaches `deadline_ns`; returns the time read last.
pub fn spin_until_ns(deadline_ns: u64) -> u64 {
    Monotonic.spin_until_ns(deadline_ns)
}

/// Sets the calling thread's timer slack (`PR_SET_TIMERSLACK`), ns; 0 restores the
/// thread's default. Linux lets timers of normal threads expire up to the slack late (50 us
/// by default) to batch wake-ups; SCHED_FIFO threads get none. Needs no privilege.
pub fn set_timer_slack_ns(slack_ns: u64) -> std::io::Result<()> {
    // SAFETY: prctl with PR_SET_TIMERSLACK takes a plain integer argument.
    let rc = unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, slack_ns as libc::c_ulong, 0, 0, 0) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// The calling thread's timer slack, ns.
pub fn timer_slack_ns() -> u64 {
    // SAFETY: PR_GET_TIMERSLACK takes no pointer and returns the slack.
    let rc = unsafe { libc::prctl(libc::PR_GET_TIMERSLACK, 0, 0, 0, 0) };
    rc.max(0) as u64
}

/// Pins the calling thread to one CPU (`sched_setaffinity`). Async-signal-safe (usable
/// between fork and exec).
pub fn pin_thread_to_cpu(cpu: usize) -> std::io::Result<()> {
    // SAFETY: cpu_set_t is plain data; CPU_ZERO/CPU_SET write inside it; pid 0 is the
    // calling thread.
    let rc = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_ZERO(&mut set);
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// Why a rate could not be used.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum RateError {
    /// The rate is not finite, or outside 1 Hz ..= 10 kHz.
    #[error("loop rate {0} Hz is outside 1..=10000 Hz")]
    OutOfRange(f64),
}

/// The period in nanoseconds of a rate in Hz (1 Hz ..= 10 kHz).
pub fn period_ns(rate_hz: f64) -> Result<u64, RateError> {
    if !(rate_hz.is_finite() && (1.0..=10_000.0).contains(&rate_hz)) {
        return Err(RateError::OutOfRange(rate_hz));
    }
    Ok((NS_PER_S as f64 / rate_hz).round() as u64)
}

/// One wake-up of a [`RateLoop`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Wake {
    /// The deadline this tick was scheduled for, monotonic ns: the tick's time.
    pub deadline_ns: u64,
    /// When the thread actually woke, monotonic ns.
    pub woke_ns: u64,
    /// Whole periods skipped before this tick because the previous work overran them.
    pub skipped: u64,
    /// True when the previous tick's work ran past this tick's deadline.
    pub overrun: bool,
}

impl Wake {
    /// Wake-up latency (`woke - deadline`), ns.
    pub fn latency_ns(&self) -> u64 {
        self.woke_ns.saturating_sub(self.deadline_ns)
    }
}

/// A fixed-rate loop on absolute CLOCK_MONOTONIC deadlines.
#[derive(Clone, Debug)]
pub struct RateLoop {
    period_ns: u64,
    spin_margin_ns: u64,
    next_ns: u64,
    ticks: u64,
    overruns: u64,
    skipped: u64,
}

impl RateLoop {
    /// A loop whose first deadline is `first_deadline_ns` (e.g. `monotonic_ns() + period`).
    pub fn new(period_ns: u64, first_deadline_ns: u64) -> Self {
        Self {
            period_ns: period_ns.max(1),
            spin_margin_ns: 0,
            next_ns: first_deadline_ns,
            ticks: 0,
            overruns: 0,
            skipped: 0,
        }
    }

    /// A loop at `rate_hz` starting one period from now.
    pub fn at_rate(rate_hz: f64) -> Result<Self, RateError> {
        let period = period_ns(rate_hz)?;
        Ok(Self::new(period, monotonic_ns().saturating_add(period)))
    }

    /// The same loop, sleeping only until `margin_ns` before each deadline and spinning on
    /// the clock for the rest (capped at half a period).
    pub fn with_spin_margin_ns(mut self, margin_ns: u64) -> Self {
        self.spin_margin_ns = margin_ns.min(self.period_ns / 2);
        self
    }

    /// The spin margin in force, ns.
    pub fn spin_margin_ns(&self) -> u64 {
        self.spin_margin_ns
    }

    /// The period, ns.
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// The next deadline, monotonic ns.
    pub fn next_deadline_ns(&self) -> u64 {
        self.next_ns
    }

    /// Ticks so far.
    pub fn ticks(&self) -> u64 {
        self.ticks
    }

    /// Ticks whose previous work ran past their deadline, so far.
    pub fn overruns(&self) -> u64 {
        self.overruns
    }

    /// Deadlines skipped entirely, so far.
    pub fn skipped(&self) -> u64 {
        self.skipped
    }

    /// [`RateLoop::wait_on`] CLOCK_MONOTONIC.
    pub fn wait(&mut self) -> Wake {
        self.wait_on(&Monotonic)
    }

    /// Sleeps on `clock` until the next deadline and schedules the one after
    /// (`next += period`). When the caller is already late, it returns at once; when whole
    /// periods passed, they are skipped (counted) so the loop keeps its phase.
    pub fn wait_on(&mut self, clock: &dyn Clock) -> Wake {
        let now = clock.now_ns();
        let mut overrun = false;
        let mut skipped = 0;
        if now > self.next_ns {
            overrun = true;
            self.overruns += 1;
            skipped = (now - self.next_ns) / self.period_ns;
            if skipped > 0 {
                self.skipped += skipped;
                self.next_ns += skipped * self.period_ns;
            }
        }
        let woke_ns = if self.spin_margin_ns == 0 {
            clock.sleep_until_ns(self.next_ns);
            clock.now_ns()
        } else {
            clock.sleep_until_ns(self.next_ns.saturating_sub(self.spin_margin_ns));
            clock.spin_until_ns(self.next_ns)
        };
        let deadline_ns = self.next_ns;
        self.next_ns += self.period_ns;
        self.ticks += 1;
        Wake {
            deadline_ns,
            woke_ns,
            skipped,
            overrun,
        }
    }
}

/// What [`apply_realtime`] obtained.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RealtimeReport {
    /// SCHED_FIFO is in force at this priority.
    pub fifo_priority: Option<u8>,
    /// The thread is pinned to this CPU.
    pub cpu: Option<u16>,
    /// Memory is locked.
    pub memory_locked: bool,
    /// The thread's timer slack was set to this (ns); `None`: left as it was.
    pub timer_slack_ns: Option<u64>,
    /// One line per setting that was asked for and refused.
    pub warnings: Vec<String>,
}

impl fmt::Display for RealtimeReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "SCHED_FIFO {}, CPU {}, memory {}, timer slack {}",
            self.fifo_priority
                .map_or("off".to_string(), |p| format!("priority {p}")),
            self.cpu.map_or("free".to_string(), |c| format!("{c}")),
            if self.memory_locked {
                "locked"
            } else {
                "not locked"
            },
            self.timer_slack_ns
                .map_or("default".to_string(), |s| format!("{s} ns"))
        )
    }
}

fn errno_text() -> String {
    std::io::Error::last_os_error().to_string()
}

/// Applies the settings to the calling thread (priority, affinity) and process (memory).
/// Every refusal becomes a warning in the report; nothing here fails the caller.
pub fn apply_realtime(options: &RealtimeOptions) -> RealtimeReport {
    let mut report = RealtimeReport::default();
    if let Some(priority) = options.fifo_priority {
        let param = libc::sched_param {
            sched_priority: i32::from(priority.clamp(1, 99)),
        };
        // SAFETY: pid 0 is the calling thread; `param` is a valid sched_param.
        let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        if rc == 0 {
            report.fifo_priority = Some(priority.clamp(1, 99));
        } else {
            report.warnings.push(format!(
                "SCHED_FIFO priority {priority} refused ({}): running with the default \
                 scheduler, expect more jitter (needs CAP_SYS_NICE or an rtprio limit)",
                errno_text()
            ));
        }
    }
    if let Some(cpu) = options.cpu {
        match pin_thread_to_cpu(usize::from(cpu)) {
            Ok(()) => report.cpu = Some(cpu),
            Err(e) => report.warnings.push(format!(
                "pinning to CPU {cpu} refused ({e}): the thread may migrate"
            )),
        }
    }
    if options.timer_slack_ns > 0 && report.fifo_priority.is_none() {
        match set_timer_slack_ns(options.timer_slack_ns) {
            Ok(()) => report.timer_slack_ns = Some(options.timer_slack_ns),
            Err(e) => report.warnings.push(format!(
                "timer slack {} ns refused ({e}): wake-ups may be up to 50 us late",
                options.timer_slack_ns
            )),
        }
    }
    if options.lock_memory {
        // SAFETY: plain system call without pointers.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if rc == 0 {
            report.memory_locked = true;
        } else {
            report.warnings.push(format!(
                "mlockall refused ({}): page faults may delay ticks (needs CAP_IPC_LOCK or a \
                 memlock limit)",
                errno_text()
            ));
        }
    }
    report
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn on_a_manual_clock_deadlines_overruns_and_skips_are_exact() {
        let clock = crossvs_clock::ManualClock::new(0);
        let mut rate = RateLoop::new(10, 10);
        let w = rate.wait_on(&clock);
        assert_eq!(
            (w.deadline_ns, w.woke_ns, w.skipped, w.overrun),
            (10, 10, 0, false)
        );
        // Work of 5 ns: on time for 20.
        clock.advance(5);
        let w = rate.wait_on(&clock);
        assert_eq!(
            (w.deadline_ns, w.woke_ns, w.skipped, w.overrun),
            (20, 20, 0, false)
        );
        // Work of 25 ns ends at 45: 30 and 40 have passed, 40 is skipped, 30 is late.
        clock.advance(25);
        let w = rate.wait_on(&clock);
        assert_eq!(
            (w.deadline_ns, w.woke_ns, w.skipped, w.overrun),
            (40, 45, 1, true)
        );
        assert_eq!(w.latency_ns(), 5);
        let w = rate.wait_on(&clock);
        assert_eq!((w.deadline_ns, w.woke_ns), (50, 50));
        assert_eq!((rate.ticks(), rate.overruns(), rate.skipped()), (4, 1, 1));
        // With a spin margin the wake-up is the deadline too.
        let mut spin = RateLoop::new(10, 60).with_spin_margin_ns(3);
        let w = spin.wait_on(&clock);
        assert_eq!((w.deadline_ns, w.woke_ns), (60, 60));
    }

    #[test]
    fn period_of_rates() {
        assert_eq!(period_ns(50.0), Ok(20_000_000));
        assert_eq!(period_ns(200.0), Ok(5_000_000));
        assert!(period_ns(0.0).is_err());
        assert!(period_ns(f64::NAN).is_err());
    }

    #[test]
    fn deadlines_advance_by_one_period_and_keep_phase() {
        let period = 2_000_000;
        let start = monotonic_ns() + period;
        let mut rate = RateLoop::new(period, start);
        let mut deadlines = [0u64; 20];
        for d in deadlines.iter_mut() {
            let w = rate.wait();
            assert!(w.woke_ns >= w.deadline_ns, "woke before the deadline");
            *d = w.deadline_ns;
        }
        for pair in deadlines.windows(2) {
            let step = pair[1] - pair[0];
            assert_eq!(step % period, 0, "deadlines off phase");
        }
        assert_eq!((deadlines[19] - start) % period, 0);
    }

    #[test]
    fn a_spinning_loop_wakes_at_or_after_each_deadline_on_phase() {
        let period = 2_000_000;
        let start = monotonic_ns() + period;
        let mut rate = RateLoop::new(period, start).with_spin_margin_ns(300_000);
        assert_eq!(rate.spin_margin_ns(), 300_000);
        for _ in 0..10 {
            let w = rate.wait();
            assert!(w.woke_ns >= w.deadline_ns, "woke before the deadline");
            assert_eq!((w.deadline_ns - start) % period, 0, "deadline off phase");
        }
        // The margin never exceeds half a period.
        assert_eq!(
            RateLoop::new(period, start)
                .with_spin_margin_ns(period)
                .spin_margin_ns(),
            period / 2
        );
    }

    #[test]
    fn the_timer_slack_is_applied_without_privileges() {
        std::thread::spawn(|| {
            let report = apply_realtime(&RealtimeOptions {
                timer_slack_ns: 1,
                ..RealtimeOptions::default()
            });
            assert_eq!(report.timer_slack_ns, Some(1));
            assert_eq!(timer_slack_ns(), 1);
            assert!(report.warnings.is_empty(), "{:?}", report.warnings);
        })
        .join()
        .unwrap();
    }

    #[test]
    fn overruns_are_counted_and_periods_skipped() {
        let period = 1_000_000;
        let mut rate = RateLoop::new(period, monotonic_ns() + period);
        let first = rate.wait();
        // Work that takes 3.5 periods.
        crossvs_clock::sleep_until_monotonic_ns(first.deadline_ns + 4 * period + period / 2);
        let second = rate.wait();
        assert!(second.overrun);
        assert!(second.skipped >= 3, "skipped {}", second.skipped);
        assert_eq!((second.deadline_ns - first.deadline_ns) % period, 0);
        assert_eq!(rate.overruns(), 1);
    }
}
