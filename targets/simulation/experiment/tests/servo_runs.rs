//! Closed-loop servo runs in the synthetic world, judged against the ground truth
//! (the desired pose induced from the TRUE target model).

use std::path::Path;

use crossvs_experiment::run::{run, RunOutput};
use crossvs_experiment::sweep::{run_trials, spread, trial_specs, SweepConfig, Transformation};
use crossvs_experiment::timeseries::to_csv;
use crossvs_world::cars::builtin_cars;
use crossvs_world::scenario::{ScenarioError, ScenarioFile};
use firmware_core::geometry::theta_u;
use firmware_core::nalgebra::Vector3;
use firmware_core::servo::{HoldReason, ServoState};

fn scenario(text: &str) -> ScenarioFile {
    ScenarioFile::from_toml_str(text, "test").unwrap()
}

fn run_text(text: &str) -> RunOutput {
    let s = scenario(text).resolve(Path::new(".")).unwrap();
    run(&s).unwrap()
}

/// A noise-free 6-DOF scenario with gain 1 and convergence thresholds tight enough for
/// the exponential decay to reach 1e-7 m.
fn exact_6dof(
    source: &str,
    target: &str,
    target_yaw: f64,
    desired: (f64, f64, f64),
    initial: (f64, f64, f64),
) -> String {
    format!(
        r#"
        name = "{source}-to-{target}"
        seed = 1
        mode = "6dof"
        tick_rate_hz = 30
        duration_s = 60
        [source]
        car = "{source}"
        [target]
        car = "{target}"
        position_m = [1.5, -2.0, 0.0]
        yaw_deg = {target_yaw}
        [desired]
        azimuth_deg = {}
        elevation_deg = {}
        distance_m = {}
        [initial]
        azimuth_deg = {}
        elevation_deg = {}
        distance_m = {}
        [servo]
        gain = 1.0
        max_linear_m_s = 5.0
        max_angular_rad_s = 2.0
        max_linear_accel_m_s2 = 50.0
        max_angular_accel_rad_s2 = 50.0
        converged_position_m = 1e-7
        converged_rotation_deg = 1e-5
        converged_dwell_s = 0.5
        "#,
        desired.0, desired.1, desired.2, initial.0, initial.1, initial.2
    )
}

#[test]
fn noise_free_cross_instance_runs_converge_to_the_true_induced_pose() {
    // (source, target, target yaw, desired view w.r.t. the source, initial view w.r.t. the
    // target); azimuth 0 = front, 90 = left side, 180 = back. Every run turns by 90 degrees
    // of azimuth or more.
    let runs = [
        (
            "sedan_compact",
            "suv_large",
            0.0,
            (0.0, 10.0, 6.5),
            (90.0, 10.0, 7.5),
        ), // side to front
        (
            "hatchback",
            "pickup",
            20.0,
            (180.0, 15.0, 6.0),
            (80.0, 20.0, 8.0),
        ), // side to back
        ("estate", "van", -35.0, (10.0, 12.0, 6.0), (-95.0, 8.0, 7.0)), // side to front
        (
            "city_car",
            "sedan_large",
            90.0,
            (180.0, 12.0, 5.5),
            (90.0, 15.0, 7.0),
        ), // side to back
        (
            "coupe",
            "suv_compact",
            150.0,
            (0.0, 8.0, 6.0),
            (-90.0, 12.0, 6.5),
        ), // side to front
        (
            "van",
            "city_car",
            -120.0,
            (100.0, 10.0, 7.0),
            (0.0, 10.0, 6.0),
        ), // front to side
        (
            "pickup",
            "hatchback",
            45.0,
            (70.0, 15.0, 6.5),
            (180.0, 10.0, 7.0),
        ), // back to side
        (
            "suv_large",
            "coupe",
            0.0,
            (180.0, 10.0, 6.0),
            (-90.0, 14.0, 7.0),
        ), // side to back
        (
            "sedan_large",
            "estate",
            200.0,
            (150.0, 20.0, 6.0),
            (45.0, 10.0, 7.5),
        ), // 105 degrees
        (
            "suv_compact",
            "sedan_compact",
            -60.0,
            (30.0, 12.0, 7.0),
            (135.0, 18.0, 6.0),
        ), // 105 degrees
    ];
    for (source, target, yaw, desired, initial) in runs {
        let out = run_text(&exact_6dof(source, target, yaw, desired, initial));
        let r = &out.result;
        assert!(r.converged, "{source} -> {target}: not converged: {r:?}");
        assert!(
            r.final_relative_position_error < 1e-6,
            "{source} -> {target}: position error {} m of {} m",
            r.final_position_error_m,
            r.camera_target_distance_m
        );
        assert!(
            r.final_rotation_error_deg < 1e-4,
            "{source} -> {target}: rotation error {} deg",
            r.final_rotation_error_deg
        );
        assert!(
            r.final_keypoint_error_px < 1e-3,
            "{source} -> {target}: keypoint error {} px",
            r.final_keypoint_error_px
        );
        // it really moved: large initial errors
        assert!(
            r.initial_errors.rotation_deg > 80.0 && r.initial_errors.position_m > 5.0,
            "{r:?}"
        );
        assert_eq!(r.final_alignment.as_deref(), Some("Protocol"));
    }
}

#[test]
fn noise_free_pbvs_follows_the_analytic_solution() {
    // Limits far above the commands: the law is v = -lambda R^T t, w = -lambda theta u, so
    // from the moment servoing starts c*t_c(t) = exp(-lambda (t - ts)) c*t_c(ts), theta u
    // likewise, and the optical centre moves on the straight line to the goal.
    let lambda = 0.5;
    let text = format!(
        r#"
        seed = 5
        mode = "6dof"
        tick_rate_hz = 100
        duration_s = 14
        stop_on_converged = false
        [source]
        car = "estate"
        [target]
        car = "van"
        yaw_deg = 25
        [desired]
        azimuth_deg = 0
        elevation_deg = 12
        distance_m = 6
        [initial]
        azimuth_deg = 95
        elevation_deg = 18
        distance_m = 8
        [servo]
        gain = {lambda}
        max_linear_m_s = 1000.0
        max_angular_rad_s = 1000.0
        max_linear_accel_m_s2 = 1e9
        max_angular_accel_rad_s2 = 1e9
        # the line passes 4.6 m from the car's centre: no detour with the footprint alone
        standoff_margin_m = 0.0
        "#
    );
    let out = run_text(&text);
    let desired = out.truth.world_from_desired_camera;
    let start = out
        .records
        .iter()
        .position(|r| {
            r.state() == Some(ServoState::Servoing) && r.hold_reason() == Some(HoldReason::None)
        })
        .expect("servoing starts");
    let r0 = &out.records[start];
    let e0 = desired.inverse() * r0.world_from_camera;
    let (t0, tu0) = (e0.translation.vector, theta_u(&e0.rotation));
    assert!(
        t0.norm() > 5.0 && tu0.norm() > 1.4,
        "a large transformation: {t0} {tu0}"
    );
    let c0 = r0.world_from_camera.translation.vector;
    let goal = desired.translation.vector;
    let line = (goal - c0).normalize();
    let (mut worst_t, mut worst_r, mut worst_line) = (0.0f64, 0.0f64, 0.0f64);
    let mut checked = 0;
    for r in &out.records[start..] {
        let dt = r.time_s - r0.time_s;
        let e = desired.inverse() * r.world_from_camera;
        let decay = (-lambda * dt).exp();
        worst_t = worst_t.max((e.translation.vector - t0 * decay).norm() / t0.norm());
        worst_r = worst_r.max((theta_u(&e.rotation) - tu0 * decay).norm() / tu0.norm());
        let c: Vector3<f64> = r.world_from_camera.translation.vector - c0;
        worst_line = worst_line.max((c - line * c.dot(&line)).norm() / t0.norm());
        checked += 1;
    }
    assert!(checked > 1000);
    eprintln!("deviation from the analytic solution, fraction of the start: translation {worst_t:.2e}, theta-u {worst_r:.2e}, off the line {worst_line:.2e}");
    // the run ended close to the goal
    let last = out.records.last().unwrap();
    assert!(
        last.errors.position_m < 0.01 * t0.norm(),
        "{}",
        last.errors.position_m
    );
    // Discretisation (100 Hz zero-order hold, exact exponential-map integration of each
    // constant twist) bounds the deviation from the continuous solution.
    assert!(
        worst_t < 5e-3,
        "translation deviates from exp decay by {worst_t} of its start"
    );
    assert!(
        worst_r < 5e-3,
        "theta-u deviates from exp decay by {worst_r} of its start"
    );
    assert!(
        worst_line < 5e-3,
        "the optical centre leaves the straight line by {worst_line} of the distance"
    );
}

#[test]
fn one_pixel_noise_stays_within_one_percent_and_one_degree() {
    // A small sweep at sigma = 1 px over random cross-instance pairs, both transformation
    // classes; the full curve comes from `crossvs-sim sweep` (README).
    let config = SweepConfig {
        sigmas_px: vec![1.0],
        trials: 12,
        seed: 21,
        ..SweepConfig::default()
    };
    let cars = builtin_cars().unwrap();
    let specs = trial_specs(&config, cars.len());
    assert!(specs
        .iter()
        .any(|s| s.transformation == Transformation::Large));
    let outcomes = run_trials(&config, &specs, &cars, None, &|_, _| {});
    let results: Vec<_> = outcomes
        .iter()
        .map(|o| o.result.as_ref().unwrap())
        .collect();
    let position = spread(
        &results
            .iter()
            .map(|r| r.final_relative_position_error)
            .collect::<Vec<_>>(),
    );
    let yaw = spread(
        &results
            .iter()
            .map(|r| r.final_yaw_error_deg.abs())
            .collect::<Vec<_>>(),
    );
    eprintln!(
        "sigma 1 px, {} trials: position {:.3} % median / {:.3} % p90 of the distance, |yaw| {:.3} / {:.3} deg",
        results.len(),
        100.0 * position.median,
        100.0 * position.p90,
        yaw.median,
        yaw.p90
    );
    for r in &results {
        // the target stayed in view and the servo kept servoing
        assert!(
            matches!(r.final_state.as_str(), "Servoing" | "Converged"),
            "{r:?}"
        );
        assert_eq!(r.final_hold_reason, "None", "{r:?}");
    }
    assert!(
        position.median <= 0.01,
        "median position error {} % of the distance",
        100.0 * position.median
    );
    assert!(yaw.median <= 1.0, "median yaw error {} deg", yaw.median);
}

#[test]
fn the_same_scenario_and_seed_give_identical_outputs() {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../processes/sim/scenarios/occluded_noisy_4dof.toml"
    ))
    .unwrap();
    let mut file = scenario(&text);
    file.duration_s = 20.0;
    let a = run(&file.resolve(Path::new(".")).unwrap()).unwrap();
    let b = run(&file.resolve(Path::new(".")).unwrap()).unwrap();
    let ja = serde_json::to_string_pretty(&a.result).unwrap();
    let jb = serde_json::to_string_pretty(&b.result).unwrap();
    assert_eq!(ja, jb);
    assert_eq!(to_csv(&a.records), to_csv(&b.records));
    // and the files on disk
    let dir = std::env::temp_dir().join(format!("crossvs-sim-determinism-{}", std::process::id()));
    let (da, db) = (dir.join("a"), dir.join("b"));
    crossvs_experiment::output::write_run(&da, &a, false).unwrap();
    crossvs_experiment::output::write_run(&db, &b, false).unwrap();
    for f in ["result.json", "timeseries.csv"] {
        assert_eq!(
            std::fs::read(da.join(f)).unwrap(),
            std::fs::read(db.join(f)).unwrap(),
            "{f}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
    // a different seed gives a different noisy run
    file.seed += 1;
    let c = run(&file.resolve(Path::new(".")).unwrap()).unwrap();
    assert_ne!(to_csv(&a.records), to_csv(&c.records));
}

#[test]
fn shipped_scenarios_are_valid() {
    let dir = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../processes/sim/scenarios"
    ));
    let mut n = 0;
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            crossvs_world::scenario::load_scenario(&path)
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            n += 1;
        }
    }
    assert!(n >= 4);
}

#[test]
fn scenario_files_with_bad_fields_are_rejected_naming_the_field() {
    let dir = std::env::temp_dir().join(format!("crossvs-sim-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let base = exact_6dof("coupe", "van", 0.0, (0.0, 10.0, 6.0), (90.0, 10.0, 7.0));
    let cases = [
        ("tick_rate_hz = 30", "tick_rate_hz = -5", "tick_rate_hz"),
        ("gain = 1.0", "gain = 0.0", "servo.gain"),
        (
            "[servo]",
            "[camera]\noutlier_probability = 2.0\n[servo]",
            "camera.outlier_probability",
        ),
        ("car = \"van\"", "car = \"vans/van.toml\"", "target.car"),
        ("yaw_deg = 0", "yaw_deg = nan", "target.yaw_deg"),
        (
            "converged_dwell_s = 0.5",
            "converged_dwel_s = 0.5",
            "converged_dwel_s",
        ),
    ];
    for (from, to, field) in cases {
        let text = base.replacen(from, to, 1);
        assert_ne!(text, base, "{from}");
        let path = dir.join("bad.toml");
        std::fs::write(&path, &text).unwrap();
        let e: ScenarioError = crossvs_world::scenario::load_scenario(&path).unwrap_err();
        assert!(e.to_string().contains(field), "expected `{field}` in: {e}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn run_outputs_are_well_formed() {
    let mut file = scenario(&exact_6dof(
        "sedan_compact",
        "van",
        10.0,
        (0.0, 10.0, 6.0),
        (90.0, 10.0, 7.0),
    ));
    file.duration_s = 8.0;
    file.camera.noise_px = 0.5;
    let out = run(&file.resolve(Path::new(".")).unwrap()).unwrap();
    let csv = to_csv(&out.records);
    let mut lines = csv.lines();
    let columns = lines.next().unwrap().split(',').count();
    let mut rows = 0;
    for line in lines {
        assert_eq!(line.split(',').count(), columns, "{line}");
        rows += 1;
    }
    assert_eq!(rows, out.records.len());
    assert_eq!(out.result.ticks as usize, rows);
    // result.json parses back into the same result
    let json = serde_json::to_string(&out.result).unwrap();
    let back: crossvs_experiment::result::RunResult = serde_json::from_str(&json).unwrap();
    assert_eq!(
        back.final_position_error_m,
        out.result.final_position_error_m
    );
    // plots: PNG files when a font is installed, a NoFont error naming the remedy otherwise
    let dir = std::env::temp_dir().join(format!("crossvs-sim-plots-{}", std::process::id()));
    let written = crossvs_experiment::output::write_run(&dir, &out, true).unwrap();
    match crossvs_plot::ensure_font() {
        Ok(_) => {
            assert_eq!(written.plots.len(), 3, "{:?}", written.plot_error);
            for p in &written.plots {
                let bytes = std::fs::read(p).unwrap();
                assert!(
                    bytes.len() > 10_000 && bytes.starts_with(b"\x89PNG"),
                    "{}",
                    p.display()
                );
            }
        }
        Err(e) => {
            assert!(written.plots.is_empty());
            assert!(e.to_string().contains("fonts-dejavu-core"));
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

fn shipped(name: &str) -> RunOutput {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../processes/sim/scenarios")
        .join(name);
    run(&crossvs_world::scenario::load_scenario(&path).unwrap()).unwrap()
}

#[test]
fn real_views_converge_in_every_paper_case() {
    // Self-occlusion, 1 px, 2 % outliers, 2 % dropouts: the paper's cases fixed to the
    // car's sides, a few trials each (the README's sweep runs 25 per case).
    let config = SweepConfig {
        sigmas_px: vec![1.0],
        trials: 3,
        seed: 33,
        transformations: vec![
            Transformation::SideToFront,
            Transformation::SideToBack,
            Transformation::Quarter,
            Transformation::FrontToBack,
        ],
        self_occlusion: true,
        outlier_probability: 0.02,
        dropout_probability: 0.02,
        ..SweepConfig::default()
    };
    let cars = builtin_cars().unwrap();
    let specs = trial_specs(&config, cars.len());
    let outcomes = run_trials(&config, &specs, &cars, None, &|_, _| {});
    let results: Vec<_> = outcomes
        .iter()
        .map(|o| o.result.as_ref().unwrap())
        .collect();
    assert_eq!(results.len(), 12);
    let position = spread(
        &results
            .iter()
            .map(|r| r.final_relative_position_error)
            .collect::<Vec<_>>(),
    );
    let within = results
        .iter()
        .filter(|r| r.final_relative_position_error <= 0.02)
        .count();
    let converged = results
        .iter()
        .filter(|r| r.final_relative_position_error <= 0.02 && r.converged)
        .count();
    eprintln!(
        "real views, {} trials: median {:.3} % of the distance, {within} within 2 %, {converged} of those converged",
        results.len(),
        100.0 * position.median
    );
    assert!(position.median <= 0.01, "{}", position.median);
    assert!(within >= 11, "{within} of 12 within 2 %");
    assert!(converged >= within - 1, "{converged} of {within} converged");
    for r in &results {
        // the camera never came near the car's body
        assert!(r.closest_approach_m > r.target_extent_m + 0.5, "{r:?}");
    }
}

#[test]
fn the_occluded_scenario_converges_within_two_percent_and_a_degree() {
    let r = shipped("occluded_noisy_4dof.toml").result;
    assert!(r.converged, "{r:?}");
    assert!(r.final_relative_position_error <= 0.02, "{r:?}");
    assert!(r.final_yaw_error_deg.abs() <= 1.0, "{r:?}");
}

#[test]
fn front_to_back_goes_round_the_car_outside_the_standoff_radius() {
    let out = shipped("front_to_back_4dof.toml");
    let r = &out.result;
    assert!(
        r.converged && r.final_relative_position_error <= 0.02,
        "{r:?}"
    );
    // The straight line passes the car's centre within a metre: the path did not.
    let start = out
        .records
        .first()
        .unwrap()
        .world_from_camera
        .translation
        .vector;
    let goal = out.truth.world_from_desired_camera.translation.vector;
    let c = out.truth.target_centre_world.coords;
    let (a, b) = (start - c, goal - c);
    let ab = b - a;
    let t = (-a.dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
    let line = (a + ab * t).xy().norm();
    assert!(line < 1.0, "straight line passes {line} m from the centre");
    let radius = r.standoff_radius_m.unwrap();
    eprintln!(
        "front to back: closest approach {:.2} m, standoff radius {radius:.2} m, footprint {:.2} m",
        r.closest_approach_m, r.target_extent_m
    );
    assert!(r.closest_approach_m >= radius, "{r:?}");
}

#[test]
fn a_drone_turned_away_from_the_car_recovers_by_itself() {
    let out = shipped("lost_and_found_4dof.toml");
    let r = &out.result;
    // The gust at 15 s hid the car: frames without keypoints for a while ...
    let gust = out.records.iter().position(|t| t.time_s >= 15.0).unwrap();
    let blind = out.records[gust..]
        .iter()
        .take_while(|t| t.keypoints_detected() < 3)
        .count();
    assert!(blind > 5, "the car stayed in view: {blind} ticks");
    // ... and the run ends converged at the goal.
    assert!(r.converged, "{r:?}");
    assert!(r.final_relative_position_error <= 0.02, "{r:?}");
    assert!(r.final_yaw_error_deg.abs() <= 1.0, "{r:?}");
}
