//! `crossvs-servo log-stats`: the timing statistics a flight log holds (wake-up latency,
//! core time, loop body, frame to command, command to datagram). Benchmarks that run the
//! loop or the links live in `crossvs-timing`.

use hdrhistogram::Histogram;

/// Percentiles of a latency distribution, microseconds.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Percentiles {
    /// Samples.
    pub samples: u64,
    /// Median, us.
    pub p50_us: f64,
    /// 99th percentile, us.
    pub p99_us: f64,
    /// 99.9th percentile, us.
    pub p999_us: f64,
    /// Largest, us.
    pub max_us: f64,
}

fn percentiles(h: &Histogram<u64>) -> Percentiles {
    let us = |v: u64| v as f64 * 1e-3;
    Percentiles {
        samples: h.len(),
        p50_us: us(h.value_at_quantile(0.5)),
        p99_us: us(h.value_at_quantile(0.99)),
        p999_us: us(h.value_at_quantile(0.999)),
        max_us: us(h.max()),
    }
}

fn histogram() -> Histogram<u64> {
    // 1 ns .. 60 s at 3 significant digits; values beyond are clamped to the top.
    match Histogram::new_with_bounds(1, 60_000_000_000, 3) {
        Ok(h) => h,
        Err(_) => {
            let mut h = Histogram::new(3).unwrap_or_else(|_| std::process::abort());
            h.auto(true);
            h
        }
    }
}

/// Timing statistics of a recorded run (from its flight log).
#[derive(Clone, Debug, serde::Serialize)]
pub struct LogStats {
    /// Ticks in the log.
    pub ticks: u64,
    /// Loop overruns at the end of the run.
    pub overruns: u64,
    /// Skipped deadlines at the end of the run.
    pub skipped: u64,
    /// Wake-up latency (woke - deadline).
    pub wake_latency: Percentiles,
    /// Time of the core's `tick`.
    pub core: Percentiles,
    /// The whole loop body of the previous tick (drain, link, core, queueing).
    pub loop_work: Percentiles,
    /// From a frame's publish time to the end of the core tick that first used it.
    pub publish_to_command: Percentiles,
    /// From a frame's capture time to the end of the core tick that first used it.
    pub capture_to_command: Percentiles,
    /// From a set-point's tick to the first datagram that carried it (links that report
    /// deliveries: the Bebop's PCMD, MAVLink's SET_POSITION_TARGET_LOCAL_NED; no samples
    /// otherwise).
    pub command_to_datagram: Percentiles,
}

/// Timing statistics of a flight log's records.
pub fn log_stats(records: &[crossvs_tick_record::TickRecord]) -> LogStats {
    let (mut wake, mut core, mut work, mut p2c, mut c2c, mut c2d) = (
        histogram(),
        histogram(),
        histogram(),
        histogram(),
        histogram(),
        histogram(),
    );
    let mut last_delivery = crossvs_tick_record::Delivery::default();
    for r in records {
        wake.saturating_record(r.wake_latency_ns.max(1));
        core.saturating_record(r.core_ns.max(1));
        if r.previous_work_ns > 0 {
            work.saturating_record(r.previous_work_ns);
        }
        if r.has_frame == 1 && r.outputs.processed_frame == r.frame.sequence {
            let done = r.now_ns + r.core_ns;
            p2c.saturating_record(done.saturating_sub(r.frame.publish_time_ns).max(1));
            c2c.saturating_record(done.saturating_sub(r.frame.capture_time_ns).max(1));
        }
        let d = r.delivery;
        if d.sent_ns != 0 && d != last_delivery {
            c2d.saturating_record(d.sent_ns.saturating_sub(d.command_time_ns).max(1));
            last_delivery = d;
        }
    }
    let last = records.last();
    LogStats {
        ticks: records.len() as u64,
        overruns: last.map_or(0, |r| r.overruns),
        skipped: last.map_or(0, |r| r.skipped),
        wake_latency: percentiles(&wake),
        core: percentiles(&core),
        loop_work: percentiles(&work),
        publish_to_command: percentiles(&p2c),
        capture_to_command: percentiles(&c2c),
        command_to_datagram: percentiles(&c2d),
    }
}
