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

use crate::bundle::{BundleConfig, BundleProblem, BundleReport, MAX_BA_POINTS, MAX_BA_VIEWS};
use crate::geometry::{point_is_finite, pose_is_finite, rotation_angle, Pose};
use crate::multiview::{ray_angle, RayAccumulator};
use crate::pnp::{refine_pnp, solve_pnp, PnpConfig, PnpError, PnpSolution, MIN_PNP_POINTS};
use crate::triangulation::{camera_centre, triangulate, TriangulationConfig, TriangulationError};

mod map;

use map::{gate, moved_enough, push_pending, ray_direction, seed_rays};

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
}
