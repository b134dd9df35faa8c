//! The closed loop the core benchmarks run: a crossvs-sim scenario (car, keypoint camera,
//! vehicle) driving the servo core tick by tick on simulated time, as fast as it goes.
//!
//! The loop mirrors crossvs-sim's experiment: frames are observed from the vehicle's true
//! camera pose every `frame_every_ticks` ticks and become visible to the servo once their
//! publish time (capture + latency) has passed; the command moves the vehicle by one tick.
//! Each `Servo::tick` call is timed with CLOCK_MONOTONIC around the call, outside the core.

use std::collections::VecDeque;
use std::path::Path;

use crossvs_world::scenario::{Scenario, ScenarioError, ScenarioFile};
use crossvs_world::vehicle::VehicleError;
use firmware_core::category::CAR;
use firmware_core::servo::{
    DesiredView, Servo, ServoConfigError, ServoState, TickInput, TickOutput,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use shm_schemas::KeypointFrame;

use crate::stats::LatencyHistogram;
use crossvs_clock::monotonic_ns;

/// The built-in scenarios: (file name, text).
pub const SCENARIOS: [(&str, &str); 2] = [
    (
        "core_6dof.toml",
        include_str!("../scenarios/core_6dof.toml"),
    ),
    (
        "core_4dof.toml",
        include_str!("../scenarios/core_4dof.toml"),
    ),
];

/// Why a closed-loop run failed.
#[derive(Debug, thiserror::Error)]
pub enum LoopError {
    /// A scenario did not parse or validate.
    #[error("scenario {name}: {source}")]
    Scenario {
        /// File name.
        name: String,
        /// The error.
        #[source]
        source: ScenarioError,
    },
    /// The core refused the scenario's configuration.
    #[error("servo configuration: {0}")]
    Servo(ServoConfigError),
    /// The vehicle refused a command.
    #[error("vehicle: {0}")]
    Vehicle(#[from] VehicleError),
    /// A recorded flight log could not be read or its core not built.
    #[error("flight log {path}: {message}")]
    Log {
        /// The file.
        path: std::path::PathBuf,
        /// What went wrong.
        message: String,
    },
}

/// Parses and resolves the built-in scenarios (built-in cars only).
pub fn builtin_scenarios() -> Result<Vec<Scenario>, LoopError> {
    SCENARIOS
        .iter()
        .map(|(name, text)| {
            ScenarioFile::from_toml_str(text, name)
                .and_then(|f| f.resolve(Path::new(".")))
                .map_err(|source| LoopError::Scenario {
                    name: (*name).to_string(),
                    source,
                })
        })
        .collect()
}

/// Builds the servo of a scenario (boxed: the core is large).
pub fn build_servo(scenario: &Scenario) -> Result<Box<Servo>, LoopError> {
    let desired = DesiredView {
        source_from_camera: scenario.source_from_desired_camera,
    };
    Servo::new(
        scenario.servo,
        &CAR,
        &scenario.source.keypoint_set(),
        &desired,
    )
    .map(Box::new)
    .map_err(LoopError::Servo)
}

/// What one tick of the loop saw, handed to the observer.
pub struct TickEvent<'a> {
    /// The core's output.
    pub output: &'a TickOutput,
    /// True when this tick carried a frame the core had not seen before.
    pub new_frame: bool,
    /// Wall time of the `Servo::tick` call, ns.
    pub tick_ns: u64,
    /// The least of `tick_ns` and [`RERUNS`] more calls of the same tick on copies of the
    /// core's state before it, when `tick_ns` exceeded [`RERUN_ABOVE_NS`]: the tick's own
    /// cost without the machine's pauses (the core is deterministic, every rerun computes
    /// the same output).
    pub rerun_ns: u64,
}

/// A tick slower than this is timed again, ns.
pub const RERUN_ABOVE_NS: u64 = 20_000;
/// How many more times.
pub const RERUNS: usize = 4;

/// Runs `scenario` (its seed offset by `seed_offset`) for all its ticks. `around_tick` wraps
/// each core call (it must call the closure it is given exactly once and return its
/// result), e.g. to count allocations; `observe` sees each tick.
pub fn run_scenario(
    scenario: &Scenario,
    seed_offset: u64,
    mut around_tick: impl FnMut(&mut dyn FnMut() -> TickOutput) -> TickOutput,
    mut observe: impl FnMut(&TickEvent<'_>),
) -> Result<(), LoopError> {
    let mut servo = build_servo(scenario)?;
    let mut rng = ChaCha8Rng::seed_from_u64(scenario.seed.wrapping_add(seed_offset));
    let mut vehicle = scenario.vehicle;
    let dt_s = scenario.tick_period_ns as f64 * 1e-9;
    let mut pending: VecDeque<KeypointFrame> = VecDeque::with_capacity(8);
    let mut latest: Option<KeypointFrame> = None;
    let mut sequence = 0u64;
    let start_ns = 1_000_000_000u64;
    for tick in 0..=scenario.max_ticks {
        let now = start_ns + tick * scenario.tick_period_ns;
        if tick % scenario.frame_every_ticks.max(1) == 0 {
            let camera_pose = vehicle.world_from_camera();
            pending.push_back(scenario.camera.observe(
                &camera_pose,
                &scenario.target,
                &mut rng,
                sequence,
                now,
                now + scenario.latency_ns,
            ));
            sequence += 1;
        }
        let mut new_frame = false;
        while pending.front().is_some_and(|f| f.publish_time_ns <= now) {
            latest = pending.pop_front();
            new_frame = true;
        }
        let state = vehicle.state(now);
        let input = TickInput {
            now_ns: now,
            frame: latest.as_ref(),
            vehicle: &state,
        };
        // The state before the tick, to time a slow tick again on identical inputs.
        let before = (*servo).clone();
        let mut tick_ns = 0;
        let output = around_tick(&mut || {
            let t0 = monotonic_ns();
            let out = servo.tick(&input);
            tick_ns = monotonic_ns().saturating_sub(t0);
            out
        });
        let mut rerun_ns = tick_ns;
        if tick_ns > RERUN_ABOVE_NS {
            for _ in 0..RERUNS {
                let mut again = before.clone();
                let t0 = monotonic_ns();
                let _ = std::hint::black_box(again.tick(&input));
                rerun_ns = rerun_ns.min(monotonic_ns().saturating_sub(t0));
            }
        }
        observe(&TickEvent {
            output: &output,
            new_frame,
            tick_ns,
            rerun_ns,
        });
        vehicle.apply(&output.command, dt_s)?;
    }
    Ok(())
}

/// Tick latency distributions of one scenario.
#[derive(Clone, Debug, Default)]
pub struct TickHistograms {
    /// Every tick.
    pub all: LatencyHistogram,
    /// Every tick, slow ones as the least of five calls on identical inputs
    /// ([`TickEvent::rerun_ns`]; recorded logs: as `all`).
    pub all_rerun: LatencyHistogram,
    /// Ticks that carried a new frame (PnP, reconstruction, induction).
    pub with_frame: LatencyHistogram,
    /// Ticks without a new frame.
    pub without_frame: LatencyHistogram,
    /// By servo state after the tick: waiting, stereo init, servoing, converged.
    pub by_state: [LatencyHistogram; 4],
    /// Runs that reached Converged.
    pub converged_runs: u32,
    /// Runs.
    pub runs: u32,
    /// Recorded logs only: the first tick whose replayed outputs differ from the logged
    /// ones (a log from another build); `None` when the replay was exact.
    pub replay_diverged_at: Option<u64>,
}

/// Index of a state in [`TickHistograms::by_state`].
pub fn state_index(state: ServoState) -> usize {
    match state {
        ServoState::WaitingForTarget => 0,
        ServoState::StereoInit => 1,
        ServoState::Servoing => 2,
        ServoState::Converged => 3,
    }
}

/// Names of the states, in [`TickHistograms::by_state`] order.
pub const STATE_NAMES: [&str; 4] = ["waiting", "stereo init", "servoing", "converged"];

/// Runs `runs` seeds of `scenario` and collects the tick latencies.
pub fn measure_ticks(scenario: &Scenario, runs: u32) -> Result<TickHistograms, LoopError> {
    let mut h = TickHistograms::default();
    for run in 0..runs {
        let mut converged = false;
        run_scenario(
            scenario,
            u64::from(run),
            |tick| tick(),
            |e| {
                h.all.record(e.tick_ns);
                h.all_rerun.record(e.rerun_ns);
                if e.new_frame {
                    h.with_frame.record(e.tick_ns);
                } else {
                    h.without_frame.record(e.tick_ns);
                }
                h.by_state[state_index(e.output.status.state)].record(e.tick_ns);
                converged |= e.output.status.state == ServoState::Converged;
            },
        )?;
        h.runs += 1;
        h.converged_runs += u32::from(converged);
    }
    Ok(h)
}

/// Replays a recorded flight log `runs` times through a fresh core (configured from the
/// log's header) and collects the tick latencies: the core on real inputs, timed the same
/// way as the closed loop. "With a new frame": the tick processed a frame it had not seen.
pub fn measure_log(path: &Path, runs: u32) -> Result<TickHistograms, LoopError> {
    let bad = |message: String| LoopError::Log {
        path: path.to_path_buf(),
        message,
    };
    let log = crossvs_servo::flightlog::read_log(path).map_err(|e| bad(e.to_string()))?;
    if log.records.is_empty() {
        return Err(bad("no tick records".into()));
    }
    let mut h = TickHistograms::default();
    for _ in 0..runs {
        let mut servo =
            crossvs_servo::replay::servo_for_log(&log).map_err(|e| bad(e.to_string()))?;
        let mut converged = false;
        let mut last_processed = u64::MAX;
        for r in &log.records {
            let t0 = monotonic_ns();
            let full = crossvs_servo_host::tick_on_record(&mut servo, r);
            let tick_ns = monotonic_ns().saturating_sub(t0);
            let out = crossvs_tick_record::CoreOutputs::from_tick_output(&full);
            h.all.record(tick_ns);
            h.all_rerun.record(tick_ns);
            let new_frame =
                out.processed_frame != u64::MAX && out.processed_frame != last_processed;
            last_processed = out.processed_frame;
            if new_frame {
                h.with_frame.record(tick_ns);
            } else {
                h.without_frame.record(tick_ns);
            }
            let state = full.status.state;
            h.by_state[state_index(state)].record(tick_ns);
            converged |= state == ServoState::Converged;
            if h.replay_diverged_at.is_none()
                && crossvs_servo::replay::first_difference(r.tick, &r.outputs, &out).is_some()
            {
                h.replay_diverged_at = Some(r.tick);
            }
        }
        h.runs += 1;
        h.converged_runs += u32::from(converged);
    }
    Ok(h)
}
