//! A pure-Rust renderer of car scenes with exact keypoint labels, deterministic for a seed.
//!
//! One frame:
//! 1. **mesh**: the car's smooth-shaded mesh ([`car_mesh`]), built through its 14 keypoints,
//!    then the distractor cars' and the scene's clutter ([`objects`]); edges subdivided to
//!    [`car_mesh::MAX_EDGE_M`] (clutter to [`CLUTTER_MAX_EDGE_M`]); the sun's shadow map
//!    drawn from them ([`shadow`]);
//! 2. **projection**: every vertex through the core's camera model,
//!    [`firmware_core::camera::CameraIntrinsics::project`] (pinhole and plumb_bob
//!    distortion), onto a supersampled grid ([`SUPERSAMPLING`] x [`SUPERSAMPLING`] samples
//!    per pixel). Triangles are rasterised between their projected vertices, in distorted
//!    image space: per-vertex projection. At the Bebop 2's distortion and the mesh's edge
//!    lengths a projected edge bends by at most a few hundredths of a pixel away from the
//!    straight line the rasteriser draws (a test bounds it); keypoints, being vertices,
//!    land exactly on their projections;
//! 3. **z-buffer** ([`raster`]): nearest triangle per sample, 1/z interpolated;
//! 4. **shading** ([`shade`]): per sample from its undistorted viewing ray, precomputed per
//!    camera ([`camera::RayTable`]): smooth-shaded car materials with procedural details,
//!    texture noise, highlights and clear-coat sky reflections, the ground plane and sky where no triangle is. A pixel whose
//!    samples all miss the mesh, or all hit one triangle, is shaded once at its centre
//!    (the samples still decide coverage: anti-aliasing where it matters, at edges);
//! 5. **post** ([`post`], [`lens`], [`sensor`]): the samples averaged (anti-aliasing),
//!    optional Gaussian blur, defocus and motion blur, white balance and exposure (with
//!    their drift), shot and read noise, gamma, 8-bit RGB ([`h264`]: the optional H.264
//!    round trip after it);
//! 6. **labels** ([`output`]): each keypoint's pixel (OpenCV convention: pixel `(i, j)`
//!    centred at `(i, j)`) by the same projection, and its visibility from the z-buffer: a
//!    keypoint inside the image is visible when any of the 2 x 2 samples around its
//!    position holds a depth no nearer than the keypoint's own minus
//!    [`VISIBILITY_TOLERANCE_M`] + [`VISIBILITY_TOLERANCE_REL`] x depth (the keypoint is on
//!    the surface, so an occluder has to cover all four samples to hide it); the box of
//!    the car's visible silhouette.
//!
//! Randomness lives in the inputs ([`scene::Look`], the view): the same inputs give the
//! same bytes.
//!
//! Beside the renderer: [`frames`], the rendered camera of a scenario (the frames a
//! simulated flight sees), and [`dataset`], keypoint data sets (PNG images, COCO
//! keypoint annotations).
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod camera;
pub mod car_mesh;
pub mod dataset;
pub mod frames;
pub mod h264;
pub mod lens;
pub mod material;
pub mod mesh;
pub mod objects;
pub mod output;
pub mod photos;
pub mod post;
pub mod raster;
pub mod scene;
pub mod sensor;
pub mod shade;
pub mod shadow;
pub mod texture;

use firmware_core::camera::{CameraIntrinsics, IntrinsicsError};
use firmware_core::geometry::Pose;
use firmware_core::nalgebra::{Point2, Point3};

use self::camera::{pixel_to_sample, Projected, Projector, RayTable};
use self::car_mesh::{build_car_mesh, CarMesh, CarMeshError};
use self::mesh::Material;
use self::mesh::Mesh;
use self::output::{KeypointLabel, PixelBox, Rendered, RgbImage, Visibility};
use self::post::{encode_into, gaussian_blur, GammaLut};
use self::raster::{draw_triangle, DepthBuffer, NO_TRIANGLE};
use self::scene::{clutter_mesh, Look};
use self::shade::{Shader, Textures};
use self::shadow::ShadowMap;
use crossvs_world::cars::{CarModel, CAR_KEYPOINTS};

/// Version of the renderer's output (bumped whenever the same inputs render differently).
pub const RENDERER_VERSION: u32 = 3;

/// Samples per pixel along each axis.
pub const SUPERSAMPLING: usize = 2;

/// Absolute depth tolerance of the visibility test, metres.
pub const VISIBILITY_TOLERANCE_M: f64 = 0.03;
/// Depth tolerance of the visibility test per metre of depth.
pub const VISIBILITY_TOLERANCE_REL: f64 = 0.003;

/// Why a frame could not be rendered.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// The car cannot be meshed.
    #[error(transparent)]
    Mesh(#[from] CarMeshError),
    /// The intrinsics are unusable.
    #[error("camera intrinsics: {0}")]
    Intrinsics(IntrinsicsError),
    /// The supersampling factor is out of range.
    #[error("supersampling must be 1 to 4 samples per axis, got {0}")]
    Supersampling(usize),
    /// The camera pose has a NaN or infinite component.
    #[error("the camera pose is not finite")]
    NonFinitePose,
    /// The output buffer does not hold one image.
    #[error("the output buffer holds {got} bytes, the image needs {expected}")]
    OutputSize {
        /// `width * height * 3`.
        expected: usize,
        /// The buffer's length.
        got: usize,
    },
    /// The camera is at or below the ground plane.
    #[error("the camera is at or below the ground (z = {z_m:.3} m)")]
    CameraBelowGround {
        /// Camera height, metres.
        z_m: f64,
    },
}

/// What to render: a car (at the world origin, world = car frame), a camera pose and a
/// look.
#[derive(Clone, Copy, Debug)]
pub struct Scene<'a> {
    /// The car.
    pub car: &'a CarModel,
    /// The camera pose, `world_from_camera` (camera x right, y down, z forward).
    pub world_from_camera: Pose,
    /// Everything else.
    pub look: &'a Look,
}

/// Longest clutter edge after subdivision, metres (scenery a few metres away and more:
/// coarser than the car's [`car_mesh::MAX_EDGE_M`]).
pub const CLUTTER_MAX_EDGE_M: f64 = 1.5;

/// The triangles of a scene, car first.
#[derive(Clone, Debug)]
pub struct SceneMesh {
    /// Car, distractor cars and clutter, world frame.
    pub mesh: Mesh,
    /// Triangles `0..car_triangles` belong to the car.
    pub car_triangles: usize,
    /// The car's mesh on its own (keypoint vertices, footprint).
    pub car: CarMesh,
    /// The triangles of each distractor car (`Look::distractors`, in order), after the
    /// car's and before the clutter's.
    pub distractor_triangles: Vec<core::ops::Range<usize>>,
}

/// Builds the triangles of a scene: the target car, the distractor cars (their paint
/// triangles as [`Material::DistractorPaint`]), then the clutter.
pub fn scene_mesh(car: &CarModel, look: &Look) -> Result<SceneMesh, RenderError> {
    let car_mesh = build_car_mesh(car)?;
    let mut mesh = car_mesh.mesh.clone();
    let car_triangles = mesh.triangles.len();
    let mut distractor_triangles = Vec::with_capacity(look.distractors.len());
    for (k, d) in look.distractors.iter().enumerate() {
        let start = mesh.triangles.len();
        // a distractor that cannot be meshed is left out, not an error of the frame
        if let Ok(mut other) = build_car_mesh(&d.model) {
            // the smooth-shading normals turn with the car
            other.mesh.transform(&d.pose());
            for t in &mut other.mesh.triangles {
                if t.material == Material::Paint {
                    t.material = Material::DistractorPaint(k.min(u8::MAX as usize) as u8);
                }
            }
            mesh.append(&other.mesh);
        }
        distractor_triangles.push(start..mesh.triangles.len());
    }
    let mut clutter = clutter_mesh(&look.clutter);
    clutter.subdivide(CLUTTER_MAX_EDGE_M);
    mesh.append(&clutter);
    Ok(SceneMesh {
        mesh,
        car_triangles,
        car: car_mesh,
        distractor_triangles,
    })
}

/// A distractor car's labels in a rendered frame.
#[derive(Clone, Debug, PartialEq)]
pub struct DistractorLabels {
    /// Its keypoints (pixel, depth, visibility from the z-buffer, as the target's).
    pub keypoints: [KeypointLabel; CAR_KEYPOINTS],
    /// The box of its visible silhouette, grown to its visible keypoints.
    pub bbox: Option<PixelBox>,
    /// Its visible area, pixels.
    pub visible_area_px: f64,
}

/// A shaded frame before encoding.
struct Shaded {
    /// Linear RGB per pixel, interleaved.
    linear: Vec<f32>,
    /// Share of each pixel's samples on the car.
    coverage: Vec<f32>,
    /// The inverse of the camera pose.
    camera_from_world: Pose,
}

/// A renderer for one camera: its ray tables, buffers and textures, reused frame after
/// frame (one per thread).
pub struct Renderer {
    projector: Projector,
    ss: usize,
    rays: RayTable,
    pixel_rays: RayTable,
    buffer: DepthBuffer,
    textures: Textures,
    lut: GammaLut,
    lens: lens::LensBuffers,
    photos: Option<std::sync::Arc<photos::PhotoLibrary>>,
    shadow: ShadowMap,
    /// The distractors' triangle ranges in the last frame.
    distractor_triangles: Vec<core::ops::Range<usize>>,
}

impl Renderer {
    /// A renderer for `camera` with `ss x ss` samples per pixel (1 to 4; the data sets
    /// use [`SUPERSAMPLING`]).
    pub fn new(camera: CameraIntrinsics, ss: usize) -> Result<Self, RenderError> {
        camera.validate().map_err(RenderError::Intrinsics)?;
        if !(1..=4).contains(&ss) {
            return Err(RenderError::Supersampling(ss));
        }
        let rays = RayTable::new(&camera, ss);
        let pixel_rays = RayTable::new(&camera, 1);
        let buffer = DepthBuffer::new(rays.width, rays.height);
        Ok(Self {
            projector: Projector::new(camera, ss),
            ss,
            rays,
            pixel_rays,
            buffer,
            textures: Textures::new(),
            lut: GammaLut::new(),
            lens: lens::LensBuffers::default(),
            photos: None,
            shadow: ShadowMap::new(),
            distractor_triangles: Vec::new(),
        })
    }

    /// Photographs for the looks that show some ([`photos::PhotoChoice`]), or none.
    pub fn set_photos(&mut self, library: Option<std::sync::Arc<photos::PhotoLibrary>>) {
        self.photos = library;
    }

    /// The camera.
    pub fn camera(&self) -> &CameraIntrinsics {
        &self.projector.camera
    }

    /// Samples per pixel along each axis.
    pub fn supersampling(&self) -> usize {
        self.ss
    }

    /// The z-buffer of the last frame.
    pub fn depth_buffer(&self) -> &DepthBuffer {
        &self.buffer
    }

    /// Renders one frame.
    pub fn render(&mut self, scene: &Scene<'_>) -> Result<Rendered, RenderError> {
        let shaded = self.shade(scene)?;
        let cam = self.projector.camera;
        let (w, h) = (cam.width_px as usize, cam.height_px as usize);
        let mut data = vec![0u8; w * h * 3];
        let look = scene.look;
        encode_into(
            &shaded.linear,
            &look.post,
            look.lighting.exposure,
            &look.camera,
            &self.lut,
            &mut data,
        );
        let image = RgbImage {
            width: cam.width_px,
            height: cam.height_px,
            data,
        };
        let keypoints = self.labels(scene.car, &shaded.camera_from_world);
        let (bbox, silhouette_area_px) = silhouette_box(&shaded.coverage, w, h, &keypoints);
        Ok(Rendered {
            image,
            keypoints,
            bbox,
            silhouette_area_px,
            coverage: shaded.coverage,
        })
    }

    /// Renders one frame's pixels into `rgb` (8-bit RGB, rows packed, `width * height * 3`
    /// bytes, e.g. a loaned shared-memory sample): the same bytes as
    /// [`Renderer::render`]'s image, without labels and without allocating the image.
    pub fn render_into(&mut self, scene: &Scene<'_>, rgb: &mut [u8]) -> Result<(), RenderError> {
        let cam = self.projector.camera;
        let expected = cam.width_px as usize * cam.height_px as usize * 3;
        if rgb.len() != expected {
            return Err(RenderError::OutputSize {
                expected,
                got: rgb.len(),
            });
        }
        let shaded = self.shade(scene)?;
        let look = scene.look;
        encode_into(
            &shaded.linear,
            &look.post,
            look.lighting.exposure,
            &look.camera,
            &self.lut,
            rgb,
        );
        Ok(())
    }

    /// Rasterises and shades a frame: linear RGB and the car's coverage per pixel, blurred
    /// as the look says, not yet encoded.
    fn shade(&mut self, scene: &Scene<'_>) -> Result<Shaded, RenderError> {
        let pose = &scene.world_from_camera;
        let t = pose.translation.vector;
        if !(t.iter().all(|v| v.is_finite()) && pose.rotation.coords.iter().all(|v| v.is_finite()))
        {
            return Err(RenderError::NonFinitePose);
        }
        if t.z <= 0.0 {
            return Err(RenderError::CameraBelowGround { z_m: t.z });
        }
        let sm = scene_mesh(scene.car, scene.look)?;
        let camera_from_world = pose.inverse();
        let projected: Vec<Option<Projected>> = sm
            .mesh
            .vertices
            .iter()
            .map(|p| {
                self.projector
                    .project(&camera_from_world.transform_point(p).coords)
            })
            .collect();
        self.buffer.clear();
        for (id, tri) in sm.mesh.triangles.iter().enumerate() {
            let [a, b, c] = tri.v.map(|i| projected[i as usize].as_ref());
            if let (Some(a), Some(b), Some(c)) = (a, b, c) {
                draw_triangle(&mut self.buffer, [a, b, c], id as u32);
            }
        }
        let rotation = pose.rotation.to_rotation_matrix().into_inner();
        let origin = firmware_core::nalgebra::Point3::from(t);
        let lighting = &scene.look.lighting;
        self.shadow
            .build(&sm.mesh, lighting.sun_dir, lighting.shadow_softness_m);
        self.distractor_triangles
            .clone_from(&sm.distractor_triangles);
        let shader = Shader::new(
            scene.look,
            &self.textures,
            &sm.mesh,
            &rotation,
            &origin,
            sm.car.footprint,
        )
        .with_shadows(&self.shadow);
        let cam = self.projector.camera;
        let (w, h) = (cam.width_px as usize, cam.height_px as usize);
        let ss = self.ss;
        let bw = self.buffer.width;
        let inv = 1.0 / (ss * ss) as f32;
        let car_tris = sm.car_triangles as u32;
        let mut linear = vec![0.0f32; w * h * 3];
        let mut coverage = vec![0.0f32; w * h];
        for j in 0..h {
            for i in 0..w {
                let mut any = false;
                let mut on_car = 0u32;
                let first = self.buffer.id[j * ss * bw + i * ss];
                let mut one_triangle = first != NO_TRIANGLE;
                let mut inv_z = 0.0f32;
                for sy in 0..ss {
                    let row = (j * ss + sy) * bw + i * ss;
                    for sx in 0..ss {
                        let id = self.buffer.id[row + sx];
                        any |= id != NO_TRIANGLE;
                        one_triangle &= id == first;
                        on_car += u32::from(id < car_tris);
                        inv_z += self.buffer.inv_depth[row + sx];
                    }
                }
                let px = if one_triangle {
                    // one triangle covers the pixel: shade once at its centre, where 1/z is
                    // the samples' mean (1/z is affine on the image plane)
                    let depth = 1.0 / (inv_z * inv);
                    shader.sample(self.pixel_rays.rays[j * w + i], first, depth)
                } else if any {
                    let mut acc = [0.0f32; 3];
                    for sy in 0..ss {
                        let row = (j * ss + sy) * bw + i * ss;
                        for sx in 0..ss {
                            let s = row + sx;
                            let c = shader.sample(
                                self.rays.rays[s],
                                self.buffer.id[s],
                                self.buffer.depth(s),
                            );
                            acc[0] += c[0];
                            acc[1] += c[1];
                            acc[2] += c[2];
                        }
                    }
                    acc.map(|v| v * inv)
                } else {
                    shader.background(shader.world_ray(self.pixel_rays.rays[j * w + i]))
                };
                let o = (j * w + i) * 3;
                linear[o..o + 3].copy_from_slice(&px);
                coverage[j * w + i] = on_car as f32 * inv;
            }
        }
        let optics = &scene.look.camera;
        if let Some(library) = &self.photos {
            photos::apply(
                &mut linear,
                library,
                &optics.photos,
                &self.buffer,
                ss,
                &self.pixel_rays,
                pose,
                cam.fx as f32,
            );
        }
        let post = &scene.look.post;
        gaussian_blur(&mut linear, w, h, post.blur_sigma_px);
        lens::apply(
            &mut linear,
            &mut self.lens,
            &self.buffer,
            ss,
            &self.pixel_rays,
            pose,
            &cam,
            &optics.defocus,
            &optics.motion,
        );
        Ok(Shaded {
            linear,
            coverage,
            camera_from_world,
        })
    }

    /// The labels of the distractor cars of `scene` (in `Look::distractors` order) in the
    /// last frame rendered, which must have been of `scene`: keypoints with their
    /// visibility from the z-buffer, and the box of each one's visible silhouette (what a
    /// car detector trains on).
    pub fn distractor_labels(&self, scene: &Scene<'_>) -> Vec<DistractorLabels> {
        let camera_from_world = scene.world_from_camera.inverse();
        let b = &self.buffer;
        let ss = self.ss;
        let n = scene
            .look
            .distractors
            .len()
            .min(self.distractor_triangles.len());
        // per distractor: sample bounds and count, from one pass over the z-buffer
        let mut bounds = vec![(usize::MAX, usize::MAX, 0usize, 0usize, 0usize); n];
        let first = self.distractor_triangles.first().map_or(0, |r| r.start);
        let last = self.distractor_triangles.last().map_or(0, |r| r.end);
        for (s, &id) in b.id.iter().enumerate() {
            let id = id as usize;
            if id < first || id >= last {
                continue;
            }
            if let Some(k) = self.distractor_triangles[..n]
                .iter()
                .position(|r| r.contains(&id))
            {
                let (x, y) = (s % b.width, s / b.width);
                let e = &mut bounds[k];
                e.0 = e.0.min(x);
                e.1 = e.1.min(y);
                e.2 = e.2.max(x);
                e.3 = e.3.max(y);
                e.4 += 1;
            }
        }
        scene.look.distractors[..n]
            .iter()
            .zip(bounds)
            .map(|(d, (x0, y0, x1, y1, count))| {
                let world_kp: [Point3<f64>; CAR_KEYPOINTS] =
                    core::array::from_fn(|k| d.transform(&d.model.keypoints[k]));
                let keypoints = self.labels_of(&world_kp, &camera_from_world);
                // a sample covers [x - 0.5, x + 0.5] / ss on the sample grid
                let edge = |v: usize, side: f64| camera::sample_to_pixel(v as f64 + 0.5 * side, ss);
                let mut bx = (count > 0)
                    .then(|| (edge(x0, -1.0), edge(y0, -1.0), edge(x1, 1.0), edge(y1, 1.0)));
                for k in &keypoints {
                    if let (Visibility::Visible, Some(p)) = (k.visibility, k.pixel) {
                        let e = bx.get_or_insert((p.x, p.y, p.x, p.y));
                        e.0 = e.0.min(p.x);
                        e.1 = e.1.min(p.y);
                        e.2 = e.2.max(p.x);
                        e.3 = e.3.max(p.y);
                    }
                }
                DistractorLabels {
                    keypoints,
                    bbox: bx.map(|(x0, y0, x1, y1)| PixelBox {
                        x: x0,
                        y: y0,
                        w: x1 - x0,
                        h: y1 - y0,
                    }),
                    visible_area_px: count as f64 / (ss * ss) as f64,
                }
            })
            .collect()
    }

    /// The keypoints' pixels and visibility in the current z-buffer.
    fn labels(&self, car: &CarModel, camera_from_world: &Pose) -> [KeypointLabel; CAR_KEYPOINTS] {
        self.labels_of(&car.keypoints, camera_from_world)
    }

    /// The pixels and visibility of world points `points` in the current z-buffer.
    fn labels_of(
        &self,
        points: &[Point3<f64>; CAR_KEYPOINTS],
        camera_from_world: &Pose,
    ) -> [KeypointLabel; CAR_KEYPOINTS] {
        let cam = &self.projector.camera;
        let (w, h) = (cam.width_px as f64, cam.height_px as f64);
        core::array::from_fn(|k| {
            let p = camera_from_world.transform_point(&points[k]).coords;
            let pixel = cam.project(&p);
            let visibility = match pixel {
                Some(px) if px.x >= -0.5 && px.y >= -0.5 && px.x < w - 0.5 && px.y < h - 0.5 => {
                    if self.unoccluded(&px, p.z) {
                        Visibility::Visible
                    } else {
                        Visibility::Occluded
                    }
                }
                _ => Visibility::Outside,
            };
            KeypointLabel {
                pixel,
                depth_m: p.z,
                visibility,
            }
        })
    }

    /// The z-buffer test of a point at pixel `px` and depth `z`.
    fn unoccluded(&self, px: &Point2<f64>, z: f64) -> bool {
        let b = &self.buffer;
        let (sx, sy) = (
            pixel_to_sample(px.x, self.ss),
            pixel_to_sample(px.y, self.ss),
        );
        let clamp = |v: f64, n: usize| (v.max(0.0) as usize).min(n - 1);
        let (i0, j0) = (clamp(sx.floor(), b.width), clamp(sy.floor(), b.height));
        let (i1, j1) = ((i0 + 1).min(b.width - 1), (j0 + 1).min(b.height - 1));
        let limit = z - (VISIBILITY_TOLERANCE_M + VISIBILITY_TOLERANCE_REL * z);
        [(i0, j0), (i1, j0), (i0, j1), (i1, j1)]
            .iter()
            .any(|&(i, j)| b.depth(j * b.width + i) as f64 >= limit)
    }
}

/// The silhouette's box (grown to the visible keypoints) and area.
fn silhouette_box(
    coverage: &[f32],
    w: usize,
    h: usize,
    keypoints: &[KeypointLabel],
) -> (Option<PixelBox>, f64) {
    let mut area = 0.0f64;
    let (mut x0, mut y0, mut x1, mut y1) = (
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    );
    for j in 0..h {
        for i in 0..w {
            let c = coverage[j * w + i];
            if c > 0.0 {
                area += c as f64;
                x0 = x0.min(i as f64 - 0.5);
                x1 = x1.max(i as f64 + 0.5);
                y0 = y0.min(j as f64 - 0.5);
                y1 = y1.max(j as f64 + 0.5);
            }
        }
    }
    for k in keypoints {
        if let (Visibility::Visible, Some(p)) = (k.visibility, k.pixel) {
            x0 = x0.min(p.x);
            x1 = x1.max(p.x);
            y0 = y0.min(p.y);
            y1 = y1.max(p.y);
        }
    }
    let bbox = (x0 <= x1 && y0 <= y1).then_some(PixelBox {
        x: x0,
        y: y0,
        w: x1 - x0,
        h: y1 - y0,
    });
    (bbox, area)
}

#[cfg(test)]
mod scene_tests;
#[cfg(test)]
mod tests;
