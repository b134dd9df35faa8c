//! Shading: the colour of a sample from its viewing ray and what the z-buffer holds there
//! (a triangle and its depth, or nothing: ground or sky).
//!
//! The car is smooth-shaded: per triangle [`Shader::new`] precomputes the dual basis of
//! its edges, so the barycentric coordinates of the shaded point (camera centre + ray x
//! depth) are two dot products, and the corner normals and detail coordinates
//! ([`crate::mesh::CornerShading`]) are interpolated from them. Per point: the material's
//! procedural detail ([`crate::material`]), texture noise (paint mottling, metallic flake),
//! ambient sky light (more on up-facing normals) plus the sun's Lambert term times its
//! visibility in the shadow map ([`super::shadow`]), a Blinn-Phong highlight, and a
//! clear-coat reflection of the sky and ground weighted by Schlick's Fresnel
//! approximation (paint from 4 % face-on, glass, lamps). Paint is metallic or solid per
//! look. Clutter stays flat-shaded: sky light and the sun's term once per triangle, the
//! shadow per point. The ground is shaded per sample from the ray's intersection with
//! `z = 0`: two noise scales, the ground kind's pattern, painted markings, the sun's cast
//! shadows, darkening under the cars, haze.

use firmware_core::nalgebra::{Matrix3, Point3, Vector3};

use crate::car_mesh::Footprint;
use crate::material::{fract, paint_detail, SurfacePoint};
use crate::mesh::{triangle_normal, CornerShading, Detail, Material, Mesh};
use crate::scene::{GroundKind, GroundRect, Look, MarkingKind, Rgb};
use crate::shadow::ShadowMap;
use crate::texture::NoiseTexture;

mod environment;

/// Textures shared by every frame of a renderer.
#[derive(Clone, Debug)]
pub struct Textures {
    /// Fine grain (ground grit, paint mottling).
    pub fine: NoiseTexture,
    /// Large, smooth patches (ground patches, clouds).
    pub coarse: NoiseTexture,
    /// Independent values per texel, read without filtering (stones, specks, blocks).
    pub cells: NoiseTexture,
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
            cells: NoiseTexture::new(0x0ce1_1500, 256, &[(256, 1.0)]),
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
    /// Albedo times the sky light it receives, plus emission (flat-shaded triangles).
    lit: [f32; 3],
    /// Albedo times the sun light it receives when nothing shadows it (flat-shaded).
    sunlit: [f32; 3],
    /// Albedo and emission (as a multiple of it), lit per point on smooth triangles.
    albedo: [f32; 3],
    emit: f32,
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
    /// Index into [`Shader::smooth`], or `u32::MAX` for a flat-shaded triangle.
    smooth: u32,
}

/// A smooth-shaded triangle's interpolation set-up: the barycentric coordinates of a
/// point `p` are `b = g1 . (p - a)`, `c = g2 . (p - a)` (the dual basis of the edges in
/// the triangle's plane), and the normal and detail coordinates are affine in them.
#[derive(Clone, Copy, Debug)]
struct SmoothTri {
    /// The first corner relative to the camera centre.
    a: [f32; 3],
    g1: [f32; 3],
    g2: [f32; 3],
    /// Normal at the first corner and its changes towards the second and third, on the
    /// camera's side.
    n0: [f32; 3],
    dn1: [f32; 3],
    dn2: [f32; 3],
    /// Detail coordinates, likewise.
    uv0: [f32; 2],
    duv1: [f32; 2],
    duv2: [f32; 2],
    detail: Detail,
}

/// A footprint that darkens the ground under and around it (sky light blocked by a car).
#[derive(Clone, Copy, Debug)]
struct Contact {
    centre: [f32; 2],
    cos_sin: [f32; 2],
    half: [f32; 2],
}

/// How far beyond a footprint its darkening reaches, metres.
const CONTACT_REACH_M: f32 = 0.6;
/// How far inside a footprint the darkening deepens, metres.
const CONTACT_DEPTH_M: f32 = 0.6;

/// Approximately `exp(-x)` for `x >= 0` without a library call: `(1 + x/16)^-16`, within
/// 0.02 of the true value everywhere (haze and fades only).
#[inline]
fn exp_neg(x: f32) -> f32 {
    let mut y = 1.0 + x.max(0.0) * (1.0 / 16.0);
    y *= y;
    y *= y;
    y *= y;
    y *= y;
    1.0 / y
}

/// Metres a sample spans per metre of distance, about (the Bebop cameras' angular sample
/// spacing, rounded up): scales the ground's detail fade.
const SAMPLE_ANGLE_RAD: f32 = 0.0015;

/// Per-frame shading state.
pub struct Shader<'a> {
    look: &'a Look,
    textures: &'a Textures,
    /// world_from_camera rotation and centre.
    rot: [[f32; 3]; 3],
    origin: [f32; 3],
    sun: [f32; 3],
    tris: Vec<TriShade>,
    smooth: Vec<SmoothTri>,
    footprint: Footprint,
    /// The sun's shadow map (none: nothing is shadowed).
    shadow: Option<&'a ShadowMap>,
    /// Footprints darkening the ground beneath them (the cars): centre, axis cos and sin,
    /// half extents, and the reach of their darkening.
    contacts: Vec<Contact>,
    /// Sine and cosine of the ground texture's and the markings' headings.
    ground_axes: [f32; 2],
    marking_axes: [f32; 2],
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
fn add(a: Rgb, b: Rgb) -> Rgb {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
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

/// The interpolation set-up of triangle `c` with corner attributes `cs`, seen from
/// `origin`; `flip` turns the normals to the camera's side.
fn smooth_tri(
    c: &[Point3<f64>; 3],
    cs: &CornerShading,
    origin: &Point3<f64>,
    flip: bool,
) -> SmoothTri {
    let (e1, e2) = (c[1] - c[0], c[2] - c[0]);
    let (d11, d12, d22) = (e1.dot(&e1), e1.dot(&e2), e2.dot(&e2));
    let det = d11 * d22 - d12 * d12;
    let inv = if det.abs() > 0.0 { 1.0 / det } else { 0.0 };
    let g1 = (e1 * d22 - e2 * d12) * inv;
    let g2 = (e2 * d11 - e1 * d12) * inv;
    let f3 = |v: Vector3<f64>| [v.x as f32, v.y as f32, v.z as f32];
    let sign = if flip { -1.0 } else { 1.0 };
    let n: [[f32; 3]; 3] = cs.normals.map(|n| n.map(|v| v * sign));
    let sub3 = |a: [f32; 3], b: [f32; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    let sub2 = |a: [f32; 2], b: [f32; 2]| [a[0] - b[0], a[1] - b[1]];
    SmoothTri {
        a: f3(c[0] - origin),
        g1: f3(g1),
        g2: f3(g2),
        n0: n[0],
        dn1: sub3(n[1], n[0]),
        dn2: sub3(n[2], n[0]),
        uv0: cs.uv[0],
        duv1: sub2(cs.uv[1], cs.uv[0]),
        duv2: sub2(cs.uv[2], cs.uv[0]),
        detail: cs.detail,
    }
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
        // metallic or solid paint, fixed per look (from its paint texture offset, so the
        // look's random draws are unchanged)
        let metallic = fract(look.paint_offset[0] * 0.173) < 0.5;
        let mut smooth = Vec::with_capacity(mesh.shading.len());
        let tris = mesh
            .triangles
            .iter()
            .enumerate()
            .map(|(id, t)| {
                let c = mesh.corners(t);
                let face = triangle_normal(&c);
                let mut n = face;
                let centroid = (c[0].coords + c[1].coords + c[2].coords) / 3.0;
                let flip = n.dot(&(origin.coords - centroid)) < 0.0;
                if flip {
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
                    // clear coat over the base coat: Schlick's Fresnel from 4 %; a
                    // metallic base is darker face-on, broader in its highlight, and
                    // sparkles (fine, strong texture)
                    Material::Paint if metallic => (
                        mul(pal.paint, 0.85),
                        0.0,
                        0.5 + 0.6 * pal.paint_gloss,
                        5,
                        0.55 + 0.45 * pal.paint_gloss,
                        0.04,
                        pal.paint_noise + 0.08,
                        0.008,
                    ),
                    Material::Paint => (
                        pal.paint,
                        0.0,
                        0.9 * pal.paint_gloss,
                        7,
                        0.45 + 0.5 * pal.paint_gloss,
                        0.04,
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
                    Material::DistractorPaint(i) => (
                        look.distractor_paint(i),
                        0.0,
                        0.8 * pal.paint_gloss,
                        6,
                        0.6 * pal.paint_gloss,
                        0.05,
                        pal.paint_noise,
                        0.06,
                    ),
                    Material::Clutter(i) => {
                        (look.clutter_albedo(i), 0.0, 0.05, 3, 0.0, 0.0, 0.3, 0.04)
                    }
                };
                let hemi = 0.6 + 0.4 * nf[2];
                let lambert = dot(nf, sun).max(0.0);
                let lit: [f32; 3] =
                    core::array::from_fn(|k| albedo[k] * (l.ambient[k] * hemi + emit));
                let sunlit: [f32; 3] = core::array::from_fn(|k| albedo[k] * l.sun[k] * lambert);
                let a = [n.x.abs(), n.y.abs(), n.z.abs()];
                let axis = if a[0] >= a[1] && a[0] >= a[2] {
                    0
                } else if a[1] >= a[2] {
                    1
                } else {
                    2
                };
                let smooth_index = match mesh.shading.get(id) {
                    Some(cs) if face.norm_squared() > 0.0 => {
                        smooth.push(smooth_tri(&c, cs, origin, flip));
                        (smooth.len() - 1) as u32
                    }
                    _ => u32::MAX,
                };
                TriShade {
                    lit,
                    sunlit,
                    albedo,
                    emit,
                    n: nf,
                    spec,
                    squarings: sq,
                    reflect,
                    r0,
                    noise,
                    noise_m,
                    axis,
                    smooth: smooth_index,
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
        let skyline_max = look.sky.skyline.iter().copied().fold(0.0f32, f32::max);
        Self {
            look,
            textures,
            rot,
            origin: [origin.x as f32, origin.y as f32, origin.z as f32],
            sun,
            tris,
            smooth,
            footprint,
            shadow: None,
            contacts: Vec::new(),
            ground_axes: {
                let (s, c) = look.ground.yaw_rad.sin_cos();
                [s, c]
            },
            marking_axes: {
                let (s, c) = look.ground.markings.yaw_rad.sin_cos();
                [s, c]
            },
            ground_far,
            skyline_max,
        }
    }

    /// Shades with cast shadows from `map` (built for this frame's mesh and sun), and the
    /// ground darkened under the target's and the distractors' footprints.
    pub fn with_shadows(mut self, map: &'a ShadowMap) -> Self {
        self.shadow = map.is_active().then_some(map);
        let rects = core::iter::once(GroundRect::of_footprint(&self.footprint))
            .chain(self.look.distractors.iter().map(|d| d.rect()));
        self.contacts = rects
            .map(|r| {
                let (s, c) = r.yaw_rad.sin_cos();
                Contact {
                    centre: [r.centre[0] as f32, r.centre[1] as f32],
                    cos_sin: [c as f32, s as f32],
                    half: [r.half[0] as f32, r.half[1] as f32],
                }
            })
            .collect();
        self
    }

    /// The share of the sun reaching world point `p` on triangle `t` (0 on faces turned
    /// from the sun).
    #[inline]
    fn sun_visibility(&self, t: &TriShade, p: [f32; 3]) -> f32 {
        if dot(t.n, self.sun) <= 0.0 {
            return 0.0;
        }
        self.shadow.map_or(1.0, |m| m.visibility(p, Some(t.n)))
    }

    /// The sky light left at ground point `(x, y)` by the cars above and beside it.
    #[inline]
    fn ground_occlusion(&self, x: f32, y: f32) -> f32 {
        let mut open = 1.0f32;
        for c in &self.contacts {
            let (dx, dy) = (x - c.centre[0], y - c.centre[1]);
            let lx = (c.cos_sin[0] * dx + c.cos_sin[1] * dy).abs() - c.half[0];
            let ly = (-c.cos_sin[1] * dx + c.cos_sin[0] * dy).abs() - c.half[1];
            if lx > CONTACT_REACH_M || ly > CONTACT_REACH_M {
                continue;
            }
            // signed distance to the rectangle (negative inside)
            let outside = (lx.max(0.0) * lx.max(0.0) + ly.max(0.0) * ly.max(0.0)).sqrt();
            let sd = if lx > 0.0 || ly > 0.0 {
                outside
            } else {
                lx.max(ly)
            };
            let k = smoothstep(CONTACT_REACH_M, -CONTACT_DEPTH_M, sd);
            open *= 1.0 - 0.75 * k;
        }
        open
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
        let Some(st) = self.smooth.get(t.smooth as usize) else {
            return self.flat_surface(t, d, depth);
        };
        // the shaded point relative to the camera centre, and its barycentric coordinates
        let q = [d[0] * depth, d[1] * depth, d[2] * depth];
        let pa = [q[0] - st.a[0], q[1] - st.a[1], q[2] - st.a[2]];
        let (b1, b2) = (dot(st.g1, pa), dot(st.g2, pa));
        let n = normalize(core::array::from_fn(|k| {
            st.n0[k] + b1 * st.dn1[k] + b2 * st.dn2[k]
        }));
        let mut sp = SurfacePoint {
            albedo: t.albedo,
            emit: t.emit,
            spec: t.spec,
            reflect: t.reflect,
        };
        if st.detail != Detail::None {
            let uv = [
                st.uv0[0] + b1 * st.duv1[0] + b2 * st.duv2[0],
                st.uv0[1] + b1 * st.duv1[1] + b2 * st.duv2[1],
            ];
            paint_detail(st.detail, uv, &mut sp);
        }
        let o = &self.origin;
        let p = [o[0] + q[0], o[1] + q[1], o[2] + q[2]];
        if t.noise > 0.0 {
            sp.albedo = mul(sp.albedo, self.noise_factor(t, p));
        }
        let l = &self.look.lighting;
        let hemi = 0.6 + 0.4 * n[2];
        // the sun's direct term, times its visibility in the shadow map (tested along the
        // interpolated normal: a face slightly turned from the sun still shades smoothly)
        let mut sun = dot(n, self.sun).max(0.0);
        if sun > 0.0 {
            sun *= self.shadow.map_or(1.0, |m| m.visibility(p, Some(n)));
        }
        let mut c: Rgb = core::array::from_fn(|k| {
            sp.albedo[k] * (l.ambient[k] * hemi + l.sun[k] * sun + sp.emit)
        });
        if sp.spec > 0.0 || sp.reflect > 0.0 {
            let dn = normalize(d);
            let v = [-dn[0], -dn[1], -dn[2]];
            let nv = dot(n, v).max(0.0);
            if sp.spec > 0.0 && sun > 0.0 {
                let h = normalize([v[0] + self.sun[0], v[1] + self.sun[1], v[2] + self.sun[2]]);
                // the highlight fades in with the sun's term, so it follows the shadow too
                let s = sp.spec * pow2n(dot(n, h).max(0.0), t.squarings) * (4.0 * sun).min(1.0);
                c = [
                    c[0] + l.sun[0] * s,
                    c[1] + l.sun[1] * s,
                    c[2] + l.sun[2] * s,
                ];
            }
            if sp.reflect > 0.0 {
                let k = 2.0 * dot(dn, n);
                let r = [dn[0] - k * n[0], dn[1] - k * n[1], dn[2] - k * n[2]];
                let env = if r[2] > 0.0 {
                    self.sky_env(r)
                } else {
                    self.ground_far
                };
                // Schlick's approximation of the Fresnel reflectance
                let f = 1.0 - nv;
                let f2 = f * f;
                let fresnel = (t.r0 + (1.0 - t.r0) * f2 * f2 * f) * sp.reflect;
                c = mix(c, env, fresnel.min(1.0));
            }
        }
        c
    }

    /// The texture-noise factor at world point `p` on triangle `t`.
    #[inline]
    fn noise_factor(&self, t: &TriShade, p: [f32; 3]) -> f32 {
        let (a, b) = match t.axis {
            0 => (p[1], p[2]),
            1 => (p[0], p[2]),
            _ => (p[0], p[1]),
        };
        let off = self.look.paint_offset;
        let s = 1.0 / t.noise_m;
        let n = self.textures.fine.sample(a * s + off[0], b * s + off[1]);
        1.0 + t.noise * (2.0 * n - 1.0)
    }

    /// A flat-shaded triangle (the clutter): lighting precomputed per triangle, the
    /// shadow per point.
    fn flat_surface(&self, t: &TriShade, d: [f32; 3], depth: f32) -> Rgb {
        let o = &self.origin;
        let p = [
            o[0] + d[0] * depth,
            o[1] + d[1] * depth,
            o[2] + d[2] * depth,
        ];
        // the sun's share at this point (cast shadows); 0 for faces turned from the sun
        let sun_vis = self.sun_visibility(t, p);
        let mut c = add(t.lit, mul(t.sunlit, sun_vis));
        if t.noise > 0.0 {
            c = mul(c, self.noise_factor(t, p));
        }
        if t.spec > 0.0 || t.reflect > 0.0 {
            let dn = normalize(d);
            let v = [-dn[0], -dn[1], -dn[2]];
            let nv = dot(t.n, v).max(0.0);
            if t.spec > 0.0 {
                let h = normalize([v[0] + self.sun[0], v[1] + self.sun[1], v[2] + self.sun[2]]);
                let s = t.spec * sun_vis * pow2n(dot(t.n, h).max(0.0), t.squarings);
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
}
