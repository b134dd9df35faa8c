//! Scripted sequences, one transition or one rule at a time: the stereo start and its
//! restart, lost tracking, convergence and its dwell, acceleration limits, 4-DOF signs
//! through a tilted mount, invalid vehicle states, stale and sparse frames.

use super::*;

#[test]
fn first_good_frame_starts_the_stereo_move_sideways_then_servoing() {
    let mut run = Run::new(
        servo_with(free_config(), &side_view()),
        FreeCamera::at(moved(&side_camera(), [1.0, -0.5, 0.2])),
    );
    let start = run.vehicle.camera();
    // no frame yet: waiting, holding
    let state = run.vehicle.state(run.now_ns);
    let out = run.step_with(Feed::Same, &state);
    assert_eq!(out.status.state, ServoState::WaitingForTarget);
    assert_eq!(out.status.hold_reason, HoldReason::NoFrame);
    // the first good frame: StereoInit at once
    let out = run.step(Feed::Fresh);
    assert_eq!(out.status.state, ServoState::StereoInit);
    assert_eq!(out.status.processed_frame, Some(0));

    let config = *run.servo.config();
    let x_cam = start.rotation * Vector3::x();
    // (the still vehicle's first view is this frame: the move may start on this tick)
    let mut moving_ticks = u32::from(out.command.hold == 0);
    let mut previous_speed = out.command.linear_m_s[0];
    let done = loop {
        let out = run.step(Feed::Fresh);
        if out.status.state != ServoState::StereoInit {
            break out;
        }
        assert!(moving_ticks < 1000, "the stereo move never ends");
        if out.command.hold == 0 {
            moving_ticks += 1;
            // along camera +x only (camera frame), at most the stereo speed, ramped
            let v = linear(&out.command);
            assert_eq!(out.command.frame, CommandFrame::Camera);
            assert!(v.x > 0.0 && v.y == 0.0 && v.z == 0.0, "{v:?}");
            assert!(angular(&out.command).norm() == 0.0);
            assert!(v.x <= config.stereo_speed_m_s + SLACK);
            assert!(v.x - previous_speed <= config.limits.max_linear_accel_m_s2 * DT_S + SLACK);
            previous_speed = v.x;
        } else {
            assert_eq!(out.status.hold_reason, HoldReason::Settling);
            previous_speed = 0.0;
        }
    };
    assert_eq!(done.status.state, ServoState::Servoing, "{:?}", done.status);
    // the move went the stereo baseline along the first view's camera +x, and reached the
    // stereo speed on the way
    let travel = run.vehicle.camera().translation.vector - start.translation.vector;
    assert!(travel.dot(&x_cam) >= config.stereo_baseline_m, "{travel:?}");
    assert!((travel - x_cam * travel.dot(&x_cam)).norm() < 1e-9);
    assert!(moving_ticks as f64 * DT_S * config.stereo_speed_m_s >= config.stereo_baseline_m);
    assert!(done.status.map_points >= config.reconstruction.min_init_points);
    std::eprintln!(
        "stereo: {moving_ticks} moving ticks, {} map points, servoing at {:.2} s",
        done.status.map_points,
        (run.now_ns - START_NS) as f64 * 1e-9
    );
}

#[test]
fn a_stereo_move_that_goes_nowhere_restarts_and_the_next_goes_the_other_way() {
    let config = ServoConfig {
        stereo_timeout_ns: 5_000_000_000,
        ..free_config()
    };
    let timeout = config.stereo_timeout_ns;
    let mut run = Run::new(
        servo_with(config, &side_view()),
        FreeCamera::at(side_camera()),
    );
    let x_cam = side_camera().rotation * Vector3::x();
    // The vehicle does not answer (stuck, or its odometry frozen): the move never gets
    // anywhere, twice; then it flies and the third move completes.
    run.frozen = true;
    let mut sides = Vec::new();
    for attempt in 0..3 {
        run.frozen = attempt < 2;
        let from = run.vehicle.camera().translation.vector;
        let start = run
            .until(100, |o| {
                o.status.state == ServoState::StereoInit && o.command.hold == 0
            })
            .expect("the stereo move starts");
        let started_ns = start.command.time_ns;
        let side = start.command.linear_m_s[0].signum();
        sides.push(side);
        let end = loop {
            let out = run.step(Feed::Fresh);
            if out.status.state != ServoState::StereoInit {
                break out;
            }
            let elapsed = out.command.time_ns - started_ns;
            assert!(
                elapsed <= timeout + TICK_NS,
                "no restart after {elapsed} ns"
            );
            if elapsed <= timeout && run.frozen {
                // still moving, the same way
                assert_eq!(out.command.hold, 0, "{:?}", out.status);
                assert_eq!(out.command.linear_m_s[0].signum(), side);
            }
        };
        if run.frozen {
            // restarted by the timeout: back to waiting, holding, nothing kept
            let elapsed = end.command.time_ns - started_ns;
            assert!(
                elapsed > timeout && elapsed <= timeout + TICK_NS,
                "{elapsed}"
            );
            assert_eq!(end.status.state, ServoState::WaitingForTarget);
            assert_eq!(end.status.hold_reason, HoldReason::Settling);
            assert_eq!(end.status.map_points, 0);
        } else {
            assert_eq!(end.status.state, ServoState::Servoing, "{:?}", end.status);
            let travel = run.vehicle.camera().translation.vector - from;
            assert!(travel.dot(&x_cam) * side >= run.servo.config().stereo_baseline_m);
        }
    }
    assert_eq!(sides, [1.0, -1.0, 1.0]);
}

#[test]
fn tracking_lost_for_max_failures_frames_restarts_and_counts_them() {
    let mut run = Run::new(
        servo_with(free_config(), &side_view()),
        FreeCamera::at(moved(&side_camera(), [0.5, -0.3, 0.0])),
    );
    let stereo_side = run
        .until(100, |o| o.command.hold == 0)
        .map(|o| o.command.linear_m_s[0].signum());
    run.initialise();
    let settled = run
        .until(100, |o| o.status.hold_reason == HoldReason::None)
        .expect("servoing");
    let failures0 = settled.status.tracking_failures;
    let max = run.servo.config().max_tracking_failures;
    // Keypoints everywhere in the image, valid and confident, where no car pose puts them.
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for k in 1..=max {
        let out = run.step(Feed::Given(scrambled_frame(&mut rng)));
        assert_eq!(out.status.frames_rejected, 0, "the frames are valid");
        if k < max {
            assert!(
                matches!(
                    out.status.state,
                    ServoState::Servoing | ServoState::Converged
                ),
                "failure {k}: {:?}",
                out.status
            );
            assert_eq!(
                out.status.tracking_failures,
                failures0 + u64::from(k),
                "failure {k}: {:?}",
                out.status
            );
        } else {
            assert_eq!(out.status.state, ServoState::WaitingForTarget);
            assert_eq!(out.status.hold_reason, HoldReason::TrackingLost);
            assert_eq!(out.status.tracking_failures, failures0 + u64::from(max));
            assert_eq!(out.status.map_points, 0);
        }
    }
    // The car again: a new stereo initialisation, the move the other way.
    let again = run
        .until(100, |o| {
            o.status.state == ServoState::StereoInit && o.command.hold == 0
        })
        .expect("a new stereo move");
    assert_eq!(
        Some(again.command.linear_m_s[0].signum()),
        stereo_side.map(|s| -s)
    );
    run.initialise();
}

/// A configuration that converges on noise-free frames without a long wait.
fn converging_config() -> ServoConfig {
    ServoConfig {
        gain: GainSchedule::Constant { lambda: 1.0 },
        ..free_config()
    }
}

#[test]
fn converged_only_after_the_dwell_under_threshold_and_back_on_a_disturbance() {
    let mut run = Run::new(
        servo_with(converging_config(), &side_view()),
        FreeCamera::at(moved(&side_camera(), [0.8, -0.6, 0.3])),
    );
    let dwell = run.servo.config().converged_dwell_ns;
    run.initialise();
    // (time, filtered error, threshold) of the ticks before Converged
    let mut under_since: Option<u64> = None;
    let mut converged = None;
    for _ in 0..2000 {
        let out = run.step(Feed::Fresh);
        let s = &out.status;
        if s.state == ServoState::Converged {
            converged = Some(out);
            break;
        }
        assert_eq!(s.state, ServoState::Servoing, "{s:?}");
        if s.filtered_position_error_m < s.converged_threshold_m {
            under_since.get_or_insert(out.command.time_ns);
        } else {
            under_since = None;
        }
    }
    let converged = converged.expect("converges");
    let s = converged.status;
    assert!(
        s.filtered_position_error_m < s.converged_threshold_m,
        "{s:?}"
    );
    let since = under_since.expect("under the threshold before Converged");
    assert!(
        converged.command.time_ns - since >= dwell,
        "Converged {} ns after the error went under the threshold, dwell {dwell}",
        converged.command.time_ns - since
    );
    // the camera truly is at the goal (target = source: the goal is the desired view)
    let truth = (run.vehicle.camera().translation.vector - side_camera().translation.vector).norm();
    assert!(truth < s.converged_threshold_m, "{truth} m from the goal");
    // Converged still servos (no hold), and stays Converged while nothing happens.
    for _ in 0..50 {
        let out = run.step(Feed::Fresh);
        assert_eq!(out.status.state, ServoState::Converged);
        assert_eq!(out.status.hold_reason, HoldReason::None);
    }

    // A gust: the camera is 1 m higher at once (the odometry sees it).
    run.vehicle.jump(&Vector3::new(0.0, 0.0, 1.0));
    let back = run
        .until(15, |o| o.status.state == ServoState::Servoing)
        .expect("back to Servoing on the disturbance");
    assert!(back.status.position_error_m > 0.5, "{:?}", back.status);
    // ... flies back down (world z of the commanded velocity), and converges again
    let out = run.until(30, |o| o.command.hold == 0).expect("flying");
    let down = run.vehicle.camera().rotation * linear(&out.command);
    assert!(down.z < 0.0, "{down:?}");
    let again = run
        .until(2000, |o| o.status.state == ServoState::Converged)
        .expect("converges again");
    std::eprintln!(
        "converged at {:.2} s, again {:.2} s after the gust",
        (converged.command.time_ns - START_NS) as f64 * 1e-9,
        (again.command.time_ns - back.command.time_ns) as f64 * 1e-9
    );
}

#[test]
fn commands_ramp_within_the_acceleration_limits_across_ticks() {
    let limits = VelocityLimits {
        max_linear_m_s: 0.6,
        max_angular_rad_s: 0.3,
        max_linear_accel_m_s2: 0.8,
        max_angular_accel_rad_s2: 0.6,
    };
    // Far from the goal and turned away from it: the speed limits bind, and gusts and
    // turns make the command change as fast as it may.
    let start = Pose::from_parts(
        Translation3::new(10.5, -1.5, 1.2),
        yaw_rotation(0.35) * side_camera().rotation,
    );
    let config = ServoConfig {
        limits,
        gain: GainSchedule::Constant { lambda: 1.5 },
        ..free_config()
    };
    let mut run = Run::new(servo_with(config, &side_view()), FreeCamera::at(start));
    let (mut at_linear_limit, mut at_angular_limit) = (0u32, 0u32);
    let (mut accel_bound, mut angular_accel_bound) = (0u32, 0u32);
    let mut previous = run.step(Feed::Fresh);
    for k in 0..1000u32 {
        if k == 400 {
            run.vehicle.jump(&Vector3::new(-0.8, 1.0, -0.5));
        }
        if k == 700 {
            // turned at once, by 17 deg about the vertical
            run.vehicle.pose.rotation = yaw_rotation(0.3) * run.vehicle.pose.rotation;
        }
        // irregular ticks: the limits scale with the time between them
        run.dt_ns = [TICK_NS, TICK_NS / 2, 3 * TICK_NS / 2, TICK_NS][k as usize % 4];
        let out = run.step(Feed::Fresh); // (Run checks every tick's limits)
        let dt = out.command.time_ns.saturating_sub(previous.command.time_ns) as f64 * 1e-9;
        if out.command.hold == 0 && previous.command.hold == 0 {
            let dv = (linear(&out.command) - linear(&previous.command)).norm();
            let dw = (angular(&out.command) - angular(&previous.command)).norm();
            accel_bound += u32::from(dv > 0.999 * limits.max_linear_accel_m_s2 * dt);
            angular_accel_bound += u32::from(dw > 0.999 * limits.max_angular_accel_rad_s2 * dt);
        }
        at_linear_limit += u32::from(linear(&out.command).norm() > 0.999 * limits.max_linear_m_s);
        at_angular_limit +=
            u32::from(angular(&out.command).norm() > 0.999 * limits.max_angular_rad_s);
        previous = out;
    }
    std::eprintln!(
        "limits: {at_linear_limit} ticks at the speed limit, {at_angular_limit} at the turn \
         limit, {accel_bound} on the linear ramp, {angular_accel_bound} on the angular ramp"
    );
    // the checks bit: the limiters were the binding constraint on some ticks
    assert!(at_linear_limit > 0 && accel_bound > 0);
    assert!(at_angular_limit > 0 && angular_accel_bound > 0);

    // The same through a quadcopter's 4-DOF body commands.
    let mount = tilted_mount();
    let config = ServoConfig {
        limits,
        mode: ControlMode::Quadcopter4Dof,
        body_from_camera: mount,
        ..ServoConfig::default()
    };
    let mut run = Run::new(servo_with(config, &side_view()), quad_facing_car(mount));
    run.vehicle.yaw += 0.3;
    run.vehicle.position += Vector3::new(2.0, -1.0, 0.8);
    let (mut ramped, mut yaw_ramped) = (0u32, 0u32);
    let mut previous = run.step(Feed::Fresh);
    for k in 0..800u32 {
        if k == 350 {
            run.vehicle.jump(&Vector3::new(0.7, 0.7, -0.6));
        }
        if k == 600 {
            run.vehicle.yaw -= 0.3;
        }
        let out = run.step(Feed::Fresh);
        assert_eq!(
            out.command.angular_rad_s[..2],
            [0.0, 0.0],
            "4-DOF: yaw rate only"
        );
        if out.command.hold == 0 && previous.command.hold == 0 {
            let dv = (linear(&out.command) - linear(&previous.command)).norm();
            let dw = (angular(&out.command) - angular(&previous.command)).norm();
            ramped += u32::from(dv > 0.999 * limits.max_linear_accel_m_s2 * DT_S);
            yaw_ramped += u32::from(dw > 0.999 * limits.max_angular_accel_rad_s2 * DT_S);
        }
        previous = out;
    }
    std::eprintln!("4-DOF limits: {ramped} ticks on the linear ramp, {yaw_ramped} on the yaw ramp");
    assert!(ramped > 0 && yaw_ramped > 0);
}

/// A quadcopter 8 m from the car's left side, facing it, high enough for the tilted camera
/// to centre it.
fn quad_facing_car(body_from_camera: Pose) -> Quadcopter {
    Quadcopter {
        position: Vector3::new(8.0, 0.0, 1.5),
        yaw: core::f64::consts::PI,
        body_from_camera,
        velocity: Vector3::zeros(),
        yaw_rate: 0.0,
        lag_s: 0.0,
    }
}

/// The first commands of a 4-DOF servo whose goal is `goal(body pose once servoing)`: a
/// probe run finds where the stereo initialisation leaves the drone (it does not depend on
/// the goal), the real run has its desired view there.
fn first_4dof_commands(goal: impl Fn(&Pose) -> Pose) -> Vec<VelocityCommand> {
    let mount = tilted_mount();
    let config = ServoConfig {
        mode: ControlMode::Quadcopter4Dof,
        body_from_camera: mount,
        ..ServoConfig::default()
    };
    let probe_goal = DesiredView {
        source_from_camera: quad_facing_car(mount).camera(),
    };
    let mut probe = Run::new(servo_with(config, &probe_goal), quad_facing_car(mount));
    probe.initialise();
    let there = probe.vehicle.world_from_body();
    // target car = source car, both at the origin: the induced pose is the desired view
    let desired = DesiredView {
        source_from_camera: goal(&there) * mount,
    };
    let mut run = Run::new(servo_with(config, &desired), quad_facing_car(mount));
    run.initialise();
    let here = run.vehicle.world_from_body();
    assert!((here.translation.vector - there.translation.vector).norm() < 1e-12);
    (0..10)
        .map(|_| run.step(Feed::Fresh))
        .inspect(|o| {
            assert_eq!(o.status.hold_reason, HoldReason::None, "{:?}", o.status);
            assert_eq!(o.command.frame, CommandFrame::Body);
        })
        .map(|o| o.command)
        .collect()
}

/// `body` moved by `offset` in its own level frame (FLU), and turned by `yaw` to the left.
fn body_goal(body: &Pose, offset: [f64; 3], yaw: f64) -> Pose {
    Pose::from_parts(
        Translation3::from(body.translation.vector + body.rotation * Vector3::from(offset)),
        yaw_rotation(yaw) * body.rotation,
    )
}

#[test]
fn quadcopter_command_signs_through_a_tilted_camera_mount() {
    // each goal 0.6 m (or 0.25 rad) from where the drone is once servoing
    let ahead = first_4dof_commands(|b| body_goal(b, [0.6, 0.0, 0.0], 0.0));
    let left = first_4dof_commands(|b| body_goal(b, [0.0, 0.6, 0.0], 0.0));
    let above = first_4dof_commands(|b| body_goal(b, [0.0, 0.0, 0.6], 0.0));
    let yawed_left = first_4dof_commands(|b| body_goal(b, [0.0, 0.0, 0.0], 0.25));
    for (name, commands, axis) in [
        ("ahead", &ahead, 0usize),
        ("left", &left, 1),
        ("above", &above, 2),
        ("yawed left", &yawed_left, 3),
    ] {
        let last = commands.last().unwrap();
        let v = [
            last.linear_m_s[0],
            last.linear_m_s[1],
            last.linear_m_s[2],
            last.angular_rad_s[2],
        ];
        std::eprintln!("goal {name}: (vx, vy, vz, yaw rate) {v:.4?}");
        for c in commands {
            let u = [
                c.linear_m_s[0],
                c.linear_m_s[1],
                c.linear_m_s[2],
                c.angular_rad_s[2],
            ];
            assert!(u[axis] > 0.0, "goal {name}: {u:?}");
        }
        // the other components stay small beside the one that the goal asks for
        for (i, x) in v.iter().enumerate() {
            if i != axis {
                assert!(x.abs() < 0.2 * v[axis], "goal {name}: {v:?}");
            }
        }
    }
}

#[test]
fn an_invalid_vehicle_state_holds_and_the_servo_resumes_once_it_is_valid() {
    let mut run = Run::new(
        servo_with(free_config(), &side_view()),
        FreeCamera::at(moved(&side_camera(), [0.5, -0.4, 0.2])),
    );
    let corruptions: [fn(&mut VehicleState); 5] = [
        |v| v.flags = 0,
        |v| v.flags = vehicle_flags::FLYING | vehicle_flags::LINK_UP,
        |v| v.position_m[1] = f64::NAN,
        |v| v.position_m[0] = f64::INFINITY,
        |v| v.orientation_wxyz = [0.0; 4],
    ];
    let corrupt = |run: &mut Run<FreeCamera>, which: usize, ticks: u32| {
        let before = run.servo.state();
        let points = run.servo.reconstruction().point_count();
        for _ in 0..ticks {
            let mut v = run.vehicle.state(run.now_ns);
            corruptions[which](&mut v);
            let out = run.step_with(Feed::Fresh, &v);
            assert_eq!(out.command.hold, 1);
            assert_eq!(out.status.hold_reason, HoldReason::InvalidVehicleState);
            // nothing else changes: no transition, the map kept
            assert_eq!(out.status.state, before);
            assert_eq!(out.status.map_points, points);
        }
    };
    // Waiting: the first frame with an invalid state does not start the stereo move.
    corrupt(&mut run, 0, 3);
    assert_eq!(run.servo.state(), ServoState::WaitingForTarget);
    let out = run.step(Feed::Fresh);
    assert_eq!(out.status.state, ServoState::StereoInit);
    // During the sideways move: a hold, then the move goes on.
    run.until(20, |o| o.command.hold == 0).expect("moving");
    for _ in 0..10 {
        run.step(Feed::Fresh);
    }
    corrupt(&mut run, 2, 5);
    let out = run.step(Feed::Fresh);
    assert_eq!(out.status.state, ServoState::StereoInit);
    assert_eq!(out.status.hold_reason, HoldReason::None, "{:?}", out.status);
    assert!(out.command.linear_m_s[0] > 0.0);
    // Servoing: each corruption holds, a valid state resumes at once, no restart.
    run.initialise();
    run.until(50, |o| o.status.hold_reason == HoldReason::None)
        .expect("servoing");
    let failures = run.last.unwrap().status.tracking_failures;
    for which in 0..corruptions.len() {
        for _ in 0..10 {
            let out = run.step(Feed::Fresh);
            assert_eq!(out.status.hold_reason, HoldReason::None, "{:?}", out.status);
        }
        corrupt(&mut run, which, 8);
        let out = run.step(Feed::Fresh);
        assert_eq!(out.status.state, ServoState::Servoing);
        assert_eq!(out.status.hold_reason, HoldReason::None, "{:?}", out.status);
        assert!(linear(&out.command).norm() > 0.0);
    }
    assert_eq!(run.last.unwrap().status.tracking_failures, failures);
}

#[test]
fn stale_frames_hold_keeping_the_map_and_fresh_ones_resume_without_a_new_stereo_start() {
    let mut run = Run::new(
        servo_with(free_config(), &side_view()),
        FreeCamera::at(moved(&side_camera(), [0.6, -0.4, 0.2])),
    );
    let stale_ns = run.servo.config().stale_timeout_ns;
    run.initialise();
    for _ in 0..50 {
        run.step(Feed::Fresh);
    }
    let last = run.step(Feed::Fresh);
    assert_eq!(last.status.hold_reason, HoldReason::None);
    let capture = last.command.time_ns;
    let points = last.status.map_points;
    let stale0 = last.status.stale_ticks;
    let mut stale_ticks = 0;
    // Perception stops: the last frame comes again (or nothing at all).
    for k in 0..100 {
        let feed = if k % 3 == 0 {
            Feed::Nothing
        } else {
            Feed::Same
        };
        let out = run.step(feed);
        let age = out.command.time_ns - capture;
        assert!(matches!(
            out.status.state,
            ServoState::Servoing | ServoState::Converged
        ));
        assert_eq!(out.status.map_points, points);
        if age > stale_ns {
            stale_ticks += 1;
            assert_eq!(out.status.hold_reason, HoldReason::StaleKeypoints);
            assert_eq!(out.status.stale_ticks, stale0 + stale_ticks);
        } else {
            // young enough: flying on odometry
            assert_eq!(out.status.hold_reason, HoldReason::None, "{age}");
        }
    }
    assert!(stale_ticks > 50);
    // Fresh frames: servoing at once, on the same map (never a stereo start again)
    for _ in 0..100 {
        let out = run.step(Feed::Fresh);
        assert_eq!(out.status.hold_reason, HoldReason::None, "{:?}", out.status);
        assert!(matches!(
            out.status.state,
            ServoState::Servoing | ServoState::Converged
        ));
        assert!(out.status.map_points >= points);
    }
}

#[test]
fn sparse_frames_while_servoing_keep_flying() {
    let mut run = Run::new(
        servo_with(free_config(), &side_view()),
        FreeCamera::at(moved(&side_camera(), [1.0, -0.8, 0.3])),
    );
    let min = run.servo.config().min_keypoints;
    run.initialise();
    for _ in 0..20 {
        run.step(Feed::Fresh);
    }
    let points = run.last.unwrap().status.map_points;
    let failures = run.last.unwrap().status.tracking_failures;
    assert!(points >= 6);
    // 3 to min_keypoints - 1 usable keypoints, all on map points, for 2 s
    for k in 0..100usize {
        let keep = 3 + k % (min as usize - 3);
        let mut f = frame_from(&run.vehicle.camera(), &car(), 0, 0);
        let mut kept = 0;
        for kp in f.keypoints.iter_mut() {
            if kp.is_usable() && kept < keep {
                kept += 1;
            } else {
                kp.flags = 0;
            }
        }
        let out = run.step(Feed::Given(f));
        assert_eq!(out.status.keypoints_used, keep as u32);
        assert_eq!(out.status.hold_reason, HoldReason::None, "{:?}", out.status);
        assert!(out.status.guidance != Guidance::None, "{:?}", out.status);
        assert!(linear(&out.command).norm() > 0.0 || out.status.position_error_m < 0.05);
        assert_eq!(out.status.state, ServoState::Servoing);
        assert!(out.status.map_points >= points, "the map is kept");
        assert_eq!(out.status.tracking_failures, failures);
    }
    // the odometry took it on towards the goal
    let out = run.step(Feed::Fresh);
    assert_eq!(out.status.hold_reason, HoldReason::None);
}
