//! Heatmap decoding: argmax plus sub-pixel refinement.
//!
//! Coordinates are in heatmap cells with the centre of cell `(i, j)` at `(i, j)` (OpenCV's
//! pixel-centre convention). The refinement fits a quadratic to the logarithm of the heatmap
//! around the argmax and takes one Newton step (the Taylor-expansion refinement of
//! "Distribution-Aware Coordinate Representation for Human Pose Estimation", Zhang et al.,
//! CVPR 2020): for a sampled Gaussian blob the log is exactly quadratic, so the step lands on
//! the true centre up to rounding. For other blob shapes the step is a second-order estimate.
//! When the log-Hessian is not negative definite (flat tops, noise, non-positive values) the
//! decoder falls back to independent 1-D parabola fits on the raw values, and to the argmax
//! itself where even those are degenerate. The step is clamped to half a cell, so the result
//! always stays within the argmax cell.

/// Smallest value taken into the logarithm; keeps `ln` finite near zero and below.
const LOG_FLOOR: f32 = 1e-10;

/// One decoded heatmap peak.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HeatmapPeak {
    /// Column of the peak, heatmap cells (cell centres at integers).
    pub x: f64,
    /// Row of the peak, heatmap cells (cell centres at integers).
    pub y: f64,
    /// The heatmap's maximum value (the raw network output at the argmax cell).
    pub peak: f32,
}

/// Why a heatmap could not be decoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// Width or height is zero.
    #[error("heatmap has zero width or height ({width}x{height})")]
    Empty {
        /// Width, cells.
        width: usize,
        /// Height, cells.
        height: usize,
    },
    /// The slice length is not `width * height` (times the channel count for a stack).
    #[error("heatmap data has {found} values, expected {expected}")]
    WrongLength {
        /// Values expected.
        expected: usize,
        /// Values found.
        found: usize,
    },
    /// Every value is NaN (the network produced no usable output).
    #[error("heatmap contains no finite value")]
    NoFiniteValue,
}

/// Decodes the peak of one heatmap stored row-major (`data[y * width + x]`).
///
/// NaN values are ignored when looking for the argmax; a heatmap with no finite value is an
/// error.
pub fn decode_heatmap(
    data: &[f32],
    width: usize,
    height: usize,
) -> Result<HeatmapPeak, DecodeError> {
    if width == 0 || height == 0 {
        return Err(DecodeError::Empty { width, height });
    }
    if data.len() != width * height {
        return Err(DecodeError::WrongLength {
            expected: width * height,
            found: data.len(),
        });
    }
    let mut best: Option<(usize, f32)> = None;
    for (i, &v) in data.iter().enumerate() {
        if !v.is_finite() {
            continue;
        }
        match best {
            Some((_, b)) if v <= b => {}
            _ => best = Some((i, v)),
        }
    }
    let (index, peak) = best.ok_or(DecodeError::NoFiniteValue)?;
    let (ix, iy) = (index % width, index / width);
    let (dx, dy) = refine(data, width, height, ix, iy);
    Ok(HeatmapPeak {
        x: ix as f64 + dx,
        y: iy as f64 + dy,
        peak,
    })
}

/// Decodes `channels` heatmaps stored back to back (`[channels][height][width]`, the layout of
/// one image of an NCHW tensor).
pub fn decode_heatmaps(
    data: &[f32],
    channels: usize,
    width: usize,
    height: usize,
) -> Result<Vec<HeatmapPeak>, DecodeError> {
    let plane = width * height;
    if data.len() != channels * plane {
        return Err(DecodeError::WrongLength {
            expected: channels * plane,
            found: data.len(),
        });
    }
    if plane == 0 {
        return Err(DecodeError::Empty { width, height });
    }
    data.chunks_exact(plane)
        .map(|h| decode_heatmap(h, width, height))
        .collect()
}

/// Sub-cell offset of the peak from the argmax cell `(ix, iy)`.
fn refine(data: &[f32], width: usize, height: usize, ix: usize, iy: usize) -> (f64, f64) {
    let at = |x: usize, y: usize| -> f64 {
        let v = data[y * width + x];
        if v.is_finite() {
            v as f64
        } else {
            f64::NAN
        }
    };
    let has_x = ix > 0 && ix + 1 < width;
    let has_y = iy > 0 && iy + 1 < height;

    // Newton step on the log-heatmap when the full 3x3 neighbourhood exists.
    if has_x && has_y {
        let l = |x: usize, y: usize| -> f64 { (at(x, y).max(LOG_FLOOR as f64)).ln() };
        let c = l(ix, iy);
        let gx = 0.5 * (l(ix + 1, iy) - l(ix - 1, iy));
        let gy = 0.5 * (l(ix, iy + 1) - l(ix, iy - 1));
        let hxx = l(ix + 1, iy) - 2.0 * c + l(ix - 1, iy);
        let hyy = l(ix, iy + 1) - 2.0 * c + l(ix, iy - 1);
        let hxy =
            0.25 * (l(ix + 1, iy + 1) - l(ix + 1, iy - 1) - l(ix - 1, iy + 1) + l(ix - 1, iy - 1));
        let det = hxx * hyy - hxy * hxy;
        // Negative definite: hxx < 0 and det > 0.
        if hxx < 0.0 && det > 1e-12 && gx.is_finite() && gy.is_finite() && det.is_finite() {
            let dx = -(hyy * gx - hxy * gy) / det;
            let dy = -(hxx * gy - hxy * gx) / det;
            if dx.is_finite() && dy.is_finite() {
                return (clamp_half(dx), clamp_half(dy));
            }
        }
    }
    // Fallback: 1-D parabolas on the raw values, per axis where neighbours exist.
    let dx = if has_x {
        parabola(at(ix - 1, iy), at(ix, iy), at(ix + 1, iy))
    } else {
        0.0
    };
    let dy = if has_y {
        parabola(at(ix, iy - 1), at(ix, iy), at(ix, iy + 1))
    } else {
        0.0
    };
    (dx, dy)
}

/// Vertex offset of the parabola through (-1, a), (0, b), (1, c); 0 when degenerate.
fn parabola(a: f64, b: f64, c: f64) -> f64 {
    let denom = a - 2.0 * b + c;
    // NaN denominators fail `denom < 0.0` too.
    if denom.is_nan() || denom >= 0.0 || !a.is_finite() || !c.is_finite() {
        return 0.0;
    }
    clamp_half(0.5 * (a - c) / denom)
}

fn clamp_half(v: f64) -> f64 {
    v.clamp(-0.5, 0.5)
}

/// Renders an isotropic Gaussian `amplitude * exp(-r^2 / (2 sigma^2))` centred at `(cx, cy)`
/// (cell coordinates) into a `width x height` heatmap. Used to build synthetic heatmaps and
/// the exact-output test models; kept here so tests and tools share one definition.
pub fn gaussian_heatmap(
    width: usize,
    height: usize,
    cx: f64,
    cy: f64,
    sigma: f64,
    amplitude: f32,
) -> Vec<f32> {
    let mut out = vec![0.0f32; width * height];
    let k = 1.0 / (2.0 * sigma * sigma);
    for y in 0..height {
        for x in 0..width {
            let dx = x as f64 - cx;
            let dy = y as f64 - cy;
            out[y * width + x] = (amplitude as f64 * (-(dx * dx + dy * dy) * k).exp()) as f32;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_for_sampled_gaussians() {
        // f32 storage limits the accuracy; the bound the README states is 0.01 cell.
        let mut worst = 0.0f64;
        for i in 0..200 {
            let cx = 5.0 + (i as f64 * 0.6180339887).fract() * 53.0;
            let cy = 5.0 + (i as f64 * 0.4142135623).fract() * 53.0;
            let sigma = 1.0 + (i % 5) as f64 * 0.5;
            let h = gaussian_heatmap(64, 64, cx, cy, sigma, 0.9);
            let p = decode_heatmap(&h, 64, 64).unwrap();
            worst = worst.max((p.x - cx).abs()).max((p.y - cy).abs());
        }
        assert!(worst < 1e-3, "worst error {worst} cells");
    }

    /// Deterministic uniform numbers in [0, 1).
    fn lcg(state: &mut u64) -> f64 {
        *state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (*state >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Mean and worst error (cells, Euclidean) over 400 Gaussians of width `sigma` with
    /// uniform noise of +-`noise` times the amplitude added to every cell.
    fn noisy_errors(sigma: f64, noise: f64) -> (f64, f64) {
        let mut state = 12345u64 + (sigma * 100.0) as u64;
        let (mut sum, mut worst) = (0.0f64, 0.0f64);
        let n = 400;
        for _ in 0..n {
            let cx = 8.0 + lcg(&mut state) * 48.0;
            let cy = 8.0 + lcg(&mut state) * 48.0;
            let mut h = gaussian_heatmap(64, 64, cx, cy, sigma, 1.0);
            for v in h.iter_mut() {
                *v += ((lcg(&mut state) * 2.0 - 1.0) * noise) as f32;
            }
            let p = decode_heatmap(&h, 64, 64).unwrap();
            let e = (p.x - cx).hypot(p.y - cy);
            sum += e;
            worst = worst.max(e);
        }
        (sum / n as f64, worst)
    }

    #[test]
    fn accuracy_bounds_with_noise() {
        // The bounds the README states (cells of the 64x64 heatmap; 1 cell = 4 input px).
        for (sigma, noise, mean_bound, worst_bound) in [
            (1.0, 0.01, 0.02, 0.05),
            (2.0, 0.01, 0.05, 0.12),
            (3.0, 0.01, 0.10, 0.30),
            (2.0, 0.05, 0.25, 0.50),
        ] {
            let (mean, worst) = noisy_errors(sigma, noise);
            eprintln!("sigma {sigma} noise {noise}: mean {mean:.4} worst {worst:.4} cells");
            assert!(
                mean < mean_bound && worst < worst_bound,
                "sigma {sigma} noise {noise}: mean {mean} worst {worst}"
            );
        }
    }

    #[test]
    fn plain_argmax_would_be_off_by_up_to_half_a_cell() {
        // Negative control: the refinement is what buys the accuracy.
        let h = gaussian_heatmap(64, 64, 20.4, 30.45, 2.0, 1.0);
        let p = decode_heatmap(&h, 64, 64).unwrap();
        assert!((p.x - 20.4).abs() < 1e-3 && (p.y - 30.45).abs() < 1e-3);
        assert!((20.0f64 - 20.4).abs() > 0.3);
    }

    #[test]
    fn border_peaks_and_degenerate_maps_do_not_panic() {
        let h = gaussian_heatmap(16, 16, 0.0, 15.0, 1.5, 1.0);
        let p = decode_heatmap(&h, 16, 16).unwrap();
        assert_eq!((p.x, p.y), (0.0, 15.0));

        let flat = vec![0.25f32; 64];
        let p = decode_heatmap(&flat, 8, 8).unwrap();
        assert_eq!((p.x, p.y, p.peak), (0.0, 0.0, 0.25));

        let negative = vec![-1.0f32; 9];
        assert!(decode_heatmap(&negative, 3, 3).is_ok());

        let nan = vec![f32::NAN; 9];
        assert_eq!(decode_heatmap(&nan, 3, 3), Err(DecodeError::NoFiniteValue));
        assert_eq!(
            decode_heatmap(&[0.0; 5], 3, 3),
            Err(DecodeError::WrongLength {
                expected: 9,
                found: 5
            })
        );
        assert_eq!(
            decode_heatmap(&[], 0, 3),
            Err(DecodeError::Empty {
                width: 0,
                height: 3
            })
        );
    }

    #[test]
    fn stacks_decode_per_channel() {
        let mut data = gaussian_heatmap(32, 24, 3.3, 4.4, 1.5, 0.8);
        data.extend(gaussian_heatmap(32, 24, 20.7, 10.2, 2.0, 0.3));
        let peaks = decode_heatmaps(&data, 2, 32, 24).unwrap();
        assert!((peaks[0].x - 3.3).abs() < 1e-3 && (peaks[0].y - 4.4).abs() < 1e-3);
        assert!((peaks[1].x - 20.7).abs() < 1e-3 && (peaks[1].y - 10.2).abs() < 1e-3);
        assert!((peaks[1].peak - 0.3).abs() < 0.05);
    }
}
