//! What a rendered scene looks like apart from the car's shape: lighting, sky, ground,
//! paint and the other materials, clutter boxes and the sensor's post-processing; and how
//! each is drawn at random for a data set.
//!
//! Colours are linear RGB in `[0, 1]` (the image is gamma-encoded at the end).

use rand::Rng;

use super::car_mesh::Footprint;
use super::mesh::{Material, Mesh};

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

/// Sun and sky light.
#[derive(Clone, Debug, PartialEq)]
pub struct Lighting {
    /// Unit vector towards the sun, world frame (z up).
    pub sun_dir: [f64; 3],
    /// Sun irradiance colour (a white surface facing the sun gets this much plus ambient).
    pub sun: Rgb,
    /// Ambient (sky) light.
    pub ambient: Rgb,
    /// Overall exposure factor.
    pub exposure: f32,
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
    /// Dark fine-grained asphalt, maybe with parking lines.
    Asphalt,
    /// Concrete slabs with joints.
    Concrete,
    /// Grass.
    Grass,
    /// Gravel or dirt.
    Gravel,
}

/// The ground plane `z = 0`.
#[derive(Clone, Debug, PartialEq)]
pub struct Ground {
    /// Kind (for the record; the fields below define the look).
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
    /// Slab size of joints, metres (0 = none).
    pub tiles_m: f32,
    /// Spacing of painted lines, metres (0 = none).
    pub stripes_m: f32,
    /// Line colour.
    pub line_colour: Rgb,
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

/// A box standing on the ground.
#[derive(Clone, Debug, PartialEq)]
pub struct ClutterBox {
    /// Centre on the ground, world x and y, metres.
    pub centre: [f64; 2],
    /// Heading, radians.
    pub yaw_rad: f64,
    /// Length, width, height, metres.
    pub size: [f64; 3],
    /// Albedo.
    pub colour: Rgb,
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
    /// Clutter boxes.
    pub clutter: Vec<ClutterBox>,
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
        let overcast = rng.random::<f32>() < 0.25;
        let sun_az = u64r(rng, 0.0, std::f64::consts::TAU);
        let sun_el = u64r(rng, 15.0, 75.0).to_radians();
        let sun_dir = [
            sun_el.cos() * sun_az.cos(),
            sun_el.cos() * sun_az.sin(),
            sun_el.sin(),
        ];
        let warm = u(rng, 0.85, 1.0);
        let (sun_k, amb_k) = if overcast {
            (u(rng, 0.05, 0.25), u(rng, 0.55, 0.85))
        } else {
            (u(rng, 0.55, 1.05), u(rng, 0.18, 0.45))
        };
        let sky_tint = [u(rng, 0.8, 0.95), u(rng, 0.9, 1.0), 1.0];
        let lighting = Lighting {
            sun_dir,
            sun: scale([1.0, 0.5 + 0.5 * warm, warm], sun_k),
            ambient: scale(sky_tint, amb_k),
            exposure: u(rng, 0.8, 1.25),
        };
        let (zenith, horizon) = if overcast {
            let g = u(rng, 0.35, 0.65);
            (
                scale([0.95, 0.97, 1.0], g),
                scale([1.0, 1.0, 1.0], g * u(rng, 1.05, 1.3)),
            )
        } else {
            (
                [u(rng, 0.04, 0.2), u(rng, 0.12, 0.35), u(rng, 0.45, 0.9)],
                [u(rng, 0.45, 0.75), u(rng, 0.55, 0.8), u(rng, 0.7, 0.9)],
            )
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
            clouds: if overcast { 0.0 } else { u(rng, 0.0, 0.7) },
            cloud_colour: scale([1.0, 1.0, 1.0], u(rng, 0.6, 0.95)),
            cloud_scale: u(rng, 20.0, 80.0),
            skyline,
            skyline_colour: [u(rng, 0.02, 0.1), u(rng, 0.03, 0.12), u(rng, 0.02, 0.1)],
        };
        let ground = random_ground(rng);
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
            post,
            paint_offset: [u(rng, 0.0, 256.0), u(rng, 0.0, 256.0)],
            camera: crate::sensor::CameraEffects::IDEAL,
        }
    }

    /// The same look without sensor blur and noise (for pictures to look at).
    pub fn without_sensor_effects(mut self) -> Self {
        self.post.blur_sigma_px = 0.0;
        self.post.noise_sigma = 0.0;
        self
    }
}

fn random_ground<R: Rng>(rng: &mut R) -> Ground {
    let kind = match rng.random_range(0..10) {
        0..=3 => GroundKind::Asphalt,
        4..=5 => GroundKind::Concrete,
        6..=7 => GroundKind::Grass,
        _ => GroundKind::Gravel,
    };
    let grey = |rng: &mut R, lo: f32, hi: f32| {
        let g = u(rng, lo, hi);
        [g * u(rng, 0.95, 1.05), g, g * u(rng, 0.95, 1.08)]
    };
    let (base, alt, contrast, fine_m, coarse_m) = match kind {
        GroundKind::Asphalt => {
            let b = grey(rng, 0.03, 0.12);
            (
                b,
                scale(b, u(rng, 0.7, 1.3)),
                u(rng, 0.2, 0.5),
                0.02,
                u(rng, 0.3, 1.0),
            )
        }
        GroundKind::Concrete => {
            let b = grey(rng, 0.12, 0.35);
            (
                b,
                scale(b, u(rng, 0.8, 1.15)),
                u(rng, 0.15, 0.35),
                0.03,
                u(rng, 0.5, 2.0),
            )
        }
        GroundKind::Grass => (
            [u(rng, 0.02, 0.07), u(rng, 0.06, 0.16), u(rng, 0.01, 0.04)],
            [u(rng, 0.05, 0.12), u(rng, 0.07, 0.15), u(rng, 0.02, 0.05)],
            u(rng, 0.4, 0.7),
            0.03,
            u(rng, 0.5, 3.0),
        ),
        GroundKind::Gravel => (
            [u(rng, 0.1, 0.25), u(rng, 0.07, 0.17), u(rng, 0.04, 0.1)],
            grey(rng, 0.08, 0.2),
            u(rng, 0.3, 0.6),
            0.025,
            u(rng, 0.4, 2.0),
        ),
    };
    let tiles_m = if kind == GroundKind::Concrete {
        u(rng, 0.6, 3.0)
    } else {
        0.0
    };
    let stripes_m = if kind == GroundKind::Asphalt && rng.random::<f32>() < 0.5 {
        u(rng, 2.3, 3.0)
    } else {
        0.0
    };
    let line_colour = if rng.random::<f32>() < 0.7 {
        scale([1.0, 1.0, 1.0], u(rng, 0.4, 0.7))
    } else {
        [u(rng, 0.5, 0.7), u(rng, 0.4, 0.55), u(rng, 0.02, 0.08)]
    };
    Ground {
        kind,
        base,
        alt,
        contrast,
        fine_m,
        coarse_m,
        tiles_m,
        stripes_m,
        line_colour,
        yaw_rad: u(rng, 0.0, std::f32::consts::TAU),
        offset: [u(rng, -50.0, 50.0), u(rng, -50.0, 50.0)],
        haze_m: u(rng, 60.0, 400.0),
    }
}

/// Clearance kept between any clutter box and the camera, metres (horizontal).
pub const CAMERA_CLEARANCE_M: f64 = 1.5;
/// Clearance kept between any clutter box and the car's footprint, metres.
pub const CAR_CLEARANCE_M: f64 = 0.4;

/// Random clutter: some boxes scattered 4-25 m around the car and, with probability
/// `occluder_probability`, one or two low boxes between the camera and the car that may
/// hide part of it. No box comes within [`CAR_CLEARANCE_M`] of the car or
/// [`CAMERA_CLEARANCE_M`] of the camera.
pub fn random_clutter<R: Rng>(
    rng: &mut R,
    footprint: &Footprint,
    camera_xy: [f64; 2],
    target_xy: [f64; 2],
    occluder_probability: f64,
) -> Vec<ClutterBox> {
    let mut boxes = Vec::new();
    let colour = |rng: &mut R| -> Rgb {
        hsv_to_linear(u(rng, 0.0, 360.0), u(rng, 0.0, 0.5), u(rng, 0.15, 0.8))
    };
    let fits = |b: &ClutterBox| -> bool {
        let r = 0.5 * (b.size[0].hypot(b.size[1]));
        let [x, y] = b.centre;
        let dx = (x.clamp(footprint.x_min, footprint.x_max) - x).abs();
        let dy = (y.clamp(-footprint.half_width, footprint.half_width) - y).abs();
        let to_car = dx.hypot(dy) - r;
        let to_cam = (x - camera_xy[0]).hypot(y - camera_xy[1]) - r;
        to_car > CAR_CLEARANCE_M && to_cam > CAMERA_CLEARANCE_M
    };
    let n = rng.random_range(0..10);
    for _ in 0..n {
        let a = u64r(rng, 0.0, std::f64::consts::TAU);
        let dist = u64r(rng, 4.0, 25.0);
        let pole = rng.random::<f32>() < 0.25;
        let size = if pole {
            let t = u64r(rng, 0.08, 0.25);
            [t, t, u64r(rng, 1.5, 4.0)]
        } else {
            [
                u64r(rng, 0.3, 3.0),
                u64r(rng, 0.3, 2.0),
                u64r(rng, 0.3, 2.5),
            ]
        };
        let b = ClutterBox {
            centre: [target_xy[0] + dist * a.cos(), target_xy[1] + dist * a.sin()],
            yaw_rad: u64r(rng, 0.0, std::f64::consts::PI),
            size,
            colour: colour(rng),
        };
        if fits(&b) {
            boxes.push(b);
        }
    }
    if rng.random::<f64>() < occluder_probability {
        let count = rng.random_range(1..=2);
        let (dx, dy) = (target_xy[0] - camera_xy[0], target_xy[1] - camera_xy[1]);
        let len = dx.hypot(dy).max(1e-6);
        let (ux, uy) = (dx / len, dy / len);
        for _ in 0..count {
            let f = u64r(rng, 0.3, 0.8);
            let lateral = u64r(rng, -2.5, 2.5) * f;
            let b = ClutterBox {
                centre: [
                    camera_xy[0] + ux * len * f - uy * lateral,
                    camera_xy[1] + uy * len * f + ux * lateral,
                ],
                yaw_rad: u64r(rng, 0.0, std::f64::consts::PI),
                size: [
                    u64r(rng, 0.3, 1.5),
                    u64r(rng, 0.3, 1.0),
                    u64r(rng, 0.4, 1.4),
                ],
                colour: colour(rng),
            };
            if fits(&b) {
                boxes.push(b);
            }
        }
    }
    boxes
}

/// The clutter as one mesh (material `Clutter(i)` for box `i`).
pub fn clutter_mesh(boxes: &[ClutterBox]) -> Mesh {
    let mut mesh = Mesh::default();
    for (i, b) in boxes.iter().enumerate() {
        mesh.add_box(
            b.centre,
            0.0,
            b.yaw_rad,
            b.size,
            Material::Clutter(i.min(u16::MAX as usize) as u16),
        );
    }
    mesh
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
                let dcam = (b.centre[0] - cam[0]).hypot(b.centre[1] - cam[1]) - r;
                assert!(dcam > CAMERA_CLEARANCE_M);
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
