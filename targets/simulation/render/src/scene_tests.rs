//! Scene tests: cast shadows against geometry, distractor cars against a ray cast,
//! clearances of clutter and distractors, determinism; and a gallery of lighting kinds and
//! grounds (written where `CROSSVS_GALLERY_DIR` says, ignored by default).

use firmware_core::camera::CameraIntrinsics;
use firmware_core::geometry::Pose;
use firmware_core::nalgebra::{Point2, Point3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::camera::ViewParams;
use super::output::{RgbImage, Visibility};
use super::scene::{
    random_clutter_avoiding, random_distractors, ClutterKind, Distractor, GroundKind, GroundRect,
    LightingKind, Look, MarkingKind, CAMERA_CLEARANCE_M, CAR_CLEARANCE_M, SIGHT_CLEARANCE_M,
};
use super::*;
use crossvs_world::cars::builtin_car;

fn look(seed: u64) -> Look {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    Look::random(&mut rng, [0.3, 0.05, 0.05]).without_sensor_effects()
}

/// The first look from seed `from` on that `pick` accepts.
fn find_look(from: u64, pick: impl Fn(&Look) -> bool) -> (u64, Look) {
    (from..from + 2000)
        .map(|s| (s, look(s)))
        .find(|(_, l)| pick(l))
        .expect("no seed gives such a look")
}

fn renderer() -> Renderer {
    Renderer::new(CameraIntrinsics::bebop2(), SUPERSAMPLING).unwrap()
}

fn luminance(img: &RgbImage, px: &Point2<f64>) -> f64 {
    // the mean of a 5 x 5 patch (the ground's fine grain averaged out)
    let (cx, cy) = (px.x.round() as i64, px.y.round() as i64);
    let mut sum = 0.0;
    for dy in -2..=2 {
        for dx in -2..=2 {
            let (x, y) = ((cx + dx) as usize, (cy + dy) as usize);
            let o = (y * img.width as usize + x) * 3;
            sum += img.data[o..o + 3].iter().map(|&v| v as f64).sum::<f64>() / 3.0;
        }
    }
    sum / 25.0
}

/// Möller-Trumbore: the ray parameter of the hit of `o + s d` with a triangle, if any.
fn ray_triangle(o: &Point3<f64>, d: &Vector3<f64>, p: &[Point3<f64>; 3]) -> Option<f64> {
    let (e1, e2) = (p[1] - p[0], p[2] - p[0]);
    let h = d.cross(&e2);
    let a = e1.dot(&h);
    if a.abs() < 1e-14 {
        return None;
    }
    let f = 1.0 / a;
    let s = o - p[0];
    let u = f * s.dot(&h);
    let q = s.cross(&e1);
    let v = f * d.dot(&q);
    if !(0.0..=1.0).contains(&u) || v < 0.0 || u + v > 1.0 {
        return None;
    }
    let t = f * e2.dot(&q);
    (t > 0.0).then_some(t)
}

/// The triangles hit between the camera and camera-frame point `p_cam` (short of it by
/// the visibility tolerance).
fn hits(mesh: &Mesh, world_from_camera: &Pose, p_cam: &Vector3<f64>) -> Vec<usize> {
    let o = Point3::from(world_from_camera.translation.vector);
    let d = world_from_camera.transform_point(&Point3::from(*p_cam)) - o;
    let z = p_cam.z;
    let s_max = 1.0 - (VISIBILITY_TOLERANCE_M + VISIBILITY_TOLERANCE_REL * z) / z;
    (0..mesh.triangles.len())
        .filter(|&i| {
            ray_triangle(&o, &d, &mesh.corners(&mesh.triangles[i])).is_some_and(|s| s < s_max)
        })
        .collect()
}

#[test]
fn a_clear_sun_shadows_the_ground_where_geometry_says() {
    let car = builtin_car("hatchback").unwrap();
    let mut r = renderer();
    let mut checked = 0;
    for from in (0..12u64).map(|k| 150 * k) {
        if checked >= 3 {
            break;
        }
        let (seed, mut l) = find_look(from, |l| {
            l.lighting.kind == LightingKind::Clear && (0.35..0.85).contains(&l.lighting.sun_dir[2])
        });
        l.ground.markings.kind = MarkingKind::None;
        // the sun alone, no haze: ground in the shadow is black, lit ground is not
        l.lighting.ambient = [0.0; 3];
        l.ground.haze_m = 1e9;
        let s = l.lighting.sun_dir;
        let sun_az = s[1].atan2(s[0]).to_degrees();
        // the camera across the sun: the shadow falls sideways in the image
        let view = ViewParams::centred(10.0, sun_az + 90.0, 40.0);
        let pose = view.pose(&car.centroid()).unwrap();
        let frame = r
            .render(&Scene {
                car: &car,
                world_from_camera: pose,
                look: &l,
            })
            .unwrap();
        // the roof's centre casts onto the ground along the sun's rays
        let roof = (10..14).fold(Vector3::zeros(), |a, k| a + car.keypoints[k].coords) / 4.0;
        let shadow = roof - Vector3::new(s[0], s[1], s[2]) * (roof.z / s[2]);
        // a ground point as far on the sun's side of the car: nothing between it and the sun
        let horizontal = Vector3::new(s[0], s[1], 0.0).normalize();
        let reach = (shadow - Vector3::new(roof.x, roof.y, 0.0)).norm();
        let lit = Vector3::new(roof.x, roof.y, 0.0) + horizontal * reach.max(3.5);
        let cfw = pose.inverse();
        let cam = CameraIntrinsics::bebop2();
        let px = |p: &Vector3<f64>| cam.project(&cfw.transform_point(&Point3::from(*p)).coords);
        let (Some(ps), Some(pl)) = (px(&shadow), px(&lit)) else {
            continue;
        };
        let inside = |p: &Point2<f64>| {
            p.x > 3.0
                && p.y > 3.0
                && p.x < cam.width_px as f64 - 4.0
                && p.y < cam.height_px as f64 - 4.0
        };
        if !(inside(&ps) && inside(&pl)) {
            continue;
        }
        let on_car = |p: &Point2<f64>| {
            frame.coverage[p.y.round() as usize * cam.width_px as usize + p.x.round() as usize]
                > 0.0
        };
        if on_car(&ps) || on_car(&pl) {
            continue;
        }
        let (ys, yl) = (luminance(&frame.image, &ps), luminance(&frame.image, &pl));
        assert!(
            ys < 1.0 && yl > 10.0,
            "seed {seed}: shadow {ys:.1} not darker than the lit ground {yl:.1}"
        );
        // and a point well beside the shadow, across the sun, is lit too
        let across = Vector3::new(-horizontal.y, horizontal.x, 0.0);
        let beside = shadow + across * 3.5;
        if let Some(pb) = px(&beside).filter(|p| inside(p) && !on_car(p)) {
            let yb = luminance(&frame.image, &pb);
            assert!(
                ys < 0.8 * yb,
                "seed {seed}: shadow {ys:.1}, beside it {yb:.1}"
            );
        }
        checked += 1;
    }
    assert!(checked >= 3, "only {checked} views checked");
}

#[test]
fn a_distractor_in_front_hides_target_keypoints_as_a_ray_cast_says() {
    let car = builtin_car("hatchback").unwrap();
    let view = ViewParams::centred(10.0, 90.0, 6.0);
    let pose = view.pose(&car.centroid()).unwrap();
    let mut l = look(3);
    // a van parked between the camera (on the +y side) and the car, shifted forward: it
    // hides the rear half of the car's near side
    l.distractors = vec![Distractor {
        model: builtin_car("van").unwrap(),
        centre: [-2.5, 4.0],
        yaw_rad: 0.05,
        paint: [0.1, 0.3, 0.6],
    }];
    let mut r = renderer();
    let scene = Scene {
        car: &car,
        world_from_camera: pose,
        look: &l,
    };
    let frame = r.render(&scene).unwrap();
    let sm = scene_mesh(&car, &l).unwrap();
    let range = sm.distractor_triangles[0].clone();
    assert!(range.start == sm.car_triangles && range.end > range.start);
    let cfw = pose.inverse();
    let cam = CameraIntrinsics::bebop2();
    let (mut by_distractor, mut compared) = (0, 0);
    for (k, label) in frame.keypoints.iter().enumerate() {
        if label.visibility == Visibility::Outside {
            continue;
        }
        let pc = cfw.transform_point(&car.keypoints[k]).coords;
        let px = label.pixel.unwrap();
        let mut verdicts = vec![hits(&sm.mesh, &pose, &pc)];
        for (du, dv) in [(0.5, 0.0), (-0.5, 0.0), (0.0, 0.5), (0.0, -0.5)] {
            let x = cam.undistort(&Point2::new(px.x + du, px.y + dv)).unwrap();
            verdicts.push(hits(&sm.mesh, &pose, &(Vector3::new(x.x, x.y, 1.0) * pc.z)));
        }
        let occluded: Vec<bool> = verdicts.iter().map(|h| !h.is_empty()).collect();
        if occluded.iter().any(|&o| o != occluded[0]) {
            continue;
        }
        compared += 1;
        let expected = if occluded[0] {
            Visibility::Occluded
        } else {
            Visibility::Visible
        };
        assert_eq!(label.visibility, expected, "keypoint {k}");
        if verdicts[0].iter().any(|t| range.contains(t)) {
            by_distractor += 1;
        }
    }
    assert!(compared >= 10, "compared {compared}");
    assert!(
        by_distractor >= 2,
        "{by_distractor} keypoints hidden by the van"
    );
    // the target's coverage is the target's only: a pixel on the van is not the car's
    let labels = r.distractor_labels(&scene);
    assert_eq!(labels.len(), 1);
    let van_box = labels[0].bbox.expect("the van is in view");
    assert!(labels[0].visible_area_px > 1000.0);
    let centre = (
        (van_box.x + 0.5 * van_box.w).round() as usize,
        (van_box.y + 0.5 * van_box.h).round() as usize,
    );
    let id = r.depth_buffer().id
        [(centre.1 * SUPERSAMPLING) * r.depth_buffer().width + centre.0 * SUPERSAMPLING];
    if range.contains(&(id as usize)) {
        assert_eq!(frame.coverage[centre.1 * 856 + centre.0], 0.0);
    }
    // the van's own keypoints: those seen are inside its box, and some are seen
    let seen: Vec<_> = labels[0]
        .keypoints
        .iter()
        .filter(|k| k.visibility == Visibility::Visible)
        .collect();
    assert!(seen.len() >= 5);
    for k in seen {
        let p = k.pixel.unwrap();
        assert!(p.x >= van_box.x && p.x <= van_box.x + van_box.w);
        assert!(p.y >= van_box.y && p.y <= van_box.y + van_box.h);
    }
}

#[test]
fn clutter_and_distractors_keep_their_clearances() {
    let car = builtin_car("sedan_compact").unwrap();
    let fp = car_mesh::build_car_mesh(&car).unwrap().footprint;
    let (mut placed, mut kinds) = (0, std::collections::HashSet::new());
    for seed in 0..60u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let az = (seed as f64 * 47.0).to_radians();
        let dist = 3.5 + (seed % 12) as f64;
        let cam = [dist * az.cos(), dist * az.sin()];
        let distractors = random_distractors(&mut rng, &fp, cam, 4, 0.5);
        let avoid: Vec<GroundRect> = distractors.iter().map(|d| d.rect()).collect();
        let clutter = random_clutter_avoiding(&mut rng, &fp, cam, [0.0, 0.0], 1.0, &avoid);
        // independent truth: the meshes' own vertices
        let inside_car = |p: &Point3<f64>, margin: f64| {
            p.x > fp.x_min - margin && p.x < fp.x_max + margin && p.y.abs() < fp.half_width + margin
        };
        let to_cam = |p: &Point3<f64>| (p.x - cam[0]).hypot(p.y - cam[1]);
        for d in &distractors {
            let m = car_mesh::build_car_mesh(&d.model).unwrap().mesh;
            for v in &m.vertices {
                let w = d.transform(v);
                assert!(
                    !inside_car(&w, CAR_CLEARANCE_M - 0.05),
                    "seed {seed}: a car in the car"
                );
                assert!(
                    to_cam(&w) > CAMERA_CLEARANCE_M,
                    "seed {seed}: a car on the camera"
                );
            }
            placed += 1;
        }
        for b in &clutter {
            kinds.insert(format!("{:?}", b.kind));
            let m = super::scene::clutter_mesh(std::slice::from_ref(b));
            for v in &m.vertices {
                assert!(
                    !inside_car(v, CAR_CLEARANCE_M - 0.05),
                    "seed {seed}: {:?} in the car",
                    b.kind
                );
                assert!(
                    to_cam(v) > CAMERA_CLEARANCE_M,
                    "seed {seed}: {:?} on the camera",
                    b.kind
                );
            }
            for d in &avoid {
                assert!(
                    !b.rect().overlaps(d, 0.0),
                    "seed {seed}: {:?} in a car",
                    b.kind
                );
            }
            if matches!(b.kind, ClutterKind::Building | ClutterKind::Tree) {
                for k in 0..=20 {
                    let f = k as f64 / 20.0;
                    let p = [cam[0] * (1.0 - f), cam[1] * (1.0 - f)];
                    assert!(b.rect().distance_to(p) > SIGHT_CLEARANCE_M - 0.05);
                }
            }
        }
    }
    assert!(placed >= 60, "{placed} distractors placed");
    assert!(kinds.len() >= 6, "kinds drawn: {kinds:?}");
}

#[test]
fn a_scene_with_distractors_and_objects_is_the_same_bytes_for_a_seed() {
    let car = builtin_car("estate").unwrap();
    let view = ViewParams::centred(8.0, 35.0, 20.0);
    let pose = view.pose(&car.centroid()).unwrap();
    let fp = car_mesh::build_car_mesh(&car).unwrap().footprint;
    let build = |seed: u64| {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut l = Look::random(&mut rng, [0.5, 0.5, 0.1]);
        let t = pose.translation.vector;
        l.distractors = random_distractors(&mut rng, &fp, [t.x, t.y], 3, 0.3);
        let avoid: Vec<GroundRect> = l.distractors.iter().map(|d| d.rect()).collect();
        l.clutter = random_clutter_avoiding(&mut rng, &fp, [t.x, t.y], [0.0, 0.0], 0.5, &avoid);
        l
    };
    let (a_look, b_look) = (build(11), build(11));
    assert_eq!(a_look, b_look);
    let render = |l: &Look| {
        let mut r = renderer();
        let scene = Scene {
            car: &car,
            world_from_camera: pose,
            look: l,
        };
        let f = r.render(&scene).unwrap();
        (f, r.distractor_labels(&scene))
    };
    let (a, al) = render(&a_look);
    let (b, bl) = render(&b_look);
    assert_eq!(a.image, b.image);
    assert_eq!(al, bl);
    let (c, _) = render(&build(12));
    assert_ne!(a.image.data, c.image.data);
}

/// A property a look may have.
type LookTest = fn(&Look) -> bool;

/// Pictures of each lighting kind and ground: `CROSSVS_GALLERY_DIR=/tmp/g cargo test
/// --release -p crossvs-render gallery -- --ignored`. Checks that each kind is drawn.
#[test]
#[ignore = "writes pictures to look at"]
fn gallery() {
    let dir = std::env::var("CROSSVS_GALLERY_DIR").unwrap_or_else(|_| "/tmp".into());
    let car = builtin_car("hatchback").unwrap();
    let fp = car_mesh::build_car_mesh(&car).unwrap().footprint;
    let view = ViewParams::centred(7.0, 35.0, 28.0);
    let pose = view.pose(&car.centroid()).unwrap();
    let t = pose.translation.vector;
    let mut r = renderer();
    let mut shoot = |name: &str, seed: u64, mut l: Look| {
        let mut rng = ChaCha8Rng::seed_from_u64(seed + 7);
        l.distractors = random_distractors(&mut rng, &fp, [t.x, t.y], 2, 0.0);
        let avoid: Vec<GroundRect> = l.distractors.iter().map(|d| d.rect()).collect();
        l.clutter = random_clutter_avoiding(&mut rng, &fp, [t.x, t.y], [0.0, 0.0], 0.0, &avoid);
        let f = r
            .render(&Scene {
                car: &car,
                world_from_camera: pose,
                look: &l,
            })
            .unwrap();
        let path = format!("{dir}/b26_{name}.png");
        f.image.write_png(std::path::Path::new(&path)).unwrap();
    };
    let lights: [(&str, LookTest); 4] = [
        ("clear_high_sun", |l| {
            l.lighting.kind == LightingKind::Clear && l.lighting.sun_dir[2] > 0.7
        }),
        ("clear_low_sun", |l| {
            l.lighting.kind == LightingKind::Clear && l.lighting.sun_dir[2] < 0.3
        }),
        ("overcast", |l| l.lighting.kind == LightingKind::Overcast),
        ("hazy", |l| l.lighting.kind == LightingKind::Hazy),
    ];
    for (name, pick) in lights {
        let (seed, l) = find_look(0, pick);
        shoot(name, seed, l);
    }
    let grounds: [(&str, LookTest); 6] = [
        ("asphalt_bays", |l| {
            l.ground.kind == GroundKind::Asphalt && l.ground.markings.kind == MarkingKind::Bays
        }),
        ("asphalt_line", |l| {
            l.ground.kind == GroundKind::Asphalt && l.ground.markings.kind == MarkingKind::Line
        }),
        ("gravel", |l| l.ground.kind == GroundKind::Gravel),
        ("grass", |l| l.ground.kind == GroundKind::Grass),
        ("paving", |l| l.ground.kind == GroundKind::Paving),
        ("concrete", |l| l.ground.kind == GroundKind::Concrete),
    ];
    for (name, pick) in grounds {
        let (seed, l) = find_look(0, |l| pick(l) && l.lighting.kind == LightingKind::Clear);
        shoot(name, seed, l);
    }
}
