//! The fixed-rate loop under test: the servo process's own loop (crossvs-servo's `rate`
//! module: `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)` to absolute deadlines,
//! `next += period`, late periods skipped), timer slack and spin margin included.

pub use crossvs_servo::rate::{
    apply_realtime, period_ns, pin_thread_to_cpu, set_timer_slack_ns, timer_slack_ns, RateError,
    RateLoop, RealtimeOptions, RealtimeReport, Wake,
};
