//! `jitter`: wake-up latency of the fixed-rate loop at several rates, with and without
//! real-time settings (SCHED_FIFO, mlockall, CPU affinity), measured side by side.
//!
//! Each (rate, mode) pair runs in a fresh thread (scheduling policy and affinity are
//! per thread) for its share of the duration; pairs alternate round by round so that
//! background load falls on all of them alike. After a run that locked memory, the memory
//! is unlocked again. A refused setting is reported as "not permitted", and the run still
//! happens (with the settings that were granted).
//!
//! Modes: `default` (nothing asked), `slack 1 ns` (the thread's timer slack lowered from
//! Linux's 50 us default, which needs no privilege), `slack 1 ns + spin` (the same, and the
//! loop sleeps only until `spin_margin_us` before each deadline and spins on the clock for
//! the rest: no privilege either, `margin / period` of one CPU) and `realtime` (SCHED_FIFO,
//! mlockall, one CPU: real-time threads get no timer slack).

use serde::Serialize;

use crate::report::{Goal, Section, Table};
use crate::stats::{format_ns, LatencyHistogram, Summary};
use crossvs_clock::NS_PER_S;
use crossvs_config::realtime::RealtimeOptions;
use crossvs_servo::rate::{
    apply_realtime, period_ns, set_timer_slack_ns, timer_slack_ns, RateLoop, RealtimeReport,
};

/// Scheduling of a loop thread.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// The default scheduler, nothing asked of the OS.
    Default,
    /// The default scheduler with the thread's timer slack at 1 ns (no privilege needed).
    LowSlack,
    /// [`Mode::LowSlack`] plus the loop's spin margin before each deadline.
    Spin,
    /// SCHED_FIFO, memory locked, pinned to one CPU (whatever of it is permitted).
    Realtime,
}

impl Mode {
    /// Name in tables.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Default => "default",
            Mode::LowSlack => "slack 1 ns",
            Mode::Spin => "slack 1 ns + spin",
            Mode::Realtime => "realtime",
        }
    }
}

/// Settings of the `jitter` benchmark.
#[derive(Clone, Debug, Serialize)]
pub struct JitterConfig {
    /// Loop rates, Hz.
    pub rates_hz: Vec<f64>,
    /// Time per (rate, mode), seconds.
    pub duration_s: f64,
    /// Chunks per (rate, mode); pairs alternate chunk by chunk.
    pub rounds: u32,
    /// Modes to compare.
    pub modes: Vec<Mode>,
    /// SCHED_FIFO priority of the real-time mode.
    pub fifo_priority: u8,
    /// CPU the real-time mode pins to.
    pub cpu: u16,
    /// Spin margin of the spinning mode, us.
    pub spin_margin_us: u32,
}

impl Default for JitterConfig {
    fn default() -> Self {
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        Self {
            rates_hz: vec![50.0, 200.0, 1000.0],
            duration_s: 3.0,
            rounds: 3,
            modes: vec![Mode::Default, Mode::LowSlack, Mode::Spin, Mode::Realtime],
            fifo_priority: 80,
            cpu: (cpus.saturating_sub(1)) as u16,
            spin_margin_us: 200,
        }
    }
}

/// What one (rate, mode) pair measured.
#[derive(Clone, Debug)]
pub struct JitterRun {
    /// Rate, Hz.
    pub rate_hz: f64,
    /// Mode.
    pub mode: Mode,
    /// Wake-up latency (woke - deadline), ns.
    pub latency: LatencyHistogram,
    /// Wake-ups.
    pub ticks: u64,
    /// Wake-ups later than one whole period after their deadline.
    pub late_by_a_period: u64,
    /// Deadlines skipped by the loop because a wake-up came after them.
    pub skipped: u64,
    /// What the OS granted (the last chunk's report).
    pub granted: RealtimeReport,
}

/// Runs one chunk of `duration_ns` at `period` in a new thread.
fn chunk(
    period: u64,
    duration_ns: u64,
    mode: Mode,
    options: RealtimeOptions,
) -> (LatencyHistogram, u64, u64, u64, RealtimeReport) {
    let handle = std::thread::spawn(move || {
        let granted = match mode {
            Mode::Default => RealtimeReport::default(),
            Mode::LowSlack | Mode::Spin => {
                let mut r = RealtimeReport::default();
                if let Err(e) = set_timer_slack_ns(1) {
                    r.warnings
                        .push(format!("timer slack 1 ns not permitted ({e})"));
                }
                r
            }
            Mode::Realtime => apply_realtime(&options),
        };
        let mut latency = LatencyHistogram::new();
        let ticks = (duration_ns / period).max(1);
        let spin_ns = if mode == Mode::Spin {
            options.spin_margin_ns()
        } else {
            0
        };
        let mut rate = RateLoop::new(period, crossvs_clock::monotonic_ns() + period)
            .with_spin_margin_ns(spin_ns);
        let mut late = 0;
        for _ in 0..ticks {
            let wake = rate.wait();
            let l = wake.latency_ns();
            if l >= period {
                late += 1;
            }
            latency.record(l);
        }
        let skipped = rate.skipped();
        if granted.memory_locked {
            // SAFETY: plain system call without pointers.
            unsafe { libc::munlockall() };
        }
        (latency, ticks, late, skipped, granted)
    });
    handle.join().unwrap_or_else(|_| {
        (
            LatencyHistogram::new(),
            0,
            0,
            0,
            RealtimeReport {
                warnings: vec!["the loop thread panicked".to_string()],
                ..RealtimeReport::default()
            },
        )
    })
}

/// Runs the benchmark.
pub fn measure(config: &JitterConfig) -> Result<Vec<JitterRun>, crossvs_servo::rate::RateError> {
    let mut runs = Vec::new();
    for &rate_hz in &config.rates_hz {
        period_ns(rate_hz)?;
        for &mode in &config.modes {
            runs.push(JitterRun {
                rate_hz,
                mode,
                latency: LatencyHistogram::new(),
                ticks: 0,
                late_by_a_period: 0,
                skipped: 0,
                granted: RealtimeReport::default(),
            });
        }
    }
    let rounds = config.rounds.max(1);
    let chunk_ns = ((config.duration_s.max(0.0) * NS_PER_S as f64) as u64) / u64::from(rounds);
    for _ in 0..rounds {
        for run in runs.iter_mut() {
            let period = period_ns(run.rate_hz)?;
            let options = RealtimeOptions {
                fifo_priority: Some(config.fifo_priority),
                cpu: Some(config.cpu),
                lock_memory: true,
                timer_slack_ns: 1,
                spin_margin_us: config.spin_margin_us,
            };
            let (latency, ticks, late, skipped, granted) =
                chunk(period, chunk_ns, run.mode, options);
            run.latency.merge(&latency);
            run.ticks += ticks;
            run.late_by_a_period += late;
            run.skipped += skipped;
            run.granted = granted;
        }
    }
    Ok(runs)
}

#[derive(Serialize)]
struct RunJson {
    rate_hz: f64,
    mode: Mode,
    ticks: u64,
    wake_latency: Summary,
    late_by_a_period: u64,
    skipped: u64,
    sched_fifo_priority: Option<u8>,
    cpu: Option<u16>,
    memory_locked: bool,
    refused: Vec<String>,
}

/// Turns runs into the `jitter` section.
pub fn section(config: &JitterConfig, runs: &[JitterRun]) -> Section {
    let mut s = Section::new(
        "jitter",
        serde_json::to_value(config).unwrap_or(serde_json::Value::Null),
    );
    let mut table = Table::new(
        format!(
            "fixed-rate loop wake-up latency (woke - deadline), clock_nanosleep(TIMER_ABSTIME) \
             on absolute deadlines, {:.1} s per row in {} interleaved rounds",
            config.duration_s, config.rounds
        ),
        &[
            "rate",
            "mode",
            "granted",
            "ticks",
            "p50",
            "p99",
            "p99.9",
            "max",
            ">1 period late",
            "skipped",
        ],
    );
    let default_slack = timer_slack_ns();
    let mut json = Vec::new();
    for r in runs {
        let sum = r.latency.summary();
        let granted = match r.mode {
            Mode::Default => format!("slack {}", format_ns(default_slack)),
            Mode::LowSlack => "-".to_string(),
            Mode::Spin => format!("spin {} us", config.spin_margin_us),
            Mode::Realtime => format!(
                "FIFO {}, CPU {}, mlock {}",
                r.granted
                    .fifo_priority
                    .map_or("not permitted".to_string(), |p| p.to_string()),
                r.granted
                    .cpu
                    .map_or("not permitted".to_string(), |c| c.to_string()),
                if r.granted.memory_locked {
                    "yes"
                } else {
                    "not permitted"
                }
            ),
        };
        table.push(vec![
            format!("{} Hz", r.rate_hz),
            r.mode.name().to_string(),
            granted,
            r.ticks.to_string(),
            format_ns(sum.p50_ns),
            format_ns(sum.p99_ns),
            format_ns(sum.p999_ns),
            format_ns(sum.max_ns),
            r.late_by_a_period.to_string(),
            r.skipped.to_string(),
        ]);
        for w in &r.granted.warnings {
            let note = format!("{} Hz {}: {w}", r.rate_hz, r.mode.name());
            if !s.notes.contains(&note) {
                s.notes.push(note);
            }
        }
        json.push(RunJson {
            rate_hz: r.rate_hz,
            mode: r.mode,
            ticks: r.ticks,
            wake_latency: sum,
            late_by_a_period: r.late_by_a_period,
            skipped: r.skipped,
            sched_fifo_priority: r.granted.fifo_priority,
            cpu: r.granted.cpu,
            memory_locked: r.granted.memory_locked,
            refused: r.granted.warnings.clone(),
        });
    }
    s.tables.push(table);
    let unprivileged = [Mode::Default, Mode::LowSlack, Mode::Spin];
    for mode in unprivileged
        .into_iter()
        .filter(|m| config.modes.contains(m))
    {
        let name = format!(
            "loop wake-up p99 at 200 Hz, no real-time privileges ({})",
            mode.name()
        );
        let at_200 = runs
            .iter()
            .find(|r| r.mode == mode && (r.rate_hz - 200.0).abs() < 1e-9);
        s.goals.push(match at_200 {
            Some(r) => {
                let p99 = r.latency.summary().p99_ns;
                Goal::new(&name, "<= 100 us", format_ns(p99), Some(p99 <= 100_000))
            }
            None => Goal::new(&name, "<= 100 us", "not run".into(), None),
        });
    }
    s.results = serde_json::json!({ "runs": json });
    s
}
