//! The multi-process closed loop (servo process + synthetic perception process over
//! iceoryx2, launched by `crossvs_sim::demo`) converges to the desired pose induced from
//! the TRUE target model, judged from the ground-truth pose the simulated vehicle (or the
//! Bebop emulator, flown over ARSDK3, or the MAVLink emulator as PX4 and as ArduPilot,
//! flown over MAVLink 2) published.

use crossvs_experiment::truth::ground_truth;
use crossvs_sim::demo::{EmulatedAutopilot, MavlinkEmulator};
use crossvs_tests::{binaries, demo_options, temp_dir, write_scenario};
use crossvs_world::scenario::load_scenario;
use firmware_core::geometry::{rotation_angle, Pose};
use firmware_core::nalgebra::{Quaternion, Translation3, UnitQuaternion};

/// Which vehicle the servo flies.
#[derive(Clone, Copy, PartialEq)]
enum Vehicle {
    InServo,
    Process,
    BebopEmulator,
    MavlinkEmulator(EmulatedAutopilot),
}

#[test]
fn multi_process_closed_loop_converges_to_the_ground_truth() {
    closed_loop("closed-loop", Vehicle::InServo);
}

/// Three processes: the simulated vehicle on its own (`crossvs-sim vehicle`), the
/// servo talking to it over iceoryx2 (`link.kind = "sim_process"`), the perception.
#[test]
fn closed_loop_with_a_separate_vehicle_process_converges_to_the_ground_truth() {
    closed_loop("closed-loop-vehicle", Vehicle::Process);
}

/// The emulated Bebop 2 flown through the Bebop link over ARSDK3/UDP (take-off, PCMDs from
/// the link's velocity tracker, 5 Hz navdata odometry), judged from the emulator's own
/// true pose.
#[test]
fn closed_loop_through_the_bebop_emulator_converges_to_the_ground_truth() {
    closed_loop("closed-loop-bebop", Vehicle::BebopEmulator);
}

/// The emulated PX4 flown through the MAVLink link over MAVLink 2/UDP (arming, take-off,
/// OFFBOARD after a set-point stream, body-frame velocity set-points, 50 Hz ODOMETRY),
/// judged from the emulator's own true pose: within 2 % of the distance and 2 degrees.
#[test]
fn closed_loop_through_the_mavlink_emulator_as_px4_converges_to_the_ground_truth() {
    closed_loop(
        "closed-loop-mavlink-px4",
        Vehicle::MavlinkEmulator(EmulatedAutopilot::Px4),
    );
}

/// The same as ArduCopter in GUIDED.
#[test]
fn closed_loop_through_the_mavlink_emulator_as_ardupilot_converges_to_the_ground_truth() {
    closed_loop(
        "closed-loop-mavlink-ardupilot",
        Vehicle::MavlinkEmulator(EmulatedAutopilot::ArduPilot),
    );
}

fn closed_loop(name: &str, vehicle: Vehicle) {
    let dir = temp_dir(name);
    let scenario_path = write_scenario(&dir, "");
    let mut options = demo_options(name, scenario_path.clone(), dir.join("out"));
    options.vehicle_process = vehicle == Vehicle::Process;
    if vehicle == Vehicle::BebopEmulator {
        options.bebop_emulator = Some(binaries().emulator.clone());
    }
    if let Vehicle::MavlinkEmulator(autopilot) = vehicle {
        options.mavlink_emulator = Some(MavlinkEmulator {
            binary: binaries().mavlink_emulator.clone(),
            autopilot,
        });
    }
    let outcome = crossvs_sim::demo::run_demo(&options).expect("the demo runs");
    let r = &outcome.result;
    assert!(r.converged, "not converged: {r:#?}");

    // Independent check from the ground truth the simulated vehicle published over
    // iceoryx2 after its final hold, against the induced desired pose of the true target.
    let scenario = load_scenario(&scenario_path).unwrap();
    let truth = ground_truth(
        &scenario.source,
        &scenario.source_from_desired_camera,
        &scenario.target,
    )
    .unwrap();
    let gt = outcome
        .final_ground_truth
        .expect("ground truth received over iceoryx2");
    let [w, x, y, z] = gt.orientation_wxyz;
    let world_from_body = Pose::from_parts(
        Translation3::new(gt.position_m[0], gt.position_m[1], gt.position_m[2]),
        UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
    );
    let camera = world_from_body * scenario.vehicle.body_from_camera();
    let rel = truth.world_from_desired_camera.inverse() * camera;
    let position_error = rel.translation.vector.norm();
    let rotation_error_deg = rotation_angle(&rel.rotation).to_degrees();
    assert!(
        position_error < 0.15,
        "final position error {position_error} m vs ground truth"
    );
    let relative = position_error / truth.camera_target_distance_m;
    println!(
        "final error {position_error:.4} m ({:.2} % of {:.2} m), {rotation_error_deg:.2} deg",
        100.0 * relative,
        truth.camera_target_distance_m
    );
    let limit = if matches!(vehicle, Vehicle::MavlinkEmulator(_)) {
        0.02
    } else {
        0.025
    };
    assert!(relative < limit, "relative error {relative}");
    assert!(
        rotation_error_deg < 2.0,
        "final rotation error {rotation_error_deg} deg"
    );
    // The result agrees with the independent computation, and the run had work to do.
    assert!((r.final_position_error_m - position_error).abs() < 1e-9);
    assert!(
        r.initial_errors.position_m > 1.0,
        "initial error {}",
        r.initial_errors.position_m
    );
    assert!(r.final_yaw_error_deg.abs() < 2.0);

    // The files: result.json with the fields of `crossvs-sim run`, and a flight log that
    // replays bit-identically.
    let json = std::fs::read_to_string(&outcome.written.result_json).unwrap();
    let parsed: crossvs_experiment::result::RunResult = serde_json::from_str(&json).unwrap();
    // (serde_json's float printing is not guaranteed to round-trip the last bit.)
    assert_eq!(parsed.converged, r.converged);
    assert_eq!(parsed.ticks, r.ticks);
    assert!((parsed.final_position_error_m - r.final_position_error_m).abs() < 1e-12);
    let replayed = crossvs_tests::replay_with_binary(&outcome.flight_log);
    assert_eq!(replayed.code, 0, "{replayed:?}");

    // Through the Bebop link the log holds when each new set-point left in a PCMD (through
    // the MAVLink link, in a SET_POSITION_TARGET_LOCAL_NED datagram): after the command's
    // tick, and for most servoing ticks' commands.
    let log = crossvs_servo::flightlog::read_log(&outcome.flight_log).unwrap();
    let deliveries: Vec<_> = log.records.iter().map(|r| r.delivery).collect();
    if matches!(
        vehicle,
        Vehicle::BebopEmulator | Vehicle::MavlinkEmulator(_)
    ) {
        let mut seen = deliveries
            .iter()
            .filter(|d| d.sent_ns != 0)
            .collect::<Vec<_>>();
        seen.dedup();
        assert!(seen.len() > 50, "{} deliveries", seen.len());
        assert!(
            seen.iter().all(|d| d.sent_ns >= d.command_time_ns),
            "{seen:?}"
        );
    } else {
        assert!(
            deliveries.iter().all(|d| d.sent_ns == 0),
            "a sim link reports no datagram"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
