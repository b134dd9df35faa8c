//! The frame service across processes: `crossvs-sim frames` follows the vehicle's true pose
//! (published here, as the simulated vehicle or `crossvs-bebop-emu` would), renders the
//! scenario's target car and publishes CameraFrames on `<prefix>/frames`; perception's
//! iceoryx2 source reads them here. Each frame must equal, bit for bit, the frame rendered
//! in this process from the same pose through the data sets' `Renderer::render` path
//! (independent of the renderer process, of `render_into` and of the transport), carry the
//! pose's time as its capture time and arrive no earlier than the latency after it. Then
//! `crossvs-perception run --source iceoryx2:<prefix>/frames` (a small test model) publishes
//! KeypointFrames stamped with those capture times.

use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crossvs_render::frames::{frame_look, FrameOptions, FrameScene};
use crossvs_tests::{binaries, perception_test_models, temp_dir, unique_prefix, write_scenario};
use crossvs_world::scenario::load_scenario;
use firmware_core::geometry::Pose;
use firmware_core::nalgebra::{Translation3, UnitQuaternion, Vector3};
use iceoryx2::prelude::*;
use opencv::prelude::*;
use perception_proc::{FrameSource, SourceSpec};
use shm_schemas::{GroundTruthPose, KeypointFrame};

const LATENCY_MS: u64 = 30;
/// Poses the renderer is shown, one frame each.
const POSES: usize = 3;

/// Kills the child when the test ends, however it ends.
struct Reaper(Option<Child>);

impl Reaper {
    fn child(&mut self) -> &mut Child {
        self.0.as_mut().expect("the child")
    }

    /// Asks the child to stop (SIGTERM) and collects what it wrote.
    fn stop(mut self) -> std::process::Output {
        let child = self.0.take().expect("the child");
        // SAFETY: kill(2) on the id of a child this test started and has not waited for.
        unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
        child.wait_with_output().expect("waiting for the child")
    }
}

impl Drop for Reaper {
    fn drop(&mut self) {
        if let Some(child) = &mut self.0 {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

use crossvs_clock::monotonic_ns;

/// Body pose `k`: the scenario's initial camera, stepped sideways and turned a little.
fn body_pose(initial_body: &Pose, k: usize) -> Pose {
    let step = Pose::from_parts(
        Translation3::new(0.0, 0.25 * k as f64, 0.05 * k as f64),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), (2.0 * k as f64).to_radians()),
    );
    initial_body * step
}

fn ground_truth(pose: &Pose, time_ns: u64, sequence: u64) -> GroundTruthPose {
    let t = pose.translation.vector;
    let q = pose.rotation.quaternion();
    GroundTruthPose {
        time_ns,
        sequence,
        position_m: [t.x, t.y, t.z],
        orientation_wxyz: [q.w, q.i, q.j, q.k],
    }
}

/// Publishes pose `current` every 5 ms on `service` until `current` is past the last pose,
/// stamped with the time it was first published (recorded in `times`).
fn publish_poses(
    service: String,
    poses: Arc<Vec<Pose>>,
    times: Arc<Vec<AtomicU64>>,
    current: Arc<AtomicUsize>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let node = NodeBuilder::new().create::<ipc::Service>().unwrap();
        let name: ServiceName = service.as_str().try_into().unwrap();
        let publisher = node
            .service_builder(&name)
            .publish_subscribe::<GroundTruthPose>()
            .open_or_create()
            .unwrap()
            .publisher_builder()
            .create()
            .unwrap();
        loop {
            let k = current.load(Ordering::Relaxed);
            let (Some(pose), Some(time)) = (poses.get(k), times.get(k)) else {
                break;
            };
            if time.load(Ordering::Relaxed) == 0 {
                time.store(monotonic_ns(), Ordering::Relaxed);
            }
            let gt = ground_truth(pose, time.load(Ordering::Relaxed), k as u64);
            publisher.send_copy(gt).unwrap();
            std::thread::sleep(Duration::from_millis(5));
        }
    })
}

#[test]
fn rendered_frames_reach_perception_bit_identical_with_their_capture_times() {
    set_log_level(LogLevel::Error);
    let bins = binaries();
    let dir = temp_dir("frames");
    let scenario_path = write_scenario(&dir, "");
    let scenario = load_scenario(&scenario_path).unwrap();
    let prefix = unique_prefix("frames");
    let frames_service = format!("{prefix}/frames");

    // The truth: this process's own renderer with the options `crossvs-sim frames` defaults
    // to (the data sets' supersampling, clutter, sensor effects), for the first look seed
    // with sensor noise, so that each frame's own noise pattern is checked too.
    let seed = (1..100u64)
        .find(|&seed| {
            let options = FrameOptions {
                seed,
                ..FrameOptions::default()
            };
            frame_look(&scenario, &options)
                .unwrap()
                .camera
                .noise
                .is_on()
        })
        .expect("a look with sensor noise");
    let options = FrameOptions {
        seed,
        ..FrameOptions::default()
    };
    let mut truth_scene = FrameScene::new(&scenario, options).unwrap();
    let initial_body = scenario.requested_initial_world_from_camera
        * scenario.vehicle.body_from_camera().inverse();
    let poses: Arc<Vec<Pose>> = Arc::new(
        (0..POSES + 40)
            .map(|k| body_pose(&initial_body, k))
            .collect(),
    );
    let times: Arc<Vec<AtomicU64>> = Arc::new(poses.iter().map(|_| AtomicU64::new(0)).collect());

    // The reader first (it may create the service), then the renderer.
    let mut source = FrameSource::open_with_timeout(
        &SourceSpec::parse(&format!("iceoryx2:{frames_service}")).unwrap(),
        Duration::from_secs(60),
    )
    .unwrap();
    let current = Arc::new(AtomicUsize::new(0));
    let gt_thread = publish_poses(
        format!("{prefix}/sim/ground_truth"),
        Arc::clone(&poses),
        Arc::clone(&times),
        Arc::clone(&current),
    );
    let renderer = Command::new(&bins.sim)
        .arg("frames")
        .arg("--scenario")
        .arg(&scenario_path)
        .args(["--prefix", &prefix, "--rate-hz", "20", "--seed"])
        .arg(seed.to_string())
        .arg("--latency-ms")
        .arg(LATENCY_MS.to_string())
        .args(["--duration-s", "120", "--node-name"])
        .arg(format!("crossvs-sim-frames-{}", std::process::id()))
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let renderer = Reaper(Some(renderer));

    let started = Instant::now();
    for k in 0..POSES {
        let frame = source
            .next_frame()
            .unwrap_or_else(|e| panic!("frame {k}: {e}"))
            .unwrap_or_else(|| panic!("the renderer stopped before frame {k}"));
        let arrived_ns = monotonic_ns();
        let pose_time_ns = times[k].load(Ordering::Relaxed);
        // One frame per pose, in order: the pose changes only once its frame is here.
        assert_eq!(frame.index, k as u64, "frame sequence");
        assert_eq!(
            frame.capture_time_ns, pose_time_ns,
            "capture time of frame {k}"
        );
        assert!(
            arrived_ns >= pose_time_ns + LATENCY_MS * 1_000_000,
            "frame {k} arrived {} ms after its capture, before the {LATENCY_MS} ms latency",
            (arrived_ns - pose_time_ns) as f64 * 1e-6
        );
        assert_eq!(frame.camera_id, Some(scenario.camera.camera_id));
        current.store(k + 1, Ordering::Relaxed);

        let truth = truth_scene.render(&poses[k], k as u64).unwrap();
        assert!(truth.silhouette_area_px > 5_000.0, "the car is in view");
        let (w, h) = (truth.image.width as usize, truth.image.height as usize);
        assert_eq!((frame.width() as usize, frame.height() as usize), (w, h));
        let bgr = frame.image.data_bytes().unwrap();
        let expected: Vec<u8> = truth
            .image
            .data
            .chunks_exact(3)
            .flat_map(|p| [p[2], p[1], p[0]])
            .collect();
        let differing = bgr.iter().zip(&expected).filter(|(a, b)| a != b).count();
        assert_eq!(
            differing, 0,
            "frame {k}: {differing} bytes differ from the truth"
        );
        assert_eq!(bgr.len(), expected.len());
    }
    eprintln!("{POSES} frames in {:.2} s", started.elapsed().as_secs_f64());
    drop(source);

    // Perception on the same service: its KeypointFrames carry the frames' capture times.
    let models = perception_test_models(&dir.join("models"));
    let keypoints_service = format!("{prefix}/keypoints");
    let node = NodeBuilder::new().create::<ipc::Service>().unwrap();
    let name: ServiceName = keypoints_service.as_str().try_into().unwrap();
    let keypoints = shm_schemas::keypoints_service::open_or_create(&node, &name)
        .unwrap()
        .subscriber_builder()
        .create()
        .unwrap();
    let perception = Command::new(&bins.perception)
        .args(["run", "--source"])
        .arg(format!("iceoryx2:{frames_service}"))
        .arg("--model")
        .arg(models.join("kp_blobs.onnx"))
        .args(["--service", &keypoints_service, "--no-tracking"])
        .args(["--max-frames", "2", "--open-timeout-s", "60"])
        .env("RUST_LOG", "warn")
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut perception = Reaper(Some(perception));
    let mut received: Vec<KeypointFrame> = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(120);
    let mut next_pose = POSES;
    let mut last_step = Instant::now();
    while received.len() < 2 {
        assert!(
            Instant::now() < deadline,
            "no keypoint frames from perception"
        );
        if let Some(status) = perception.child().try_wait().unwrap() {
            while let Some(sample) = keypoints.receive().unwrap() {
                received.push(*sample.payload());
            }
            assert!(
                status.success() && received.len() >= 2,
                "perception: {status}"
            );
            break;
        }
        while let Some(sample) = keypoints.receive().unwrap() {
            received.push(*sample.payload());
        }
        // New poses now and then, so the renderer keeps rendering new frames.
        if last_step.elapsed() > Duration::from_millis(150) && next_pose + 1 < poses.len() {
            next_pose += 1;
            current.store(next_pose, Ordering::Relaxed);
            last_step = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let times: Vec<u64> = times.iter().map(|t| t.load(Ordering::Relaxed)).collect();
    let mut previous = None;
    for f in &received {
        assert_eq!(f.validate(previous), Ok(()));
        previous = Some(f.capture_time_ns);
        assert!(
            times.contains(&f.capture_time_ns),
            "keypoint frame {} captured at {} ns, no pose's time",
            f.sequence,
            f.capture_time_ns
        );
        assert_eq!(f.camera_id, scenario.camera.camera_id);
        assert_eq!((f.image_width_px, f.image_height_px), (856, 480));
    }

    current.store(usize::MAX, Ordering::Relaxed);
    gt_thread.join().unwrap();
    let out = renderer.stop();
    let stderr = String::from_utf8_lossy(&out.stderr);
    eprintln!("{stderr}");
    assert!(
        stderr.contains("crossvs-sim frames: stopped after"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
