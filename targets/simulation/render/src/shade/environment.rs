//! The environment's shading: the sky (gradient, clouds, sun glow, skyline), its
//! reflection in surfaces, and the ground (the ground kind's pattern, painted markings,
//! cast shadows, darkening under the cars, haze).

use super::*;

impl Shader<'_> {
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
    pub(super) fn sky_env(&self, d: [f32; 3]) -> Rgb {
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
        let tx = &self.textures;
        let o = self.origin;
        let t = -o[2] / d[2];
        let (x, y) = (o[0] + d[0] * t, o[1] + d[1] * t);
        let len = dot(d, d).sqrt();
        let dist = t * len;
        // the ground a sample spans, metres: detail finer than it fades out (no shimmer)
        let footprint = dist * SAMPLE_ANGLE_RAD * (len / -d[2]).min(8.0);
        let detail = |cell_m: f32| (1.5 - footprint / cell_m).clamp(0.0, 1.0);
        let [sn, cs] = self.ground_axes;
        let (gx, gy) = (x - g.offset[0], y - g.offset[1]);
        let (u, v) = (cs * gx + sn * gy, -sn * gx + cs * gy);
        let coarse = tx.coarse.sample(u / g.coarse_m, v / g.coarse_m);
        let fine = tx.fine.sample(u / g.fine_m, v / g.fine_m);
        let mut albedo = mix(g.base, g.alt, coarse);
        let fine_k = g.contrast * detail(g.fine_m);
        albedo = mul(albedo, 1.0 + fine_k * (2.0 * fine - 1.0));
        let grain_k = g.grain_contrast * detail(g.grain_m.max(0.004));
        match g.kind {
            GroundKind::Asphalt | GroundKind::Concrete if grain_k > 0.0 => {
                // aggregate specks
                let c = tx.cells.sample_nearest(u / g.grain_m, v / g.grain_m);
                albedo = mul(albedo, 1.0 + grain_k * (2.0 * c - 1.0));
            }
            GroundKind::Gravel if grain_k > 0.0 => {
                // stones: one shade per cell, darker gaps between them
                let (cu, cv) = (u / g.grain_m, v / g.grain_m);
                let c = tx.cells.sample_nearest(cu, cv);
                let (fu, fv) = (cu - cu.floor() - 0.5, cv - cv.floor() - 0.5);
                let round = 1.0 - 1.6 * (fu * fu + fv * fv);
                albedo = mul(
                    albedo,
                    (1.0 + grain_k * (1.6 * c - 0.8)) * (0.75 + 0.25 * round),
                );
            }
            GroundKind::Grass if grain_k > 0.0 => {
                // blades: streaks across two directions, dark roots between
                let a = tx.fine.sample(u / g.grain_m, v / (4.0 * g.grain_m));
                let b = tx.fine.sample(v / g.grain_m + 31.0, u / (4.0 * g.grain_m));
                let blade = (a.max(b) - 0.35).max(0.0) * 1.6;
                albedo = mul(albedo, 1.0 + grain_k * (blade - 0.5));
            }
            GroundKind::Paving => {
                let [bl, bw] = g.block_m;
                let row = (v / bw).floor();
                // running bond: odd rows shifted by half a block
                let shift = 0.5 * bl * (row - 2.0 * (0.5 * row).floor());
                let col = ((u + shift) / bl).floor();
                let (fu, fv) = ((u + shift) / bl - col, v / bw - row);
                let edge = (fu.min(1.0 - fu) * bl).min(fv.min(1.0 - fv) * bw);
                let shade = tx.cells.sample_nearest(col, row);
                albedo = mul(albedo, 1.0 + g.grain_contrast * (2.0 * shade - 1.0));
                let joint = detail(0.006);
                if edge < 0.005 {
                    albedo = mul(albedo, 1.0 - 0.6 * joint);
                } else if edge < 0.012 {
                    // bevelled block edges
                    albedo = mul(albedo, 1.0 - 0.2 * joint);
                }
            }
            _ => {}
        }
        if g.tiles_m > 0.0 {
            let (fu, fv) = ((u / g.tiles_m).fract().abs(), (v / g.tiles_m).fract().abs());
            let edge = fu.min(1.0 - fu).min(fv.min(1.0 - fv)) * g.tiles_m;
            if edge < 0.012 {
                albedo = mul(albedo, 1.0 - 0.45 * detail(0.012));
            }
        }
        albedo = self.markings(albedo, x, y, fine, coarse, footprint);
        let l = &self.look.lighting;
        let lz = self.sun[2].max(0.0);
        let open = self.ground_occlusion(x, y);
        let sun_k = if lz > 0.0 {
            lz * self.shadow.map_or(1.0, |m| m.visibility([x, y, 0.0], None))
        } else {
            0.0
        };
        let lit: Rgb = core::array::from_fn(|k| {
            albedo[k] * (l.ambient[k] * open + l.sun[k] * sun_k * (0.5 + 0.5 * open))
        });
        let haze = 1.0 - exp_neg(dist / g.haze_m);
        mix(lit, self.look.sky.horizon, haze)
    }

    /// Painted markings over the ground's albedo at `(x, y)`; `fine` and `coarse` are the
    /// ground's noise there (worn paint), `footprint` the ground a sample spans.
    #[inline]
    fn markings(&self, albedo: Rgb, x: f32, y: f32, fine: f32, coarse: f32, footprint: f32) -> Rgb {
        let m = &self.look.ground.markings;
        if m.kind == MarkingKind::None {
            return albedo;
        }
        let [sn, cs] = self.marking_axes;
        let (mx, my) = (x - m.origin[0], y - m.origin[1]);
        let (u, v) = (cs * mx + sn * my, -sn * mx + cs * my);
        if u.abs() > m.extent_m[0] || v.abs() > m.extent_m[1] {
            return albedo;
        }
        let half = 0.5 * m.width_m;
        // a line narrower than a sample is drawn wider and fainter (about the same mean)
        let drawn = half.max(0.5 * footprint);
        let strength = (half / drawn).min(1.0);
        let on = match m.kind {
            MarkingKind::None => false,
            MarkingKind::Line => v.abs() < drawn,
            MarkingKind::Dashes => {
                v.abs() < drawn && u.rem_euclid(m.length_m + m.spacing_m) < m.length_m
            }
            MarkingKind::Bays => {
                // double rows of bays back to back, an aisle between double rows
                const AISLE_M: f32 = 6.0;
                let period = 2.0 * m.length_m + AISLE_M;
                let r = u.rem_euclid(period);
                let in_rows = r < 2.0 * m.length_m;
                let sep = (v - m.spacing_m * (v / m.spacing_m).round()).abs() < drawn;
                let back = (r - m.length_m).abs() < drawn;
                in_rows && (sep || back)
            }
        };
        if !on {
            return albedo;
        }
        let worn = (1.0 - m.wear * (0.6 * fine + 0.8 * coarse)).clamp(0.0, 1.0);
        mix(albedo, m.colour, 0.92 * worn * strength)
    }
}
