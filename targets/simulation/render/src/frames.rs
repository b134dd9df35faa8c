//! Camera frames of the simulated world: the scenario's target car seen from the vehicle's
//! camera, rendered by [`crate::Renderer`] with the look the keypoint data sets are drawn
//! with, into a [`shm_schemas::CameraFrame`].
//!
//! The scene is fixed for a run (car, paint, light, sky, ground, clutter drawn once from
//! the seed, as `crossvs-sim render` draws them); only the camera pose and the sensor
//! noise change from frame to frame (the noise seed is mixed with the frame's sequence
//! number, so no two frames share a noise pattern). The renderer places the car at its
//! own origin: a world pose is moved into the car's frame first.
//!
//! The camera is the Bebop's, not an ideal one ([`crate::sensor`], [`crate::lens`]):
//! shot and read noise, exposure and white balance drifting smoothly over the flight (a
//! function of the sequence number at 30 fps), a lens focused at a distance drawn from
//! the seed, and motion blur from the camera's own motion: its velocity from the pose of
//! the previous frame to this one, over the shutter time drawn from the seed. Optionally
//! ([`FrameScene::set_compression`]) each frame also takes the stream's H.264 round trip
//! ([`crate::h264::H264Stream`]). `clean` turns all of that off.

use firmware_core::camera::CameraIntrinsics;
use firmware_core::geometry::Pose;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use shm_schemas::{CameraFrame, CameraFrameError};

use crate::dataset::random_paint;
use crate::h264::{H264Error, H264Settings, H264Stream};
use crate::lens::CameraMotion;
use crate::output::Rendered;
use crate::scene::{random_clutter, Look};
use crate::sensor::{CameraEffects, FRAME_RATE_HZ};
use crate::texture::{mix2, mix64};
use crate::{scene_mesh, RenderError, Renderer, Scene, SUPERSAMPLING};
use crossvs_world::cars::CarModel;
use crossvs_world::scenario::Scenario;

/// How frames are drawn.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameOptions {
    /// Seed of the look (paint, light, sky, ground, clutter, sensor noise).
    pub seed: u64,
    /// Samples per pixel along each axis, 1 to 4 ([`SUPERSAMPLING`], the data sets' 2, by
    /// default; 1 is about twice as fast and aliases at edges).
    pub supersampling: usize,
    /// Boxes and poles scattered around the car, as in the data sets (never between the
    /// initial camera and the car).
    pub clutter: bool,
    /// No blur, no sensor noise, no drift, defocus or motion blur: an ideal camera.
    pub clean: bool,
}

impl Default for FrameOptions {
    fn default() -> Self {
        Self {
            seed: 0,
            supersampling: SUPERSAMPLING,
            clutter: true,
            clean: false,
        }
    }
}

/// Why a frame could not be made.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    /// The renderer refused the scene or the pose.
    #[error(transparent)]
    Render(#[from] RenderError),
    /// The camera's image does not fit a [`CameraFrame`].
    #[error(
        "the scenario's camera ({width_px} x {height_px} px) does not fit a camera frame: {source}"
    )]
    Layout {
        /// Image width, pixels.
        width_px: u32,
        /// Image height, pixels.
        height_px: u32,
        /// The frame's verdict.
        source: CameraFrameError,
    },
    /// The H.264 round trip failed.
    #[error(transparent)]
    Compression(#[from] H264Error),
}

/// Stream of the camera effects' draws (apart from the look's, so the rest of the look is
/// the same with or without them).
const CAMERA_STREAM: u64 = 0xca3e_7a5e;

/// The look of a run's frames (before the per-frame noise seed): paint, light, sky and
/// ground drawn from `options.seed` as `crossvs-sim render` draws them, then (with
/// `options.clutter`) the clutter around the target car, kept clear of the scenario's
/// initial camera.
pub fn frame_look(scenario: &Scenario, options: &FrameOptions) -> Result<Look, RenderError> {
    let car = &scenario.target.model;
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    let paint = random_paint(&mut rng, None);
    let mut look = Look::random(&mut rng, paint);
    if options.clean {
        look = look.without_sensor_effects();
    } else {
        let mut camera_rng = ChaCha8Rng::seed_from_u64(mix2(options.seed, CAMERA_STREAM));
        look.camera = CameraEffects::random(&mut camera_rng);
        // the sensor's own noise replaces the look's additive 8-bit noise
        look.post.noise_sigma = 0.0;
    }
    if options.clutter {
        let footprint = scene_mesh(car, &look)?.car.footprint;
        let initial =
            scenario.target.world_from_car.inverse() * scenario.requested_initial_world_from_camera;
        let t = initial.translation.vector;
        let c = car.centroid();
        look.clutter = random_clutter(&mut rng, &footprint, [t.x, t.y], [c.x, c.y], 0.0);
    }
    Ok(look)
}

/// The scenario's target car and the vehicle's camera, ready to render frames.
pub struct FrameScene {
    car: CarModel,
    car_from_world: Pose,
    body_from_camera: Pose,
    look: Look,
    camera_id: u32,
    renderer: Renderer,
    poses: PoseHistory,
    compression: Option<H264Stream>,
}

/// The camera poses (`car_from_camera`) of the last two distinct frames, for the
/// camera's velocity.
#[derive(Clone, Copy, Debug, Default)]
struct PoseHistory {
    last: Option<(u64, Pose)>,
    before: Option<(u64, Pose)>,
}

impl PoseHistory {
    /// Records frame `sequence` at `pose`; returns the pose and sequence of the frame
    /// before it (a frame rendered again keeps its predecessor; a sequence that goes
    /// back starts the history anew).
    fn record(&mut self, sequence: u64, pose: Pose) -> Option<(u64, Pose)> {
        match self.last {
            Some((s, _)) if s == sequence => {}
            Some((s, _)) if s < sequence => self.before = self.last,
            _ => self.before = None,
        }
        self.last = Some((sequence, pose));
        self.before
    }
}

impl std::fmt::Debug for FrameScene {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FrameScene")
            .field("car", &self.car.name)
            .field("camera_id", &self.camera_id)
            .finish_non_exhaustive()
    }
}

impl FrameScene {
    /// The scene of `scenario`: its target car where the scenario puts it, its camera
    /// intrinsics and id, the vehicle's camera mount, a look drawn from `options.seed`.
    pub fn new(scenario: &Scenario, options: FrameOptions) -> Result<Self, FrameError> {
        let camera: CameraIntrinsics = scenario.camera.intrinsics;
        let layout_error = |source| FrameError::Layout {
            width_px: camera.width_px,
            height_px: camera.height_px,
            source,
        };
        let capacity = shm_schemas::FRAME_CAPACITY_BYTES as u64;
        if u64::from(camera.width_px) * u64::from(camera.height_px) * 3 > capacity {
            return Err(layout_error(CameraFrameError::TooLarge {
                width_px: camera.width_px,
                height_px: camera.height_px,
                stride_bytes: camera.width_px.saturating_mul(3),
            }));
        }
        let look = frame_look(scenario, &options)?;
        let renderer = Renderer::new(camera, options.supersampling)?;
        Ok(Self {
            car: scenario.target.model.clone(),
            car_from_world: scenario.target.world_from_car.inverse(),
            body_from_camera: scenario.vehicle.body_from_camera(),
            look,
            camera_id: scenario.camera.camera_id,
            renderer,
            poses: PoseHistory::default(),
            compression: None,
        })
    }

    /// Turns the H.264 round trip of [`FrameScene::render_into`]'s frames on (a stream
    /// at `settings`, frames in the order rendered) or off (`None`).
    pub fn set_compression(&mut self, settings: Option<H264Settings>) -> Result<(), FrameError> {
        let cam = *self.renderer.camera();
        self.compression = match settings {
            Some(s) => Some(H264Stream::new(
                cam.width_px as usize,
                cam.height_px as usize,
                &s,
            )?),
            None => None,
        };
        Ok(())
    }

    /// The camera's intrinsics.
    pub fn camera(&self) -> &CameraIntrinsics {
        self.renderer.camera()
    }

    /// The camera id written into every frame (the scenario's).
    pub fn camera_id(&self) -> u32 {
        self.camera_id
    }

    /// The car rendered, in its own frame.
    pub fn car(&self) -> &CarModel {
        &self.car
    }

    /// The camera pose in the car's frame (what the renderer takes) for a vehicle pose in
    /// the world (`world_from_body`, as `GroundTruthPose` carries it).
    pub fn car_from_camera(&self, world_from_body: &Pose) -> Pose {
        self.car_from_world * world_from_body * self.body_from_camera
    }

    /// The look of frame `sequence` of a still camera: the run's look with that frame's
    /// sensor-noise seed and drifted gains.
    pub fn look_for(&self, sequence: u64) -> Look {
        let mut look = self.look.clone();
        look.post.noise_seed = mix64(self.look.post.noise_seed ^ mix64(sequence));
        look.camera = look.camera.at_frame(sequence);
        look
    }

    /// The look of frame `sequence` at camera pose `pose` (car frame): [`Self::look_for`]
    /// with the motion blur of the camera's velocity since the previous frame rendered.
    fn moving_look(&mut self, sequence: u64, pose: &Pose) -> Look {
        let mut look = self.look_for(sequence);
        let previous = self.poses.record(sequence, *pose);
        if let Some((s0, p0)) = previous {
            let frames = sequence.saturating_sub(s0).max(1) as f64;
            let share = f64::from(look.camera.exposure_s) * FRAME_RATE_HZ / frames;
            look.camera.motion = CameraMotion::between(&p0, pose, share);
        }
        look
    }

    /// Renders frame `sequence` seen from `world_from_body` into `frame`: header (schema
    /// version, RGB8 layout of the camera's size, camera id, sequence, capture time; the
    /// publish time is left at the capture time for the publisher to set) and pixels.
    pub fn render_into(
        &mut self,
        world_from_body: &Pose,
        sequence: u64,
        capture_time_ns: u64,
        frame: &mut CameraFrame,
    ) -> Result<(), FrameError> {
        let cam = *self.renderer.camera();
        frame
            .set_rgb8_layout(cam.width_px, cam.height_px)
            .map_err(|source| FrameError::Layout {
                width_px: cam.width_px,
                height_px: cam.height_px,
                source,
            })?;
        frame.camera_id = self.camera_id;
        frame.sequence = sequence;
        frame.capture_time_ns = capture_time_ns;
        frame.publish_time_ns = capture_time_ns;
        let pose = self.car_from_camera(world_from_body);
        let look = self.moving_look(sequence, &pose);
        let scene = Scene {
            car: &self.car,
            world_from_camera: pose,
            look: &look,
        };
        self.renderer.render_into(&scene, frame.image_bytes_mut())?;
        if let Some(stream) = &mut self.compression {
            stream.round_trip(frame.image_bytes_mut())?;
        }
        Ok(())
    }

    /// Renders frame `sequence` with labels through [`Renderer::render`] (the path the data
    /// sets take), e.g. as the truth a transported frame is compared with: the same pixels
    /// as [`Self::render_into`] before its H.264 round trip.
    pub fn render(
        &mut self,
        world_from_body: &Pose,
        sequence: u64,
    ) -> Result<Rendered, RenderError> {
        let pose = self.car_from_camera(world_from_body);
        let look = self.moving_look(sequence, &pose);
        let scene = Scene {
            car: &self.car,
            world_from_camera: pose,
            look: &look,
        };
        self.renderer.render(&scene)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crossvs_world::scenario::ScenarioFile;

    const SCENARIO: &str = r#"
        [source]
        car = "sedan_compact"
        [target]
        car = "hatchback"
        position_m = [2.0, 1.0, 0.0]
        yaw_deg = 30
        [desired]
        azimuth_deg = 0
        elevation_deg = 10
        distance_m = 7
        [initial]
        azimuth_deg = 60
        elevation_deg = 10
        distance_m = 8
    "#;

    #[test]
    fn a_frame_rendered_in_place_equals_the_rendered_image() {
        let scenario = ScenarioFile::from_toml_str(SCENARIO, "t")
            .and_then(|f| f.resolve(std::path::Path::new(".")))
            .unwrap();
        let mut scene = FrameScene::new(
            &scenario,
            FrameOptions {
                seed: 4,
                supersampling: 1,
                ..FrameOptions::default()
            },
        )
        .unwrap();
        // the body pose whose camera is the scenario's initial camera
        let world_from_body =
            scenario.requested_initial_world_from_camera * scene.body_from_camera.inverse();
        let truth = scene.render(&world_from_body, 3).unwrap();
        let mut words = vec![0u64; std::mem::size_of::<CameraFrame>() / 8];
        let frame: &mut CameraFrame = shm_schemas::bytemuck::from_bytes_mut(
            shm_schemas::bytemuck::cast_slice_mut(&mut words),
        );
        scene.render_into(&world_from_body, 3, 77, frame).unwrap();
        assert_eq!(frame.validate(None), Ok(()));
        assert_eq!((frame.sequence, frame.capture_time_ns), (3, 77));
        assert_eq!((frame.width_px, frame.height_px), (856, 480));
        assert!(frame.image_bytes() == truth.image.data.as_slice());
        // the car is in view, where the world pose puts it
        assert!(
            truth.silhouette_area_px > 2_000.0,
            "{}",
            truth.silhouette_area_px
        );
        // another frame of the same pose differs only by its sensor noise (if any)
        assert_eq!(scene.look_for(3), scene.look_for(3));
        assert_ne!(
            scene.look_for(3).post.noise_seed,
            scene.look_for(4).post.noise_seed
        );
    }

    #[test]
    fn a_moving_camera_blurs_and_a_stream_compresses_deterministically() {
        let scenario = ScenarioFile::from_toml_str(SCENARIO, "t")
            .and_then(|f| f.resolve(std::path::Path::new(".")))
            .unwrap();
        let options = FrameOptions {
            seed: 4,
            supersampling: 1,
            ..FrameOptions::default()
        };
        let mut scene = FrameScene::new(&scenario, options).unwrap();
        // the drawn camera is not an ideal one
        assert!(scene.look.camera.noise.is_on() && scene.look.camera.exposure_s > 0.0);
        let start = scenario.requested_initial_world_from_camera * scene.body_from_camera.inverse();
        let step = |k: f64| {
            // 1 m/s sideways and 0.5 rad/s of yaw, 30 frames a second
            let t = firmware_core::nalgebra::Translation3::new(0.0, k / 30.0, 0.0);
            let r = firmware_core::nalgebra::UnitQuaternion::from_axis_angle(
                &firmware_core::nalgebra::Vector3::z_axis(),
                0.5 * k / 30.0,
            );
            Pose::from_parts(t, r) * start
        };
        let first = scene.render(&step(0.0), 10).unwrap();
        // no earlier frame: no motion, the first frame is what a still camera sees
        assert!(scene
            .moving_look(10, &scene.car_from_camera(&step(0.0)))
            .camera
            .motion
            .is_still());
        let second = scene.render(&step(1.0), 11).unwrap();
        let moving = scene.moving_look(11, &scene.car_from_camera(&step(1.0)));
        assert!(!moving.camera.motion.is_still());
        // the exposure's share of the frame interval, of the step between the frames
        let share = f64::from(scene.look.camera.exposure_s) * FRAME_RATE_HZ;
        let expected = 0.5 / 30.0 * share;
        let turned = moving.camera.motion.rotation_rad;
        let angle = f64::from(turned.iter().map(|v| v * v).sum::<f32>().sqrt());
        assert!(
            (angle - expected).abs() < 1e-3 * expected + 1e-7,
            "{angle} vs {expected}"
        );
        assert_ne!(first.image.data, second.image.data);
        // a second scene replays the same frames byte for byte, compressed or not
        let mut again = FrameScene::new(&scenario, options).unwrap();
        again.render(&step(0.0), 10).unwrap();
        assert_eq!(again.render(&step(1.0), 11).unwrap().image, second.image);
        let mut words = vec![0u64; std::mem::size_of::<CameraFrame>() / 8];
        let frame: &mut CameraFrame = shm_schemas::bytemuck::from_bytes_mut(
            shm_schemas::bytemuck::cast_slice_mut(&mut words),
        );
        let mut coded = Vec::new();
        for s in [&mut scene, &mut again] {
            s.set_compression(Some(H264Settings::default())).unwrap();
            s.render_into(&step(2.0), 12, 0, frame).unwrap();
            coded.push(frame.image_bytes().to_vec());
        }
        assert!(coded[0] == coded[1]);
        let raw = scene.render(&step(2.0), 12).unwrap().image.data;
        let quality = crate::h264::psnr(&raw, &coded[0]);
        assert!(quality > 25.0 && quality.is_finite(), "{quality}");
        // clean: the ideal camera
        let clean = FrameScene::new(
            &scenario,
            FrameOptions {
                clean: true,
                ..options
            },
        )
        .unwrap();
        assert!(clean.look.camera.is_ideal());
    }
}
