//! Property tests: arbitrary and garbage correspondences never panic, and every `Ok`
//! keeps the promises of [`super::PnpSolution`].

extern crate std;
use super::tests::check_solution;
use super::*;
use proptest::prelude::*;
use std::vec::Vec;

fn wild_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        4 => -20.0..20.0f64,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(1e300),
        1 => Just(-1e300),
        1 => Just(0.0),
        1 => Just(1e-300),
        1 => any::<f64>(),
    ]
}

fn wild_weight() -> impl Strategy<Value = f64> {
    prop_oneof![
        4 => 0.0..=1.0f64,
        2 => Just(0.0),
        2 => Just(1.0),
        1 => Just(f64::NAN),
        1 => Just(1.5),
    ]
}

type Row = ((f64, f64, f64), (f64, f64), f64);

fn split(rows: &[Row], duplicate: bool) -> (Vec<Point3<f64>>, Vec<Vector2<f64>>, Vec<f64>) {
    let mut rows = rows.to_vec();
    if duplicate {
        let half: Vec<_> = rows.iter().take(rows.len() / 2).copied().collect();
        rows.truncate(rows.len() - half.len());
        rows.extend(half);
    }
    let world = rows
        .iter()
        .map(|r| Point3::new(r.0 .0, r.0 .1, r.0 .2))
        .collect();
    let image = rows.iter().map(|r| Vector2::new(r.1 .0, r.1 .1)).collect();
    let weights = rows.iter().map(|r| r.2).collect();
    (world, image, weights)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

    #[test]
    fn garbage_never_panics_nor_returns_non_finite(
        rows in prop::collection::vec(
            ((wild_f64(), wild_f64(), wild_f64()), (wild_f64(), wild_f64()), wild_weight()),
            0..36,
        ),
        duplicate in any::<bool>(),
        prior in ((wild_f64(), wild_f64(), wild_f64()), (-4.0..4.0f64, -4.0..4.0f64, -4.0..4.0f64)),
    ) {
        let (world, image, weights) = split(&rows, duplicate);
        let config = PnpConfig::default();
        if let Ok(sol) = solve_pnp(&world, &image, &weights, &config) {
            check_solution(&sol, &world, &image, &weights, &config);
        }
        let prior = Pose::from_parts(
            Translation3::new(prior.0 .0, prior.0 .1, prior.0 .2),
            UnitQuaternion::from_scaled_axis(Vector3::new(prior.1 .0, prior.1 .1, prior.1 .2)),
        );
        if let Ok(sol) = refine_pnp(&prior, &world, &image, &weights, &config) {
            check_solution(&sol, &world, &image, &weights, &config);
        }
    }

    #[test]
    fn finite_random_inputs_keep_every_promise(
        rows in prop::collection::vec(
            ((-5.0..5.0f64, -5.0..5.0f64, -5.0..5.0f64), (-1.0..1.0f64, -1.0..1.0f64), 0.0..=1.0f64),
            4..33,
        ),
        duplicate in any::<bool>(),
        min_inliers in 0u32..10,
    ) {
        let (world, image, weights) = split(&rows, duplicate);
        let config = PnpConfig { min_inliers, ..PnpConfig::default() };
        if let Ok(sol) = solve_pnp(&world, &image, &weights, &config) {
            check_solution(&sol, &world, &image, &weights, &config);
            let again = refine_pnp(&sol.camera_from_world, &world, &image, &weights, &config);
            if let Ok(again) = again {
                check_solution(&again, &world, &image, &weights, &config);
            }
        }
    }
}
