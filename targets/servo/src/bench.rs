//! Timing benchmarks (the `timing/` crate formalises them):
//! - [`jitter`]: wake-up latency of the [`RateLoop`] (woke - deadline) at a rate;
//! - [`publish_to_command`]: latency from a KeypointFrame's publish time (a publisher
//!   thread on its own iceoryx2 node) to the servo command that first used it leaving the
//!   loop (after `VehicleLink::send` returned), through the real loop body.

use std::time::Duration;

use hdrhistogram::Histogram;
use shm_schemas::KeypointFrame;

use crate::config::Resolved;
use crate::host::{build_servo, ServoHost, TickTiming};
use crate::ipc::{create_node, publisher, send, subscriber, IpcError};
use crate::link::{SimLink, VehicleLink};
use crate::rate::{apply_realtime, monotonic_ns, RateLoop, RealtimeOptions, RealtimeReport};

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

/// Wake-up jitter of a loop run.
#[derive(Clone, Debug, serde::Serialize)]
pub struct JitterReport {
    /// Loop rate, Hz.
    pub rate_hz: f64,
    /// Wake-up latency (woke - deadline).
    pub wake_latency: Percentiles,
    /// Ticks whose previous work ran past their deadline.
    pub overruns: u64,
    /// Deadlines skipped entirely.
    pub misses: u64,
    /// The real-time settings in force.
    pub realtime: String,
}

/// Runs an empty [`RateLoop`] at `rate_hz` for `ticks` ticks on the calling thread.
pub fn jitter(
    rate_hz: f64,
    ticks: u64,
    realtime: &RealtimeOptions,
) -> Result<JitterReport, crate::rate::RateError> {
    let rt: RealtimeReport = apply_realtime(realtime);
    let mut rate = RateLoop::at_rate(rate_hz)?.with_spin_margin_ns(realtime.spin_margin_ns());
    let mut h = histogram();
    for _ in 0..ticks {
        let w = rate.wait();
        h.saturating_record(w.latency_ns().max(1));
    }
    Ok(JitterReport {
        rate_hz,
        wake_latency: percentiles(&h),
        overruns: rate.overruns(),
        misses: rate.skipped(),
        realtime: if rt.warnings.is_empty() {
            rt.to_string()
        } else {
            format!("{rt} ({})", rt.warnings.join("; "))
        },
    })
}

/// Publish-to-command latency of a run.
#[derive(Clone, Debug, serde::Serialize)]
pub struct LatencyReport {
    /// Servo loop rate, Hz.
    pub rate_hz: f64,
    /// Frame rate of the publisher, Hz.
    pub frame_rate_hz: f64,
    /// Publish time to the command leaving the loop.
    pub publish_to_command: Percentiles,
    /// Publish time to the frame being received by the loop (part of the above).
    pub publish_to_receive: Percentiles,
}

/// Runs the servo loop body at the config's rate for `seconds`, fed by a publisher thread
/// sending `frame` (fresh timestamps each time) at `frame_rate_hz` on a unique service.
pub fn publish_to_command(
    config: &Resolved,
    frame: KeypointFrame,
    frame_rate_hz: f64,
    seconds: f64,
) -> Result<LatencyReport, IpcError> {
    let prefix = format!("crossvs/bench-{}", std::process::id());
    let service = format!("{prefix}/keypoints");
    let node = create_node(&format!("crossvs-bench-servo-{}", std::process::id()))?;
    let sub = subscriber::<KeypointFrame>(&node, &service)?;
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let stop_p = std::sync::Arc::clone(&stop);
    let service_p = service.clone();
    let period_frames = Duration::from_secs_f64(1.0 / frame_rate_hz.clamp(0.1, 1000.0));
    let pub_thread = std::thread::spawn(move || -> Result<(), IpcError> {
        let node = create_node(&format!("crossvs-bench-camera-{}", std::process::id()))?;
        let p = publisher::<KeypointFrame>(&node, &service_p)?;
        // Move the whole frame in (a closure capturing only some of its fields trips rustc).
        let template: KeypointFrame = frame;
        let mut sequence = 0;
        while !stop_p.load(std::sync::atomic::Ordering::Relaxed) {
            let now = monotonic_ns();
            let f = KeypointFrame {
                sequence,
                capture_time_ns: now,
                publish_time_ns: monotonic_ns(),
                ..template
            };
            send(&p, &f);
            sequence += 1;
            std::thread::sleep(period_frames);
        }
        Ok(())
    });
    let sim = config.sim_link.unwrap_or(crate::config::SimLinkConfig {
        initial_world_from_body: firmware_core::geometry::Pose::identity(),
        time_constant_s: 0.3,
        command_timeout_ns: 500_000_000,
    });
    let mut link = SimLink::new(&sim, config.servo.mode, config.servo.body_from_camera);
    let servo = build_servo(config).map_err(|e| IpcError::Setup {
        what: "servo".into(),
        message: e.to_string(),
    })?;
    let mut host = ServoHost::new(servo);
    let mut to_command = histogram();
    let mut to_receive = histogram();
    let mut rate = RateLoop::new(config.period_ns, monotonic_ns() + config.period_ns);
    let end = monotonic_ns() + (seconds * 1e9) as u64;
    let mut last_seq = u64::MAX;
    while monotonic_ns() < end {
        let wake = rate.wait();
        let mut newest: Option<(u64, u64)> = None;
        while let Ok(Some(s)) = sub.receive() {
            let f = s.payload();
            to_receive.saturating_record(monotonic_ns().saturating_sub(f.publish_time_ns).max(1));
            newest = Some((f.sequence, f.publish_time_ns));
            host.offer_frame(f);
        }
        let now = monotonic_ns();
        let record = host.tick(
            now,
            &mut link,
            &TickTiming {
                deadline_ns: wake.deadline_ns,
                wake_latency_ns: wake.latency_ns(),
                ..TickTiming::default()
            },
        );
        let sent = monotonic_ns();
        if let Some((seq, published)) = newest {
            if record.has_frame == 1 && record.frame.sequence == seq && seq != last_seq {
                to_command.saturating_record(sent.saturating_sub(published).max(1));
                last_seq = seq;
            }
        }
    }
    let _ = link.hold(monotonic_ns());
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    if let Ok(r) = pub_thread.join() {
        r?;
    }
    Ok(LatencyReport {
        rate_hz: 1e9 / config.period_ns as f64,
        frame_rate_hz,
        publish_to_command: percentiles(&to_command),
        publish_to_receive: percentiles(&to_receive),
    })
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
    /// deliveries: the Bebop's PCMD; no samples otherwise).
    pub command_to_datagram: Percentiles,
}

/// Timing statistics of a flight log's records.
pub fn log_stats(records: &[crate::flightlog::TickRecord]) -> LogStats {
    let (mut wake, mut core, mut work, mut p2c, mut c2c, mut c2d) = (
        histogram(),
        histogram(),
        histogram(),
        histogram(),
        histogram(),
        histogram(),
    );
    let mut last_delivery = crate::link::Delivery::default();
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
