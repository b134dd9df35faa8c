//! Deterministic RANSAC over 3-point subsets: P3P hypotheses, MSAC scoring, adaptive
//! stopping, a fixed-seed LCG inside each call.

use nalgebra::{Vector2, Vector3};

use super::p3p::p3p;
use super::refine::residual;
use super::{CentredPose, PnpConfig, Problem, MAX_PNP_POINTS};

/// Points per RANSAC hypothesis (P3P's minimal set).
const SAMPLE_SIZE: usize = 3;

/// A 64-bit LCG (Knuth's MMIX constants), seeded inside each call: no state across calls.
struct Lcg(u64);

impl Lcg {
    fn next_below(&mut self, n: usize) -> usize {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        ((self.0 >> 33) % (n.max(1) as u64)) as usize
    }
}

/// MSAC score (weighted truncated squared residuals, lower is better) and inlier count.
fn msac_score(problem: &Problem, pose: &CentredPose, threshold: f64) -> (f64, u32) {
    let rot = pose.rotation.to_rotation_matrix().into_inner();
    let min_depth = problem.min_depth();
    let th2 = threshold * threshold;
    let mut score = 0.0;
    let mut count = 0;
    for (_, p, x, w) in problem.points(problem.active) {
        let r2 = match residual(&rot, &pose.translation, p, x, min_depth) {
            Some((_, e)) => e.norm_squared(),
            None => th2,
        };
        if r2 < th2 {
            score += w * r2;
            count += 1;
        } else {
            score += w * th2;
        }
    }
    (score, count)
}

/// Hypotheses needed to draw an outlier-free sample with probability `confidence`.
fn trials_needed(inlier_ratio: f64, confidence: f64) -> f64 {
    let all_inliers = libm::pow(inlier_ratio, SAMPLE_SIZE as f64);
    if all_inliers >= 1.0 {
        return 1.0;
    }
    let denom = libm::log(1.0 - all_inliers);
    if denom.is_nan() || denom >= 0.0 {
        return f64::INFINITY;
    }
    libm::ceil(libm::log(1.0 - confidence) / denom)
}

/// RANSAC over 3-point subsets (P3P, up to 4 hypotheses each); returns the best-scoring
/// hypothesis, if any.
pub(super) fn ransac(
    problem: &Problem,
    config: &PnpConfig,
    seed_pose: Option<&CentredPose>,
) -> Option<CentredPose> {
    let mut indices = [0u8; MAX_PNP_POINTS];
    let mut n = 0usize;
    for (i, _, _, _) in problem.points(problem.active) {
        if let Some(slot) = indices.get_mut(n) {
            *slot = i as u8;
            n += 1;
        }
    }
    let pool = indices.get_mut(..n)?;
    let total = n as f64;
    let mut best: Option<(f64, CentredPose)> = None;
    let mut needed = f64::from(config.max_hypotheses);
    if let Some(pose) = seed_pose {
        let (score, count) = msac_score(problem, pose, config.outlier_threshold);
        best = Some((score, *pose));
        needed = needed.min(trials_needed(
            f64::from(count) / total,
            config.ransac_confidence,
        ));
    }
    let mut rng = Lcg(0x9E37_79B9_7F4A_7C15 ^ (n as u64));
    let mut drawn = 0u32;
    while drawn < config.max_hypotheses && f64::from(drawn) < needed {
        drawn += 1;
        // Partial Fisher-Yates: the first SAMPLE_SIZE entries become the sample.
        let mut subset = 0u32;
        for j in 0..SAMPLE_SIZE.min(n) {
            let pick = j + rng.next_below(n - j);
            pool.swap(j, pick);
            if let Some(&idx) = pool.get(j) {
                subset |= 1 << idx;
            }
        }
        let mut world = [Vector3::zeros(); 3];
        let mut image = [Vector2::zeros(); 3];
        for ((w, x), (_, p, obs, _)) in world
            .iter_mut()
            .zip(image.iter_mut())
            .zip(problem.points(subset))
        {
            *w = *p;
            *x = *obs;
        }
        let mut poses = [CentredPose::identity(); 4];
        let found = p3p(&world, &image, &mut poses);
        for pose in poses.iter().take(found) {
            let (score, count) = msac_score(problem, pose, config.outlier_threshold);
            if best.is_none_or(|(s, _)| score < s) {
                best = Some((score, *pose));
                needed = needed.min(trials_needed(
                    f64::from(count) / total,
                    config.ransac_confidence,
                ));
            }
        }
    }
    best.map(|(_, pose)| pose)
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use crate::pnp::tests::{car_metres, noisy_case, ones};
    use crate::pnp::MAX_HYPOTHESES_LIMIT;
    use nalgebra::Point3;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use std::{vec, vec::Vec};

    /// RANSAC on extreme but finite correspondences, with the largest hypothesis budget:
    /// it stops (at most `max_hypotheses` samples) with a finite pose or none.
    #[test]
    fn extreme_inputs_stop_with_a_finite_pose_or_none() {
        let mut rng = ChaCha8Rng::seed_from_u64(99);
        let car = car_metres();
        let case = noisy_case(&mut rng, &car, 4.0..8.0, 1.0, 3);
        let mixed = |p: &Point3<f64>| Point3::new(p.x * 1e-150, p.y * 1e150, p.z);
        let worlds: [Vec<Point3<f64>>; 4] = [
            car.clone(),
            car.iter().map(|p| p * 1e150).collect(),
            car.iter().map(|p| p * 1e-150).collect(),
            car.iter().map(mixed).collect(),
        ];
        let images: [Vec<Vector2<f64>>; 4] = [
            case.image.clone(),
            case.image.iter().map(|x| x * 1e150).collect(),
            case.image.iter().map(|x| x * 1e-150).collect(),
            vec![Vector2::zeros(); car.len()],
        ];
        let config = PnpConfig {
            max_hypotheses: MAX_HYPOTHESES_LIMIT,
            ..PnpConfig::default()
        };
        let mut built = 0;
        for world in &worlds {
            for image in &images {
                let Ok(problem) = Problem::new(world, image, &ones(car.len())) else {
                    continue;
                };
                built += 1;
                for seed in [None, Some(CentredPose::identity())] {
                    if let Some(pose) = ransac(&problem, &config, seed.as_ref()) {
                        assert!(pose.is_finite());
                    }
                }
            }
        }
        assert!(built >= 8, "{built} problems built");
        assert_eq!(trials_needed(0.0, 0.999), f64::INFINITY);
        assert_eq!(trials_needed(1.0, 0.999), 1.0);
    }
}
