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

/// `per_template` procedural cars around each of the ten built-in recipes (so every body
/// class is covered), each one plausible.
fn procedural_cars_of_every_class(per_template: usize, seed: u64) -> Vec<CarModel> {
    use crossvs_world::cars::{builtin_specs, generate};
    use crossvs_world::procedural::{plausible, random_spec, ShapeRanges};
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let ranges = ShapeRanges::default();
    let mut cars = Vec::new();
    for template in builtin_specs() {
        let mut n = 0;
        let mut draws = 0;
        while n < per_template && draws < 50 * per_template {
            draws += 1;
            let car = generate(&random_spec(&template, &ranges, &mut rng));
            if plausible(&car) {
                cars.push(car);
                n += 1;
            }
        }
        assert_eq!(n, per_template, "{}", template.name);
    }
    cars
}

/// The materials a keypoint's vertex must touch: the surface the keypoint names.
fn keypoint_surface(k: usize) -> &'static [mesh::Material] {
    use mesh::Material::*;
    match k {
        0..=3 => &[Rim],
        4 | 5 => &[HeadLight],
        6 | 7 => &[TailLight],
        _ => &[Paint],
    }
}

#[test]
fn every_keypoint_is_a_vertex_of_the_surface_it_names_on_every_car() {
    let mut cars = builtin_cars().unwrap();
    let classes: std::collections::BTreeSet<String> =
        cars.iter().map(|c| c.class.clone()).collect();
    cars.extend(procedural_cars_of_every_class(50, 7));
    for car in &cars {
        let m = car_mesh::build_car_mesh(car).unwrap();
        for (k, &v) in m.keypoint_vertices.iter().enumerate() {
            assert_eq!(
                m.mesh.vertices[v as usize], car.keypoints[k],
                "{}",
                car.name
            );
            let touching: Vec<_> = m
                .mesh
                .triangles
                .iter()
                .filter(|t| t.v.contains(&v))
                .map(|t| t.material)
                .collect();
            assert!(
                touching.iter().any(|m| keypoint_surface(k).contains(m)),
                "{} keypoint {k} touches {touching:?}",
                car.name
            );
        }
    }
    assert!(classes.len() >= 7, "{classes:?}");
}

/// The connected parts of a mesh (triangles joined through corners at one position):
/// the car's body, cabin, wheels and mirrors. Returns each triangle's part.
fn parts(mesh: &Mesh) -> Vec<usize> {
    fn find(up: &mut [usize], mut i: usize) -> usize {
        while up[i] != i {
            up[i] = up[up[i]];
            i = up[i];
        }
        i
    }
    let key = |p: &Point3<f64>| [p.x, p.y, p.z].map(|v| (v * 1e6).round() as i64);
    let mut up: Vec<usize> = (0..mesh.triangles.len()).collect();
    let mut first: std::collections::HashMap<[i64; 3], usize> = Default::default();
    for (i, t) in mesh.triangles.iter().enumerate() {
        for &v in &t.v {
            let j = *first.entry(key(&mesh.vertices[v as usize])).or_insert(i);
            let (a, b) = (find(&mut up, i), find(&mut up, j));
            up[a] = b;
        }
    }
    (0..up.len()).map(|i| find(&mut up, i)).collect()
}

/// Hits of the ray `o + s d`, `s > 0`, with the triangles of part `part` other than
/// `skip`.
fn ray_hits(
    mesh: &Mesh,
    part_of: &[usize],
    o: &Point3<f64>,
    d: &Vector3<f64>,
    skip: usize,
) -> usize {
    let part = part_of[skip];
    mesh.triangles
        .iter()
        .enumerate()
        .filter(|&(i, t)| {
            i != skip && part_of[i] == part && ray_triangle(o, d, &mesh.corners(t)).is_some()
        })
        .count()
}

/// The mesh with each part's open rim (the cabin's foot in the body, a mirror's root in
/// the cabin) closed by a fan from the rim's centroid, so every part bounds a solid.
fn closed(mesh: &Mesh, part_of: &[usize]) -> (Mesh, Vec<usize>) {
    let key = |v: u32| {
        let p = mesh.vertices[v as usize];
        [p.x, p.y, p.z].map(|c| (c * 1e6).round() as i64)
    };
    // an edge by its ends' welded positions -> its vertices and part, while used once
    type EdgeKey = ([i64; 3], [i64; 3]);
    let mut edges: std::collections::HashMap<EdgeKey, (u32, u32, usize)> = Default::default();
    for (i, t) in mesh.triangles.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (t.v[k], t.v[(k + 1) % 3]);
            let (ka, kb) = (key(a), key(b));
            let e = if ka < kb { (ka, kb) } else { (kb, ka) };
            if edges.remove(&e).is_none() {
                edges.insert(e, (a, b, part_of[i]));
            }
        }
    }
    let mut rims: std::collections::BTreeMap<usize, Vec<(u32, u32)>> = Default::default();
    for (a, b, part) in edges.into_values() {
        rims.entry(part).or_default().push((a, b));
    }
    let mut out = mesh.clone();
    let mut parts = part_of.to_vec();
    for (part, rim) in rims {
        let n = (2 * rim.len()) as f64;
        let centre = rim.iter().fold(Vector3::zeros(), |s, &(a, b)| {
            s + mesh.vertices[a as usize].coords + mesh.vertices[b as usize].coords
        }) / n;
        let c = out.vertex(Point3::from(centre));
        for (a, b) in rim {
            out.tri(c, b, a, mesh::Material::Underbody);
            parts.push(part);
        }
    }
    (out, parts)
}

#[test]
fn smooth_normals_are_unit_and_point_out_of_the_closed_body() {
    let mut cars = builtin_cars().unwrap();
    cars.extend(procedural_cars_of_every_class(1, 11));
    for car in &cars {
        let cm = car_mesh::build_car_mesh(car).unwrap();
        assert_eq!(
            cm.mesh.shading.len(),
            cm.mesh.triangles.len(),
            "{}",
            car.name
        );
        let (capped, part_of) = closed(&cm.mesh, &parts(&cm.mesh));
        let m = &capped;
        let (mut fails, mut nested, mut checked) = (0, 0, 0);
        for (i, (t, s)) in m.triangles.iter().zip(&cm.mesh.shading).enumerate() {
            let p = m.corners(t);
            let face = mesh::triangle_normal(&p);
            if face.norm() == 0.0 {
                continue;
            }
            for n in &s.normals {
                let n = Vector3::new(n[0] as f64, n[1] as f64, n[2] as f64);
                assert!((n.norm() - 1.0).abs() < 1e-5, "{} triangle {i}", car.name);
                // on the outer side of the triangle itself
                assert!(
                    n.dot(&face) > 0.0,
                    "{} triangle {i}: {n:?} {face:?}",
                    car.name
                );
            }
            if i % 5 != 0 {
                continue;
            }
            let c = Point3::from((p[0].coords + p[1].coords + p[2].coords) / 3.0);
            // parity within the triangle's own closed part: a ray leaving the surface
            // along the outward normal crosses the part an even number of times, one
            // leaving inwards an odd number (an even/even or odd/odd count, a ray through
            // an edge, says nothing)
            let out = ray_hits(m, &part_of, &(c + face * 1e-6), &face, i);
            let inward = ray_hits(m, &part_of, &(c - face * 1e-6), &-face, i);
            checked += 1;
            match (out % 2, inward % 2) {
                (0, 1) => {}
                (1, 1) | (0, 0) => nested += 1,
                _ => {
                    fails += 1;
                    if fails < 12 {
                        eprintln!(
                            "{} {:?} at {c:?} n {face:?} out {out} in {inward}",
                            car.name, t.material
                        );
                    }
                }
            }
        }
        assert_eq!(fails, 0, "{}: {fails} of {checked} face inwards", car.name);
        assert!(
            nested * 8 < checked,
            "{}: {nested} of {checked} nested",
            car.name
        );
    }
}

/// The nearest hit of the camera ray towards `p_cam` (camera frame) with the scene, as a
/// fraction of the way to the point.
fn nearest_hit(mesh: &Mesh, world_from_camera: &Pose, p_cam: &Vector3<f64>) -> Option<f64> {
    let o = Point3::from(world_from_camera.translation.vector);
    let target = world_from_camera.transform_point(&Point3::from(*p_cam));
    let d = target - o;
    mesh.triangles
        .iter()
        .filter_map(|t| ray_triangle(&o, &d, &mesh.corners(t)))
        .min_by(f64::total_cmp)
}

#[test]
fn random_cars_and_views_label_every_keypoint_as_the_ray_cast_sees_it() {
    use rand::Rng;
    let mut r = renderer();
    let cam = CameraIntrinsics::bebop2();
    let mut cars = builtin_cars().unwrap();
    cars.extend(procedural_cars_of_every_class(5, 23));
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let (mut compared, mut skipped, mut visible, mut occluded) = (0, 0, 0, 0);
    for (i, car) in cars.iter().enumerate() {
        let view = ViewParams {
            roll_deg: rng.random_range(-5.0..5.0),
            pitch_deg: rng.random_range(-4.0..4.0),
            yaw_deg: rng.random_range(-6.0..6.0),
            ..ViewParams::centred(
                rng.random_range(3.5..15.0),
                rng.random_range(-180.0..180.0),
                rng.random_range(0.0..40.0),
            )
        };
        let p = pose(car, view);
        let l = scene_look(car, &view, 300 + i as u64, i % 3 == 0);
        let frame = r
            .render(&Scene {
                car,
                world_from_camera: p,
                look: &l,
            })
            .unwrap();
        let sm = scene_mesh(car, &l).unwrap();
        let cfw = p.inverse();
        for (k, label) in frame.keypoints.iter().enumerate() {
            if label.visibility == Visibility::Outside {
                continue;
            }
            let pc = cfw.transform_point(&car.keypoints[k]).coords;
            let px = label.pixel.unwrap();
            let tol = (VISIBILITY_TOLERANCE_M + VISIBILITY_TOLERANCE_REL * pc.z) / pc.z;
            // the exact ray and four half a pixel away (an edge within half a pixel of
            // the keypoint makes its verdict ambiguous at this resolution)
            let mut rays = vec![pc];
            for (du, dv) in [(0.5, 0.0), (-0.5, 0.0), (0.0, 0.5), (0.0, -0.5)] {
                let x = cam.undistort(&Point2::new(px.x + du, px.y + dv)).unwrap();
                rays.push(Vector3::new(x.x, x.y, 1.0) * pc.z);
            }
            let hidden: Vec<bool> = rays
                .iter()
                .map(|q| nearest_hit(&sm.mesh, &p, q).is_some_and(|s| s < 1.0 - tol))
                .collect();
            if hidden.iter().any(|&h| h != hidden[0]) {
                skipped += 1;
                continue;
            }
            compared += 1;
            if hidden[0] {
                occluded += 1;
                assert_eq!(label.visibility, Visibility::Occluded, "{} {k}", car.name);
            } else {
                visible += 1;
                assert_eq!(label.visibility, Visibility::Visible, "{} {k}", car.name);
                // the ray reaches the keypoint's own surface: aimed a millimetre inside
                // one of the triangles around the keypoint, it hits first there
                let v = sm.car.keypoint_vertices[k];
                let kp = car.keypoints[k];
                let on_surface = sm.mesh.triangles[..sm.car_triangles]
                    .iter()
                    .filter(|t| t.v.contains(&v))
                    .any(|t| {
                        let c = sm.mesh.corners(t);
                        let centroid =
                            Point3::from((c[0].coords + c[1].coords + c[2].coords) / 3.0);
                        let dir = centroid - kp;
                        let q = kp + dir * (1e-3 / dir.norm().max(1e-9));
                        let qc = cfw.transform_point(&q).coords;
                        nearest_hit(&sm.mesh, &p, &qc).is_some_and(|s| (s - 1.0).abs() < tol)
                    });
                assert!(
                    on_surface,
                    "{} keypoint {k} is not on the surface seen",
                    car.name
                );
            }
        }
    }
    assert!(compared >= 400, "compared {compared}, skipped {skipped}");
    assert!(
        skipped * 6 < compared,
        "compared {compared}, skipped {skipped}"
    );
    assert!(
        visible >= 200 && occluded >= 100,
        "{visible} visible, {occluded} occluded"
    );
}

#[test]
fn car_meshes_stay_within_their_triangle_budget() {
    // the rasteriser's cost grows with triangles: the smooth body is tessellated no finer
    // than the faceted one it replaced (about 4,500 to 7,400 triangles per car)
    for car in builtin_cars().unwrap() {
        let n = car_mesh::build_car_mesh(&car).unwrap().mesh.triangles.len();
        eprintln!("{}: {n} triangles", car.name);
        assert!(n <= 8_000, "{}: {n} triangles", car.name);
    }
}
