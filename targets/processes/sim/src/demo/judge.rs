//! A flight log judged against the simulator's ground truth.
use super::*;

pub(super) fn body_pose(position: &[f64; 3], q: &[f64; 4]) -> Pose {
    pose_from_array(&[
        position[0],
        position[1],
        position[2],
        q[0],
        q[1],
        q[2],
        q[3],
    ])
}

/// Judges a flight log against the ground truth: the sim's time series and result. Each
/// logged record is a row as it is; the core is rerun on the logged inputs (it is
/// deterministic) only for what the record does not carry: the reconstruction's map (its
/// error against the true keypoints) and its keyframe count.
///
/// The true camera of each tick is the logged odometry (exact for the simulated vehicles)
/// or, given `truth_track` (the emulator's published poses, sorted by time), the sample
/// nearest to the tick: a real drone's odometry is in its own take-off frame and drifts.
pub fn judge(
    scenario: &Scenario,
    log: &LogContents,
    final_ground_truth: Option<&GroundTruthPose>,
    truth_track: Option<&[GroundTruthPose]>,
) -> Result<(RunOutput, GroundTruth), DemoError> {
    let records: &[TickRecord] = &log.records;
    let truth = ground_truth(
        &scenario.source,
        &scenario.source_from_desired_camera,
        &scenario.target,
    )?;
    let mut servo =
        crossvs_servo::replay::servo_for_log(log).map_err(|e| DemoError::Servo(e.to_string()))?;
    let mount = scenario.vehicle.body_from_camera();
    let first = records.first().ok_or(DemoError::EmptyLog)?;
    let t0 = first.now_ns;
    let sim: Vec<RunTick> = records
        .iter()
        .map(|r| {
            tick_on_record(&mut servo, r);
            let body = match truth_track.and_then(|t| nearest_truth(t, r.now_ns)) {
                Some(g) => body_pose(&g.position_m, &g.orientation_wxyz),
                None => body_pose(&r.vehicle.position_m, &r.vehicle.orientation_wxyz),
            };
            let camera = body * mount;
            RunTick {
                record: *r,
                time_s: (r.now_ns - t0) as f64 * 1e-9,
                world_from_camera: camera,
                errors: pose_errors(&camera, &truth, &mount, &scenario.camera),
                map_error_m: map_error(
                    &servo.reconstruction().points(),
                    &truth.target_keypoints_world,
                ),
                keyframes: servo.reconstruction().keyframe_count(),
            }
        })
        .collect();
    let last_record = records.last().ok_or(DemoError::EmptyLog)?;
    let last = sim.last().ok_or(DemoError::EmptyLog)?;
    // The final pose from the ground truth the simulated vehicle published (after the
    // final hold), else the last logged odometry (the same in simulation).
    let final_camera = final_ground_truth
        .map(|g| body_pose(&g.position_m, &g.orientation_wxyz) * mount)
        .unwrap_or(last.world_from_camera);
    let result = summarize(
        scenario,
        &truth,
        &sim,
        &final_camera,
        &RunCounts {
            frames_published: last_record.frames_received,
        },
    );
    Ok((
        RunOutput {
            result,
            records: sim,
            truth: truth.clone(),
            target: scenario.target.clone(),
            final_map: servo.reconstruction().points(),
        },
        truth,
    ))
}

/// The ground-truth sample of `track` (sorted by time) nearest to `time_ns`.
pub(super) fn nearest_truth(track: &[GroundTruthPose], time_ns: u64) -> Option<&GroundTruthPose> {
    let i = track.partition_point(|g| g.time_ns < time_ns);
    let after = track.get(i);
    let before = i.checked_sub(1).and_then(|j| track.get(j));
    match (before, after) {
        (Some(b), Some(a)) => Some(if time_ns - b.time_ns <= a.time_ns - time_ns {
            b
        } else {
            a
        }),
        (b, a) => b.or(a),
    }
}
