//! The property test: plausible sequences (noise, dropped, stale and garbage frames,
//! corrupt vehicle states, jumps) visit every state, make only legal transitions and keep
//! every command within the limits.

use super::*;

/// One plausible sequence: where the camera starts, how long it flies, how often each
/// thing goes wrong (per tick).
#[derive(Clone, Debug)]
struct Plan {
    seed: u64,
    ticks: u32,
    quadcopter: bool,
    /// Start offset from the goal, metres (world), and turn about the vertical, radians.
    offset: [f64; 3],
    yaw_rad: f64,
    noise_px: f64,
    /// The vehicle's velocity lag, seconds.
    lag_s: f64,
    /// No new frame this tick.
    drop: f64,
    /// Perception stops for 5 to 60 ticks.
    stale_spell: f64,
    /// A garbage frame.
    garbage: f64,
    /// Scrambled (valid, meaningless) frames for 5 to 40 ticks.
    garbage_spell: f64,
    /// The odometry is corrupt for 1 to 15 ticks.
    corrupt: f64,
    /// The vehicle does not answer its commands for 1 to 5 s.
    stuck: f64,
    /// Irregular tick times (sometimes twice at the same time, sometimes a 0.2 s gap).
    jitter: bool,
}

fn plans() -> impl Strategy<Value = Plan> {
    let start = (
        proptest::array::uniform3(-0.8f64..0.8),
        -0.15f64..0.15,
        any::<bool>(),
        any::<u64>(),
        0.0f64..0.25,
    );
    // long and clean enough to converge
    let clean = (start.clone(), 650u32..800, 0.0f64..0.5).prop_map(
        |((offset, yaw_rad, quadcopter, seed, lag_s), ticks, noise_px)| Plan {
            seed,
            ticks,
            quadcopter,
            offset,
            yaw_rad,
            noise_px,
            lag_s,
            drop: 0.0,
            stale_spell: 0.0,
            garbage: 0.0,
            garbage_spell: 0.0,
            corrupt: 0.0,
            stuck: 0.0,
            jitter: false,
        },
    );
    let rates = (
        0.0f64..0.3,
        0.0f64..0.02,
        0.0f64..0.06,
        0.0f64..0.01,
        0.0f64..0.02,
        0.0f64..0.004,
        any::<bool>(),
    );
    let messy = (start, 200u32..700, 0.0f64..1.5, rates).prop_map(
        |(
            (offset, yaw_rad, quadcopter, seed, lag_s),
            ticks,
            noise_px,
            (drop, stale_spell, garbage, garbage_spell, corrupt, stuck, jitter),
        )| Plan {
            seed,
            ticks,
            quadcopter,
            offset,
            yaw_rad,
            noise_px,
            lag_s,
            drop,
            stale_spell,
            garbage,
            garbage_spell,
            corrupt,
            stuck,
            jitter,
        },
    );
    prop_oneof![1 => clean, 3 => messy]
}

/// The property test's servo: a shorter stereo move, a looser convergence test, a quicker
/// tracking-loss restart, so that a few hundred ticks visit every state.
fn property_config(quadcopter: bool) -> ServoConfig {
    let (mode, body_from_camera) = if quadcopter {
        (ControlMode::Quadcopter4Dof, tilted_mount())
    } else {
        (ControlMode::FreeCamera6Dof, Pose::identity())
    };
    ServoConfig {
        mode,
        body_from_camera,
        gain: GainSchedule::Constant { lambda: 1.0 },
        stereo_baseline_m: 0.6,
        stereo_timeout_ns: 5_000_000_000,
        converged_position_m: 0.1,
        converged_rotation_rad: 0.06,
        converged_dwell_ns: 500_000_000,
        convergence_filter_ns: 250_000_000,
        max_tracking_failures: 15,
        ..ServoConfig::default()
    }
}

/// Ticks per state and per hold reason, over all the cases.
#[derive(Clone, Debug, Default)]
struct Counts {
    states: [u64; 4],
    holds: [u64; 11],
    ticks: u64,
    cases: u64,
    cases_converged: u64,
    restarts: u64,
}

/// A projection of the car with pixel noise, kept inside the image.
fn noisy_frame(camera: &Pose, noise: &Normal<f64>, rng: &mut ChaCha8Rng) -> KeypointFrame {
    let mut f = frame_from(camera, &car(), 0, 0);
    let (w, h) = (f64::from(f.image_width_px), f64::from(f.image_height_px));
    for kp in f.keypoints.iter_mut().filter(|k| k.is_usable()) {
        kp.u_px = (kp.u_px + noise.sample(rng)).clamp(0.0, w);
        kp.v_px = (kp.v_px + noise.sample(rng)).clamp(0.0, h);
    }
    f
}

/// Garbage of some kind, valid or not; stamped now unless its times are the garbage.
fn garbage_frame<V: Vehicle>(run: &mut Run<V>, rng: &mut ChaCha8Rng) -> KeypointFrame {
    let good = frame_from(&run.vehicle.camera(), &car(), 0, 0);
    match rng.random_range(0..6) {
        0 => run.stamp(scrambled_frame(rng)),
        1 => {
            // random finite values, random flags
            let mut f = good;
            for kp in f.keypoints.iter_mut() {
                *kp = Keypoint {
                    u_px: rng.random_range(-500.0..1500.0),
                    v_px: rng.random_range(-500.0..1000.0),
                    confidence: rng.random_range(-0.5..1.5),
                    flags: rng.random_range(0..4),
                };
            }
            f.keypoint_count = rng.random_range(0..20);
            run.stamp(f)
        }
        2 => {
            let mut f = good;
            let i = rng.random_range(0..14);
            if rng.random_bool(0.5) {
                f.keypoints[i].u_px = f64::NAN;
            } else {
                f.keypoints[i].confidence = f32::NAN;
            }
            f.keypoints[i].flags = shm_schemas::keypoint_flags::DETECTED;
            run.stamp(f)
        }
        3 => {
            // the detector's flags at random: some undetected, some low confidence
            let mut f = good;
            for kp in f.keypoints.iter_mut() {
                kp.flags = rng.random_range(0..4);
                kp.confidence = rng.random_range(0.0..1.0);
            }
            run.stamp(f)
        }
        4 => {
            // late: captured up to a second ago (maybe before the last frame)
            let mut f = run.stamp(good);
            f.capture_time_ns = f
                .capture_time_ns
                .saturating_sub(rng.random_range(0..1_000_000_000));
            f
        }
        _ => {
            let mut f = run.stamp(good);
            match rng.random_range(0..4) {
                0 => f.schema_version += 1,
                1 => f.image_width_px = 0,
                2 => f.keypoint_count = 17,
                _ => f.publish_time_ns = f.capture_time_ns.saturating_sub(1),
            }
            f
        }
    }
}

/// The odometry corrupted, and whether the corruption makes it invalid.
fn corrupt_state(v: &mut VehicleState, kind: u32) -> bool {
    match kind {
        0 => v.flags = 0,
        1 => v.position_m[1] = f64::NAN,
        2 => v.position_m[2] = f64::NEG_INFINITY,
        3 => v.orientation_wxyz = [0.0; 4],
        4 => v.orientation_wxyz = v.orientation_wxyz.map(|q| q * 3.0),
        // a bad velocity with a valid pose: not a reason to hold by itself
        _ => {
            v.velocity_m_s = [f64::NAN; 3];
            return false;
        }
    }
    true
}

/// The servo's frame acceptance as the schema defines it: which frame it holds, by key.
#[derive(Default)]
struct Accepted {
    key: Option<(u64, u64)>,
    rejected: Option<(u64, u64)>,
}

impl Accepted {
    fn offer(&mut self, f: &KeypointFrame) {
        let key = (f.sequence, f.capture_time_ns);
        if self.key == Some(key) || self.rejected == Some(key) {
            return;
        }
        if f.validate(self.key.map(|(_, t)| t)).is_ok() {
            self.key = Some(key);
        } else {
            self.rejected = Some(key);
        }
    }
}

fn legal(from: ServoState, to: ServoState) -> bool {
    use ServoState::*;
    matches!(
        (from, to),
        (WaitingForTarget, WaitingForTarget | StereoInit)
            | (StereoInit, StereoInit | Servoing | WaitingForTarget)
            | (Servoing, Servoing | Converged | WaitingForTarget)
            | (Converged, Converged | Servoing | WaitingForTarget)
    )
}

fn fly_plan<V: Vehicle>(
    plan: &Plan,
    mut run: Run<V>,
    counts: &mut Counts,
) -> Result<(), TestCaseError> {
    let mut rng = ChaCha8Rng::seed_from_u64(plan.seed);
    let noise = Normal::new(0.0, plan.noise_px.max(1e-9)).unwrap();
    let stale_ns = run.servo.config().stale_timeout_ns;
    let (mut stale_left, mut garbage_left, mut corrupt_left, mut stuck_left) =
        (0u32, 0u32, 0u32, 0u32);
    let mut corrupt_kind = 0u32;
    let mut accepted = Accepted::default();
    let mut state = ServoState::WaitingForTarget;
    let mut converged = false;
    for tick in 0..plan.ticks {
        run.dt_ns = match (plan.jitter, rng.random_range(0..100)) {
            (true, 0) => 0,
            (true, 1) => 200_000_000,
            (true, _) => rng.random_range(12_000_000..28_000_000),
            (false, _) => TICK_NS,
        };
        if stuck_left == 0 && rng.random_bool(plan.stuck) {
            stuck_left = rng.random_range(50..250);
        }
        run.frozen = stuck_left > 0;
        stuck_left = stuck_left.saturating_sub(1);

        let feed = if tick == 0 {
            Feed::Nothing
        } else if stale_left > 0 {
            stale_left -= 1;
            Feed::Same
        } else if rng.random_bool(plan.stale_spell) {
            stale_left = rng.random_range(5..60);
            Feed::Same
        } else if garbage_left > 0 || rng.random_bool(plan.garbage_spell) {
            if garbage_left == 0 {
                garbage_left = rng.random_range(5..40);
            }
            garbage_left -= 1;
            let f = scrambled_frame(&mut rng);
            Feed::Raw(run.stamp(f))
        } else if rng.random_bool(plan.drop) {
            if rng.random_bool(0.9) {
                Feed::Same
            } else {
                Feed::Nothing
            }
        } else if rng.random_bool(plan.garbage) {
            Feed::Raw(garbage_frame(&mut run, &mut rng))
        } else {
            let f = noisy_frame(&run.vehicle.camera(), &noise, &mut rng);
            Feed::Raw(run.stamp(f))
        };

        let mut vehicle = run.vehicle.state(run.now_ns);
        if corrupt_left == 0 && rng.random_bool(plan.corrupt) {
            corrupt_left = rng.random_range(1..15);
            corrupt_kind = rng.random_range(0..6);
        }
        let invalid = corrupt_left > 0 && corrupt_state(&mut vehicle, corrupt_kind);
        corrupt_left = corrupt_left.saturating_sub(1);

        let now = run.now_ns;
        let frame_after = match feed {
            Feed::Raw(f) => Some(f),
            Feed::Nothing => None,
            _ => run.frame,
        };
        // (Run checks the command against the limits and the previous command)
        let out = run.step_with(feed, &vehicle);
        let s = &out.status;
        if !invalid {
            if let Some(f) = &frame_after {
                accepted.offer(f);
            }
        }
        counts.ticks += 1;
        counts.states[s.state as usize] += 1;
        counts.holds[s.hold_reason as usize] += 1;
        prop_assert!(
            legal(state, s.state),
            "{:?} -> {:?} at tick {tick}",
            state,
            s.state
        );
        if s.state == ServoState::WaitingForTarget && state != ServoState::WaitingForTarget {
            counts.restarts += 1;
        }
        state = s.state;
        converged |= state == ServoState::Converged;
        if invalid {
            prop_assert_eq!(out.command.hold, 1);
            prop_assert_eq!(s.hold_reason, HoldReason::InvalidVehicleState);
            continue;
        }
        let stale = accepted
            .key
            .is_none_or(|(_, t)| now.saturating_sub(t) > stale_ns);
        prop_assert!(
            !stale || out.command.hold == 1,
            "no hold on stale keypoints at tick {tick}: {s:?}"
        );
    }
    counts.cases += 1;
    counts.cases_converged += u64::from(converged);
    Ok(())
}

#[test]
fn plausible_sequences_visit_every_state_within_the_limits() {
    let counts = RefCell::new(Counts::default());
    let started = std::time::Instant::now();
    let mut runner = TestRunner::new(ProptestConfig {
        cases: 128,
        failure_persistence: None,
        ..ProptestConfig::default()
    });
    let result = runner.run(&plans(), |plan| {
        let config = property_config(plan.quadcopter);
        let servo = servo_with(config, &side_view());
        let mut counts = counts.borrow_mut();
        if plan.quadcopter {
            let goal = LevelPose::from_camera(&side_camera(), &config.body_from_camera);
            let quad = Quadcopter {
                position: goal.position + Vector3::from(plan.offset),
                yaw: goal.yaw + plan.yaw_rad,
                body_from_camera: config.body_from_camera,
                velocity: Vector3::zeros(),
                yaw_rate: 0.0,
                lag_s: plan.lag_s,
            };
            fly_plan(&plan, Run::new(servo, quad), &mut counts)
        } else {
            let start = Pose::from_parts(
                Translation3::from(side_camera().translation.vector + Vector3::from(plan.offset)),
                yaw_rotation(plan.yaw_rad) * side_camera().rotation,
            );
            let camera = FreeCamera {
                lag_s: plan.lag_s,
                ..FreeCamera::at(start)
            };
            fly_plan(&plan, Run::new(servo, camera), &mut counts)
        }
    });
    let counts = counts.into_inner();
    let holds = [
        HoldReason::None,
        HoldReason::NoFrame,
        HoldReason::StaleKeypoints,
        HoldReason::TooFewKeypoints,
        HoldReason::InvalidFrame,
        HoldReason::InvalidVehicleState,
        HoldReason::Settling,
        HoldReason::TrackingLost,
        HoldReason::NoAlignment,
        HoldReason::NonFiniteCommand,
        HoldReason::Converged,
    ];
    std::eprintln!(
        "{} cases, {} ticks, {:.1} s; {} converged, {} restarts",
        counts.cases,
        counts.ticks,
        started.elapsed().as_secs_f64(),
        counts.cases_converged,
        counts.restarts
    );
    for (state, n) in [
        ServoState::WaitingForTarget,
        ServoState::StereoInit,
        ServoState::Servoing,
        ServoState::Converged,
    ]
    .iter()
    .zip(counts.states.iter())
    {
        std::eprintln!("  state {state:?}: {n} ticks");
    }
    for h in holds {
        std::eprintln!("  hold {h:?}: {} ticks", counts.holds[h as usize]);
    }
    result.unwrap();
    assert!(
        counts.states.iter().all(|n| *n > 0),
        "a state never reached: {:?}",
        counts.states
    );
}
