//! The fixed-rate loop under test: the servo process's own loop (crossvs-servo's `rate`
//! module: `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)` to absolute deadlines,
//! `next += period`, late periods skipped), plus the one unprivileged setting it lacks.

pub use crossvs_servo::rate::{
    apply_realtime, period_ns, RateError, RateLoop, RealtimeOptions, RealtimeReport, Wake,
};

/// Sets the calling thread's timer slack (`PR_SET_TIMERSLACK`), ns. Linux lets timers of
/// normal threads expire up to the slack late (50 us by default) to batch wake-ups;
/// SCHED_FIFO threads get none. Needs no privilege. Returns the OS error on refusal.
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
