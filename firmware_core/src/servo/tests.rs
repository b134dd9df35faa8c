use super::*;
use crate::category::CAR;
use nalgebra::Translation3;
use proptest::prelude::*;
use shm_schemas::{vehicle_flags, CommandFrame, Keypoint};

use crate::category::CAR_MEAN_SHAPE as MEAN_CAR;

fn car() -> KeypointSet {
    let mut s = EMPTY_KEYPOINT_SET;
    for (p, q) in s.iter_mut().zip(MEAN_CAR.iter()) {
        *p = Some(Point3::new(q[0], q[1], q[2]) * 0.4);
    }
    s
}

/// A camera 8 m from the car's left side, looking at it (camera z towards the car).
fn side_camera() -> Pose {
    let r = nalgebra::Matrix3::new(0.0, 0.0, -1.0, 1.0, 0.0, 0.0, 0.0, -1.0, 0.0);
    Pose::from_parts(
        Translation3::new(8.0, 0.0, 0.3),
        crate::geometry::rotation_from_matrix(&r),
    )
}

fn frame_from(world_from_camera: &Pose, model: &KeypointSet, seq: u64, t_ns: u64) -> KeypointFrame {
    let cam = CameraIntrinsics::bebop2();
    let mut f = KeypointFrame {
        sequence: seq,
        capture_time_ns: t_ns,
        publish_time_ns: t_ns,
        image_width_px: cam.width_px,
        image_height_px: cam.height_px,
        keypoint_count: 14,
        ..KeypointFrame::default()
    };
    let camera_from_world = world_from_camera.inverse();
    for (kp, p) in f.keypoints.iter_mut().zip(model.iter()) {
        if let Some(px) = p.and_then(|p| cam.project(&(camera_from_world * p).coords)) {
            if cam.contains(&px) {
                *kp = Keypoint::detected(px.x, px.y, 1.0);
            }
        }
    }
    f
}

fn vehicle_at(pose: &Pose, t_ns: u64) -> VehicleState {
    let q = pose.rotation.into_inner();
    VehicleState {
        time_ns: t_ns,
        flags: vehicle_flags::POSE_VALID,
        position_m: [pose.translation.x, pose.translation.y, pose.translation.z],
        orientation_wxyz: [q.w, q.i, q.j, q.k],
        ..VehicleState::default()
    }
}

fn free_camera_servo() -> Servo {
    let config = ServoConfig {
        mode: ControlMode::FreeCamera6Dof,
        ..ServoConfig::default()
    };
    let desired = DesiredView {
        source_from_camera: side_camera(),
    };
    Servo::new(config, &CAR, &car(), &desired).unwrap()
}

#[test]
fn each_mode_commands_in_its_own_frame() {
    assert_eq!(
        ControlMode::FreeCamera6Dof.command_frame(),
        CommandFrame::Camera
    );
    assert_eq!(
        ControlMode::Quadcopter4Dof.command_frame(),
        CommandFrame::Body
    );
    // A const fn: a host may name a mode's frame in a constant.
    const QUADCOPTER: CommandFrame = ControlMode::Quadcopter4Dof.command_frame();
    assert_eq!(QUADCOPTER, CommandFrame::Body);
}

#[test]
fn rejects_bad_configuration_naming_the_field() {
    let desired = DesiredView {
        source_from_camera: side_camera(),
    };
    let bad = ServoConfig {
        min_keypoints: 2,
        ..ServoConfig::default()
    };
    assert_eq!(
        Servo::new(bad, &CAR, &car(), &desired).err(),
        Some(ServoConfigError::OutOfRange("min_keypoints"))
    );
    let bad = ServoConfig {
        stereo_baseline_m: f64::NAN,
        ..ServoConfig::default()
    };
    assert_eq!(
        Servo::new(bad, &CAR, &car(), &desired).err(),
        Some(ServoConfigError::OutOfRange("stereo_baseline_m"))
    );
    let mut no_wheels = car();
    no_wheels[3] = None;
    assert!(matches!(
        Servo::new(ServoConfig::default(), &CAR, &no_wheels, &desired),
        Err(ServoConfigError::SourceModel(_))
    ));
}

#[test]
fn holds_without_frames_and_on_stale_or_invalid_ones() {
    let mut servo = free_camera_servo();
    let camera = side_camera();
    let v = vehicle_at(&camera, 0);
    let out = servo.tick(&TickInput {
        now_ns: 0,
        frame: None,
        vehicle: &v,
    });
    assert_eq!(
        (out.command.hold, out.status.hold_reason),
        (1, HoldReason::NoFrame)
    );

    let good = frame_from(&camera, &car(), 0, 1_000_000);
    let out = servo.tick(&TickInput {
        now_ns: 1_000_000,
        frame: Some(&good),
        vehicle: &v,
    });
    assert_eq!(out.status.state, ServoState::StereoInit);
    assert_eq!(out.status.processed_frame, Some(0));

    // the same frame, past the staleness timeout: hold within one tick
    let late = 1_000_000 + servo.config().stale_timeout_ns + 1;
    let out = servo.tick(&TickInput {
        now_ns: late,
        frame: Some(&good),
        vehicle: &v,
    });
    assert_eq!(
        (out.command.hold, out.status.hold_reason),
        (1, HoldReason::StaleKeypoints)
    );
    assert_eq!(out.status.stale_ticks, 1);

    // a NaN keypoint is rejected and counted, once
    let mut bad = frame_from(&camera, &car(), 1, late);
    bad.keypoints[2].u_px = f64::NAN;
    let out = servo.tick(&TickInput {
        now_ns: late,
        frame: Some(&bad),
        vehicle: &v,
    });
    assert_eq!(out.status.hold_reason, HoldReason::InvalidFrame);
    let out = servo.tick(&TickInput {
        now_ns: late + 1,
        frame: Some(&bad),
        vehicle: &v,
    });
    assert_eq!(out.status.frames_rejected, 1);
    assert_eq!(out.command.hold, 1);

    // too few keypoints, before the sideways move: nothing to act on (the car was seen
    // just now, so no search either)
    let mut few = frame_from(&camera, &car(), 2, late + 2);
    for kp in few.keypoints.iter_mut().skip(3) {
        kp.flags = 0;
    }
    let mut fresh_servo = free_camera_servo();
    let out = fresh_servo.tick(&TickInput {
        now_ns: late + 2,
        frame: Some(&few),
        vehicle: &v,
    });
    assert_eq!(out.status.hold_reason, HoldReason::TooFewKeypoints);
    assert_eq!(out.status.state, ServoState::WaitingForTarget);
    // ... during the sideways move, it flies on (the move is measured by odometry)
    let out = servo.tick(&TickInput {
        now_ns: late + 2,
        frame: Some(&few),
        vehicle: &v,
    });
    assert_eq!(out.status.state, ServoState::StereoInit);
    assert_eq!(out.status.hold_reason, HoldReason::None);

    // an invalid vehicle state
    let mut lost = v;
    lost.flags = 0;
    let fresh = frame_from(&camera, &car(), 3, late + 3);
    let out = servo.tick(&TickInput {
        now_ns: late + 3,
        frame: Some(&fresh),
        vehicle: &lost,
    });
    assert_eq!(out.status.hold_reason, HoldReason::InvalidVehicleState);
}

#[test]
fn a_frame_from_the_future_is_refused_and_does_not_blind_the_servo() {
    let mut servo = free_camera_servo();
    let camera = side_camera();
    let v = vehicle_at(&camera, 0);
    let now = 5_000_000_000u64;
    // Captured an hour ahead of the tick's clock (a clock that jumped).
    let future = frame_from(&camera, &car(), 0, now + 3_600_000_000_000);
    let out = servo.tick(&TickInput {
        now_ns: now,
        frame: Some(&future),
        vehicle: &v,
    });
    assert_eq!(out.status.hold_reason, HoldReason::InvalidFrame);
    assert_eq!(out.status.frames_rejected, 1);
    // The real frames after it are taken: nothing "goes back" behind the future one.
    let real = frame_from(&camera, &car(), 1, now);
    let out = servo.tick(&TickInput {
        now_ns: now + 1,
        frame: Some(&real),
        vehicle: &v,
    });
    assert_eq!(out.status.processed_frame, Some(1));
    assert_eq!(out.status.state, ServoState::StereoInit);
    assert_eq!(out.status.frames_rejected, 1);
}

#[test]
fn stereo_initialisation_moves_sideways_within_limits() {
    let mut servo = free_camera_servo();
    let camera = side_camera();
    let v = vehicle_at(&camera, 0);
    let mut moved = false;
    for k in 0..10u64 {
        let t = k * 20_000_000;
        let f = frame_from(&camera, &car(), k, t);
        let out = servo.tick(&TickInput {
            now_ns: t,
            frame: Some(&f),
            vehicle: &v,
        });
        if out.command.hold == 0 {
            moved |= out.command.linear_m_s[0] > 0.0;
            assert_eq!(out.command.frame, CommandFrame::Camera);
            let [vx, vy, vz] = out.command.linear_m_s;
            // along the camera's +x only, and ramped within the acceleration limit
            assert!(vx >= 0.0 && vy == 0.0 && vz == 0.0);
            assert!(vx <= servo.config().stereo_speed_m_s + 1e-12);
            assert!(vx <= servo.config().limits.max_linear_accel_m_s2 * 0.02 * (k as f64) + 1e-12);
        }
    }
    assert!(moved);
}

fn arbitrary_frame() -> impl Strategy<Value = KeypointFrame> {
    let kp = (any::<f64>(), any::<f64>(), any::<f32>(), any::<u32>()).prop_map(|(u, v, c, fl)| {
        Keypoint {
            u_px: u,
            v_px: v,
            confidence: c,
            flags: fl,
        }
    });
    (
        any::<u32>(),
        any::<u64>(),
        any::<u64>(),
        any::<u64>(),
        any::<u32>(),
        any::<u32>(),
        any::<u32>(),
        proptest::array::uniform16(kp),
    )
        .prop_map(|(ver, seq, cap, publ, w, h, n, kps)| KeypointFrame {
            schema_version: if ver % 4 == 0 {
                ver
            } else {
                shm_schemas::SCHEMA_VERSION
            },
            sequence: seq % 8,
            capture_time_ns: cap % 4_000_000_000,
            publish_time_ns: publ % 4_000_000_000,
            image_width_px: w % 2000,
            image_height_px: h % 2000,
            keypoint_count: n % 20,
            keypoints: kps,
            ..KeypointFrame::default()
        })
}

fn arbitrary_vehicle() -> impl Strategy<Value = VehicleState> {
    (
        any::<u32>(),
        proptest::array::uniform3(-1e3f64..1e3),
        proptest::array::uniform4(any::<f64>()),
        proptest::array::uniform3(any::<f64>()),
    )
        .prop_map(|(flags, p, q, v)| VehicleState {
            flags,
            position_m: p,
            orientation_wxyz: q,
            velocity_m_s: v,
            ..VehicleState::default()
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn garbage_never_panics_and_commands_stay_within_limits(
        steps in proptest::collection::vec((arbitrary_frame(), arbitrary_vehicle(), 0u64..100_000_000), 1..40)
    ) {
        let mut servo = free_camera_servo();
        let limits = servo.config().limits;
        let mut now = 0u64;
        for (frame, vehicle, dt) in &steps {
            now += dt;
            let out = servo.tick(&TickInput { now_ns: now, frame: Some(frame), vehicle });
            let lin = Vector3::from(out.command.linear_m_s);
            let ang = Vector3::from(out.command.angular_rad_s);
            prop_assert!(lin.iter().chain(ang.iter()).all(|v| v.is_finite()));
            prop_assert!(lin.norm() <= limits.max_linear_m_s * (1.0 + 1e-12));
            prop_assert!(ang.norm() <= limits.max_angular_rad_s * (1.0 + 1e-12));
            // Below the altitude floor, never down (the free camera's mount is identity).
            if let Some(pose) = vehicle_pose(vehicle) {
                if pose.translation.vector.z < servo.config().min_altitude_m {
                    prop_assert!((pose.rotation * lin).z >= -1e-9 * (1.0 + lin.norm()));
                }
            }
        }
    }
}

#[test]
fn below_the_altitude_floor_the_command_never_descends() {
    let desired = DesiredView {
        source_from_camera: side_camera(),
    };
    let quad = Servo::new(ServoConfig::default(), &CAR, &car(), &desired).unwrap();
    let down = Twist {
        linear: Vector3::new(0.4, -0.2, -0.6),
        angular: Vector3::new(0.0, 0.0, 0.1),
    };
    let at = |z: f64| {
        vehicle_at(
            &Pose::from_parts(
                Translation3::new(1.0, 2.0, z),
                nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.0, 1.0),
            ),
            1,
        )
    };
    // 4-DOF, level body frame (+z up): the descent goes, the rest stays.
    let (out, floored) = quad.above_the_floor(&down, &at(0.3));
    assert!(floored);
    assert_eq!(out.linear, Vector3::new(0.4, -0.2, 0.0));
    assert_eq!(out.angular, down.angular);
    // Above the floor, climbing below it, or without odometry: unchanged.
    assert_eq!(quad.above_the_floor(&down, &at(0.6)), (down, false));
    let up = Twist {
        linear: Vector3::new(0.0, 0.0, 0.3),
        ..down
    };
    assert_eq!(quad.above_the_floor(&up, &at(0.1)), (up, false));
    let no_pose = VehicleState {
        flags: 0,
        ..at(0.1)
    };
    assert_eq!(quad.above_the_floor(&down, &no_pose), (down, false));
    // Turned off.
    let off = Servo::new(
        ServoConfig {
            min_altitude_m: f64::NEG_INFINITY,
            ..ServoConfig::default()
        },
        &CAR,
        &car(),
        &desired,
    )
    .unwrap();
    assert_eq!(off.above_the_floor(&down, &at(-5.0)), (down, false));
    // 6-DOF, camera frame: the side camera looks level, its +y is world down; only the
    // world-vertical part of the command goes.
    let free = free_camera_servo();
    let camera = side_camera();
    assert!(camera.translation.vector.z < 0.5);
    let twist = Twist {
        linear: Vector3::new(0.1, 0.5, 0.2),
        angular: Vector3::zeros(),
    };
    let (out, floored) = free.above_the_floor(&twist, &vehicle_at(&camera, 1));
    assert!(floored);
    let before = camera.rotation * twist.linear;
    let after = camera.rotation * out.linear;
    assert!(before.z < -0.4);
    assert!(after.z.abs() < 1e-12, "{after}");
    assert!((after.xy() - before.xy()).norm() < 1e-12);
    assert!(out.linear.norm() <= twist.linear.norm());
}

#[test]
fn a_servo_low_over_the_ground_reports_the_floor() {
    // The free camera's side view is 0.3 m up and the desired view 1 m lower: the descent
    // the servo wants is taken out.
    let camera = side_camera();
    let desired = DesiredView {
        source_from_camera: Pose::from_parts(Translation3::new(8.0, 0.0, -0.7), camera.rotation),
    };
    let config = ServoConfig {
        mode: ControlMode::FreeCamera6Dof,
        ..ServoConfig::default()
    };
    let mut servo = Servo::new(config, &CAR, &car(), &desired).unwrap();
    // The camera flies its commands (integrated each tick), seeing the car all along.
    let mut camera = camera;
    let mut floored = 0;
    let dt = 0.033;
    for k in 0..900u64 {
        let t = k * 33_000_000;
        let frame = frame_from(&camera, &car(), k, t);
        let out = servo.tick(&TickInput {
            now_ns: t,
            frame: Some(&frame),
            vehicle: &vehicle_at(&camera, t),
        });
        let world = camera.rotation * Vector3::from(out.command.linear_m_s);
        if camera.translation.vector.z < 0.5 {
            assert!(world.z >= -1e-12, "tick {k}: {world}");
        }
        floored += u32::from(out.status.altitude_floor);
        camera = Pose::from_parts(
            Translation3::from(camera.translation.vector + world * dt),
            camera.rotation
                * crate::geometry::exp_so3(&(Vector3::from(out.command.angular_rad_s) * dt)),
        );
    }
    // It never went lower than it started.
    assert!(
        camera.translation.vector.z > 0.3 - 1e-9,
        "{}",
        camera.translation.vector
    );
    assert!(
        floored > 0,
        "the stereo manoeuvre or the servo never wanted to descend"
    );
}

/// The state machine one transition at a time, and the property test on plausible sequences.
#[path = "transitions/mod.rs"]
mod transitions;

#[test]
fn a_map_bent_by_a_misplaced_point_does_not_replace_a_firm_alignment() {
    let up = Vector3::z();
    let whole = car();
    let firm = align(&whole, &CAR, &EMPTY_KEYPOINT_SET, Some(&up)).unwrap();
    // The left front wheel triangulated a metre back (a detection on the wrong part of the
    // car): the protocol still applies, exactly on the wrong point, and the map is no
    // longer mirror-symmetric.
    let mut bent = whole;
    bent[0] = bent[0].map(|p| p + Vector3::new(0.0, 1.0, 0.0));
    let wrong = align(&bent, &CAR, &EMPTY_KEYPOINT_SET, Some(&up)).unwrap();
    assert_eq!(wrong.method, AlignmentMethod::Protocol);
    // The mean car is mirror-symmetric to a few centimetres.
    assert!(firm.uncertainty < 0.05, "{firm:?}");
    assert!(
        wrong.uncertainty > MAX_FIRM_ALIGNMENT_UNCERTAINTY,
        "{wrong:?}"
    );
    assert!(!replaces(Some(&firm), &wrong));
    assert!(replaces(Some(&wrong), &firm));
    // With nothing firmer, the servo flies on what it has.
    assert!(replaces(None, &wrong));
    // A firm alignment takes the place of another firm one: the map firms up.
    assert!(replaces(Some(&firm), &firm));
}
