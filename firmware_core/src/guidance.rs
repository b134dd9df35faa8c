//! Where to fly when the straight line is not the way: around the car (standoff), facing
//! it (active viewing) and turning back to where it was last seen (search).
//!
//! PBVS drives the optical centre along a straight line to the goal; from a front view to a
//! back view that line goes through the car. Everything here works in the horizontal plane
//! of the odometry frame (world +z up): the car stands on the ground, the drone flies around
//! it. All functions are pure and bounded; angles are headings about world +z.

use nalgebra::{Point3, Similarity3, Vector2, Vector3};

use crate::category::KeypointSet;
use crate::geometry::wrap_angle;

/// The disc the camera keeps out of: centre and radius in the horizontal plane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StandoffDisc {
    /// The car's centre in the world (the canonical origin: the wheel centroid), metres.
    pub centre: Vector3<f64>,
    /// Horizontal radius around the centre the camera must stay out of, metres.
    pub radius_m: f64,
}

fn horizontal(v: &Vector3<f64>) -> Vector2<f64> {
    Vector2::new(v.x, v.y)
}

/// Heading of the horizontal direction from `from` to `to`; `None` when they are
/// (nearly) above each other.
pub fn heading_towards(from: &Vector3<f64>, to: &Vector3<f64>) -> Option<f64> {
    let d = horizontal(&(to - from));
    (d.norm() > 1e-6 && d.iter().all(|v| v.is_finite())).then(|| libm::atan2(d.y, d.x))
}

/// The standoff disc of an aligned map: centred on the canonical origin, its radius the
/// farthest reconstructed (or completed) keypoint plus `margin_m`, but never so large that
/// it holds the desired camera position (then 90 % of that distance: the user asked for
/// that view).
pub fn standoff_disc(
    points: &KeypointSet,
    canonical_from_object: &Similarity3<f64>,
    desired_position: &Vector3<f64>,
    margin_m: f64,
) -> Option<StandoffDisc> {
    let centre = canonical_from_object
        .inverse_transform_point(&Point3::origin())
        .coords;
    if !centre.iter().all(|v| v.is_finite()) {
        return None;
    }
    let mut extent: f64 = 0.0;
    for p in points.iter().flatten() {
        let d = horizontal(&(p.coords - centre)).norm();
        if d.is_finite() {
            extent = extent.max(d);
        }
    }
    let desired_distance = horizontal(&(desired_position - centre)).norm();
    let radius_m = (extent + margin_m).min(0.9 * desired_distance);
    (radius_m.is_finite() && radius_m > 0.0).then_some(StandoffDisc { centre, radius_m })
}

/// Horizontal distance of a point from the disc's centre, metres.
pub fn distance_from_centre(disc: &StandoffDisc, p: &Vector3<f64>) -> f64 {
    horizontal(&(p - disc.centre)).norm()
}

/// True when the straight segment from `from` to `to` enters the disc.
pub fn segment_blocked(disc: &StandoffDisc, from: &Vector3<f64>, to: &Vector3<f64>) -> bool {
    let (a, b) = (
        horizontal(&(from - disc.centre)),
        horizontal(&(to - disc.centre)),
    );
    let ab = b - a;
    let len2 = ab.norm_squared();
    let t = if len2 > 1e-12 {
        (-a.dot(&ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (a + ab * t).norm() < disc.radius_m
}

/// Which way round the disc a detour goes: +1 anticlockwise (seen from above), -1 clockwise.
pub fn detour_side(disc: &StandoffDisc, from: &Vector3<f64>, to: &Vector3<f64>) -> i8 {
    let (a, b) = (
        horizontal(&(from - disc.centre)),
        horizontal(&(to - disc.centre)),
    );
    let turn = wrap_angle(libm::atan2(b.y, b.x) - libm::atan2(a.y, a.x));
    if turn >= 0.0 {
        1
    } else {
        -1
    }
}

/// The next point of a path around the disc from `from` towards `to` on `side`: on the
/// circle through `to` (or just outside the disc, if larger), at most `max_step_rad` further round than `from`, at the goal's
/// height. The caller flies to it instead of `to` while [`segment_blocked`] holds.
pub fn detour_waypoint(
    disc: &StandoffDisc,
    from: &Vector3<f64>,
    to: &Vector3<f64>,
    side: i8,
    max_step_rad: f64,
) -> Vector3<f64> {
    let (a, b) = (
        horizontal(&(from - disc.centre)),
        horizontal(&(to - disc.centre)),
    );
    let bearing_from = libm::atan2(a.y, a.x);
    let mut remaining = wrap_angle(libm::atan2(b.y, b.x) - bearing_from);
    // The chosen side, even when the short way round is the other one (no dithering).
    if side > 0 && remaining < 0.0 {
        remaining += core::f64::consts::TAU;
    } else if side < 0 && remaining > 0.0 {
        remaining -= core::f64::consts::TAU;
    }
    let step = remaining.clamp(-max_step_rad, max_step_rad);
    // Round at the goal's distance: the car stays in view, and the path ends where the
    // goal is.
    let radius = (1.1 * disc.radius_m).max(b.norm());
    let bearing = bearing_from + step;
    Vector3::new(
        disc.centre.x + radius * libm::cos(bearing),
        disc.centre.y + radius * libm::sin(bearing),
        to.z,
    )
}

/// `velocity` (world frame) without the part that would carry `position` into the disc:
/// when the straight path flown at `velocity` for `lookahead_s` enters the disc, the inward
/// horizontal component is removed (reversed when the position is already inside); a path
/// that stays outside is left alone.
pub fn keep_out(
    disc: &StandoffDisc,
    position: &Vector3<f64>,
    velocity: &Vector3<f64>,
    lookahead_s: f64,
) -> Vector3<f64> {
    let r = horizontal(&(position - disc.centre));
    let distance = r.norm();
    if !(distance > 1e-6) {
        return *velocity;
    }
    let ahead = position + velocity * lookahead_s;
    if !segment_blocked(disc, position, &ahead) {
        return *velocity;
    }
    let outward = r / distance;
    let v = horizontal(velocity);
    let inward_speed = -v.dot(&outward);
    if inward_speed <= 0.0 && distance >= disc.radius_m {
        return *velocity;
    }
    // Inside the disc, leave it at the speed the command had towards it.
    let corrected =
        v + outward * (inward_speed.max(0.0) * if distance < disc.radius_m { 2.0 } else { 1.0 });
    Vector3::new(corrected.x, corrected.y, velocity.z)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn disc() -> StandoffDisc {
        StandoffDisc {
            centre: Vector3::new(1.0, -2.0, 0.5),
            radius_m: 3.0,
        }
    }

    #[test]
    fn a_front_to_back_line_is_blocked_and_the_detour_goes_round() {
        let d = disc();
        let front = d.centre + Vector3::new(7.0, 0.0, 1.0);
        let back = d.centre + Vector3::new(-7.0, 0.0, 1.5);
        assert!(segment_blocked(&d, &front, &back));
        // Follow the waypoints: the path never enters the disc and reaches a clear line.
        let side = detour_side(&d, &front, &back);
        let mut p = front;
        let mut steps = 0;
        while segment_blocked(&d, &p, &back) {
            let w = detour_waypoint(&d, &p, &back, side, 0.6);
            assert!((w.z - back.z).abs() < 1e-12);
            p += (w - p) * 0.2;
            assert!(distance_from_centre(&d, &p) > d.radius_m);
            steps += 1;
            assert!(steps < 500);
        }
        assert!(steps > 3);
    }

    #[test]
    fn a_clear_line_is_not_blocked() {
        let d = disc();
        let a = d.centre + Vector3::new(7.0, 1.0, 1.0);
        let b = d.centre + Vector3::new(5.0, 5.0, 1.0);
        assert!(!segment_blocked(&d, &a, &b));
    }

    #[test]
    fn keep_out_removes_only_the_inward_part() {
        let d = disc();
        let p = d.centre + Vector3::new(3.5, 0.0, 0.0);
        // Heading in: the inward part goes, the rest stays.
        let v = keep_out(&d, &p, &Vector3::new(-1.0, 0.3, 0.2), 1.0);
        assert!((v - Vector3::new(0.0, 0.3, 0.2)).norm() < 1e-12);
        // Heading in, but not far enough to reach the disc within the look-ahead.
        let v = keep_out(&d, &p, &Vector3::new(-0.4, 0.0, 0.0), 1.0);
        assert!((v - Vector3::new(-0.4, 0.0, 0.0)).norm() < 1e-12);
        // A path that passes the disc is left alone, however fast.
        let q = d.centre + Vector3::new(5.0, 4.0, 0.0);
        let v = keep_out(&d, &q, &Vector3::new(-20.0, 0.0, 0.0), 1.0);
        assert!((v - Vector3::new(-20.0, 0.0, 0.0)).norm() < 1e-12);
        // Outward or tangential motion is left alone.
        let v = keep_out(&d, &p, &Vector3::new(0.4, -1.0, 0.0), 1.0);
        assert!((v - Vector3::new(0.4, -1.0, 0.0)).norm() < 1e-12);
        // Inside: no inward motion at all.
        let inside = d.centre + Vector3::new(2.0, 0.0, 0.0);
        let v = keep_out(&d, &inside, &Vector3::new(-1.0, 0.0, 0.0), 1.0);
        assert!(v.x > 0.0);
    }

    #[test]
    fn the_disc_is_the_car_plus_margin_but_leaves_the_goal_outside() {
        let mut set = crate::category::EMPTY_KEYPOINT_SET;
        set[0] = Some(Point3::new(2.0, 1.0, 0.3));
        set[1] = Some(Point3::new(-2.5, 0.0, 0.3));
        let canonical_from_object = Similarity3::from_parts(
            Translation3::new(0.0, 0.0, 0.0),
            UnitQuaternion::identity(),
            0.5,
        );
        let far_goal = Vector3::new(8.0, 0.0, 1.0);
        let d = standoff_disc(&set, &canonical_from_object, &far_goal, 1.0).unwrap();
        assert!((d.radius_m - 3.5).abs() < 1e-12);
        let near_goal = Vector3::new(3.0, 0.0, 1.0);
        let d = standoff_disc(&set, &canonical_from_object, &near_goal, 1.0).unwrap();
        assert!((d.radius_m - 2.7).abs() < 1e-12);
        assert_eq!(
            heading_towards(&Vector3::zeros(), &Vector3::new(0.0, 0.0, 3.0)),
            None
        );
    }
}
