//! How the map grows: PnP per frame, rays accumulated per point, new points triangulated
//! from pending observations, keyframes and the bounded bundle adjustment over the window.

use nalgebra::{Point3, Vector2};
use shm_schemas::MAX_KEYPOINTS;

use super::*;
use crate::bundle::bundle_adjust;

impl Reconstruction {
    /// Adds this view's sightings of map points to their rays, through the gate, and moves
    /// each point to its rays' solution; drops a point the gate keeps rejecting.
    pub(super) fn accumulate_rays(&mut self, obs: &ViewObservation, camera_from_world: &Pose) {
        let world_from_camera = camera_from_world.inverse();
        let centre = world_from_camera.translation.vector;
        for (i, ((point, acc), pending)) in self
            .points
            .iter_mut()
            .zip(self.rays.iter_mut())
            .zip(self.pending.iter_mut())
            .enumerate()
        {
            let (Some(p), Some((x, w))) = (*point, obs.seen(i)) else {
                continue;
            };
            let direction = ray_direction(&world_from_camera, &x);
            if ray_angle(&centre, &direction, &p) > gate(acc, &self.config) {
                acc.reject();
                if acc.rejected_in_row() >= self.config.max_rejected_sightings.max(1) {
                    *point = None;
                    pending.clear();
                    acc.reset();
                    if let Some(sigma) = self.point_sigma_m.get_mut(i) {
                        *sigma = f64::INFINITY;
                    }
                }
                continue;
            }
            let range2 = (p.coords - centre).norm_squared();
            acc.add(&centre, &direction, w / range2.max(1e-6));
            if let Some((q, spread)) = acc.solve(self.config.ray_min_conditioning) {
                *point = Some(q);
                if let Some(sigma) = self.point_sigma_m.get_mut(i) {
                    *sigma = spread * self.config.ray_noise_rad;
                }
            }
        }
    }

    /// PnP: refinement from the prior, the global solve when needed.
    pub(super) fn estimate_pose(
        &self,
        prior_world_from_camera: Option<&Pose>,
        world: &[Point3<f64>],
        image: &[Vector2<f64>],
        weights: &[f64],
    ) -> Result<PnpSolution, ReconstructionError> {
        let cfg = &self.config.pnp;
        let refined = prior_world_from_camera
            .filter(|p| pose_is_finite(p))
            .and_then(|p| refine_pnp(&p.inverse(), world, image, weights, cfg).ok());
        if let Some(r) = refined {
            if r.rms_residual <= self.config.max_refine_rms {
                return Ok(r);
            }
        }
        match (refined, solve_pnp(world, image, weights, cfg)) {
            (Some(r), Ok(g)) => {
                let global_better = g.inlier_count > r.inlier_count
                    || (g.inlier_count == r.inlier_count && g.rms_residual < r.rms_residual);
                Ok(if global_better { g } else { r })
            }
            (Some(r), Err(_)) => Ok(r),
            (None, result) => result.map_err(ReconstructionError::Pnp),
        }
    }

    /// Triangulates the keypoints seen now that are not yet in the map, from their pending
    /// observations plus this frame; remembers this frame for those that fail.
    pub(super) fn triangulate_new(
        &mut self,
        obs: &ViewObservation,
        camera_from_world: &Pose,
    ) -> u32 {
        let mut added = 0;
        for (i, (((point, pending), acc), sigma)) in self
            .points
            .iter_mut()
            .zip(self.pending.iter_mut())
            .zip(self.rays.iter_mut())
            .zip(self.point_sigma_m.iter_mut())
            .enumerate()
        {
            if point.is_some() {
                continue;
            }
            let Some((x, _)) = obs.seen(i) else {
                continue;
            };
            if !pending.is_empty() {
                let mut views: heapless::Vec<
                    (Pose, Vector2<f64>),
                    { MAX_PENDING_OBSERVATIONS + 1 },
                > = heapless::Vec::new();
                for p in pending.iter() {
                    let _ = views.push((p.camera_from_world, p.image_point));
                }
                let _ = views.push((*camera_from_world, x));
                let config = TriangulationConfig {
                    min_parallax_rad: self
                        .config
                        .triangulation
                        .min_parallax_rad
                        .max(self.config.new_point_min_parallax_rad),
                    ..self.config.triangulation
                };
                if let Some((p, outlier)) = triangulate_robust(&views, &config) {
                    if let Some(k) = outlier {
                        // The sighting that did not fit is not kept for later attempts.
                        if k < pending.len() {
                            pending.remove(k);
                        }
                        if let Some(last) = views.len().checked_sub(1) {
                            views.swap_remove(k.min(last));
                        }
                    }
                    if point_is_finite(&p) {
                        *point = Some(p);
                        acc.reset();
                        *sigma = f64::INFINITY;
                        if self.config.keyframes_on_odometry {
                            seed_rays(acc, &p, &views);
                            if let Some((_, spread)) = acc.solve(self.config.ray_min_conditioning) {
                                *sigma = spread * self.config.ray_noise_rad;
                            }
                        }
                        pending.clear();
                        added += 1;
                        continue;
                    }
                }
            }
            push_pending(pending, camera_from_world, &x, &self.config);
        }
        added
    }

    pub(super) fn push_keyframe(&mut self, kf: KeyFrame) {
        if self.window_len >= MAX_WINDOW_KEYFRAMES {
            // Drop the most redundant keyframe, not the oldest: the one whose neighbours are
            // closest together. The window then spans the whole flight instead of its last
            // metres, which keeps the parallax that triangulation and BA live on.
            let evict = redundant_keyframe(self.window.get(..self.window_len).unwrap_or(&[]));
            if let Some(tail) = self.window.get_mut(evict..) {
                tail.rotate_left(1);
            }
            if let Some(slot) = self.window.last_mut() {
                *slot = kf;
            }
        } else if let Some(slot) = self.window.get_mut(self.window_len) {
            *slot = kf;
            self.window_len += 1;
        }
    }

    /// Bundle adjustment over the window; writes the refined keyframe poses and points back.
    /// `None` when there is nothing to adjust.
    pub(super) fn run_bundle(&mut self) -> Option<BundleReport> {
        let mut problem = BundleProblem::new();
        let window = self.window.get(..self.window_len)?;
        let frames = self.stereo.iter().chain(window.iter());
        let mut seen_by = [0u32; MAX_KEYPOINTS];
        for (slot, kf) in frames.clone().enumerate() {
            problem
                .set_view(slot, &kf.camera_from_world, slot < 2)
                .ok()?;
        }
        for (i, p) in self.points.iter().enumerate() {
            if let Some(p) = p {
                problem.set_point(i, p).ok()?;
            }
        }
        for (slot, kf) in frames.enumerate() {
            for (i, (p, count)) in self.points.iter().zip(seen_by.iter_mut()).enumerate() {
                if let (Some(_), Some((x, w))) = (p, kf.observation.seen(i)) {
                    problem.set_observation(slot, i, &x, w).ok()?;
                    if slot >= 2 {
                        *count += 1;
                    }
                }
            }
        }
        // A point moves only while at least two sliding keyframes see it. Seen by fewer, it
        // is held where earlier windows put it: one view does not constrain it along its ray,
        // and the stereo pair alone knows less than the keyframes that have left the window.
        for (i, (p, count)) in self.points.iter().zip(&seen_by).enumerate() {
            if p.is_some() && *count < 2 {
                problem.set_point_fixed(i, true).ok()?;
            }
        }
        let report = bundle_adjust(&mut problem, &self.config.bundle);
        for (slot, kf) in self.window.iter_mut().take(self.window_len).enumerate() {
            if let Some(pose) = problem.view(slot + 2) {
                kf.camera_from_world = pose;
            }
        }
        for (i, p) in self.points.iter_mut().enumerate() {
            if p.is_some() {
                *p = problem.point(i);
            }
        }
        Some(report)
    }
}

/// Triangulates from every view, or, when that fails (one sighting was an outlier, the
/// rest agree), from every view but one: the first leave-one-out subset that triangulates,
/// with the index of the view left out. A point needs at least three consistent views this
/// way, so one wrong sighting can neither block a keypoint forever nor place it.
pub(super) fn triangulate_robust(
    views: &[(Pose, Vector2<f64>)],
    config: &TriangulationConfig,
) -> Option<(Point3<f64>, Option<usize>)> {
    if views.len() < 3 {
        return None;
    }
    if let Ok(p) = triangulate(views, config) {
        return Some((p, None));
    }
    let mut subset: heapless::Vec<(Pose, Vector2<f64>), { MAX_PENDING_OBSERVATIONS + 1 }> =
        heapless::Vec::new();
    for skip in 0..views.len() {
        subset.clear();
        for (k, v) in views.iter().enumerate() {
            if k != skip {
                let _ = subset.push(*v);
            }
        }
        if subset.len() >= 3 {
            if let Ok(p) = triangulate(&subset, config) {
                return Some((p, Some(skip)));
            }
        }
    }
    None
}

/// The world direction (unit) of a sighting's ray from a camera at `world_from_camera`.
pub(super) fn ray_direction(world_from_camera: &Pose, x: &Vector2<f64>) -> nalgebra::Vector3<f64> {
    (world_from_camera.rotation * nalgebra::Vector3::new(x.x, x.y, 1.0)).normalize()
}

/// The ray gate of a map point: three times wider while it has few rays (it may still be
/// where two views put it).
pub(super) fn gate(acc: &RayAccumulator, config: &ReconstructionConfig) -> f64 {
    if acc.rays() < 10 {
        3.0 * config.ray_gate_rad
    } else {
        config.ray_gate_rad
    }
}

/// Starts a new point's rays with the views that triangulated it.
pub(super) fn seed_rays(
    acc: &mut RayAccumulator,
    point: &Point3<f64>,
    views: &[(Pose, Vector2<f64>)],
) {
    acc.reset();
    for (camera_from_world, x) in views {
        let world_from_camera = camera_from_world.inverse();
        let centre = world_from_camera.translation.vector;
        let direction = world_from_camera.rotation * nalgebra::Vector3::new(x.x, x.y, 1.0);
        let range2 = (point.coords - centre).norm_squared();
        acc.add(&centre, &direction, 1.0 / range2.max(1e-6));
    }
}

/// Index of the keyframe whose removal loses the least coverage: among the inner keyframes
/// (the oldest and the newest always stay), the one whose neighbours' centres are closest.
pub(super) fn redundant_keyframe(window: &[KeyFrame]) -> usize {
    let mut best = (0usize, f64::INFINITY);
    for (i, triple) in window.windows(3).enumerate() {
        if let [a, _, c] = triple {
            let gap =
                (camera_centre(&a.camera_from_world) - camera_centre(&c.camera_from_world)).norm();
            if gap < best.1 {
                best = (i + 1, gap);
            }
        }
    }
    best.0
}

/// Whether the camera moved far enough from `reference` (baseline or rotation).
pub(super) fn moved_enough(
    reference: &Pose,
    current: &Pose,
    config: &ReconstructionConfig,
) -> bool {
    let baseline = (camera_centre(current) - camera_centre(reference)).norm();
    let angle = rotation_angle(&(current.rotation * reference.rotation.inverse()));
    baseline >= config.keyframe_min_baseline_m || angle >= config.keyframe_min_angle_rad
}

/// Remembers a sighting of a keypoint not yet in the map when the camera moved enough since
/// the last one; keeps the first sighting and the most recent ones.
pub(super) fn push_pending(
    list: &mut PendingList,
    camera_from_world: &Pose,
    image_point: &Vector2<f64>,
    config: &ReconstructionConfig,
) {
    if let Some(last) = list.last() {
        if !moved_enough(&last.camera_from_world, camera_from_world, config) {
            return;
        }
    }
    if list.is_full() {
        // Drop the second-oldest: the oldest gives the widest baseline.
        if list.len() > 1 {
            list.remove(1);
        } else {
            list.clear();
        }
    }
    let _ = list.push(Pending {
        camera_from_world: *camera_from_world,
        image_point: *image_point,
    });
}
