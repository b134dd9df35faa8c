//! The servo loop body allocates nothing per tick after warm-up: a counting global
//! allocator (counting on the loop thread only; the flight log's writer thread may
//! allocate) over thousands of ticks of a closed loop with the simulated vehicle, frames
//! from the synthetic camera, a perception dropout and invalid frames.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

use crossvs_experiment::link::SimLink;
use crossvs_servo::flightlog::{FlightLog, LogHeader};
use crossvs_servo_host::VehicleLink;
use crossvs_servo_host::{build_servo, telemetry, ServoHost, TickTiming};
use crossvs_sim::demo::config_from_scenario;
use crossvs_tests::{temp_dir, write_scenario};
use crossvs_world::scenario::ScenarioFile;
use rand::SeedableRng;

struct Counting;

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

fn note() {
    if COUNTING.try_with(Cell::get).unwrap_or(false) {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: forwards to the system allocator; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn counted<T>(f: impl FnOnce() -> T) -> T {
    COUNTING.with(|c| c.set(true));
    let out = f();
    COUNTING.with(|c| c.set(false));
    out
}

#[test]
fn the_loop_body_allocates_nothing_per_tick_after_warm_up() {
    let dir = temp_dir("alloc");
    let path = write_scenario(&dir, "");
    let file = ScenarioFile::load(&path).unwrap();
    let scenario = file.resolve(&dir).unwrap();
    let config = config_from_scenario(&file, &scenario, &dir, "crossvs/alloc", None)
        .resolve(&dir)
        .unwrap();
    let mut link = SimLink::new(
        &config.sim_link.unwrap(),
        config.servo.mode,
        config.servo.body_from_camera,
    );
    let mut host = ServoHost::new(build_servo(&config).unwrap());
    let header = LogHeader::new(
        String::new(),
        String::new(),
        config.source_model,
        config.desired.source_from_camera,
    );
    let mut log = FlightLog::start(&dir.join("alloc.mcap"), &header, 1 << 14).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let mount = scenario.vehicle.body_from_camera();
    let period = config.period_ns;

    let warm_up = 1_000u64;
    let measured = 6_000u64;
    let mut per_tick_max = 0;
    let mut states = [0u64; 4];
    let mut holds = 0u64;
    let mut sequence = 0;
    for tick in 0..warm_up + measured {
        let now = 1_000_000_000 + tick * period;
        // Perception (outside the loop body): a frame every other tick from the true pose,
        // none for 2 s in the measured window, and every 11th frame corrupt.
        let dropout = (warm_up + 2_000..warm_up + 2_100).contains(&tick);
        let frame = (tick % 2 == 0 && !dropout).then(|| {
            let gt = link.ground_truth().unwrap();
            let p = gt.position_m;
            let q = gt.orientation_wxyz;
            let body =
                crossvs_tick_record::pose_from_array(&[p[0], p[1], p[2], q[0], q[1], q[2], q[3]]);
            let mut f = scenario.camera.observe(
                &(body * mount),
                &scenario.target,
                &mut rng,
                sequence,
                now - period,
                now - period / 2,
            );
            if sequence % 11 == 10 {
                f.keypoints[0].u_px = f64::NAN;
                f.keypoints[0].flags = shm_schemas::keypoint_flags::DETECTED;
            }
            sequence += 1;
            f
        });
        let before = ALLOCATIONS.load(Ordering::Relaxed);
        let record = counted(|| {
            if let Some(f) = &frame {
                host.offer_frame(f);
            }
            let record = host.tick(
                now,
                &mut link,
                &TickTiming {
                    deadline_ns: now,
                    ..TickTiming::default()
                },
            );
            let t = telemetry(&record);
            std::hint::black_box(t);
            std::hint::black_box(link.ground_truth());
            log.push_with_map(&record, &host.servo().reconstruction().points());
            record
        });
        let n = ALLOCATIONS.load(Ordering::Relaxed) - before;
        if tick >= warm_up {
            per_tick_max = per_tick_max.max(n);
            states[record.outputs.state as usize] += 1;
            holds += u64::from(record.outputs.command.hold);
            assert_eq!(
                n, 0,
                "tick {tick} allocated {n} times (state {}, hold reason {})",
                record.outputs.state, record.outputs.hold_reason
            );
        }
    }
    assert_eq!(per_tick_max, 0);
    // The measured window exercised the servo: servoing or converged, stale holds in the
    // dropout, rejected frames.
    assert!(states[2] + states[3] > measured / 2, "states {states:?}");
    assert!(holds > 10, "holds {holds}");
    assert!(host.frames_rejected() > 100);
    let summary = log.finish().unwrap();
    assert_eq!(summary.records, warm_up + measured);
    assert_eq!(summary.dropped, 0);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_loop_body_with_iceoryx2_ports_allocates_nothing_per_tick_after_warm_up() {
    use crossvs_servo::ipc::{create_node, publisher, send, ServoPorts};
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let dir = temp_dir("alloc-ipc");
    let path = write_scenario(&dir, "");
    let file = ScenarioFile::load(&path).unwrap();
    let scenario = file.resolve(&dir).unwrap();
    let prefix = crossvs_tests::unique_prefix("alloc-ipc");
    let config = config_from_scenario(&file, &scenario, &dir, &prefix, None)
        .resolve(&dir)
        .unwrap();
    let mut ports = ServoPorts::open(
        &format!("alloc-servo-{}", std::process::id()),
        &config.services,
        true,
        false,
    )
    .unwrap();
    let camera_node = create_node(&format!("alloc-camera-{}", std::process::id())).unwrap();
    let camera =
        publisher::<shm_schemas::KeypointFrame>(&camera_node, &config.services.keypoints).unwrap();
    let monitor = crossvs_servo::ipc::subscriber::<shm_schemas::Telemetry>(
        &camera_node,
        &config.services.telemetry,
    )
    .unwrap();
    let mut link = SimLink::new(
        &config.sim_link.unwrap(),
        config.servo.mode,
        config.servo.body_from_camera,
    );
    let mut host = ServoHost::new(build_servo(&config).unwrap());
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
    let mount = scenario.vehicle.body_from_camera();
    let period = config.period_ns;
    let (warm_up, measured) = (1_000u64, 3_000u64);
    let mut received = 0;
    let mut drops = 0u64;
    for tick in 0..warm_up + measured {
        let now = 1_000_000_000 + tick * period;
        if tick % 2 == 0 {
            let gt = link.ground_truth().unwrap();
            let (p, q) = (gt.position_m, gt.orientation_wxyz);
            let body =
                crossvs_tick_record::pose_from_array(&[p[0], p[1], p[2], q[0], q[1], q[2], q[3]]);
            let f = scenario.camera.observe(
                &(body * mount),
                &scenario.target,
                &mut rng,
                tick,
                now - period,
                now - period / 2,
            );
            assert!(send(&camera, &f));
        }
        let before = ALLOCATIONS.load(Ordering::Relaxed);
        let record = counted(|| {
            ports.drain_keypoints(|f| host.offer_frame(f));
            let record = host.tick(
                now,
                &mut link,
                &TickTiming {
                    deadline_ns: now,
                    ..TickTiming::default()
                },
            );
            let ok = ports.out.telemetry(&telemetry(&record));
            let gt_ok = link
                .ground_truth()
                .is_some_and(|g| ports.out.ground_truth(&g));
            (record, ok, gt_ok)
        });
        let (record, ok, gt_ok) = record;
        drops += u64::from(!ok) + u64::from(!gt_ok);
        // The real loop sleeps between ticks; give the output thread a moment too.
        std::thread::sleep(std::time::Duration::from_micros(200));
        let n = ALLOCATIONS.load(Ordering::Relaxed) - before;
        if tick >= warm_up {
            assert_eq!(n, 0, "tick {tick} allocated {n} times");
            received += u64::from(record.outputs.processed_frame != u64::MAX);
        }
    }
    assert!(received > measured / 3, "frames processed {received}");
    // The output thread delivered the telemetry: the newest sample is the last tick's.
    ports.out.finish();
    let mut last = None;
    while let Ok(Some(s)) = monitor.receive() {
        last = Some(s.payload().tick);
    }
    assert!(last.is_some(), "no telemetry arrived");
    // A full ring drops and counts, never blocks: every drop is accounted for.
    assert_eq!(ports.out.failures(), drops);
    assert!(drops < (warm_up + measured) / 10, "{drops} samples dropped");
    let _ = std::fs::remove_dir_all(&dir);
}
