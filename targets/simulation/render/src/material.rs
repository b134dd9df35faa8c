//! The car's procedural details, painted per shaded point in the triangle's own 2-D
//! detail coordinates ([`crate::mesh::CornerShading::uv`]): door seams and handles, tyre
//! tread and sidewall, rim spokes, head-light reflectors, tail-light clusters, number
//! plates, the grille's slats and the wipers. Details that are a few millimetres to
//! centimetres across look the same from 3-15 m as geometry would, for the cost of a few
//! comparisons per point: no trigonometry, powers or library rounding calls.

use super::mesh::Detail;
use super::scene::Rgb;

/// A surface's response at one point, before lighting.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfacePoint {
    /// Diffuse albedo.
    pub albedo: Rgb,
    /// Emission, as a multiple of the albedo.
    pub emit: f32,
    /// Sun highlight strength.
    pub spec: f32,
    /// Environment reflection weight.
    pub reflect: f32,
}

/// `x - floor(x)` without a library call (the baseline x86-64 target has no rounding
/// instruction); exact for `|x| < 2^31`.
#[inline]
pub fn fract(x: f32) -> f32 {
    let i = x as i32 as f32;
    let f = if i > x { i - 1.0 } else { i };
    x - f
}

#[inline]
fn scale(c: Rgb, k: f32) -> Rgb {
    [c[0] * k, c[1] * k, c[2] * k]
}

/// Distance of `x` to the nearest integer.
#[inline]
fn to_integer(x: f32) -> f32 {
    let f = fract(x);
    f.min(1.0 - f)
}

/// A small hash of an integer cell to `[0, 1)` (plate characters).
#[inline]
fn cell_hash(i: i32) -> u32 {
    let mut h = (i as u32).wrapping_mul(0x9E37_79B9);
    h ^= h >> 15;
    h = h.wrapping_mul(0x85EB_CA6B);
    h ^ (h >> 13)
}

/// Paints `detail` at detail coordinates `uv` onto `s`.
#[inline]
pub fn paint_detail(detail: Detail, uv: [f32; 2], s: &mut SurfacePoint) {
    let [u, v] = uv;
    match detail {
        Detail::None => {}
        Detail::DoorPanel => door_panel(u, v, s),
        Detail::Tread => {
            // two circumferential grooves and lateral sipes
            let across = fract(v * 20.0);
            let around = fract(u * 28.0);
            if across < 0.18 || around < 0.22 {
                s.albedo = scale(s.albedo, 0.45);
                s.spec *= 0.3;
            }
        }
        Detail::Sidewall => {
            // a worn shoulder, a raised lettering band, the bead near the rim
            let k = if v > 0.94 {
                1.25
            } else if v > 0.8 && v < 0.86 && fract(u * 6.0) < 0.55 {
                1.35
            } else if v < 0.66 {
                0.7
            } else {
                1.0
            };
            s.albedo = scale(s.albedo, k);
        }
        Detail::RimFace => rim_face(u, v, s),
        Detail::HeadLens => head_lens(u, v, s),
        Detail::TailLens => tail_lens(u, v, s),
        Detail::Plate => plate(u, v, s),
        Detail::Grille => {
            if fract(v * 40.0) < 0.45 {
                s.albedo = scale(s.albedo, 0.3);
                s.spec *= 0.2;
                s.reflect *= 0.2;
            } else {
                s.albedo = scale(s.albedo, 1.4);
            }
        }
        Detail::SideWindow => {
            // the interior behind the glass: head rests of the front and rear seats
            // against the dark cabin
            for uc in [0.25f32, 0.66] {
                let (du, dv) = ((u - uc) * 12.0, (v - 0.28) * 6.0);
                if du * du + dv * dv < 1.0 {
                    s.albedo = [0.05, 0.05, 0.055];
                    return;
                }
            }
        }
        Detail::Windscreen => {
            // two parked wiper blades across the base of the glass
            for u0 in [-0.8f32, -0.05] {
                let t = (u - u0) * (1.0 / 0.7);
                if (0.0..=1.0).contains(&t) {
                    let line = 0.025 + 0.06 * t;
                    if (v - line).abs() < 0.008 {
                        *s = SurfacePoint {
                            albedo: [0.02, 0.02, 0.02],
                            emit: 0.0,
                            spec: 0.1,
                            reflect: 0.05,
                        };
                    }
                }
            }
        }
    }
}

/// Door seams (dark lines where the panels meet) and handles on a body side.
fn door_panel(u: f32, v: f32, s: &mut SurfacePoint) {
    if !(0.06..=1.0).contains(&v) || !(-0.02..=2.02).contains(&u) {
        return;
    }
    let seam_u = to_integer(u) < 0.005 && u > -0.01;
    let seam_v = (v - 0.1).abs() < 0.008 && u > 0.0;
    if seam_u || seam_v {
        s.albedo = scale(s.albedo, 0.25);
        s.reflect *= 0.3;
        s.spec *= 0.3;
        return;
    }
    // a handle behind each door's front third, just below the belt line
    let fu = fract(u);
    if (0.66..0.8).contains(&fu) && (0.8..0.86).contains(&v) && u > 0.0 {
        s.albedo = scale(s.albedo, 0.55);
        s.spec *= 1.5;
    }
}

/// A wheel face: hub cap, five spokes, dark gaps (the brake disc), the rim's lip.
fn rim_face(turns: f32, r: f32, s: &mut SurfacePoint) {
    let dark = |s: &mut SurfacePoint, k: f32| {
        s.albedo = scale(s.albedo, k);
        s.spec *= 0.3;
        s.reflect *= 0.3;
    };
    if r < 0.2 {
        s.albedo = scale(s.albedo, 1.1);
    } else if r < 0.25 {
        dark(s, 0.35);
    } else if r < 0.88 {
        // spokes narrow towards the rim
        let f = fract(turns * 5.0);
        let half = 0.16 + 0.08 * (0.88 - r);
        if (f - 0.5).abs() > half {
            dark(s, 0.18);
        }
    } else if r > 0.97 {
        dark(s, 0.5);
    } else {
        s.albedo = scale(s.albedo, 1.15);
    }
}

/// A head lamp: a chrome reflector behind clear glass, two projector bowls, a daytime
/// running-light strip along the top, a dark frame.
fn head_lens(u: f32, v: f32, s: &mut SurfacePoint) {
    if u.abs() > 0.9 || v.abs() > 0.88 {
        *s = SurfacePoint {
            albedo: [0.03, 0.03, 0.035],
            emit: 0.0,
            spec: 0.6,
            reflect: 0.4,
        };
        return;
    }
    if v > 0.5 && v < 0.75 && u > -0.8 {
        s.albedo = [0.95, 0.95, 0.98];
        s.emit = 1.4;
        return;
    }
    for uc in [-0.45f32, 0.4] {
        let (du, dv) = ((u - uc) * 2.5, v + 0.1);
        let d2 = du * du + dv * dv;
        if d2 < 0.04 {
            // the projector lens: bright, slightly blue
            s.albedo = [0.75, 0.8, 0.9];
            s.emit = 0.5;
            return;
        }
        if d2 < 0.36 {
            // the bowl: polished, darker towards its rim
            s.albedo = scale(s.albedo, 0.35 + 0.8 * (0.36 - d2));
            s.reflect = s.reflect.max(0.9);
            return;
        }
    }
    s.albedo = scale(s.albedo, 0.7);
}

/// A tail-light cluster: red bands, a white reversing lamp on the inner side, an amber
/// indicator on the outer side, a dark frame.
fn tail_lens(u: f32, v: f32, s: &mut SurfacePoint) {
    if u.abs() > 0.9 || v.abs() > 0.85 {
        s.albedo = [0.04, 0.01, 0.01];
        s.emit = 0.0;
        return;
    }
    if u < -0.45 && v.abs() < 0.45 {
        s.albedo = [0.8, 0.8, 0.78];
        s.emit = 0.05;
        return;
    }
    if u > 0.55 && v < -0.1 {
        s.albedo = [0.9, 0.45, 0.05];
        s.emit = 0.15;
        return;
    }
    let band = fract(v * 2.0 + 0.25) < 0.5;
    let k = if band { 1.25 } else { 0.7 };
    s.albedo = scale(s.albedo, k);
    s.emit *= k;
}

/// A number plate (520 x 110 mm, white with a dark border and characters) centred on the
/// detail coordinates' origin; outside it the base material.
fn plate(y: f32, z: f32, s: &mut SurfacePoint) {
    let (ay, az) = (y.abs(), z.abs());
    if ay > 0.26 || az > 0.055 {
        return;
    }
    let white = SurfacePoint {
        albedo: [0.82, 0.82, 0.78],
        emit: 0.0,
        spec: 0.3,
        reflect: 0.15,
    };
    let black = SurfacePoint {
        albedo: [0.03, 0.03, 0.03],
        ..white
    };
    if ay > 0.25 || az > 0.047 {
        *s = black;
        return;
    }
    // seven characters, each a 3 x 5 grid of strokes drawn from a hash of its index
    if ay < 0.2 && az < 0.035 {
        let cx = (y + 0.2) * (7.0 / 0.4);
        let ci = cx as i32;
        let fx = cx - ci as f32;
        if (0.12..0.88).contains(&fx) {
            let col = ((fx - 0.12) * (3.0 / 0.76)) as u32;
            let row = ((z + 0.035) * (5.0 / 0.07)) as u32;
            let bit = col.min(2) * 5 + row.min(4);
            if (cell_hash(ci) >> bit) & 1 == 1 {
                *s = black;
                return;
            }
        }
    }
    *s = white;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn base() -> SurfacePoint {
        SurfacePoint {
            albedo: [0.5, 0.5, 0.5],
            emit: 0.0,
            spec: 1.0,
            reflect: 1.0,
        }
    }

    #[test]
    fn fract_matches_the_library() {
        for i in -2000..2000 {
            let x = i as f32 * 0.0137;
            assert!((fract(x) - (x - x.floor())).abs() < 1e-6, "{x}");
        }
    }

    #[test]
    fn a_seam_darkens_the_door_line_and_leaves_the_panel() {
        let mut s = base();
        paint_detail(Detail::DoorPanel, [1.0, 0.5], &mut s);
        assert!(s.albedo[0] < 0.2);
        let mut s = base();
        paint_detail(Detail::DoorPanel, [0.3, 0.5], &mut s);
        assert_eq!(s, base());
    }

    #[test]
    fn the_plate_is_white_in_its_middle_and_absent_outside() {
        let mut s = base();
        paint_detail(Detail::Plate, [0.0, 0.042], &mut s);
        assert!(s.albedo[0] > 0.8);
        let mut s = base();
        paint_detail(Detail::Plate, [0.4, 0.0], &mut s);
        assert_eq!(s, base());
    }
}
