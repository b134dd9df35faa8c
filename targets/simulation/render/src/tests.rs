//! Renderer tests: labels against the core's projection and against ray casting.

use firmware_core::camera::CameraIntrinsics;
use firmware_core::geometry::Pose;
use firmware_core::nalgebra::{Point2, Point3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::camera::{sample_to_pixel, ViewParams};
use super::output::Visibility;
use super::scene::{random_clutter, Look};
use super::*;
use crossvs_world::cars::{builtin_car, builtin_cars};

fn look(seed: u64) -> Look {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    Look::random(&mut rng, [0.3, 0.05, 0.05])
}

fn renderer() -> Renderer {
    Renderer::new(CameraIntrinsics::bebop2(), SUPERSAMPLING).unwrap()
}

fn pose(car: &CarModel, view: ViewParams) -> Pose {
    view.pose(&car.centroid()).unwrap()
}

/// Möller-Trumbore: the ray parameter `s` of the hit of `o + s d` with a triangle, if any.
fn ray_triangle(o: &Point3<f64>, d: &Vector3<f64>, p: &[Point3<f64>; 3]) -> Option<f64> {
    let e1 = p[1] - p[0];
    let e2 = p[2] - p[0];
    let h = d.cross(&e2);
    let a = e1.dot(&h);
    if a.abs() < 1e-14 {
        return None;
    }
    let f = 1.0 / a;
    let s = o - p[0];
    let u = f * s.dot(&h);
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let q = s.cross(&e1);
    let v = f * d.dot(&q);
    if v < 0.0 || u + v > 1.0 {
        return None;
    }
    let t = f * e2.dot(&q);
    (t > 0.0).then_some(t)
}

/// Whether any triangle hides the camera-frame point `p_cam`, by casting the ray from the
/// camera centre against every triangle in world coordinates.
fn ray_occluded(mesh: &Mesh, world_from_camera: &Pose, p_cam: &Vector3<f64>) -> bool {
    let o = Point3::from(world_from_camera.translation.vector);
    let target = world_from_camera.transform_point(&Point3::from(*p_cam));
    let d = target - o;
    let z = p_cam.z;
    let s_max = 1.0 - (VISIBILITY_TOLERANCE_M + VISIBILITY_TOLERANCE_REL * z) / z;
    mesh.triangles
        .iter()
        .any(|t| ray_triangle(&o, &d, &mesh.corners(t)).is_some_and(|s| s < s_max))
}

fn views() -> Vec<(&'static str, ViewParams, bool)> {
    vec![
        ("sedan_compact", ViewParams::centred(6.0, 30.0, 12.0), false),
        ("suv_large", ViewParams::centred(9.0, 150.0, 25.0), false),
        ("van", ViewParams::centred(5.0, -100.0, 3.0), false),
        ("coupe", ViewParams::centred(12.0, -20.0, 35.0), true),
        ("pickup", ViewParams::centred(7.0, 200.0, 8.0), true),
        (
            "hatchback",
            ViewParams {
                roll_deg: 4.0,
                pitch_deg: -3.0,
                yaw_deg: 8.0,
                ..ViewParams::centred(4.5, 70.0, 18.0)
            },
            true,
        ),
    ]
}

fn scene_look(car: &CarModel, view: &ViewParams, seed: u64, occluders: bool) -> Look {
    let mut l = look(seed);
    let fp = car_mesh::build_car_mesh(car).unwrap().footprint;
    let t = pose(car, *view).translation.vector;
    let mut rng = ChaCha8Rng::seed_from_u64(seed + 100);
    l.clutter = random_clutter(
        &mut rng,
        &fp,
        [t.x, t.y],
        [0.0, 0.0],
        if occluders { 1.0 } else { 0.0 },
    );
    l
}

#[test]
fn keypoint_pixels_are_the_core_projection_and_the_projected_vertices() {
    let mut r = renderer();
    let cam = CameraIntrinsics::bebop2();
    for (name, view, _) in views() {
        let car = builtin_car(name).unwrap();
        let p = pose(&car, view);
        let l = look(1);
        let frame = r
            .render(&Scene {
                car: &car,
                world_from_camera: p,
                look: &l,
            })
            .unwrap();
        let cfw = p.inverse();
        let cm = car_mesh::build_car_mesh(&car).unwrap();
        let projector = camera::Projector::new(cam, SUPERSAMPLING);
        for (k, label) in frame.keypoints.iter().enumerate() {
            let pc = cfw.transform_point(&car.keypoints[k]).coords;
            let expected = cam.project(&pc).unwrap();
            assert_eq!(label.pixel, Some(expected), "{name} keypoint {k}");
            // the vertex the rasteriser drew sits on the same pixel
            let v = cm.mesh.vertices[cm.keypoint_vertices[k] as usize];
            let pv = projector.project(&cfw.transform_point(&v).coords).unwrap();
            let back = Point2::new(
                sample_to_pixel(pv.x, SUPERSAMPLING),
                sample_to_pixel(pv.y, SUPERSAMPLING),
            );
            assert!((back - expected).norm() < 1e-9, "{name} keypoint {k}");
            assert!((label.depth_m - pc.z).abs() < 1e-12);
        }
    }
}

#[test]
fn zbuffer_visibility_agrees_with_ray_casting() {
    let mut r = renderer();
    let cam = CameraIntrinsics::bebop2();
    let (mut compared, mut skipped, mut occluded, mut visible) = (0, 0, 0, 0);
    for (i, (name, view, occluders)) in views().into_iter().enumerate() {
        let car = builtin_car(name).unwrap();
        let p = pose(&car, view);
        let l = scene_look(&car, &view, i as u64, occluders);
        let frame = r
            .render(&Scene {
                car: &car,
                world_from_camera: p,
                look: &l,
            })
            .unwrap();
        let sm = scene_mesh(&car, &l).unwrap();
        let cfw = p.inverse();
        for (k, label) in frame.keypoints.iter().enumerate() {
            if label.visibility == Visibility::Outside {
                continue;
            }
            let pc = cfw.transform_point(&car.keypoints[k]).coords;
            let px = label.pixel.unwrap();
            // the exact ray and four rays half a pixel away, at the keypoint's depth: a
            // keypoint within half a pixel of an occluding edge is ambiguous at this
            // resolution and left out
            let mut verdicts = vec![ray_occluded(&sm.mesh, &p, &pc)];
            for (du, dv) in [(0.5, 0.0), (-0.5, 0.0), (0.0, 0.5), (0.0, -0.5)] {
                let x = cam.undistort(&Point2::new(px.x + du, px.y + dv)).unwrap();
                let q = Vector3::new(x.x, x.y, 1.0) * pc.z;
                verdicts.push(ray_occluded(&sm.mesh, &p, &q));
            }
            if verdicts.iter().any(|&v| v != verdicts[0]) {
                skipped += 1;
                continue;
            }
            compared += 1;
            let expect = if verdicts[0] {
                occluded += 1;
                Visibility::Occluded
            } else {
                visible += 1;
                Visibility::Visible
            };
            assert_eq!(
                label.visibility, expect,
                "{name} view {view:?} keypoint {k}"
            );
        }
    }
    assert!(compared >= 60, "compared {compared}, skipped {skipped}");
    assert!(
        skipped * 5 < compared,
        "compared {compared}, skipped {skipped}"
    );
    assert!(
        occluded >= 15 && visible >= 30,
        "{occluded} occluded, {visible} visible"
    );
}

#[test]
fn a_side_view_shows_the_near_wheels_and_hides_the_far_ones() {
    let mut r = renderer();
    for car in builtin_cars().unwrap() {
        for (azimuth, near) in [(90.0, [0usize, 2]), (-90.0, [1, 3])] {
            let l = look(2);
            let frame = r
                .render(&Scene {
                    car: &car,
                    world_from_camera: pose(&car, ViewParams::centred(8.0, azimuth, 10.0)),
                    look: &l,
                })
                .unwrap();
            for w in 0..4 {
                let expected = if near.contains(&w) {
                    Visibility::Visible
                } else {
                    Visibility::Occluded
                };
                assert_eq!(
                    frame.keypoints[w].visibility, expected,
                    "{} azimuth {azimuth} wheel {w}",
                    car.name
                );
            }
        }
    }
}

#[test]
fn the_same_seed_gives_the_same_bytes_and_another_seed_others() {
    let car = builtin_car("estate").unwrap();
    let view = ViewParams::centred(7.0, 40.0, 15.0);
    let render = |seed: u64| {
        let mut r = renderer();
        let l = scene_look(&car, &view, seed, true);
        r.render(&Scene {
            car: &car,
            world_from_camera: pose(&car, view),
            look: &l,
        })
        .unwrap()
    };
    let a = render(5);
    let b = render(5);
    assert_eq!(a.image, b.image);
    assert_eq!(a.keypoints, b.keypoints);
    let c = render(6);
    assert_ne!(a.image.data, c.image.data);
    assert_eq!(a.image.data.len(), 856 * 480 * 3);
}

#[test]
fn the_box_holds_every_visible_keypoint_and_the_silhouette() {
    let mut r = renderer();
    for (i, (name, view, occluders)) in views().into_iter().enumerate() {
        let car = builtin_car(name).unwrap();
        let l = scene_look(&car, &view, 10 + i as u64, occluders);
        let frame = r
            .render(&Scene {
                car: &car,
                world_from_camera: pose(&car, view),
                look: &l,
            })
            .unwrap();
        let b = frame.bbox.unwrap();
        assert!(frame.silhouette_area_px > 1000.0);
        assert!(frame.silhouette_area_px <= b.w * b.h + 1e-6);
        assert!(b.x >= -0.5 && b.y >= -0.5 && b.x + b.w <= 855.5 && b.y + b.h <= 479.5);
        for k in &frame.keypoints {
            if k.visibility == Visibility::Visible {
                assert!(
                    b.contains(&k.pixel.unwrap()),
                    "{name}: {:?} outside {b:?}",
                    k.pixel
                );
            }
        }
        // the box is tight: its edge pixels carry some of the car
        let (w, _) = (856usize, 480usize);
        let col = (b.x + 0.5).round() as usize;
        let row = (b.y + 0.5).round() as usize;
        let any_col = (0..480).any(|j| frame.coverage[j * w + col] > 0.0);
        let any_row = (0..856).any(|i| frame.coverage[row * w + i] > 0.0);
        assert!(any_col && any_row, "{name}");
    }
}

#[test]
fn projected_edges_stay_within_a_small_fraction_of_a_pixel_of_straight() {
    // a straight 3D edge projects to a straight line under a pinhole; the rasteriser draws
    // the segment between projected vertices, so the lens distortion's bending is the error
    let cam = CameraIntrinsics::bebop2();
    let car = builtin_car("suv_large").unwrap();
    let cm = car_mesh::build_car_mesh(&car).unwrap();
    let mut worst = 0.0f64;
    for az in [0.0, 60.0, 120.0, 200.0, 300.0] {
        for yaw in [-25.0, 0.0, 25.0] {
            let view = ViewParams {
                yaw_deg: yaw,
                pitch_deg: 10.0,
                ..ViewParams::centred(4.0, az, 5.0)
            };
            let cfw = pose(&car, view).inverse();
            for t in &cm.mesh.triangles {
                let c = cm.mesh.corners(t);
                for k in 0..3 {
                    let (a, b) = (
                        cfw.transform_point(&c[k]),
                        cfw.transform_point(&c[(k + 1) % 3]),
                    );
                    let m = Point3::from((a.coords + b.coords) * 0.5);
                    let (Some(pa), Some(pb), Some(pm)) = (
                        cam.project(&a.coords),
                        cam.project(&b.coords),
                        cam.project(&m.coords),
                    ) else {
                        continue;
                    };
                    if !(cam.contains(&pa) && cam.contains(&pb)) {
                        continue;
                    }
                    let ab = pb - pa;
                    let len = ab.norm();
                    if len < 1.0 {
                        continue;
                    }
                    let off = ((pm - pa).x * ab.y - (pm - pa).y * ab.x).abs() / len;
                    worst = worst.max(off);
                }
            }
        }
    }
    assert!(worst < 0.05, "worst bend {worst} px");
}

#[test]
fn bad_input_is_refused() {
    let car = builtin_car("sedan_compact").unwrap();
    assert!(matches!(
        Renderer::new(CameraIntrinsics::bebop2(), 0),
        Err(RenderError::Supersampling(0))
    ));
    let mut bad_cam = CameraIntrinsics::bebop2();
    bad_cam.fx = f64::NAN;
    assert!(matches!(
        Renderer::new(bad_cam, 2),
        Err(RenderError::Intrinsics(_))
    ));
    let mut r = renderer();
    let l = look(0);
    let mut p = pose(&car, ViewParams::centred(6.0, 10.0, 10.0));
    p.translation.vector.z = -1.0;
    assert!(matches!(
        r.render(&Scene {
            car: &car,
            world_from_camera: p,
            look: &l
        }),
        Err(RenderError::CameraBelowGround { .. })
    ));
    let mut broken = car.clone();
    broken.keypoints[10].x = broken.keypoints[12].x - 1.0;
    assert!(matches!(
        r.render(&Scene {
            car: &broken,
            world_from_camera: pose(&car, ViewParams::centred(6.0, 10.0, 10.0)),
            look: &l
        }),
        Err(RenderError::Mesh(_))
    ));
}
