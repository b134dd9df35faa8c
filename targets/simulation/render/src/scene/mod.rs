//! What a rendered scene looks like apart from the car's shape: lighting, sky, ground,
//! paint and the other materials, clutter boxes and the sensor's post-processing; and how
//! each is drawn at random for a data set.
//!
//! Colours are linear RGB in `[0, 1]` (the image is gamma-encoded at the end).

use rand::Rng;

use crate::car_mesh::Footprint;
use crate::mesh::Mesh;

mod placement;
pub use placement::*;

/// A linear RGB colour.
pub type Rgb = [f32; 3];

/// sRGB-encoded `[0, 1]` to linear (the usual 2.2 power law).
pub fn srgb_to_linear(c: Rgb) -> Rgb {
    c.map(|v| v.clamp(0.0, 1.0).powf(2.2))
}

/// HSV (hue in degrees, saturation and value in `[0, 1]`, sRGB-encoded value) to linear
/// RGB.
pub fn hsv_to_linear(hue_deg: f32, saturation: f32, value: f32) -> Rgb {
    let h = hue_deg.rem_euclid(360.0) / 60.0;
    let c = value * saturation;
    let x = c * (1.0 - ((h % 2.0) - 1.0).abs());
    let (r, g, b) = match h as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = value - c;
    srgb_to_linear([r + m, g + m, b + m])
}

/// The kind of weather the light comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum LightingKind {
    /// A clear sun at any elevation (low suns cast long shadows), crisp shadows.
    Clear,
    /// A soft bright sky, a faint sun: faint, diffuse shadows.
    Overcast,
    /// A veiled sun and a pale sky, softened shadows and strong distance haze.
    Hazy,
}

/// Sun and sky light.
#[derive(Clone, Debug, PartialEq)]
pub struct Lighting {
    /// The weather the light comes from (for the record; the fields below define it).
    pub kind: LightingKind,
    /// Unit vector towards the sun, world frame (z up).
    pub sun_dir: [f64; 3],
    /// Sun irradiance colour (a white surface facing the sun gets this much plus ambient).
    pub sun: Rgb,
    /// Ambient (sky) light.
    pub ambient: Rgb,
    /// Overall exposure factor.
    pub exposure: f32,
    /// Spread of the shadow map's soft filter, metres (0 = as sharp as its texels allow).
    pub shadow_softness_m: f32,
}

/// The sky dome.
#[derive(Clone, Debug, PartialEq)]
pub struct Sky {
    /// Colour straight up.
    pub zenith: Rgb,
    /// Colour at the horizon (also the haze colour of the ground).
    pub horizon: Rgb,
    /// Cloud cover in `[0, 1]`.
    pub clouds: f32,
    /// Cloud colour.
    pub cloud_colour: Rgb,
    /// Texels per unit of the cloud plane (larger = smaller clouds).
    pub cloud_scale: f32,
    /// Distant skyline (trees, buildings): tangent of its elevation per azimuth bin.
    pub skyline: Vec<f32>,
    /// Skyline colour.
    pub skyline_colour: Rgb,
}

/// What the ground is covered with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum GroundKind {
    /// Dark fine-grained asphalt with aggregate specks.
    Asphalt,
    /// Concrete slabs with joints.
    Concrete,
    /// Grass: blades, clumps and dry patches.
    Grass,
    /// Gravel or dirt: stones of a few centimetres.
    Gravel,
    /// Block paving in running bond, each block its own shade.
    Paving,
}

/// What is painted on the ground.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum MarkingKind {
    /// Nothing.
    None,
    /// Parking bays: separators along the markings' u axis every `spacing_m` across,
    /// `length_m` long, back to back in double rows with a back line, a 6 m aisle between
    /// double rows.
    Bays,
    /// One solid line along u at v = 0.
    Line,
    /// A dashed line along u at v = 0: dashes `length_m` long, gaps `spacing_m`.
    Dashes,
}

/// Painted markings in their own frame on the ground (u along the heading, v to its left).
#[derive(Clone, Debug, PartialEq)]
pub struct Markings {
    /// Kind.
    pub kind: MarkingKind,
    /// Heading of the u axis from world x, radians.
    pub yaw_rad: f32,
    /// World x, y of the frame's origin, metres.
    pub origin: [f32; 2],
    /// Bay width, or the gap between dashes, metres.
    pub spacing_m: f32,
    /// Bay length, or the length of a dash, metres.
    pub length_m: f32,
    /// Line width, metres.
    pub width_m: f32,
    /// Paint colour.
    pub colour: Rgb,
    /// Wear in `[0, 1]` (worn paint shows the ground through).
    pub wear: f32,
    /// Half extents of the painted area along u and v about `origin`, metres (a car
    /// park's size).
    pub extent_m: [f32; 2],
}

/// The ground plane `z = 0`.
#[derive(Clone, Debug, PartialEq)]
pub struct Ground {
    /// Kind (picks the pattern; the fields below define the look).
    pub kind: GroundKind,
    /// Colour of the large-scale patches (mixed with `alt`).
    pub base: Rgb,
    /// Second patch colour.
    pub alt: Rgb,
    /// Fine-grain contrast.
    pub contrast: f32,
    /// Metres per texel of the fine grain.
    pub fine_m: f32,
    /// Metres per texel of the patches.
    pub coarse_m: f32,
    /// Slab size of concrete joints, metres (0 = none).
    pub tiles_m: f32,
    /// Paving block length and width, metres (paving only).
    pub block_m: [f32; 2],
    /// Size of a stone, speck or blade cell, metres.
    pub grain_m: f32,
    /// Contrast of the stones, specks or blocks.
    pub grain_contrast: f32,
    /// Painted markings.
    pub markings: Markings,
    /// Heading of the texture, radians.
    pub yaw_rad: f32,
    /// Texture offset, metres.
    pub offset: [f32; 2],
    /// Distance at which the haze reaches 63 %, metres.
    pub haze_m: f32,
}

/// Albedos and responses of the car's materials.
#[derive(Clone, Debug, PartialEq)]
pub struct Palette {
    /// Body paint.
    pub paint: Rgb,
    /// Paint texture noise amplitude (relative).
    pub paint_noise: f32,
    /// Paint gloss in `[0, 1]` (specular and reflection strength).
    pub paint_gloss: f32,
    /// Black plastic.
    pub trim: Rgb,
    /// Glass body colour (seen through it).
    pub glass: Rgb,
    /// Tyres.
    pub tyre: Rgb,
    /// Rims.
    pub rim: Rgb,
    /// Headlight lens.
    pub head: Rgb,
    /// Tail light lens.
    pub tail: Rgb,
    /// Underbody.
    pub underbody: Rgb,
}

/// What a piece of clutter is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum ClutterKind {
    /// A plain box (crates, cabinets, low walls).
    Box,
    /// A building: a block with rows of windows (`colours[1]`).
    Building,
    /// A tree: trunk (`colours[1]`) and a low-poly crown (`colours[0]`) as wide as `size`.
    Tree,
    /// A wheelie bin or litter bin: an eight-sided drum.
    Bin,
    /// A post or bollard.
    Post,
    /// A standing person: legs (`colours[1]`), torso (`colours[0]`), head (`colours[2]`).
    Person,
    /// A kerb: a long low stone edge beside the car.
    Kerb,
}

/// A piece of clutter standing on the ground; its mesh fits in the box
/// `centre, yaw_rad, size`.
#[derive(Clone, Debug, PartialEq)]
pub struct ClutterBox {
    /// Centre on the ground, world x and y, metres.
    pub centre: [f64; 2],
    /// Heading, radians.
    pub yaw_rad: f64,
    /// Length, width, height, metres.
    pub size: [f64; 3],
    /// Albedo of the main part.
    pub colour: Rgb,
    /// What it is.
    pub kind: ClutterKind,
    /// Albedos of the second and third parts (windows, trunk, legs, head).
    pub colours: [Rgb; 2],
}

/// Another car parked in the scene (never labelled as the target; its own labels come from
/// [`crate::Renderer::distractor_labels`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Distractor {
    /// Its shape.
    pub model: crossvs_world::cars::CarModel,
    /// Where its car-frame origin stands, world x and y, metres.
    pub centre: [f64; 2],
    /// Heading of its +x, radians.
    pub yaw_rad: f64,
    /// Body paint.
    pub paint: Rgb,
}

impl Distractor {
    /// World from the distractor's car frame: a yaw and a ground-plane offset.
    pub fn pose(&self) -> firmware_core::nalgebra::Isometry3<f64> {
        use firmware_core::nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
        Isometry3::from_parts(
            Translation3::new(self.centre[0], self.centre[1], 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.yaw_rad),
        )
    }

    /// A point of the distractor's car frame in the world.
    pub fn transform(
        &self,
        p: &firmware_core::nalgebra::Point3<f64>,
    ) -> firmware_core::nalgebra::Point3<f64> {
        self.pose().transform_point(p)
    }

    /// Its footprint on the ground (with a margin for the mirrors and the mesh's
    /// overhangs).
    pub fn rect(&self) -> GroundRect {
        let d = &self.model.dimensions;
        GroundRect {
            centre: self.centre,
            yaw_rad: self.yaw_rad,
            half: [0.5 * d.length_m + 0.3, 0.5 * d.width_m + 0.2],
        }
    }
}

/// An oriented rectangle on the ground.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroundRect {
    /// Centre, world x and y, metres.
    pub centre: [f64; 2],
    /// Heading of the first half-extent's axis, radians.
    pub yaw_rad: f64,
    /// Half extents, metres.
    pub half: [f64; 2],
}

impl GroundRect {
    /// The rectangle of a footprint at the world origin.
    pub fn of_footprint(fp: &Footprint) -> Self {
        Self {
            centre: [0.5 * (fp.x_min + fp.x_max), 0.0],
            yaw_rad: 0.0,
            half: [0.5 * (fp.x_max - fp.x_min), fp.half_width],
        }
    }

    /// Distance from point `p` to the rectangle (0 inside).
    pub fn distance_to(&self, p: [f64; 2]) -> f64 {
        let (s, c) = self.yaw_rad.sin_cos();
        let (dx, dy) = (p[0] - self.centre[0], p[1] - self.centre[1]);
        let (lx, ly) = (c * dx + s * dy, -s * dx + c * dy);
        let ex = (lx.abs() - self.half[0]).max(0.0);
        let ey = (ly.abs() - self.half[1]).max(0.0);
        ex.hypot(ey)
    }

    /// The corners, in order around it.
    pub fn corners(&self) -> [[f64; 2]; 4] {
        let (s, c) = self.yaw_rad.sin_cos();
        [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)].map(|(a, b)| {
            let (lx, ly) = (a * self.half[0], b * self.half[1]);
            [
                self.centre[0] + c * lx - s * ly,
                self.centre[1] + s * lx + c * ly,
            ]
        })
    }

    /// Whether the two rectangles, each grown by `margin / 2`, overlap (separating axes).
    pub fn overlaps(&self, other: &GroundRect, margin: f64) -> bool {
        let axes = |r: &GroundRect| {
            let (s, c) = r.yaw_rad.sin_cos();
            [[c, s], [-s, c]]
        };
        let project = |r: &GroundRect, ax: [f64; 2]| {
            let (s, c) = r.yaw_rad.sin_cos();
            let centre = r.centre[0] * ax[0] + r.centre[1] * ax[1];
            let reach = r.half[0] * (c * ax[0] + s * ax[1]).abs()
                + r.half[1] * (-s * ax[0] + c * ax[1]).abs();
            (centre - reach, centre + reach)
        };
        for ax in axes(self).into_iter().chain(axes(other)) {
            let (a0, a1) = project(self, ax);
            let (b0, b1) = project(other, ax);
            if a1 + margin < b0 || b1 + margin < a0 {
                return false;
            }
        }
        true
    }
}

impl ClutterBox {
    /// Its footprint on the ground.
    pub fn rect(&self) -> GroundRect {
        GroundRect {
            centre: self.centre,
            yaw_rad: self.yaw_rad,
            half: [0.5 * self.size[0], 0.5 * self.size[1]],
        }
    }
}

/// What the sensor does to the image.
#[derive(Clone, Debug, PartialEq)]
pub struct PostFx {
    /// Gaussian blur sigma, output pixels (0 = none).
    pub blur_sigma_px: f32,
    /// Sensor noise sigma, 8-bit levels (0 = none).
    pub noise_sigma: f32,
    /// White-balance gains per channel.
    pub gain: Rgb,
    /// Seed of the sensor noise.
    pub noise_seed: u64,
}

/// Everything about a scene but the car's shape and the camera.
#[derive(Clone, Debug, PartialEq)]
pub struct Look {
    /// Lighting.
    pub lighting: Lighting,
    /// Sky.
    pub sky: Sky,
    /// Ground.
    pub ground: Ground,
    /// Car materials.
    pub palette: Palette,
    /// Clutter: boxes, buildings, trees, bins, posts, people, kerbs.
    pub clutter: Vec<ClutterBox>,
    /// Other parked cars (drawn after the look, beside the target and the camera; see
    /// [`random_distractors`]).
    pub distractors: Vec<Distractor>,
    /// Sensor effects.
    pub post: PostFx,
    /// Offset of the paint texture, texels.
    pub paint_offset: [f32; 2],
    /// The camera's own effects (sensor noise, drift, defocus, motion blur); an ideal
    /// camera unless the caller draws them ([`crate::sensor::CameraEffects::random`]).
    pub camera: crate::sensor::CameraEffects,
}

fn u<R: Rng>(rng: &mut R, lo: f32, hi: f32) -> f32 {
    lo + (hi - lo) * rng.random::<f32>()
}

fn u64r<R: Rng>(rng: &mut R, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

fn scale(c: Rgb, k: f32) -> Rgb {
    c.map(|v| v * k)
}

impl Look {
    /// A random look with the given paint colour and no clutter.
    pub fn random<R: Rng>(rng: &mut R, paint: Rgb) -> Self {
        let kind = match rng.random_range(0..20) {
            0..=10 => LightingKind::Clear,
            11..=15 => LightingKind::Overcast,
            _ => LightingKind::Hazy,
        };
        let sun_az = u64r(rng, 0.0, std::f64::consts::TAU);
        // a third of the clear suns low (long shadows, warm light)
        let sun_el_deg = match kind {
            LightingKind::Clear if rng.random::<f32>() < 0.33 => u64r(rng, 6.0, 20.0),
            LightingKind::Clear => u64r(rng, 20.0, 75.0),
            _ => u64r(rng, 15.0, 70.0),
        };
        let sun_el = sun_el_deg.to_radians();
        let sun_dir = [
            sun_el.cos() * sun_az.cos(),
            sun_el.cos() * sun_az.sin(),
            sun_el.sin(),
        ];
        // a low sun is warmer (longer path through the air)
        let low = (1.0 - (sun_el_deg as f32 - 6.0) / 24.0).clamp(0.0, 1.0);
        let warm = u(rng, 0.85, 1.0) * (1.0 - 0.3 * low);
        // sky light as a share of the sun's on level ground: clear skies give dark
        // shadows, hazy skies paler ones, an overcast sky almost no sun at all
        let sz = (sun_el.sin() as f32).max(0.45);
        let (sun_k, amb_k, softness) = match kind {
            LightingKind::Clear => (1.0, u(rng, 0.2, 0.45) * sz, 0.0),
            LightingKind::Overcast => (u(rng, 0.03, 0.15), u(rng, 0.6, 0.9), u(rng, 0.25, 0.5)),
            LightingKind::Hazy => (1.0, u(rng, 0.6, 1.1) * sz, u(rng, 0.05, 0.15)),
        };
        // the camera's auto-exposure: a level grey surface in the sun gets about the same
        // light whatever the weather and the sun's height
        let level = u(rng, 0.75, 1.15) / (sun_k * sz + amb_k);
        let (sun_k, amb_k) = (sun_k * level, amb_k * level);
        let sky_tint = [u(rng, 0.8, 0.95), u(rng, 0.9, 1.0), 1.0];
        let lighting = Lighting {
            kind,
            sun_dir,
            sun: scale([1.0, 0.45 + 0.55 * warm, warm * warm], sun_k),
            ambient: scale(sky_tint, amb_k),
            exposure: u(rng, 0.8, 1.25),
            shadow_softness_m: softness,
        };
        let (zenith, horizon) = match kind {
            LightingKind::Overcast => {
                let g = u(rng, 0.35, 0.65);
                (
                    scale([0.95, 0.97, 1.0], g),
                    scale([1.0, 1.0, 1.0], g * u(rng, 1.05, 1.3)),
                )
            }
            LightingKind::Hazy => {
                let g = u(rng, 0.45, 0.75);
                (
                    [g * u(rng, 0.55, 0.7), g * u(rng, 0.65, 0.8), g],
                    [
                        g * u(rng, 0.9, 1.0),
                        g * u(rng, 0.9, 1.0),
                        g * u(rng, 0.9, 1.0),
                    ],
                )
            }
            LightingKind::Clear => (
                [u(rng, 0.04, 0.2), u(rng, 0.12, 0.35), u(rng, 0.45, 0.9)],
                [
                    u(rng, 0.45, 0.75) * (1.0 + 0.2 * low),
                    u(rng, 0.55, 0.8),
                    u(rng, 0.7, 0.9) * (1.0 - 0.2 * low),
                ],
            ),
        };
        let mut skyline = vec![0.0f32; 256];
        let mut i = 0;
        while i < skyline.len() {
            let w = rng.random_range(2..14);
            let h = if rng.random::<f32>() < 0.3 {
                0.0
            } else {
                u(rng, 0.005, 0.09)
            };
            let jag = rng.random::<bool>();
            for k in 0..w {
                if i + k < skyline.len() {
                    let bump = if jag { u(rng, 0.8, 1.1) } else { 1.0 };
                    skyline[i + k] = h * bump;
                }
            }
            i += w;
        }
        let sky = Sky {
            zenith,
            horizon,
            clouds: match kind {
                LightingKind::Clear => u(rng, 0.0, 0.7),
                LightingKind::Hazy => u(rng, 0.0, 0.3),
                LightingKind::Overcast => 0.0,
            },
            cloud_colour: scale([1.0, 1.0, 1.0], u(rng, 0.6, 0.95)),
            cloud_scale: u(rng, 20.0, 80.0),
            skyline,
            skyline_colour: [u(rng, 0.02, 0.1), u(rng, 0.03, 0.12), u(rng, 0.02, 0.1)],
        };
        let mut ground = random_ground(rng);
        if kind == LightingKind::Hazy {
            ground.haze_m = u(rng, 30.0, 90.0);
        }
        let rim = match rng.random_range(0..3) {
            0 => scale([1.0, 1.0, 1.0], u(rng, 0.3, 0.6)),
            1 => scale([1.0, 1.0, 1.0], u(rng, 0.03, 0.1)),
            _ => scale(paint, u(rng, 0.6, 1.0)),
        };
        let palette = Palette {
            paint,
            paint_noise: u(rng, 0.0, 0.12),
            paint_gloss: u(rng, 0.1, 0.7),
            trim: scale([1.0, 1.0, 1.0], u(rng, 0.015, 0.05)),
            glass: [u(rng, 0.01, 0.03), u(rng, 0.015, 0.04), u(rng, 0.02, 0.05)],
            tyre: scale([1.0, 1.0, 1.0], u(rng, 0.015, 0.035)),
            rim,
            head: [u(rng, 0.7, 0.95), u(rng, 0.72, 0.95), u(rng, 0.75, 1.0)],
            tail: [u(rng, 0.3, 0.6), u(rng, 0.005, 0.03), u(rng, 0.005, 0.03)],
            underbody: scale([1.0, 1.0, 1.0], u(rng, 0.01, 0.03)),
        };
        let post = PostFx {
            blur_sigma_px: if rng.random::<f32>() < 0.4 {
                u(rng, 0.3, 1.0)
            } else {
                0.0
            },
            // most images without noise: it is cheap to add in training, and noisy PNGs
            // are two to three times larger
            noise_sigma: if rng.random::<f32>() < 0.3 {
                u(rng, 0.5, 2.5)
            } else {
                0.0
            },
            gain: [u(rng, 0.93, 1.07), u(rng, 0.95, 1.05), u(rng, 0.93, 1.07)],
            noise_seed: rng.random(),
        };
        Self {
            lighting,
            sky,
            ground,
            palette,
            clutter: Vec::new(),
            distractors: Vec::new(),
            post,
            paint_offset: [u(rng, 0.0, 256.0), u(rng, 0.0, 256.0)],
            camera: crate::sensor::CameraEffects::IDEAL,
        }
    }

    /// The albedo of clutter material code `code` (`4 * index + part`, see
    /// [`clutter_mesh`]).
    pub fn clutter_albedo(&self, code: u16) -> Rgb {
        match self.clutter.get(code as usize / 4) {
            Some(b) => match code % 4 {
                0 => b.colour,
                k => b.colours[(k as usize - 1).min(1)],
            },
            None => [0.2, 0.2, 0.2],
        }
    }

    /// The paint of distractor `index`.
    pub fn distractor_paint(&self, index: u8) -> Rgb {
        self.distractors
            .get(index as usize)
            .map_or(self.palette.paint, |d| d.paint)
    }

    /// The same look without sensor blur and noise (for pictures to look at).
    pub fn without_sensor_effects(mut self) -> Self {
        self.post.blur_sigma_px = 0.0;
        self.post.noise_sigma = 0.0;
        self
    }
}

fn random_ground<R: Rng>(rng: &mut R) -> Ground {
    let kind = match rng.random_range(0..20) {
        0..=6 => GroundKind::Asphalt,
        7..=8 => GroundKind::Concrete,
        9..=12 => GroundKind::Grass,
        13..=15 => GroundKind::Gravel,
        _ => GroundKind::Paving,
    };
    let grey = |rng: &mut R, lo: f32, hi: f32| {
        let g = u(rng, lo, hi);
        [g * u(rng, 0.95, 1.05), g, g * u(rng, 0.95, 1.08)]
    };
    // (base, alt, fine contrast, fine texel, patch texel, grain cell, grain contrast)
    let (base, alt, contrast, fine_m, coarse_m, grain_m, grain_contrast) = match kind {
        GroundKind::Asphalt => {
            let b = grey(rng, 0.03, 0.12);
            (
                b,
                scale(b, u(rng, 0.7, 1.3)),
                u(rng, 0.15, 0.35),
                0.02,
                u(rng, 0.3, 1.5),
                u(rng, 0.006, 0.012),
                u(rng, 0.2, 0.5),
            )
        }
        GroundKind::Concrete => {
            let b = grey(rng, 0.12, 0.35);
            (
                b,
                scale(b, u(rng, 0.8, 1.15)),
                u(rng, 0.1, 0.25),
                0.03,
                u(rng, 0.5, 2.0),
                u(rng, 0.005, 0.01),
                u(rng, 0.05, 0.15),
            )
        }
        GroundKind::Grass => (
            [u(rng, 0.02, 0.07), u(rng, 0.06, 0.16), u(rng, 0.01, 0.04)],
            // dry patches
            [u(rng, 0.08, 0.18), u(rng, 0.08, 0.15), u(rng, 0.02, 0.05)],
            u(rng, 0.3, 0.6),
            0.05,
            u(rng, 0.8, 4.0),
            u(rng, 0.006, 0.012),
            u(rng, 0.5, 0.9),
        ),
        GroundKind::Gravel => (
            [u(rng, 0.1, 0.25), u(rng, 0.07, 0.17), u(rng, 0.04, 0.1)],
            grey(rng, 0.08, 0.2),
            u(rng, 0.2, 0.4),
            0.05,
            u(rng, 0.4, 2.0),
            u(rng, 0.015, 0.04),
            u(rng, 0.5, 0.9),
        ),
        GroundKind::Paving => {
            let b = match rng.random_range(0..3) {
                0 => grey(rng, 0.1, 0.3),
                1 => [u(rng, 0.15, 0.3), u(rng, 0.06, 0.12), u(rng, 0.04, 0.08)],
                _ => grey(rng, 0.04, 0.09),
            };
            (
                b,
                scale(b, u(rng, 0.85, 1.15)),
                u(rng, 0.1, 0.25),
                0.02,
                u(rng, 0.5, 2.0),
                0.0,
                u(rng, 0.05, 0.2),
            )
        }
    };
    let tiles_m = if kind == GroundKind::Concrete {
        u(rng, 0.6, 3.0)
    } else {
        0.0
    };
    let block_m = match rng.random_range(0..3) {
        0 => [0.2, 0.1],
        1 => [0.2, 0.2],
        _ => [u(rng, 0.3, 0.6), u(rng, 0.2, 0.3)],
    };
    let paintable = matches!(
        kind,
        GroundKind::Asphalt | GroundKind::Concrete | GroundKind::Paving
    );
    let marking_kind = if !paintable {
        MarkingKind::None
    } else {
        match rng.random_range(0..10) {
            0..=4 => MarkingKind::Bays,
            5..=6 => MarkingKind::Line,
            7 => MarkingKind::Dashes,
            _ => MarkingKind::None,
        }
    };
    let colour = if rng.random::<f32>() < 0.75 {
        scale([1.0, 1.0, 1.0], u(rng, 0.4, 0.75))
    } else {
        [u(rng, 0.5, 0.7), u(rng, 0.4, 0.55), u(rng, 0.02, 0.08)]
    };
    // the markings follow the car (at the origin, heading +x): bays around it, lines
    // beside it, with a little misalignment
    let heading = if rng.random::<bool>() {
        0.0
    } else {
        std::f32::consts::PI
    } + u(rng, -0.06, 0.06);
    let (spacing_m, length_m, origin) = match marking_kind {
        MarkingKind::Bays => {
            let (w, l) = (u(rng, 2.3, 2.8), u(rng, 4.8, 5.5));
            // the car inside a bay: its centre about mid-bay
            let (cu, cv) = (0.5 * l + u(rng, -0.4, 0.4), 0.5 * w + u(rng, -0.25, 0.25));
            let (s, c) = heading.sin_cos();
            (w, l, [-(c * cu - s * cv), -(s * cu + c * cv)])
        }
        _ => {
            let side = if rng.random::<bool>() { 1.0 } else { -1.0 };
            let off = side * u(rng, 1.4, 4.0);
            let (s, c) = heading.sin_cos();
            (u(rng, 3.0, 6.0), u(rng, 1.0, 3.0), [-s * off, c * off])
        }
    };
    let markings = Markings {
        kind: marking_kind,
        yaw_rad: heading,
        origin,
        spacing_m,
        length_m,
        width_m: u(rng, 0.08, 0.15),
        colour,
        wear: u(rng, 0.0, 0.6),
        extent_m: [u(rng, 8.0, 40.0), u(rng, 6.0, 30.0)],
    };
    Ground {
        kind,
        base,
        alt,
        contrast,
        fine_m,
        coarse_m,
        tiles_m,
        block_m,
        grain_m,
        grain_contrast,
        markings,
        yaw_rad: u(rng, 0.0, std::f32::consts::TAU),
        offset: [u(rng, -50.0, 50.0), u(rng, -50.0, 50.0)],
        haze_m: u(rng, 60.0, 400.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn colours_convert() {
        let red = hsv_to_linear(0.0, 1.0, 1.0);
        assert!((red[0] - 1.0).abs() < 1e-6 && red[1] == 0.0 && red[2] == 0.0);
        let grey = hsv_to_linear(200.0, 0.0, 0.5);
        assert!((grey[0] - grey[2]).abs() < 1e-6 && (grey[0] - 0.5f32.powf(2.2)).abs() < 1e-6);
        let blue = hsv_to_linear(240.0, 1.0, 1.0);
        assert!(blue[2] > 0.99 && blue[0] < 1e-6);
    }

    #[test]
    fn clutter_keeps_its_distances() {
        let fp = Footprint {
            x_min: -2.3,
            x_max: 2.3,
            half_width: 0.9,
            height: 1.45,
        };
        for seed in 0..50 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let cam = [6.0, 3.0];
            for b in random_clutter(&mut rng, &fp, cam, [0.0, 0.0], 1.0) {
                let r = 0.5 * b.size[0].hypot(b.size[1]);
                assert!(b.rect().distance_to(cam) > CAMERA_CLEARANCE_M);
                let inside_x = b.centre[0].abs() < fp.x_max + r + CAR_CLEARANCE_M;
                let inside_y = b.centre[1].abs() < fp.half_width + r + CAR_CLEARANCE_M;
                assert!(
                    !(inside_x
                        && inside_y
                        && b.centre[0].abs() < fp.x_max
                        && b.centre[1].abs() < fp.half_width)
                );
            }
        }
    }
}
