//! `alloc`: allocations per tick, counted by [`crate::alloc_count::CountingAllocator`]
//! (which the `crossvs-timing` binary installs), in two loops run in-process:
//!
//! - `core tick`: `Servo::tick` alone, in the closed loop of [`crate::coretick`];
//! - `host loop body`: what the servo process does per tick after its sleep, with the
//!   process's own code: drain the keypoint subscriber (iceoryx2) into
//!   `ServoHost::offer_frame` (`ServoPorts::drain_keypoints`), `ServoHost::tick` (vehicle
//!   link state, core tick, command out on the simulator's `SimLink`), Telemetry and the
//!   simulated ground truth queued for the output thread (`ServoPorts::out`), the tick's
//!   record pushed into the flight log's ring: the body of `crossvs_servo::run`. The
//!   simulated camera publishes the frames from outside the counted region (that is the
//!   perception process's work); the output and flight-log writer threads are not counted
//!   (counts are per thread: they are not the loop thread).

use crossvs_config::servo_config::{ServiceNames, SimLinkConfig};
use crossvs_experiment::link::SimLink;
use crossvs_servo::flightlog::{FlightLog, LogHeader};
use crossvs_servo::ipc::ServoPorts;
use crossvs_servo_host::VehicleLink;
use crossvs_servo_host::{telemetry, ServoHost, TickTiming};
use crossvs_world::scenario::Scenario;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use shm_schemas::Telemetry;

use crate::alloc_count::{count_allocations, AllocCounts};
use crate::coretick::{self, LoopError};

/// Allocations seen in one loop.
#[derive(Clone, Debug, Default, Serialize)]
pub struct AllocResult {
    /// Which loop.
    pub name: String,
    /// Ticks counted.
    pub ticks: u64,
    /// Ticks that allocated or reallocated at least once.
    pub ticks_with_allocations: u64,
    /// All events together.
    pub total: AllocCounts,
    /// Most allocations plus reallocations in one tick.
    pub max_per_tick: u64,
    /// The first ticks (index within their run) that allocated, at most 10.
    pub first_allocating_ticks: Vec<u64>,
    /// Per step of the loop body (empty for the core tick alone).
    pub steps: Vec<(String, AllocCounts)>,
    /// Allocations plus reallocations in every tick but each run's first.
    pub after_first_tick: u64,
    /// Caveats of the run.
    pub notes: Vec<String>,
}

/// The steps of the host loop body, in order.
pub const HOST_STEPS: [&str; 4] = [
    "drain keypoints (iceoryx2 receive, offer_frame)",
    "ServoHost::tick (link state, core, command)",
    "Telemetry + ground truth out (output thread rings)",
    "flight log ring push",
];

impl AllocResult {
    fn new(name: &str) -> Self {
        Self {
            name: name.to_string(),
            ..Self::default()
        }
    }

    fn add(&mut self, tick: u64, c: &AllocCounts) {
        self.ticks += 1;
        self.total.allocations += c.allocations;
        self.total.reallocations += c.reallocations;
        self.total.deallocations += c.deallocations;
        self.total.bytes += c.bytes;
        if c.acquisitions() > 0 || c.deallocations > 0 {
            self.ticks_with_allocations += 1;
            if self.first_allocating_ticks.len() < 10 {
                self.first_allocating_ticks.push(tick);
            }
        }
        self.max_per_tick = self.max_per_tick.max(c.acquisitions());
        if tick > 0 {
            self.after_first_tick += c.acquisitions();
        }
    }

    /// Allocations plus reallocations per tick, on average.
    pub fn per_tick(&self) -> f64 {
        self.total.acquisitions() as f64 / self.ticks.max(1) as f64
    }
}

/// Counts `Servo::tick` alone over `runs` seeds of `scenario`.
pub fn core_tick(scenario: &Scenario, runs: u32) -> Result<AllocResult, LoopError> {
    let mut r = AllocResult::new(&format!("core tick ({})", scenario.name));
    for run in 0..runs {
        let mut tick = 0u64;
        let counts = std::cell::Cell::new(AllocCounts::default());
        coretick::run_scenario(
            scenario,
            u64::from(run),
            |f| {
                let (out, c) = count_allocations(f);
                counts.set(c);
                out
            },
            |_| {
                r.add(tick, &counts.get());
                tick += 1;
            },
        )?;
    }
    Ok(r)
}

/// Why the host loop could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum HostLoopError {
    /// The closed loop's scenario or servo.
    #[error(transparent)]
    Loop(#[from] LoopError),
    /// iceoryx2 setup.
    #[error(transparent)]
    Ipc(#[from] crossvs_servo::ipc::IpcError),
    /// The flight log.
    #[error(transparent)]
    Log(#[from] crossvs_servo::flightlog::LogError),
}

/// Counts the servo process's loop body over one run of `scenario`; the flight log goes to
/// `log_path` (removed afterwards).
pub fn host_loop(
    scenario: &Scenario,
    log_path: &std::path::Path,
) -> Result<AllocResult, HostLoopError> {
    let mut r = AllocResult::new(&format!("host loop body ({})", scenario.name));
    r.steps = HOST_STEPS
        .iter()
        .map(|n| ((*n).to_string(), AllocCounts::default()))
        .collect();
    let prefix = format!(
        "crossvs-timing/alloc/{}-{}",
        std::process::id(),
        crossvs_clock::monotonic_ns()
    );
    let names = ServiceNames::with_prefix(&prefix);
    // The servo process's own ports: keypoint subscriber, output thread for telemetry and
    // ground truth.
    let mut ports = ServoPorts::open("crossvs-timing-alloc", &names, true, false)?;
    // Perception's side and the telemetry consumer, on a node of their own.
    let peer = crossvs_servo::ipc::create_node("crossvs-timing-alloc-peer")?;
    let keypoints_out = crossvs_servo::ipc::keypoint_publisher(&peer, &names.keypoints)?;
    let telemetry_in = crossvs_servo::ipc::subscriber::<Telemetry>(&peer, &names.telemetry)?;

    let servo = coretick::build_servo(scenario)?;
    let mut host = ServoHost::new(servo);
    let vehicle = scenario.vehicle;
    let body_from_camera = vehicle.body_from_camera();
    let link_config = SimLinkConfig {
        initial_world_from_body: vehicle.world_from_camera() * body_from_camera.inverse(),
        time_constant_s: 0.4,
        command_timeout_ns: 500_000_000,
    };
    let mut link = SimLink::new(&link_config, scenario.servo.mode, body_from_camera);
    let header = LogHeader::new(
        String::new(),
        "crossvs-timing alloc".to_string(),
        scenario.source.keypoint_set(),
        scenario.source_from_desired_camera,
    );
    let mut log = FlightLog::start(log_path, &header, 4096)?;
    let mut rng = ChaCha8Rng::seed_from_u64(scenario.seed);
    let start_ns = 1_000_000_000u64;
    let mut sequence = 0;
    for tick in 0..=scenario.max_ticks {
        let now = start_ns + tick * scenario.tick_period_ns;
        // Perception's side, not counted.
        if tick % scenario.frame_every_ticks.max(1) == 0 {
            let capture = now.saturating_sub(scenario.latency_ns);
            let frame = scenario.camera.observe(
                &link.vehicle().world_from_camera(),
                &scenario.target,
                &mut rng,
                sequence,
                capture,
                now,
            );
            sequence += 1;
            crossvs_servo::ipc::send(&keypoints_out, &frame);
        }
        let timing = TickTiming {
            deadline_ns: now,
            ..TickTiming::default()
        };
        // The servo process's loop body (crossvs_servo::run), counted step by step.
        let ((), drain) = count_allocations(|| ports.drain_keypoints(|f| host.offer_frame(f)));
        let (record, core) = count_allocations(|| host.tick(now, &mut link, &timing));
        let (_, publish) = count_allocations(|| {
            ports.out.telemetry(&telemetry(&record));
            if let Some(gt) = link.ground_truth() {
                ports.out.ground_truth(&gt);
            }
        });
        let (_, push) = count_allocations(|| {
            log.push_with_map(&record, &host.servo().reconstruction().points())
        });
        let steps = [drain, core, publish, push];
        for (total, c) in r.steps.iter_mut().zip(&steps) {
            total.1 = sum(&total.1, c);
        }
        let c = steps.iter().fold(AllocCounts::default(), |a, c| sum(&a, c));
        r.add(tick, &c);
        // The telemetry consumer's side, not counted.
        while let Ok(Some(_)) = telemetry_in.receive() {}
    }
    ports.out.finish();
    let failures = ports.out.failures();
    log.finish()?;
    let _ = std::fs::remove_file(log_path);
    if failures > 0 {
        r.notes.push(format!(
            "{}: {failures} telemetry/ground-truth samples dropped by the output thread's rings: \
             this loop runs on simulated time as fast as it can, far faster than real time, \
             and the output thread drains every 5 ms (no effect on the counts)",
            scenario.name
        ));
    }
    Ok(r)
}

fn sum(a: &AllocCounts, b: &AllocCounts) -> AllocCounts {
    AllocCounts {
        allocations: a.allocations + b.allocations,
        reallocations: a.reallocations + b.reallocations,
        deallocations: a.deallocations + b.deallocations,
        bytes: a.bytes + b.bytes,
    }
}

/// Turns results into the `alloc` section; `installed` says whether the counting allocator
/// was active (without it every count is 0 and meaningless).
pub fn section(results: &[AllocResult], installed: bool, runs: u32) -> crate::report::Section {
    use crate::report::{Goal, Section, Table};
    let mut s = Section::new("alloc", serde_json::json!({ "runs_per_scenario": runs }));
    let mut t = Table::new(
        "allocator calls per tick on the loop thread (counting global allocator)",
        &[
            "loop",
            "ticks",
            "ticks that allocated",
            "allocs+reallocs",
            "frees",
            "bytes",
            "max per tick",
            "first allocating ticks",
        ],
    );
    for r in results {
        t.push(vec![
            r.name.clone(),
            r.ticks.to_string(),
            r.ticks_with_allocations.to_string(),
            r.total.acquisitions().to_string(),
            r.after_first_tick.to_string(),
            r.total.deallocations.to_string(),
            r.total.bytes.to_string(),
            r.max_per_tick.to_string(),
            format!("{:?}", r.first_allocating_ticks),
        ]);
    }
    s.tables.push(t);
    for r in results {
        s.notes.extend(r.notes.iter().cloned());
    }
    let mut steps = Table::new(
        "host loop body by step: allocator calls over the whole run",
        &["loop", "step", "allocs+reallocs", "frees", "bytes"],
    );
    for r in results {
        for (name, c) in &r.steps {
            steps.push(vec![
                r.name.clone(),
                name.clone(),
                c.acquisitions().to_string(),
                c.deallocations.to_string(),
                c.bytes.to_string(),
            ]);
        }
    }
    if !steps.rows.is_empty() {
        s.tables.push(steps);
    }
    if !installed {
        s.notes.push(
            "the counting allocator is not installed in this process: counts are not valid".into(),
        );
    }
    for (label, prefix) in [
        ("core tick", "core tick"),
        ("host loop body", "host loop body"),
    ] {
        let rows: Vec<&AllocResult> = results
            .iter()
            .filter(|r| r.name.starts_with(prefix))
            .collect();
        let goal = format!("allocations per tick, {label}");
        s.goals.push(if rows.is_empty() || !installed {
            Goal::new(&goal, "0", "not measured".into(), None)
        } else {
            let total: u64 = rows.iter().map(|r| r.total.acquisitions()).sum();
            let ticks: u64 = rows.iter().map(|r| r.ticks).sum();
            Goal::new(
                &goal,
                "0",
                format!("{total} in {ticks} ticks"),
                Some(total == 0),
            )
        });
        if installed && !rows.is_empty() {
            let later: u64 = rows.iter().map(|r| r.after_first_tick).sum();
            s.goals.push(Goal::new(
                &format!("allocations per tick, {label}, every tick after each run's first"),
                "0",
                format!("{later}"),
                Some(later == 0),
            ));
        }
    }
    s.results = serde_json::json!({ "loops": results, "counting_allocator_installed": installed });
    s
}
