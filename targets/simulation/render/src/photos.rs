//! Real photographs in the data sets: a photo behind the scene in place of the sky
//! (backdrop) and photographed ground textures as the ground's fine detail.
//!
//! The photos are not part of the project: they are read at data-set time from a folder
//! holding scikit-image's sample images (`skimage/data` of the `scikit-image` package on
//! PyPI), the files in [`BACKDROP_FILES`] and [`GROUND_FILES`], all public domain or CC0
//! (their licences are listed in the crate's README). Any missing file is left out; with
//! none the data sets are procedural only.
//!
//! Applied in linear space before the lens and the sensor ([`apply`]), where the samples
//! of a pixel hit no triangle: the sky's share of such a pixel becomes the backdrop, and
//! the ground's is multiplied by the texture's detail (its luminance over its mean:
//! the procedural ground keeps its colour, haze and the car's shadow), tiled on the
//! ground plane and faded out with distance, where it would alias.

use std::path::{Path, PathBuf};

use rand::Rng;

use super::camera::RayTable;
use super::raster::{DepthBuffer, NO_TRIANGLE};
use firmware_core::geometry::Pose;

/// Backdrop photographs: `(file, what, licence)`.
pub const BACKDROP_FILES: [(&str, &str, &str); 4] = [
    (
        "astronaut.png",
        "Eileen Collins, NASA",
        "public domain (NASA Great Images)",
    ),
    (
        "coffee.png",
        "a cup of coffee, Rachel Michetti",
        "CC0 by the photographer",
    ),
    (
        "chelsea.png",
        "a cat, Stefan van der Walt",
        "CC0 by the photographer",
    ),
    (
        "camera.png",
        "a cameraman, Lav Varshney",
        "CC0 by the photographer",
    ),
];

/// Ground texture photographs: `(file, what, licence)`.
pub const GROUND_FILES: [(&str, &str, &str); 3] = [
    ("brick.png", "brick paving (CC0Textures Bricks25)", "CC0"),
    ("grass.png", "grass (CC0Textures)", "CC0"),
    ("gravel.png", "gravel (CC0Textures Gravel04)", "CC0"),
];

/// Why a photo could not be read.
#[derive(Debug, thiserror::Error)]
pub enum PhotoError {
    /// The file could not be opened or decoded.
    #[error("cannot read the photo {path}: {detail}")]
    Read {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        detail: String,
    },
}

/// A photo in linear RGB, row-major, interleaved.
#[derive(Clone)]
pub struct Photo {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Linear RGB.
    pub rgb: Vec<f32>,
}

impl std::fmt::Debug for Photo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Photo({} x {})", self.width, self.height)
    }
}

impl Photo {
    /// Reads an 8-bit (or 16-bit, stripped) grey, grey-alpha, RGB or RGBA PNG, sRGB-encoded,
    /// into linear RGB.
    pub fn read_png(path: &Path) -> Result<Self, PhotoError> {
        let err = |detail: String| PhotoError::Read {
            path: path.to_path_buf(),
            detail,
        };
        let file = std::fs::File::open(path).map_err(|e| err(e.to_string()))?;
        let mut decoder = png::Decoder::new(std::io::BufReader::new(file));
        decoder.set_transformations(png::Transformations::normalize_to_color8());
        let mut reader = decoder.read_info().map_err(|e| err(e.to_string()))?;
        let mut buf = vec![0u8; reader.output_buffer_size()];
        let info = reader
            .next_frame(&mut buf)
            .map_err(|e| err(e.to_string()))?;
        let (width, height) = (info.width as usize, info.height as usize);
        let channels = match info.color_type {
            png::ColorType::Grayscale => 1,
            png::ColorType::GrayscaleAlpha => 2,
            png::ColorType::Rgb => 3,
            png::ColorType::Rgba => 4,
            png::ColorType::Indexed => return Err(err("an indexed PNG".into())),
        };
        if width == 0 || height == 0 || buf.len() < width * height * channels {
            return Err(err("an empty image".into()));
        }
        let to_linear: Vec<f32> = (0..256).map(|v| (v as f32 / 255.0).powf(2.2)).collect();
        let mut rgb = Vec::with_capacity(width * height * 3);
        for px in buf.chunks_exact(channels).take(width * height) {
            let (r, g, b) = if channels < 3 {
                (px[0], px[0], px[0])
            } else {
                (px[0], px[1], px[2])
            };
            rgb.extend([r, g, b].map(|v| to_linear[v as usize]));
        }
        Ok(Self { width, height, rgb })
    }

    /// Half the size (2 x 2 box), for a coarser level of a ground texture.
    fn half(&self) -> Self {
        let (w, h) = ((self.width / 2).max(1), (self.height / 2).max(1));
        let mut rgb = vec![0.0f32; w * h * 3];
        for y in 0..h {
            for x in 0..w {
                for c in 0..3 {
                    let mut s = 0.0;
                    for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                        let xx = (2 * x + dx).min(self.width - 1);
                        let yy = (2 * y + dy).min(self.height - 1);
                        s += self.rgb[(yy * self.width + xx) * 3 + c];
                    }
                    rgb[(y * w + x) * 3 + c] = s * 0.25;
                }
            }
        }
        Self {
            width: w,
            height: h,
            rgb,
        }
    }
}

/// Levels of a ground texture's pyramid (full size, 1/2, 1/4, 1/8).
const GROUND_LEVELS: usize = 4;

/// A ground texture as detail: luminance over its mean, per level of a pyramid.
#[derive(Clone, Debug)]
pub struct GroundDetail {
    /// Level `k` is `1 / 2^k` of the photo's size; one value per texel (mean 1).
    levels: Vec<(usize, usize, Vec<f32>)>,
}

impl GroundDetail {
    fn new(photo: &Photo) -> Self {
        let mut levels = Vec::with_capacity(GROUND_LEVELS);
        // cropped to a power of two each way: tiling is then a mask, not a division
        let pow2 = |n: usize| 1usize << n.max(1).ilog2();
        let (w, h) = (pow2(photo.width), pow2(photo.height));
        let mut p = Photo {
            width: w,
            height: h,
            rgb: (0..h)
                .flat_map(|y| {
                    let row = y * photo.width * 3;
                    photo.rgb[row..row + w * 3].iter().copied()
                })
                .collect(),
        };
        for _ in 0..GROUND_LEVELS {
            let lum: Vec<f32> = p
                .rgb
                .chunks_exact(3)
                .map(|c| 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2])
                .collect();
            let mean = (lum.iter().sum::<f32>() / lum.len().max(1) as f32).max(1e-4);
            levels.push((p.width, p.height, lum.iter().map(|v| v / mean).collect()));
            p = p.half();
        }
        Self { levels }
    }

    /// The detail at texture coordinates `(u, v)` (texels of the full photo, tiled) at
    /// pyramid `level`.
    #[inline]
    fn at(&self, u: f32, v: f32, level: usize) -> f32 {
        let (w, h, d) = &self.levels[level.min(self.levels.len() - 1)];
        let k = (1usize << level.min(self.levels.len() - 1)) as f32;
        // sizes are powers of two: the mask wraps negative coordinates too
        let x = ((u / k) as i64 as usize) & (w - 1);
        let y = ((v / k) as i64 as usize) & (h - 1);
        d[y * w + x]
    }
}

/// The photographs found in a folder.
#[derive(Clone, Debug, Default)]
pub struct PhotoLibrary {
    /// Backdrops, in [`BACKDROP_FILES`] order (those found).
    pub backdrops: Vec<Photo>,
    /// Ground textures, in [`GROUND_FILES`] order (those found).
    pub grounds: Vec<GroundDetail>,
    /// The files read.
    pub files: Vec<String>,
    /// The files looked for and not found.
    pub missing: Vec<String>,
}

impl PhotoLibrary {
    /// The photos of [`BACKDROP_FILES`] and [`GROUND_FILES`] in `dir` (missing ones listed
    /// in `missing`; a file that is there but unreadable is an error).
    pub fn load(dir: &Path) -> Result<Self, PhotoError> {
        let mut lib = Self::default();
        for (name, _, _) in BACKDROP_FILES {
            let p = dir.join(name);
            if p.is_file() {
                lib.backdrops.push(Photo::read_png(&p)?);
                lib.files.push(name.to_string());
            } else {
                lib.missing.push(name.to_string());
            }
        }
        for (name, _, _) in GROUND_FILES {
            let p = dir.join(name);
            if p.is_file() {
                lib.grounds.push(GroundDetail::new(&Photo::read_png(&p)?));
                lib.files.push(name.to_string());
            } else {
                lib.missing.push(name.to_string());
            }
        }
        Ok(lib)
    }

    /// Whether no photo was found.
    pub fn is_empty(&self) -> bool {
        self.backdrops.is_empty() && self.grounds.is_empty()
    }
}

/// Where a backdrop photo goes: which one and how it is framed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BackdropPlacement {
    /// Which photo (modulo the number found).
    pub pick: u32,
    /// Photo pixels per image pixel (the photo covers the image at 1 / its size).
    pub zoom: f32,
    /// Offset of the frame in the photo, as a share of the room left, `[0, 1]` each.
    pub offset: [f32; 2],
    /// Brightness of the photo (linear factor).
    pub brightness: f32,
}

/// How a ground texture lies on the ground.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroundPlacement {
    /// Which texture (modulo the number found).
    pub pick: u32,
    /// Metres one photo covers on the ground.
    pub metres: f32,
    /// Heading of the texture, radians.
    pub yaw_rad: f32,
    /// Offset, metres.
    pub offset: [f32; 2],
    /// How much of the detail is applied, `[0, 1]`.
    pub strength: f32,
}

/// Which photos an image shows, if any.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PhotoChoice {
    /// A photo in place of the sky.
    pub backdrop: Option<BackdropPlacement>,
    /// A photographed texture on the ground.
    pub ground: Option<GroundPlacement>,
}

impl PhotoChoice {
    /// None.
    pub const NONE: Self = Self {
        backdrop: None,
        ground: None,
    };

    /// A random choice: a backdrop with probability `backdrop_p`, a ground texture with
    /// `ground_p` (every value drawn either way).
    pub fn random<R: Rng>(rng: &mut R, backdrop_p: f64, ground_p: f64) -> Self {
        let backdrop = BackdropPlacement {
            pick: rng.random(),
            zoom: 0.35 + 0.5 * rng.random::<f32>(),
            offset: [rng.random(), rng.random()],
            brightness: 0.5 + 0.6 * rng.random::<f32>(),
        };
        let ground = GroundPlacement {
            pick: rng.random(),
            metres: 1.5 + 3.5 * rng.random::<f32>(),
            yaw_rad: std::f32::consts::TAU * rng.random::<f32>(),
            offset: [100.0 * rng.random::<f32>(), 100.0 * rng.random::<f32>()],
            strength: 0.4 + 0.6 * rng.random::<f32>(),
        };
        let backdrop_on = rng.random::<f64>() < backdrop_p;
        let ground_on = rng.random::<f64>() < ground_p;
        Self {
            backdrop: backdrop_on.then_some(backdrop),
            ground: ground_on.then_some(ground),
        }
    }
}

/// Ground detail fades out from this distance ...
const FADE_START_M: f32 = 12.0;
/// ... to none at this one.
const FADE_END_M: f32 = 30.0;

/// The photos of `choice` into the linear RGB image `linear`, where the pixel's samples
/// hit no triangle (sky: the backdrop, ground: the texture's detail).
#[allow(clippy::too_many_arguments)]
pub fn apply(
    linear: &mut [f32],
    library: &PhotoLibrary,
    choice: &PhotoChoice,
    depth: &DepthBuffer,
    ss: usize,
    pixel_rays: &RayTable,
    world_from_camera: &Pose,
    fx: f32,
) {
    let (w, h) = (pixel_rays.width, pixel_rays.height);
    let backdrop = choice
        .backdrop
        .filter(|_| !library.backdrops.is_empty())
        .map(|b| {
            let photo = &library.backdrops[b.pick as usize % library.backdrops.len()];
            (b, photo)
        });
    let ground = choice
        .ground
        .filter(|_| !library.grounds.is_empty())
        .map(|g| {
            let detail = &library.grounds[g.pick as usize % library.grounds.len()];
            (g, detail)
        });
    if (backdrop.is_none() && ground.is_none())
        || linear.len() != w * h * 3
        || ss == 0
        || depth.width < w * ss
        || depth.height < h * ss
    {
        return;
    }
    let m = world_from_camera.rotation.to_rotation_matrix().into_inner();
    let r: [[f32; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)] as f32));
    let t = world_from_camera.translation.vector;
    let (cx, cy, cz) = (t.x as f32, t.y as f32, t.z.max(1e-3) as f32);
    let inv_samples = 1.0 / (ss * ss) as f32;
    // backdrop framing: photo pixels per image pixel, offset into the photo
    let frame = backdrop.map(|(b, p)| {
        let cover = (p.width as f32 / w as f32).min(p.height as f32 / h as f32);
        let zoom = cover * b.zoom.clamp(0.05, 1.0);
        let room = [
            (p.width as f32 - zoom * w as f32).max(0.0),
            (p.height as f32 - zoom * h as f32).max(0.0),
        ];
        (
            zoom,
            [room[0] * b.offset[0], room[1] * b.offset[1]],
            b.brightness,
        )
    });
    // ground texture: world metres to texels
    let tex = ground.map(|(g, d)| {
        let (tw, _, _) = &d.levels[0];
        let per_m = *tw as f32 / g.metres.max(0.1);
        let (s, c) = g.yaw_rad.sin_cos();
        (per_m, s, c)
    });
    for j in 0..h {
        for i in 0..w {
            let mut missed = 0u32;
            for sy in 0..ss {
                let row = (j * ss + sy) * depth.width + i * ss;
                missed += depth.id[row..row + ss]
                    .iter()
                    .filter(|&&id| id == NO_TRIANGLE)
                    .count() as u32;
            }
            if missed == 0 {
                continue;
            }
            let share = missed as f32 * inv_samples;
            let ray = pixel_rays.rays[j * w + i];
            let v = [ray[0], ray[1], 1.0];
            let dz = r[2][0] * v[0] + r[2][1] * v[1] + r[2][2];
            let o = (j * w + i) * 3;
            if dz >= 0.0 {
                if let (Some((_, photo)), Some((zoom, off, bright))) = (backdrop, frame) {
                    let px = ((off[0] + zoom * i as f32) as usize).min(photo.width - 1);
                    let py = ((off[1] + zoom * j as f32) as usize).min(photo.height - 1);
                    let q = (py * photo.width + px) * 3;
                    for c in 0..3 {
                        let p = photo.rgb[q + c] * bright;
                        linear[o + c] += share * (p - linear[o + c]);
                    }
                }
            } else if let (Some((g, detail)), Some((per_m, s, c))) = (ground, tex) {
                // the ground point along the ray (camera-z 1: depth = height / -dz)
                let depth_m = cz / -dz;
                let dx = r[0][0] * v[0] + r[0][1] * v[1] + r[0][2];
                let dy = r[1][0] * v[0] + r[1][1] * v[1] + r[1][2];
                let gx = cx + dx * depth_m + g.offset[0];
                let gy = cy + dy * depth_m + g.offset[1];
                let u = (c * gx - s * gy) * per_m;
                let vv = (s * gx + c * gy) * per_m;
                let fade = ((FADE_END_M - depth_m) / (FADE_END_M - FADE_START_M)).clamp(0.0, 1.0);
                if fade <= 0.0 {
                    continue;
                }
                // texels per image pixel: pick the pyramid level that keeps it near 1
                let slant = (-dz / (1.0 + v[0] * v[0] + v[1] * v[1]).sqrt()).max(0.05);
                let footprint = depth_m / fx.max(1.0) * per_m / slant;
                let level = (footprint as u32).max(1).ilog2() as usize;
                let d = detail.at(u, vv, level);
                let factor = 1.0 + g.strength * fade * (d - 1.0);
                for ch in 0..3 {
                    linear[o + ch] *= 1.0 + share * (factor - 1.0);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detail_has_mean_one_and_tiles() {
        let photo = Photo {
            width: 8,
            height: 8,
            rgb: (0..192).map(|i| ((i / 3) % 5) as f32 / 5.0).collect(),
        };
        let d = GroundDetail::new(&photo);
        let (w, h, l0) = &d.levels[0];
        let mean = l0.iter().sum::<f32>() / (*w * *h) as f32;
        assert!((mean - 1.0).abs() < 1e-5);
        assert_eq!(d.at(1.0, 2.0, 0), d.at(9.0, 10.0, 0));
        assert_eq!(d.at(-7.0, 2.0, 0), d.at(1.0, 2.0, 0));
    }

    #[test]
    fn a_missing_folder_is_an_empty_library() {
        let lib = PhotoLibrary::load(Path::new("/nonexistent/photos")).unwrap();
        assert!(lib.is_empty());
        assert_eq!(lib.missing.len(), BACKDROP_FILES.len() + GROUND_FILES.len());
    }

    #[test]
    fn a_png_reads_back_linear() {
        let dir = std::env::temp_dir().join(format!("crossvs-photo-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let img = crate::output::RgbImage {
            width: 2,
            height: 1,
            data: vec![255, 0, 128, 0, 255, 0],
        };
        let path = dir.join("coffee.png");
        img.write_png(&path).unwrap();
        let p = Photo::read_png(&path).unwrap();
        assert_eq!((p.width, p.height), (2, 1));
        assert!((p.rgb[0] - 1.0).abs() < 1e-6 && p.rgb[1] == 0.0);
        assert!((p.rgb[2] - (128.0f32 / 255.0).powf(2.2)).abs() < 1e-6);
        let lib = PhotoLibrary::load(&dir).unwrap();
        assert_eq!(lib.backdrops.len(), 1);
        assert_eq!(lib.files, vec!["coffee.png".to_string()]);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
