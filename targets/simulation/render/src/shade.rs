//! Shading: the colour of a sample from its viewing ray and what the z-buffer holds there
//! (a triangle and its depth, or nothing: ground or sky).
//!
//! Triangles are flat-shaded (one normal each, the low-poly look): ambient from the sky
//! (more on up-facing faces) plus the sun's Lambert term, computed once per triangle;
//! per sample a texture-noise factor (paint mottling, clutter grain), a Blinn-Phong sun
//! highlight and a Fresnel-weighted reflection of the sky (strong on glass and lights, weak
//! on paint). The ground is shaded per sample from the ray's intersection with `z = 0`: two
//! noise scales, slab joints or painted lines, a soft shadow under the car, haze.

use firmware_core::nalgebra::{Matrix3, Point3};

use super::car_mesh::Footprint;
use super::mesh::{triangle_normal, Material, Mesh};
use super::scene::{Look, Rgb};
use super::texture::NoiseTexture;

/// Textures shared by every frame of a renderer.
#[derive(Clone, Debug)]
pub struct Textures {
    /// Fine grain (ground grit, paint mottling).
    pub fine: NoiseTexture,
    /// Large, smooth patches (ground patches, clouds).
    pub coarse: NoiseTexture,
}

impl Textures {
    /// The renderer's fixed textures.
    pub fn new() -> Self {
        Self {
            fine: NoiseTexture::new(0x05ee_df1e, 256, &[(64, 1.0), (128, 0.7), (256, 0.5)]),
            coarse: NoiseTexture::new(
                0x00c0_a25e,
                256,
                &[(4, 1.0), (8, 0.6), (16, 0.35), (32, 0.2)],
            ),
        }
    }
}

impl Default for Textures {
    fn default() -> Self {
        Self::new()
    }
}

/// What is precomputed per triangle.
#[derive(Clone, Copy, Debug)]
struct TriShade {
    /// Albedo times the light it receives, plus emission.
    lit: [f32; 3],
    /// Unit normal facing the camera.
    n: [f32; 3],
    /// Sun highlight strength and the number of squarings of its exponent.
    spec: f32,
    squarings: u8,
    /// Reflection weight and the Fresnel reflectance at normal incidence.
    reflect: f32,
    r0: f32,
    /// Texture noise amplitude and metres per texel.
    noise: f32,
    noise_m: f32,
    /// The normal's dominant axis (0 x, 1 y, 2 z): the texture is projected along it.
    axis: u8,
}

/// Per-frame shading state.
pub struct Shader<'a> {
    look: &'a Look,
    textures: &'a Textures,
    /// world_from_camera rotation and centre.
    rot: [[f32; 3]; 3],
    origin: [f32; 3],
    sun: [f32; 3],
    tris: Vec<TriShade>,
    footprint: Footprint,
    shadow_shift: [f32; 2],
    /// The ground's mean look from afar (reflected below the horizon).
    ground_far: Rgb,
    skyline_max: f32,
}

#[inline]
fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline]
fn normalize(a: [f32; 3]) -> [f32; 3] {
    let n = dot(a, a).sqrt();
    if n > 0.0 {
        [a[0] / n, a[1] / n, a[2] / n]
    } else {
        a
    }
}

#[inline]
fn mix(a: Rgb, b: Rgb, t: f32) -> Rgb {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

#[inline]
fn mul(a: Rgb, k: f32) -> Rgb {
    [a[0] * k, a[1] * k, a[2] * k]
}

#[inline]
fn pow2n(mut x: f32, squarings: u8) -> f32 {
    for _ in 0..squarings {
        x *= x;
    }
    x
}

#[inline]
fn smoothstep(lo: f32, hi: f32, x: f32) -> f32 {
    let t = ((x - lo) / (hi - lo)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

impl<'a> Shader<'a> {
    /// Prepares the shading of `mesh` (world frame) seen from `world_from_camera`.
    pub fn new(
        look: &'a Look,
        textures: &'a Textures,
        mesh: &Mesh,
        rotation: &Matrix3<f64>,
        origin: &Point3<f64>,
        footprint: Footprint,
    ) -> Self {
        let l = &look.lighting;
        let sun = [
            l.sun_dir[0] as f32,
            l.sun_dir[1] as f32,
            l.sun_dir[2] as f32,
        ];
        let pal = &look.palette;
        let tris = mesh
            .triangles
            .iter()
            .map(|t| {
                let c = mesh.corners(t);
                let mut n = triangle_normal(&c);
                let centroid = (c[0].coords + c[1].coords + c[2].coords) / 3.0;
                if n.dot(&(origin.coords - centroid)) < 0.0 {
                    n = -n;
                }
                let nf = [n.x as f32, n.y as f32, n.z as f32];
                // albedo, emission, spec, squarings, reflect, r0, noise, noise_m
                let (albedo, emit, spec, sq, reflect, r0, noise, noise_m): (
                    Rgb,
                    f32,
                    f32,
                    u8,
                    f32,
                    f32,
                    f32,
                    f32,
                ) = match t.material {
                    Material::Paint => (
                        pal.paint,
                        0.0,
                        0.8 * pal.paint_gloss,
                        6,
                        0.6 * pal.paint_gloss,
                        0.05,
                        pal.paint_noise,
                        0.06,
                    ),
                    Material::Glass => (pal.glass, 0.0, 1.5, 8, 1.0, 0.06, 0.0, 1.0),
                    Material::Trim => (pal.trim, 0.0, 0.15, 4, 0.1, 0.04, 0.1, 0.02),
                    Material::Underbody => (pal.underbody, 0.0, 0.0, 1, 0.0, 0.0, 0.15, 0.03),
                    Material::Tyre => (pal.tyre, 0.0, 0.05, 3, 0.0, 0.0, 0.15, 0.01),
                    Material::Rim => (pal.rim, 0.0, 0.6, 5, 0.3, 0.3, 0.05, 0.01),
                    Material::RimDark => (mul(pal.rim, 0.25), 0.0, 0.2, 5, 0.1, 0.1, 0.0, 1.0),
                    Material::HeadLight => (pal.head, 0.35, 1.0, 7, 0.6, 0.1, 0.0, 1.0),
                    Material::TailLight => (pal.tail, 0.2, 0.8, 7, 0.4, 0.08, 0.0, 1.0),
                    Material::Clutter(i) => (
                        look.clutter
                            .get(i as usize)
                            .map(|b| b.colour)
                            .unwrap_or([0.2, 0.2, 0.2]),
                        0.0,
                        0.05,
                        3,
                        0.0,
                        0.0,
                        0.3,
                        0.04,
                    ),
                };
                let hemi = 0.6 + 0.4 * nf[2];
                let lambert = dot(nf, sun).max(0.0);
                let lit: [f32; 3] = core::array::from_fn(|k| {
                    albedo[k] * (l.ambient[k] * hemi + l.sun[k] * lambert) + emit * albedo[k]
                });
                let a = [n.x.abs(), n.y.abs(), n.z.abs()];
                let axis = if a[0] >= a[1] && a[0] >= a[2] {
                    0
                } else if a[1] >= a[2] {
                    1
                } else {
                    2
                };
                TriShade {
                    lit,
                    n: nf,
                    spec,
                    squarings: sq,
                    reflect,
                    r0,
                    noise,
                    noise_m,
                    axis,
                }
            })
            .collect();
        let rot: [[f32; 3]; 3] =
            core::array::from_fn(|r| core::array::from_fn(|c| rotation[(r, c)] as f32));
        let g = &look.ground;
        let ground_albedo = mix(g.base, g.alt, 0.5);
        let ground_lit: Rgb = core::array::from_fn(|k| {
            ground_albedo[k] * (l.ambient[k] + l.sun[k] * sun[2].max(0.0))
        });
        let ground_far = mix(ground_lit, look.sky.horizon, 0.5);
        let sz = sun[2].max(0.2);
        let shift = |c: f32| (-c / sz * 0.5 * footprint.height as f32).clamp(-3.0, 3.0);
        let skyline_max = look.sky.skyline.iter().copied().fold(0.0f32, f32::max);
        Self {
            look,
            textures,
            rot,
            origin: [origin.x as f32, origin.y as f32, origin.z as f32],
            sun,
            tris,
            footprint,
            shadow_shift: [shift(sun[0]), shift(sun[1])],
            ground_far,
            skyline_max,
        }
    }

    /// The world direction of the camera ray `(x, y, 1)` (not normalised).
    #[inline]
    pub fn world_ray(&self, ray: [f32; 2]) -> [f32; 3] {
        let r = &self.rot;
        let v = [ray[0], ray[1], 1.0];
        [dot(r[0], v), dot(r[1], v), dot(r[2], v)]
    }

    /// The colour seen along camera ray `ray` where the z-buffer holds triangle `id` at
    /// `depth` (or nothing, `id` out of range).
    #[inline]
    pub fn sample(&self, ray: [f32; 2], id: u32, depth: f32) -> Rgb {
        let d = self.world_ray(ray);
        match self.tris.get(id as usize) {
            Some(t) => self.surface(t, d, depth),
            None => self.background(d),
        }
    }

    fn surface(&self, t: &TriShade, d: [f32; 3], depth: f32) -> Rgb {
        let mut c = t.lit;
        if t.noise > 0.0 {
            let o = &self.origin;
            let p = [
                o[0] + d[0] * depth,
                o[1] + d[1] * depth,
                o[2] + d[2] * depth,
            ];
            let (a, b) = match t.axis {
                0 => (p[1], p[2]),
                1 => (p[0], p[2]),
                _ => (p[0], p[1]),
            };
            let off = self.look.paint_offset;
            let s = 1.0 / t.noise_m;
            let n = self.textures.fine.sample(a * s + off[0], b * s + off[1]);
            c = mul(c, 1.0 + t.noise * (2.0 * n - 1.0));
        }
        if t.spec > 0.0 || t.reflect > 0.0 {
            let dn = normalize(d);
            let v = [-dn[0], -dn[1], -dn[2]];
            let nv = dot(t.n, v).max(0.0);
            if t.spec > 0.0 {
                let h = normalize([v[0] + self.sun[0], v[1] + self.sun[1], v[2] + self.sun[2]]);
                let s = t.spec * pow2n(dot(t.n, h).max(0.0), t.squarings);
                let sun = self.look.lighting.sun;
                c = [c[0] + sun[0] * s, c[1] + sun[1] * s, c[2] + sun[2] * s];
            }
            if t.reflect > 0.0 {
                let k = 2.0 * dot(dn, t.n);
                let r = [dn[0] - k * t.n[0], dn[1] - k * t.n[1], dn[2] - k * t.n[2]];
                let env = if r[2] > 0.0 {
                    self.sky_env(r)
                } else {
                    self.ground_far
                };
                let f = 1.0 - nv;
                let f2 = f * f;
                let fresnel = (t.r0 + (1.0 - t.r0) * f2 * f2 * f) * t.reflect;
                c = mix(c, env, fresnel.min(1.0));
            }
        }
        c
    }

    /// Ground or sky along world direction `d`.
    #[inline]
    pub fn background(&self, d: [f32; 3]) -> Rgb {
        if d[2] < -1e-6 && self.origin[2] > 0.0 {
            self.ground(d)
        } else {
            self.sky(d)
        }
    }

    /// The sky as reflected by a surface: its gradient and the sun, no clouds or skyline
    /// (a reflection is small and blurred by the body's facets anyway).
    fn sky_env(&self, d: [f32; 3]) -> Rgb {
        let sky = &self.look.sky;
        let dn = normalize(d);
        let mut c = mix(sky.horizon, sky.zenith, dn[2].max(0.0).sqrt());
        if sky.clouds > 0.0 {
            c = mix(c, sky.cloud_colour, 0.5 * sky.clouds);
        }
        let g = dot(dn, self.sun).max(0.0);
        let glow = 3.0 * pow2n(g, 9);
        let sun = self.look.lighting.sun;
        [
            c[0] + sun[0] * glow,
            c[1] + sun[1] * glow,
            c[2] + sun[2] * glow,
        ]
    }

    fn sky(&self, d: [f32; 3]) -> Rgb {
        let sky = &self.look.sky;
        let horiz = (d[0] * d[0] + d[1] * d[1]).sqrt();
        let dn = normalize(d);
        let e = dn[2].max(0.0);
        let n = sky.skyline.len();
        if horiz > 0.0 && n > 0 {
            let tan_e = d[2] / horiz;
            if tan_e < self.skyline_max {
                let az = d[1].atan2(d[0]);
                let bin = (((az / std::f32::consts::TAU + 0.5) * n as f32) as usize).min(n - 1);
                if tan_e < sky.skyline[bin] {
                    let amb = self.look.lighting.ambient;
                    let c = sky.skyline_colour;
                    return mix(
                        [
                            c[0] * (amb[0] + 0.3),
                            c[1] * (amb[1] + 0.3),
                            c[2] * (amb[2] + 0.3),
                        ],
                        sky.horizon,
                        0.35,
                    );
                }
            }
        }
        let mut c = mix(sky.horizon, sky.zenith, e.sqrt());
        if sky.clouds > 0.0 && dn[2] > 0.03 {
            let s = sky.cloud_scale;
            let (cu, cv) = (d[0] / d[2] * s, d[1] / d[2] * s);
            let n = self.textures.coarse.sample(cu, cv);
            let amount = smoothstep(1.0 - sky.clouds, 1.2 - sky.clouds, n) * (dn[2] * 6.0).min(1.0);
            c = mix(c, sky.cloud_colour, amount);
        }
        let g = dot(dn, self.sun).max(0.0);
        let glow = 3.0 * pow2n(g, 9) + 0.12 * pow2n(g, 4);
        let sun = self.look.lighting.sun;
        [
            c[0] + sun[0] * glow,
            c[1] + sun[1] * glow,
            c[2] + sun[2] * glow,
        ]
    }

    fn ground(&self, d: [f32; 3]) -> Rgb {
        let g = &self.look.ground;
        let o = self.origin;
        let t = -o[2] / d[2];
        let (x, y) = (o[0] + d[0] * t, o[1] + d[1] * t);
        let dist = t * dot(d, d).sqrt();
        let (sn, cs) = g.yaw_rad.sin_cos();
        let (gx, gy) = (x - g.offset[0], y - g.offset[1]);
        let (u, v) = (cs * gx + sn * gy, -sn * gx + cs * gy);
        let fade = (-dist / 35.0).exp();
        let coarse = self.textures.coarse.sample(u / g.coarse_m, v / g.coarse_m);
        let fine = self.textures.fine.sample(u / g.fine_m, v / g.fine_m);
        let mut albedo = mix(g.base, g.alt, coarse);
        albedo = mul(albedo, 1.0 + g.contrast * fade * (2.0 * fine - 1.0));
        if g.tiles_m > 0.0 {
            let (fu, fv) = ((u / g.tiles_m).fract().abs(), (v / g.tiles_m).fract().abs());
            let edge = fu.min(1.0 - fu).min(fv.min(1.0 - fv)) * g.tiles_m;
            if edge < 0.012 {
                albedo = mul(albedo, 1.0 - 0.45 * fade);
            }
        }
        if g.stripes_m > 0.0 && (v.rem_euclid(12.0) - 6.0).abs() < 2.5 {
            let fu = (u / g.stripes_m).rem_euclid(1.0) * g.stripes_m;
            if fu < 0.1 {
                albedo = mix(albedo, g.line_colour, 0.9 * fade.max(0.3));
            }
        }
        // a soft shadow under the car, shifted away from the sun, and contact darkening
        let fp = &self.footprint;
        let cx = 0.5 * (fp.x_min + fp.x_max) as f32;
        let half_l = 0.5 * (fp.x_max - fp.x_min) as f32;
        let half_w = fp.half_width as f32;
        let soft = |sx: f32, sy: f32, width: f32| {
            let dx = ((x - cx - sx).abs() - half_l).max(0.0);
            let dy = ((y - sy).abs() - half_w).max(0.0);
            let r2 = (dx * dx + dy * dy) / (width * width);
            // exp(-16) is nothing on an 8-bit image: skip the call far from the car
            if r2 > 16.0 {
                0.0
            } else {
                (-r2).exp()
            }
        };
        let contact = 1.0 - 0.55 * soft(0.0, 0.0, 0.25);
        let shadow = 1.0 - 0.85 * soft(self.shadow_shift[0], self.shadow_shift[1], 0.3);
        let l = &self.look.lighting;
        let lz = self.sun[2].max(0.0);
        let lit: Rgb = core::array::from_fn(|k| {
            albedo[k] * (l.ambient[k] * contact + l.sun[k] * lz * shadow * contact)
        });
        let haze = 1.0 - (-dist / g.haze_m).exp();
        mix(lit, self.look.sky.horizon, haze)
    }
}
