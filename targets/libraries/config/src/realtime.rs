//! `[realtime]`: what the servo's loop thread asks of the OS (applied by
//! `crossvs_servo::rate::apply_realtime`).

/// Real-time settings asked of the OS, and the loop's spin margin.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeOptions {
    /// SCHED_FIFO priority (1..=99); `None` keeps the default scheduler.
    #[serde(default)]
    pub fifo_priority: Option<u8>,
    /// Pin the loop thread to this CPU; `None` leaves it free.
    #[serde(default)]
    pub cpu: Option<u16>,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)`: no page faults in the loop.
    #[serde(default)]
    pub lock_memory: bool,
    /// Timer slack of the loop thread, ns (`PR_SET_TIMERSLACK`, no privilege needed;
    /// default 1: wake-ups as exact as the timer allows; 0 keeps the OS default of 50 us).
    #[serde(default = "default_timer_slack_ns")]
    pub timer_slack_ns: u64,
    /// Spin on the clock for this long before each deadline instead of sleeping, us
    /// (default 0: sleep to the deadline). Costs `margin / period` of one CPU.
    #[serde(default)]
    pub spin_margin_us: u32,
}

fn default_timer_slack_ns() -> u64 {
    1
}

impl Default for RealtimeOptions {
    /// No priority, no pinning, no locking; timer slack 1 ns; no spinning.
    fn default() -> Self {
        Self {
            fifo_priority: None,
            cpu: None,
            lock_memory: false,
            timer_slack_ns: default_timer_slack_ns(),
            spin_margin_us: 0,
        }
    }
}

impl RealtimeOptions {
    /// The spin margin, ns.
    pub fn spin_margin_ns(&self) -> u64 {
        u64::from(self.spin_margin_us).saturating_mul(1_000)
    }
}
