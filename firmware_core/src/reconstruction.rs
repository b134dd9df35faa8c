//! Incremental semantic reconstruction of the target (paper section III-C).
//!
//! The map holds one world point per semantic keypoint. It is built in three steps:
//!
//! 1. **Stereo initialisation** ([`Reconstruction::initialize`]): two views a small sideways
//!    move apart whose camera poses come from vehicle odometry, so the map is metric and lives
//!    in the odometry (world) frame. Every keypoint seen in both views is triangulated.
//! 2. **Tracking** ([`Reconstruction::track`]), once per keypoint frame: the camera pose by
//!    PnP against the map (a local refinement from the caller's prior, the global solve when
//!    that fails or fits badly); keypoints not yet in the map are triangulated from the
//!    pending observations kept for them (one per sufficiently distinct camera pose) plus the
//!    current frame, once the parallax allows.
//! 3. **Bounded bundle adjustment** whenever the camera has moved enough for a new keyframe:
//!    the window holds the two stereo views, FIXED for the whole run (they carry the metric
//!    gauge), and the most recent [`MAX_WINDOW_KEYFRAMES`] keyframes, which slide. The
//!    points seen by at least two window views move with the free views; the others are held
//!    as landmarks. Poses between keyframes are PnP only.
//!
//! Everything is fixed-size (about 12 KiB per [`Reconstruction`]); every call's cost is
//! bounded (PnP and bundle adjustment have iteration caps).

use core::fmt;

use nalgebra::{Point3, Vector2};
use shm_schemas::MAX_KEYPOINTS;

use crate::bundle::{
    bundle_adjust, BundleConfig, BundleProblem, BundleReport, MAX_BA_POINTS, MAX_BA_VIEWS,
};
use crate::geometry::{point_is_finite, pose_is_finite, rotation_angle, Pose};
use crate::multiview::{ray_angle, RayAccumulator};
use crate::pnp::{refine_pnp, solve_pnp, PnpConfig, PnpError, PnpSolution, MIN_PNP_POINTS};
use crate::triangulation::{camera_centre, triangulate, TriangulationConfig, TriangulationError};

/// Keyframes of the sliding part of the bundle-adjustment window (the two stereo views take
/// the other slots).
pub const MAX_WINDOW_KEYFRAMES: usize = MAX_BA_VIEWS - 2;

/// Pending observations kept per keypoint not yet in the map: the first sighting (widest
/// baseline) and the most recent distinct ones.
pub const MAX_PENDING_OBSERVATIONS: usize = 6;

const _: () = assert!(MAX_BA_POINTS >= MAX_KEYPOINTS);
const _: () = assert!(MAX_KEYPOINTS <= 32);

/// One view's keypoints: undistorted normalised image coordinates and weights.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ViewObservation {
    /// Undistorted normalised image coordinates of keypoint i.
    pub image_points: [Vector2<f64>; MAX_KEYPOINTS],
    /// Weight of keypoint i in [0, 1]; 0 = not seen. A non-finite or non-positive weight, or
    /// a non-finite image point, counts as not seen; weights above 1 count as 1.
    pub weights: [f64; MAX_KEYPOINTS],
}

impl Default for ViewObservation {
    /// Nothing seen.
    fn default() -> Self {
        Self {
            image_points: [Vector2::zeros(); MAX_KEYPOINTS],
            weights: [0.0; MAX_KEYPOINTS],
        }
    }
}

impl ViewObservation {
    /// The observation with every unusable keypoint cleared (weight 0, point zero) and
    /// weights clamped to [0, 1].
    fn sanitized(&self) -> Self {
        let mut out = *self;
        for (x, w) in out.image_points.iter_mut().zip(out.weights.iter_mut()) {
            if x.x.is_finite() && x.y.is_finite() && w.is_finite() && *w > 0.0 {
                *w = w.min(1.0);
            } else {
                *w = 0.0;
                *x = Vector2::zeros();
            }
        }
        out
    }

    /// Keypoint i's image point when it is seen (call on a sanitised observation).
    fn seen(&self, i: usize) -> Option<(Vector2<f64>, f64)> {
        let x = self.image_points.get(i)?;
        let w = self.weights.get(i)?;
        (*w > 0.0).then_some((*x, *w))
    }
}

/// Reconstruction settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReconstructionConfig {
    /// Triangulation acceptance thresholds.
    pub triangulation: TriangulationConfig,
    /// Bundle adjustment settings (`max_iterations` bounds the cost of a keyframe tick).
    pub bundle: BundleConfig,
    /// PnP settings.
    pub pnp: PnpConfig,
    /// A frame becomes a keyframe when its camera centre is at least this far from the last
    /// keyframe's (metres). The same distance separates the pending observations of a
    /// keypoint not yet in the map. Default 0.2.
    pub keyframe_min_baseline_m: f64,
    /// ... or when its camera has turned at least this much since the last keyframe
    /// (radians). Default 0.1 (5.7 deg).
    pub keyframe_min_angle_rad: f64,
    /// Fewest keypoints the stereo initialisation must triangulate (at least
    /// [`MIN_PNP_POINTS`], so that the next frame can be tracked). Default 4.
    pub min_init_points: u32,
    /// Smallest parallax (radians) at which a keypoint first seen after the initialisation
    /// is triangulated. Larger than the initialisation's threshold: those views' poses are
    /// estimates, not odometry. Default 0.1 (5.7 deg).
    pub new_point_min_parallax_rad: f64,
    /// A map point that is a PnP outlier in this many consecutive frames that see it is
    /// dropped from the map (and triangulated again later). Default 3.
    pub max_outlier_frames: u32,
    /// A PnP refinement from the prior is accepted when its RMS residual is at most this
    /// (normalised image units); otherwise the global solve runs too and the better of the
    /// two is kept. Default 0.01 (about 5 px).
    pub max_refine_rms: f64,
    /// Keyframes and new points take the camera pose from odometry when the caller gives
    /// it ([`Reconstruction::track_with_odometry`]), and bundle adjustment holds every view
    /// fixed: the map lives in the odometry frame and gets its depth from the whole path
    /// flown, not only from the stereo baseline (at 8 m, 1 px and a 1 m baseline the stereo
    /// depth alone is good to about 10 cm). Off, keyframe poses are PnP estimates refined
    /// by bundle adjustment, and only the stereo views carry the metric gauge. Default true.
    pub keyframes_on_odometry: bool,
    /// With keyframes on odometry, a sighting joins its map point's rays
    /// ([`crate::multiview`]) only when its ray passes within this angle of the point
    /// (radians; three times as much while the point has fewer than ten rays). Default
    /// 0.012 (about 6 px on a Bebop 2): an outlier never moves a point.
    pub ray_gate_rad: f64,
    /// The rays' least-squares point replaces the map point once their normal matrix is
    /// at least this well conditioned (smallest over largest eigenvalue). Default 0.002.
    pub ray_min_conditioning: f64,
    /// A map point whose sightings the gate rejects this many times in a row is wrong: it
    /// is dropped and triangulated afresh. Default 8.
    pub max_rejected_sightings: u32,
    /// Angular noise of a sighting, radians, for the points' uncertainty. Default 0.002
    /// (about 1 px on a Bebop 2).
    pub ray_noise_rad: f64,
    /// With keyframes on odometry, [`Reconstruction::confident_points`] holds the points
    /// whose uncertainty along their least certain direction is at most this, metres.
    /// Default 0.03.
    pub max_point_sigma_m: f64,
}

impl Default for ReconstructionConfig {
    fn default() -> Self {
        Self {
            triangulation: TriangulationConfig::default(),
            bundle: BundleConfig::default(),
            pnp: PnpConfig {
                outlier_threshold: 0.04,
                ..PnpConfig::default()
            },
            keyframe_min_baseline_m: 0.2,
            keyframe_min_angle_rad: 0.1,
            min_init_points: MIN_PNP_POINTS,
            new_point_min_parallax_rad: 0.1,
            max_outlier_frames: 3,
            max_refine_rms: 0.01,
            keyframes_on_odometry: true,
            ray_gate_rad: 0.012,
            ray_min_conditioning: 0.002,
            max_rejected_sightings: 8,
            ray_noise_rad: 0.002,
            max_point_sigma_m: 0.03,
        }
    }
}

/// Why a reconstruction step failed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ReconstructionError {
    /// `track` before `initialize`.
    NotInitialized,
    /// Too few keypoints shared with the map (tracking) or between the two stereo views
    /// (initialisation).
    TooFewCommonPoints {
        /// How many.
        found: u32,
    },
    /// PnP failed.
    Pnp(PnpError),
    /// Initialisation triangulated too few keypoints; the last triangulation failure.
    Triangulation(TriangulationError),
    /// Non-finite input pose or result.
    NonFinite,
}

impl fmt::Display for ReconstructionError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NotInitialized => f.write_str("reconstruction is not initialised"),
            Self::TooFewCommonPoints { found } => {
                write!(f, "only {found} keypoints shared with the map")
            }
            Self::Pnp(e) => write!(f, "PnP: {e}"),
            Self::Triangulation(e) => write!(f, "triangulation: {e}"),
            Self::NonFinite => f.write_str("non-finite pose or result"),
        }
    }
}

impl core::error::Error for ReconstructionError {}

/// Result of the stereo initialisation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InitReport {
    /// Keypoints triangulated.
    pub points_triangulated: u32,
}

/// Result of tracking one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackReport {
    /// Camera pose in the world frame (after bundle adjustment when this frame became a
    /// keyframe).
    pub world_from_camera: Pose,
    /// PnP inliers.
    pub pnp_inliers: u32,
    /// PnP RMS residual, normalised units.
    pub rms_residual: f64,
    /// Keypoints added to the map.
    pub points_added: u32,
    /// Whether the frame became a keyframe.
    pub keyframe_added: bool,
    /// Bundle adjustment run this frame, if any.
    pub bundle: Option<BundleReport>,
}

/// A view in the bundle-adjustment window.
#[derive(Clone, Copy, Debug, PartialEq)]
struct KeyFrame {
    camera_from_world: Pose,
    /// Sanitised, with PnP outliers cleared.
    observation: ViewObservation,
}

/// A sighting of a keypoint not yet in the map.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Pending {
    camera_from_world: Pose,
    image_point: Vector2<f64>,
}

type PendingList = heapless::Vec<Pending, MAX_PENDING_OBSERVATIONS>;

/// The target's reconstruction: map points in the world frame, the bundle-adjustment
/// window and the pending observations of keypoints not yet triangulated.
#[derive(Clone, Debug)]
pub struct Reconstruction {
    config: ReconstructionConfig,
    initialized: bool,
    points: [Option<Point3<f64>>; MAX_KEYPOINTS],
    /// The two stereo-initialisation views (fixed in bundle adjustment).
    stereo: [KeyFrame; 2],
    /// Sliding keyframes, oldest first; `window_len` used.
    window: [KeyFrame; MAX_WINDOW_KEYFRAMES],
    window_len: usize,
    pending: [PendingList; MAX_KEYPOINTS],
    /// Consecutive frames in which each map point was a PnP outlier.
    outlier_frames: [u32; MAX_KEYPOINTS],
    /// Every accepted sighting of each map point from an odometry pose.
    rays: [RayAccumulator; MAX_KEYPOINTS],
    /// Each map point's standard deviation along its least certain direction, metres
    /// (infinite until its rays solve; with keyframes not on odometry, unknown: NaN).
    point_sigma_m: [f64; MAX_KEYPOINTS],
}

fn empty_keyframe() -> KeyFrame {
    KeyFrame {
        camera_from_world: Pose::identity(),
        observation: ViewObservation::default(),
    }
}

impl Reconstruction {
    /// An empty reconstruction.
    pub fn new(config: ReconstructionConfig) -> Self {
        Self {
            config,
            initialized: false,
            points: [None; MAX_KEYPOINTS],
            stereo: [empty_keyframe(); 2],
            window: [empty_keyframe(); MAX_WINDOW_KEYFRAMES],
            window_len: 0,
            pending: core::array::from_fn(|_| heapless::Vec::new()),
            outlier_frames: [0; MAX_KEYPOINTS],
            rays: [RayAccumulator::default(); MAX_KEYPOINTS],
            point_sigma_m: [f64::INFINITY; MAX_KEYPOINTS],
        }
    }

    /// Forgets everything (the configuration stays).
    pub fn reset(&mut self) {
        *self = Self::new(self.config);
    }

    /// The configuration.
    pub fn config(&self) -> &ReconstructionConfig {
        &self.config
    }

    /// True after a successful `initialize`.
    pub fn is_initialized(&self) -> bool {
        self.initialized
    }

    /// Keyframes in the bundle-adjustment window (the two stereo views included).
    pub fn keyframe_count(&self) -> u32 {
        if self.initialized {
            2 + self.window_len as u32
        } else {
            0
        }
    }

    /// Stereo initialisation from two views whose poses are known (odometry):
    /// `world_from_camera_a` and `world_from_camera_b`. Triangulates every keypoint seen in
    /// both; the reconstruction is in the world frame. Any previous state is discarded; on
    /// failure the reconstruction stays uninitialised.
    pub fn initialize(
        &mut self,
        a: &ViewObservation,
        world_from_camera_a: &Pose,
        b: &ViewObservation,
        world_from_camera_b: &Pose,
    ) -> Result<InitReport, ReconstructionError> {
        self.reset();
        if !pose_is_finite(world_from_camera_a) || !pose_is_finite(world_from_camera_b) {
            return Err(ReconstructionError::NonFinite);
        }
        let a = a.sanitized();
        let b = b.sanitized();
        let pose_a = world_from_camera_a.inverse();
        let pose_b = world_from_camera_b.inverse();
        if !pose_is_finite(&pose_a) || !pose_is_finite(&pose_b) {
            return Err(ReconstructionError::NonFinite);
        }
        let mut common = 0u32;
        let mut triangulated = 0u32;
        let mut last_error = TriangulationError::TooFewViews;
        for (i, (point, pending)) in self
            .points
            .iter_mut()
            .zip(self.pending.iter_mut())
            .enumerate()
        {
            match (a.seen(i), b.seen(i)) {
                (Some((xa, _)), Some((xb, _))) => {
                    common += 1;
                    match triangulate(&[(pose_a, xa), (pose_b, xb)], &self.config.triangulation) {
                        Ok(p) => {
                            *point = Some(p);
                            triangulated += 1;
                            if let Some(acc) = self.rays.get_mut(i) {
                                seed_rays(acc, &p, &[(pose_a, xa), (pose_b, xb)]);
                            }
                        }
                        Err(e) => {
                            last_error = e;
                            push_pending(pending, &pose_a, &xa, &self.config);
                            push_pending(pending, &pose_b, &xb, &self.config);
                        }
                    }
                }
                (Some((x, _)), None) => push_pending(pending, &pose_a, &x, &self.config),
                (None, Some((x, _))) => push_pending(pending, &pose_b, &x, &self.config),
                (None, None) => {}
            }
        }
        let needed = self.config.min_init_points.max(MIN_PNP_POINTS);
        if triangulated < needed {
            self.reset();
            return Err(if common < needed {
                ReconstructionError::TooFewCommonPoints { found: common }
            } else {
                ReconstructionError::Triangulation(last_error)
            });
        }
        self.stereo = [
            KeyFrame {
                camera_from_world: pose_a,
                observation: a,
            },
            KeyFrame {
                camera_from_world: pose_b,
                observation: b,
            },
        ];
        self.initialized = true;
        Ok(InitReport {
            points_triangulated: triangulated,
        })
    }

    /// One new frame: PnP against the map (a refinement from `prior_world_from_camera`, e.g.
    /// the previous estimate propagated by odometry; the global solve when there is no prior,
    /// the refinement fails or fits worse than `max_refine_rms`), triangulation of keypoints
    /// not yet in the map, a keyframe in the bundle-adjustment window when the camera moved
    /// enough, then bounded bundle adjustment. Returns the current camera pose in the world
    /// frame. A failed frame leaves the map unchanged.
    pub fn track(
        &mut self,
        view: &ViewObservation,
        prior_world_from_camera: Option<&Pose>,
    ) -> Result<TrackReport, ReconstructionError> {
        self.track_with_odometry(view, prior_world_from_camera, None)
    }

    /// [`Reconstruction::track`] with the frame's odometry camera pose: with
    /// `keyframes_on_odometry`, keyframes and new points use it instead of the PnP estimate,
    /// and a frame that shares too few keypoints with the map for PnP still triangulates its
    /// new keypoints from it (the error then says so: the map may have grown).
    pub fn track_with_odometry(
        &mut self,
        view: &ViewObservation,
        prior_world_from_camera: Option<&Pose>,
        odometry_world_from_camera: Option<&Pose>,
    ) -> Result<TrackReport, ReconstructionError> {
        if !self.initialized {
            return Err(ReconstructionError::NotInitialized);
        }
        let mut obs = view.sanitized();
        let anchor = odometry_world_from_camera
            .filter(|_| self.config.keyframes_on_odometry)
            .map(|p| p.inverse())
            .filter(pose_is_finite);

        // Correspondences with the map.
        let mut world = [Point3::origin(); MAX_KEYPOINTS];
        let mut image = [Vector2::zeros(); MAX_KEYPOINTS];
        let mut weights = [0.0; MAX_KEYPOINTS];
        let mut ids = [0usize; MAX_KEYPOINTS];
        let mut n = 0usize;
        for (i, point) in self.points.iter().enumerate() {
            let (Some(p), Some((x, w))) = (point, obs.seen(i)) else {
                continue;
            };
            if let (Some(wp), Some(ip), Some(wt), Some(id)) = (
                world.get_mut(n),
                image.get_mut(n),
                weights.get_mut(n),
                ids.get_mut(n),
            ) {
                *wp = *p;
                *ip = x;
                *wt = w;
                *id = i;
                n += 1;
            }
        }
        if (n as u32) < MIN_PNP_POINTS.max(self.config.pnp.min_inliers) {
            if let Some(anchor) = &anchor {
                self.triangulate_new(&obs, anchor);
            }
            return Err(ReconstructionError::TooFewCommonPoints { found: n as u32 });
        }
        let (world, image, weights, ids) = (
            world.get(..n).unwrap_or(&[]),
            image.get(..n).unwrap_or(&[]),
            weights.get(..n).unwrap_or(&[]),
            ids.get(..n).unwrap_or(&[]),
        );
        let solution = self.estimate_pose(prior_world_from_camera, world, image, weights)?;
        let mut camera_from_world = solution.camera_from_world;
        if !pose_is_finite(&camera_from_world) {
            return Err(ReconstructionError::NonFinite);
        }
        // PnP outliers are not used again (keyframe, triangulation); map points that keep
        // being outliers are dropped, to be triangulated afresh.
        for (k, id) in ids.iter().enumerate() {
            let Some(count) = self.outlier_frames.get_mut(*id) else {
                continue;
            };
            if solution.inlier_mask & (1 << k) != 0 {
                *count = 0;
                continue;
            }
            if let Some(w) = obs.weights.get_mut(*id) {
                *w = 0.0;
            }
            *count += 1;
            if *count >= self.config.max_outlier_frames.max(1) {
                *count = 0;
                if let (Some(p), Some(pending), Some(acc)) = (
                    self.points.get_mut(*id),
                    self.pending.get_mut(*id),
                    self.rays.get_mut(*id),
                ) {
                    *p = None;
                    pending.clear();
                    acc.reset();
                }
                if let Some(sigma) = self.point_sigma_m.get_mut(*id) {
                    *sigma = f64::INFINITY;
                }
            }
        }

        let keyframe_pose = anchor.unwrap_or(camera_from_world);
        if let Some(anchor) = &anchor {
            self.accumulate_rays(&obs, anchor);
        }
        let points_added = self.triangulate_new(&obs, &keyframe_pose);

        // Keyframe decision against the most recent keyframe.
        let last = self
            .window_len
            .checked_sub(1)
            .and_then(|k| self.window.get(k))
            .or(self.stereo.get(1))
            .map(|kf| kf.camera_from_world)
            .unwrap_or(camera_from_world);
        let keyframe_added = moved_enough(&last, &keyframe_pose, &self.config);
        let mut bundle = None;
        if keyframe_added {
            self.push_keyframe(KeyFrame {
                camera_from_world: keyframe_pose,
                observation: obs,
            });
            // On odometry the rays already are the multi-view solution: no bundle
            // adjustment, and no tick pays for one.
            if anchor.is_none() {
                bundle = self.run_bundle();
                if let Some(kf) = self
                    .window_len
                    .checked_sub(1)
                    .and_then(|k| self.window.get(k))
                {
                    camera_from_world = kf.camera_from_world;
                }
            }
        }
        let world_from_camera = camera_from_world.inverse();
        if !pose_is_finite(&world_from_camera) {
            return Err(ReconstructionError::NonFinite);
        }
        Ok(TrackReport {
            world_from_camera,
            pnp_inliers: solution.inlier_count,
            rms_residual: solution.rms_residual,
            points_added,
            keyframe_added,
            bundle,
        })
    }

    /// A frame too sparse to track (the caller's choice): with `keyframes_on_odometry`,
    /// its keypoints not yet in the map are triangulated from the odometry camera pose, so
    /// that what a new side of the car shows enters the map before it fills a frame.
    /// Returns the keypoints added.
    pub fn add_view_from_odometry(
        &mut self,
        view: &ViewObservation,
        odometry_world_from_camera: &Pose,
    ) -> u32 {
        if !self.initialized || !self.config.keyframes_on_odometry {
            return 0;
        }
        let camera_from_world = odometry_world_from_camera.inverse();
        if !pose_is_finite(&camera_from_world) {
            return 0;
        }
        let obs = view.sanitized();
        self.accumulate_rays(&obs, &camera_from_world);
        self.triangulate_new(&obs, &camera_from_world)
    }

    /// Adds this view's sightings of map points to their rays, through the gate, and moves
    /// each point to its rays' solution; drops a point the gate keeps rejecting.
    fn accumulate_rays(&mut self, obs: &ViewObservation, camera_from_world: &Pose) {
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

    /// How many of the view's keypoints lie where their map points are, seen from
    /// `world_from_camera`: rays within the map's ray gate (three times it for points
    /// with few rays yet).
    pub fn consistent_sightings(&self, view: &ViewObservation, world_from_camera: &Pose) -> u32 {
        let obs = view.sanitized();
        let centre = world_from_camera.translation.vector;
        let mut n = 0;
        for (i, (point, acc)) in self.points.iter().zip(self.rays.iter()).enumerate() {
            let (Some(p), Some((x, _))) = (point, obs.seen(i)) else {
                continue;
            };
            let direction = ray_direction(world_from_camera, &x);
            if ray_angle(&centre, &direction, p) <= gate(acc, &self.config) {
                n += 1;
            }
        }
        n
    }

    /// Reconstructed keypoint i (world frame), if any.
    pub fn point(&self, i: usize) -> Option<Point3<f64>> {
        self.points.get(i).copied().flatten()
    }

    /// All keypoints (world frame); `None` where not reconstructed.
    pub fn points(&self) -> [Option<Point3<f64>>; MAX_KEYPOINTS] {
        self.points
    }

    /// The points certain enough to align the car by: with keyframes on odometry, those
    /// whose rays pin them to `max_point_sigma_m`; otherwise every point.
    pub fn confident_points(&self) -> [Option<Point3<f64>>; MAX_KEYPOINTS] {
        if !self.config.keyframes_on_odometry {
            return self.points;
        }
        let mut out = self.points;
        for (p, sigma) in out.iter_mut().zip(self.point_sigma_m.iter()) {
            if !(*sigma <= self.config.max_point_sigma_m) {
                *p = None;
            }
        }
        out
    }

    /// Standard deviation of map point i along its least certain direction, metres
    /// (infinite until its rays pin it; NaN when keyframes are not on odometry).
    pub fn point_sigma_m(&self, i: usize) -> f64 {
        if !self.config.keyframes_on_odometry {
            return f64::NAN;
        }
        self.point_sigma_m.get(i).copied().unwrap_or(f64::INFINITY)
    }

    /// Number of reconstructed keypoints.
    pub fn point_count(&self) -> u32 {
        self.points.iter().filter(|p| p.is_some()).count() as u32
    }

    /// PnP: refinement from the prior, the global solve when needed.
    fn estimate_pose(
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
    fn triangulate_new(&mut self, obs: &ViewObservation, camera_from_world: &Pose) -> u32 {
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

    fn push_keyframe(&mut self, kf: KeyFrame) {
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
    fn run_bundle(&mut self) -> Option<BundleReport> {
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
fn triangulate_robust(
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
fn ray_direction(world_from_camera: &Pose, x: &Vector2<f64>) -> nalgebra::Vector3<f64> {
    (world_from_camera.rotation * nalgebra::Vector3::new(x.x, x.y, 1.0)).normalize()
}

/// The ray gate of a map point: three times wider while it has few rays (it may still be
/// where two views put it).
fn gate(acc: &RayAccumulator, config: &ReconstructionConfig) -> f64 {
    if acc.rays() < 10 {
        3.0 * config.ray_gate_rad
    } else {
        config.ray_gate_rad
    }
}

/// Starts a new point's rays with the views that triangulated it.
fn seed_rays(acc: &mut RayAccumulator, point: &Point3<f64>, views: &[(Pose, Vector2<f64>)]) {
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
fn redundant_keyframe(window: &[KeyFrame]) -> usize {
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
fn moved_enough(reference: &Pose, current: &Pose, config: &ReconstructionConfig) -> bool {
    let baseline = (camera_centre(current) - camera_centre(reference)).norm();
    let angle = rotation_angle(&(current.rotation * reference.rotation.inverse()));
    baseline >= config.keyframe_min_baseline_m || angle >= config.keyframe_min_angle_rad
}

/// Remembers a sighting of a keypoint not yet in the map when the camera moved enough since
/// the last one; keeps the first sighting and the most recent ones.
fn push_pending(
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

#[cfg(test)]
mod tests {
    extern crate std;

    use super::*;
    use crate::bundle::tests::car;
    use crate::camera::CameraIntrinsics;
    use crate::geometry::theta_u;
    use crate::triangulation::tests::look_at;
    use nalgebra::{Translation3, Vector3};
    use proptest::prelude::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};
    use std::vec::Vec;

    const CAR_CENTRE: Point3<f64> = Point3::new(0.0, 0.0, 0.6);

    /// What a camera sees of the car: keypoints whose outward direction (the normal of
    /// an ellipsoid around the car) faces the camera, up to grazing views, and that project inside the
    /// image, with `noise_px` of Gaussian pixel noise, undistorted to normalised coordinates.
    fn observe(world_from_camera: &Pose, noise_px: f64, rng: &mut ChaCha8Rng) -> ViewObservation {
        let cam = CameraIntrinsics::bebop2();
        let noise = Normal::new(0.0, noise_px.max(1e-300)).unwrap();
        let camera_from_world = world_from_camera.inverse();
        let centre = world_from_camera.translation.vector;
        let mut obs = ViewObservation::default();
        for (i, p) in car().iter().enumerate() {
            // Normal of an ellipsoid around the car (half axes 1.2, 2.4, 2 m) at the point.
            let d = p - CAR_CENTRE;
            let outward = Vector3::new(d.x / 1.44, d.y / 5.76, d.z / 4.0);
            // Grazing views still show a keypoint (a wheel seen from slightly behind).
            let to_camera = centre - p.coords;
            if outward.dot(&to_camera) <= -0.45 * outward.norm() * to_camera.norm() {
                continue;
            }
            let Some(px) = cam.project(&(camera_from_world * *p).coords) else {
                continue;
            };
            if !cam.contains(&px) {
                continue;
            }
            let noisy = if noise_px > 0.0 {
                px + Vector2::new(noise.sample(rng), noise.sample(rng))
            } else {
                px
            };
            obs.image_points[i] = cam.undistort(&noisy).unwrap();
            obs.weights[i] = 1.0;
        }
        obs
    }

    /// Camera on a circle around the car: azimuth `az` (rad), radius and height in metres,
    /// looking at the car's centre.
    fn orbit(az: f64, radius: f64, height: f64) -> Pose {
        let c = Point3::new(radius * libm::cos(az), radius * libm::sin(az), height);
        look_at(c, CAR_CENTRE).inverse()
    }

    /// Moves a camera by `d` metres along its own x axis (a sideways step).
    fn sideways(world_from_camera: &Pose, d: f64) -> Pose {
        let step = world_from_camera.rotation * Vector3::new(d, 0.0, 0.0);
        Translation3::from(step) * world_from_camera
    }

    struct FlightResult {
        max_position_error_m: f64,
        max_rotation_error_rad: f64,
        final_position_error_m: f64,
        point_rms_error_m: f64,
        initial_points: u32,
        final_points: u32,
        keyframes: u32,
        bundles: u32,
    }

    /// Stereo initialisation from a 0.3 m sideways move with exact odometry poses, then
    /// `frames` frames along a 2 rad arc (radius and height varying), the prior being the
    /// previous estimate.
    fn fly(noise_px: f64, frames: usize, seed: u64) -> FlightResult {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // Start in front of the car (front is -y, left +x), end on its left side.
        let az0 = -1.6;
        let a = orbit(az0, 5.0, 2.0);
        let b = sideways(&a, 0.3);
        let mut rec = Reconstruction::new(ReconstructionConfig::default());
        let init = rec
            .initialize(
                &observe(&a, noise_px, &mut rng),
                &a,
                &observe(&b, noise_px, &mut rng),
                &b,
            )
            .unwrap();
        let mut prior = b;
        let mut result = FlightResult {
            max_position_error_m: 0.0,
            max_rotation_error_rad: 0.0,
            final_position_error_m: 0.0,
            point_rms_error_m: 0.0,
            initial_points: init.points_triangulated,
            final_points: 0,
            keyframes: 0,
            bundles: 0,
        };
        for k in 1..=frames {
            let s = k as f64 / frames as f64;
            let truth = orbit(
                az0 + 0.06 + 2.0 * s,
                5.0 - 1.0 * libm::sin(core::f64::consts::PI * s),
                2.0 + 0.5 * s,
            );
            let obs = observe(&truth, noise_px, &mut rng);
            let report = rec
                .track(&obs, Some(&prior))
                .unwrap_or_else(|e| panic!("frame {k}: {e}"));
            if let Some(b) = report.bundle {
                assert!(b.final_cost <= b.initial_cost);
                result.bundles += 1;
            }
            let est = report.world_from_camera;
            let pos = (est.translation.vector - truth.translation.vector).norm();
            let rot = theta_u(&(est.rotation * truth.rotation.inverse())).norm();
            result.max_position_error_m = result.max_position_error_m.max(pos);
            result.max_rotation_error_rad = result.max_rotation_error_rad.max(rot);
            result.final_position_error_m = pos;
            prior = est;
        }
        let truth = car();
        let mut sq = 0.0;
        for (i, p) in truth.iter().enumerate() {
            if let Some(q) = rec.point(i) {
                sq += (q - p).norm_squared();
            }
        }
        result.final_points = rec.point_count();
        result.point_rms_error_m = libm::sqrt(sq / result.final_points as f64);
        result.keyframes = rec.keyframe_count();
        result
    }

    #[test]
    fn noise_free_flight_reproduces_ground_truth() {
        let r = fly(0.0, 120, 1);
        // 5 m from the car: 1e-9 relative is a few nanometres.
        assert!(r.max_position_error_m < 5e-9, "{}", r.max_position_error_m);
        assert!(
            r.max_rotation_error_rad < 1e-9,
            "{}",
            r.max_rotation_error_rad
        );
        assert!(r.point_rms_error_m < 2e-9, "{}", r.point_rms_error_m);
        assert!(
            r.final_points > r.initial_points,
            "{} -> {}",
            r.initial_points,
            r.final_points
        );
        assert_eq!(r.keyframes as usize, MAX_BA_VIEWS);
        assert!(r.bundles > 10);
    }

    #[test]
    fn one_pixel_noise_flight_stays_close_to_ground_truth() {
        // The metric scale comes only from the 0.3 m stereo baseline at 5 m: with 1 px of
        // noise each initial depth is known to ~0.2 m, the map's scale to ~1.5 % (~7 cm at
        // 5 m), and PnP on 5-10 keypoints adds a few centimetres and tenths of a degree per
        // frame. Over 12 seeds (10..22) the worst frame was 0.37 m / 0.064 rad off, the
        // final frame at most 0.34 m, the map at most 0.19 m RMS; the bounds leave margin.
        let mut worst_final = 0.0f64;
        for seed in 0..3 {
            let r = fly(1.0, 120, 10 + seed);
            assert!(
                r.max_position_error_m < 0.5,
                "seed {seed}: {}",
                r.max_position_error_m
            );
            assert!(
                r.max_rotation_error_rad < 0.08,
                "seed {seed}: {}",
                r.max_rotation_error_rad
            );
            assert!(
                r.point_rms_error_m < 0.25,
                "seed {seed}: {}",
                r.point_rms_error_m
            );
            assert!(
                r.final_points > r.initial_points,
                "{} -> {}",
                r.initial_points,
                r.final_points
            );
            assert_eq!(r.keyframes as usize, MAX_BA_VIEWS);
            worst_final = worst_final.max(r.final_position_error_m);
        }
        assert!(worst_final < 0.4, "{worst_final}");
    }

    #[test]
    fn tracking_before_initialisation_and_bad_poses_fail_cleanly() {
        let mut rec = Reconstruction::new(ReconstructionConfig::default());
        let obs = ViewObservation::default();
        assert_eq!(
            rec.track(&obs, None),
            Err(ReconstructionError::NotInitialized)
        );
        let mut bad = Pose::identity();
        bad.translation.vector.x = f64::NAN;
        assert_eq!(
            rec.initialize(&obs, &bad, &obs, &Pose::identity()),
            Err(ReconstructionError::NonFinite)
        );
        assert_eq!(
            rec.initialize(&obs, &Pose::identity(), &obs, &Pose::identity()),
            Err(ReconstructionError::TooFewCommonPoints { found: 0 })
        );
        assert!(!rec.is_initialized());
        // The same view twice: every keypoint is common, none has parallax.
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let a = orbit(-1.6, 5.0, 2.0);
        let seen = observe(&a, 0.0, &mut rng);
        assert!(matches!(
            rec.initialize(&seen, &a, &seen, &a),
            Err(ReconstructionError::Triangulation(_))
        ));
        assert_eq!(rec.point_count(), 0);
    }

    #[test]
    fn losing_the_target_then_recovering() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let a = orbit(-1.6, 5.0, 2.0);
        let b = sideways(&a, 0.3);
        let mut rec = Reconstruction::new(ReconstructionConfig::default());
        rec.initialize(
            &observe(&a, 0.0, &mut rng),
            &a,
            &observe(&b, 0.0, &mut rng),
            &b,
        )
        .unwrap();
        let points = rec.points();
        // Nothing seen: a typed error and an unchanged map.
        let r = rec.track(&ViewObservation::default(), Some(&b));
        assert_eq!(r, Err(ReconstructionError::TooFewCommonPoints { found: 0 }));
        assert_eq!(rec.points(), points);
        // Seen again without any prior: the global PnP solve finds the pose.
        let c = orbit(-1.5, 4.8, 2.1);
        let report = rec.track(&observe(&c, 0.0, &mut rng), None).unwrap();
        assert!((report.world_from_camera.translation.vector - c.translation.vector).norm() < 1e-9);
        // A wildly wrong prior falls back to the global solve.
        let wrong = orbit(1.0, 9.0, -3.0);
        let d = orbit(-1.45, 4.8, 2.1);
        let report = rec
            .track(&observe(&d, 0.0, &mut rng), Some(&wrong))
            .unwrap();
        assert!((report.world_from_camera.translation.vector - d.translation.vector).norm() < 1e-9);
        rec.reset();
        assert!(!rec.is_initialized());
        assert_eq!(rec.point_count(), 0);
        assert_eq!(rec.keyframe_count(), 0);
    }

    #[test]
    fn outlier_keypoint_does_not_corrupt_the_pose() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let a = orbit(-1.6, 5.0, 2.0);
        let b = sideways(&a, 0.3);
        let mut rec = Reconstruction::new(ReconstructionConfig::default());
        rec.initialize(
            &observe(&a, 0.0, &mut rng),
            &a,
            &observe(&b, 0.0, &mut rng),
            &b,
        )
        .unwrap();
        let c = orbit(-1.4, 5.0, 2.0);
        let mut obs = observe(&c, 0.0, &mut rng);
        let i = (0..MAX_KEYPOINTS)
            .find(|&i| obs.weights[i] > 0.0 && rec.point(i).is_some())
            .unwrap();
        obs.image_points[i] += Vector2::new(0.1, 0.05);
        let tracked = (0..MAX_KEYPOINTS)
            .filter(|&k| obs.weights[k] > 0.0 && rec.point(k).is_some())
            .count() as u32;
        let report = rec.track(&obs, Some(&b)).unwrap();
        let err = (report.world_from_camera.translation.vector - c.translation.vector).norm();
        assert!(err < 1e-9, "{err}");
        assert_eq!(report.pnp_inliers, tracked - 1);
        // The outlier stays in the map for now; repeated outlier frames drop it.
        assert!(rec.point(i).is_some());
        for _ in 0..3 {
            rec.track(&obs, Some(&c)).unwrap();
        }
        assert!(rec.point(i).is_none());
    }

    fn arbitrary_view() -> impl Strategy<Value = ViewObservation> {
        let value = prop_oneof![
            any::<f64>(),
            -2.0f64..2.0,
            Just(f64::NAN),
            Just(f64::INFINITY),
            Just(0.0),
            Just(1e300),
        ];
        (
            proptest::collection::vec(value.clone(), 2 * MAX_KEYPOINTS),
            proptest::collection::vec(value, MAX_KEYPOINTS),
        )
            .prop_map(|(xy, w): (Vec<f64>, Vec<f64>)| {
                let mut obs = ViewObservation::default();
                for i in 0..MAX_KEYPOINTS {
                    obs.image_points[i] = Vector2::new(xy[2 * i], xy[2 * i + 1]);
                    obs.weights[i] = w[i];
                }
                obs
            })
    }

    fn arbitrary_pose() -> impl Strategy<Value = Pose> {
        (
            proptest::array::uniform3(-10.0f64..10.0),
            proptest::array::uniform3(-3.0f64..3.0),
        )
            .prop_map(|(t, r)| {
                Pose::from_parts(
                    Translation3::new(t[0], t[1], t[2]),
                    crate::geometry::exp_so3(&Vector3::new(r[0], r[1], r[2])),
                )
            })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn garbage_observations_never_panic(
            a in arbitrary_view(),
            b in arbitrary_view(),
            pa in arbitrary_pose(),
            pb in arbitrary_pose(),
            frames in proptest::collection::vec((arbitrary_view(), proptest::option::of(arbitrary_pose())), 1..6),
        ) {
            let mut rec = Reconstruction::new(ReconstructionConfig::default());
            let _ = rec.initialize(&a, &pa, &b, &pb);
            // Also from a good map, so that tracking and bundle adjustment see the garbage.
            let mut good = Reconstruction::new(ReconstructionConfig::default());
            let mut rng = ChaCha8Rng::seed_from_u64(0);
            let ca = orbit(-1.6, 5.0, 2.0);
            let cb = sideways(&ca, 0.3);
            good.initialize(&observe(&ca, 0.0, &mut rng), &ca, &observe(&cb, 0.0, &mut rng), &cb).unwrap();
            for (view, prior) in &frames {
                for r in [&mut rec, &mut good] {
                    if let Ok(report) = r.track(view, prior.as_ref()) {
                        prop_assert!(pose_is_finite(&report.world_from_camera));
                    }
                    for p in r.points().iter().flatten() {
                        prop_assert!(point_is_finite(p));
                    }
                }
            }
        }
    }
}
