//! One data-set image drawn from its seed: car, paint, look, view and clutter.

use firmware_core::camera::CameraIntrinsics;
use rand::Rng;
use rand_distr::{Distribution, Normal};

use super::colours::random_hsv;
use super::Split;
use crate::camera::ViewParams;
use crate::car_mesh::Footprint;
use crate::scene::{hsv_to_linear, random_clutter_avoiding, random_distractors, GroundRect, Look};
use crossvs_world::cars::CarModel;

/// The ranges views are drawn from.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct ViewRanges {
    /// Distance from the car's keypoint centroid, metres (uniform).
    pub distance_m: [f64; 2],
    /// Elevation, degrees (uniform; raised where the camera would sit lower than
    /// `min_camera_height_m`).
    pub elevation_deg: [f64; 2],
    /// Lowest camera height above the ground, metres.
    pub min_camera_height_m: f64,
    /// Standard deviation of the roll and pitch jitter, degrees (clamped at 3 sigma).
    pub jitter_sigma_deg: f64,
    /// Largest yaw offset as a share of the half horizontal field of view (uniform).
    pub yaw_offset_share: f64,
    /// Largest pitch offset as a share of the half vertical field of view (uniform).
    pub pitch_offset_share: f64,
    /// Probability of boxes between the camera and the car.
    pub occluder_probability: f64,
    /// Most other parked cars in an image (0 to this many, uniform).
    pub max_distractors: usize,
    /// Share of the other cars drawn between the camera and the target.
    pub distractor_in_front_probability: f64,
}

impl Default for ViewRanges {
    fn default() -> Self {
        Self {
            distance_m: [4.0, 15.0],
            elevation_deg: [-5.0, 40.0],
            min_camera_height_m: 0.3,
            jitter_sigma_deg: 2.0,
            yaw_offset_share: 0.3,
            pitch_offset_share: 0.3,
            occluder_probability: 0.3,
            max_distractors: 3,
            distractor_in_front_probability: 0.25,
        }
    }
}

/// A drawn view with its look.
#[derive(Clone, Debug)]
pub struct Instance {
    /// The view.
    pub view: ViewParams,
    /// The look (clutter included).
    pub look: Look,
    /// Paint colour, HSV.
    pub paint_hsv: [f32; 3],
}

/// The view part of a draw (redrawn when the car ends up out of sight).
pub fn random_view<R: Rng>(
    rng: &mut R,
    ranges: &ViewRanges,
    camera: &CameraIntrinsics,
    look_at_z: f64,
) -> ViewParams {
    let mut u = |r: [f64; 2]| r[0] + (r[1] - r[0]) * rng.random::<f64>();
    let distance_m = u(ranges.distance_m);
    let azimuth_deg = u([-180.0, 180.0]);
    let mut elevation_deg = u(ranges.elevation_deg);
    let lowest = ((ranges.min_camera_height_m - look_at_z) / distance_m)
        .clamp(-1.0, 1.0)
        .asin()
        .to_degrees();
    elevation_deg = elevation_deg.max(lowest);
    let half_h = (camera.width_px as f64 / 2.0 / camera.fx)
        .atan()
        .to_degrees();
    let half_v = (camera.height_px as f64 / 2.0 / camera.fy)
        .atan()
        .to_degrees();
    let yaw_deg = u([-1.0, 1.0]) * ranges.yaw_offset_share * half_h;
    let pitch_offset = u([-1.0, 1.0]) * ranges.pitch_offset_share * half_v;
    let s = ranges.jitter_sigma_deg;
    let mut jitter = || match Normal::new(0.0, s) {
        Ok(n) => n.sample(rng).clamp(-3.0 * s, 3.0 * s),
        Err(_) => 0.0,
    };
    let roll_deg = jitter();
    let pitch_deg = pitch_offset + jitter();
    ViewParams {
        distance_m,
        azimuth_deg,
        elevation_deg,
        roll_deg,
        pitch_deg,
        yaw_deg,
    }
}

/// Paint, look, view and clutter for one image of `split`, drawn from `rng`.
pub fn random_instance<R: Rng>(
    rng: &mut R,
    split: Split,
    car: &CarModel,
    footprint: &Footprint,
    ranges: &ViewRanges,
    camera: &CameraIntrinsics,
) -> Instance {
    let paint_hsv = random_hsv(rng, Some(split));
    let mut look = Look::random(rng, hsv_to_linear(paint_hsv[0], paint_hsv[1], paint_hsv[2]));
    let view = random_view(rng, ranges, camera, car.centroid().z);
    place_around_view(rng, &view, car, footprint, ranges, &mut look);
    Instance {
        view,
        look,
        paint_hsv,
    }
}

/// The other parked cars and the clutter of `look` for a view (drawn again whenever the
/// view is).
pub fn place_around_view<R: Rng>(
    rng: &mut R,
    view: &ViewParams,
    car: &CarModel,
    footprint: &Footprint,
    ranges: &ViewRanges,
    look: &mut Look,
) {
    let count = rng.random_range(0..=ranges.max_distractors);
    look.distractors = random_distractors(
        rng,
        footprint,
        camera_ground_xy(view, car),
        count,
        ranges.distractor_in_front_probability,
    );
    let avoid: Vec<GroundRect> = look.distractors.iter().map(|d| d.rect()).collect();
    look.clutter = clutter_for(rng, view, car, footprint, ranges, &avoid);
}

/// The camera's position on the ground for a view of `car`.
fn camera_ground_xy(view: &ViewParams, car: &CarModel) -> [f64; 2] {
    let c = car.centroid();
    let (az, el) = (
        view.azimuth_deg.to_radians(),
        view.elevation_deg.to_radians(),
    );
    [
        c.x + view.distance_m * el.cos() * az.cos(),
        c.y + view.distance_m * el.cos() * az.sin(),
    ]
}

/// Clutter for a view (the camera's ground position keeps its distance), off the `avoid`
/// rectangles (other parked cars).
pub fn clutter_for<R: Rng>(
    rng: &mut R,
    view: &ViewParams,
    car: &CarModel,
    footprint: &Footprint,
    ranges: &ViewRanges,
    avoid: &[GroundRect],
) -> Vec<crate::scene::ClutterBox> {
    let c = car.centroid();
    random_clutter_avoiding(
        rng,
        footprint,
        camera_ground_xy(view, car),
        [c.x, c.y],
        ranges.occluder_probability,
        avoid,
    )
}
