//! After shading: optional Gaussian blur, white balance and exposure (the look's, times
//! the camera's drifted gains), the sensor's shot and read noise in linear space
//! ([`crate::sensor`]), gamma encoding and the look's additive 8-bit noise, into 8-bit RGB.

use super::scene::PostFx;
use super::sensor::{gauss_from_bits, CameraEffects};
use super::texture::mix64;

/// Entries of the linear-to-sRGB table.
const LUT_SIZE: usize = 4096;

/// Linear `[0, 1]` to 8-bit gamma-encoded values (power 1/2.2), by table.
#[derive(Clone, Debug)]
pub struct GammaLut(Vec<f32>);

impl GammaLut {
    /// The table.
    pub fn new() -> Self {
        Self(
            (0..LUT_SIZE)
                .map(|i| 255.0 * (i as f32 / (LUT_SIZE - 1) as f32).powf(1.0 / 2.2))
                .collect(),
        )
    }

    #[inline]
    fn encode(&self, v: f32) -> f32 {
        let i = (v.clamp(0.0, 1.0) * (LUT_SIZE - 1) as f32 + 0.5) as usize;
        self.0[i.min(LUT_SIZE - 1)]
    }
}

impl Default for GammaLut {
    fn default() -> Self {
        Self::new()
    }
}

/// Blurs an interleaved RGB `f32` image in place with a separable Gaussian of `sigma`
/// pixels (edges clamped).
pub fn gaussian_blur(img: &mut [f32], width: usize, height: usize, sigma: f32) {
    if sigma.is_nan() || sigma <= 0.05 || width == 0 || height == 0 {
        return;
    }
    let radius = (3.0 * sigma).ceil() as i64;
    let mut kernel: Vec<f32> = (-radius..=radius)
        .map(|i| (-(i * i) as f32 / (2.0 * sigma * sigma)).exp())
        .collect();
    let sum: f32 = kernel.iter().sum();
    kernel.iter_mut().for_each(|k| *k /= sum);
    let mut tmp = vec![0.0f32; img.len()];
    let (w, h) = (width as i64, height as i64);
    for y in 0..h {
        for x in 0..w {
            let mut acc = [0.0f32; 3];
            for (k, kv) in kernel.iter().enumerate() {
                let xx = (x + k as i64 - radius).clamp(0, w - 1);
                let i = ((y * w + xx) * 3) as usize;
                acc[0] += kv * img[i];
                acc[1] += kv * img[i + 1];
                acc[2] += kv * img[i + 2];
            }
            let o = ((y * w + x) * 3) as usize;
            tmp[o..o + 3].copy_from_slice(&acc);
        }
    }
    for y in 0..h {
        for x in 0..w {
            let mut acc = [0.0f32; 3];
            for (k, kv) in kernel.iter().enumerate() {
                let yy = (y + k as i64 - radius).clamp(0, h - 1);
                let i = ((yy * w + x) * 3) as usize;
                acc[0] += kv * tmp[i];
                acc[1] += kv * tmp[i + 1];
                acc[2] += kv * tmp[i + 2];
            }
            let o = ((y * w + x) * 3) as usize;
            img[o..o + 3].copy_from_slice(&acc);
        }
    }
}

/// Linear RGB to 8-bit: white balance, exposure, gamma, then sensor noise (an ideal
/// camera: no shot or read noise, unit drift gains).
pub fn encode(linear: &[f32], fx: &PostFx, exposure: f32, lut: &GammaLut) -> Vec<u8> {
    let mut out = vec![0u8; linear.len()];
    encode_into(linear, fx, exposure, &CameraEffects::IDEAL, lut, &mut out);
    out
}

/// [`encode`] through `camera` into `out` (as many values as fit both: callers pass
/// `linear.len()` bytes): gains, then the camera's shot and read noise on the linear
/// value (per channel), gamma, then the look's additive noise on the 8-bit value.
pub fn encode_into(
    linear: &[f32],
    fx: &PostFx,
    exposure: f32,
    camera: &CameraEffects,
    lut: &GammaLut,
    out: &mut [u8],
) {
    let gain: [f32; 3] = std::array::from_fn(|c| fx.gain[c] * exposure * camera.gain[c]);
    let noisy_8bit = fx.noise_sigma > 0.0;
    let sensor = camera.noise.is_on();
    let sd = camera.noise.sd_table();
    for (i, (px, o)) in linear
        .chunks_exact(3)
        .zip(out.chunks_exact_mut(3))
        .enumerate()
    {
        let h = if noisy_8bit || sensor {
            mix64(fx.noise_seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15))
        } else {
            0
        };
        // the sensor's draws from a second hash where both noises are on (independent)
        let hs = if sensor && noisy_8bit {
            mix64(h ^ 0x5E45_0A11)
        } else {
            h
        };
        for c in 0..3 {
            let mut lin = px[c] * gain[c];
            if sensor {
                lin += sd.at(lin) * gauss_from_bits(hs >> (21 * c));
            }
            let mut v = lut.encode(lin);
            if noisy_8bit {
                v += fx.noise_sigma * gauss_from_bits(h >> (21 * c));
            }
            o[c] = (v + 0.5).clamp(0.0, 255.0) as u8;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blur_keeps_the_mean_and_spreads_a_point() {
        let (w, h) = (9, 7);
        let mut img = vec![0.0f32; w * h * 3];
        let c = (3 * w + 4) * 3;
        img[c] = 1.0;
        gaussian_blur(&mut img, w, h, 1.0);
        let sum: f32 = img.iter().step_by(3).sum();
        assert!((sum - 1.0).abs() < 1e-4);
        assert!(img[c] < 0.2 && img[c] > 0.1 && img[c + 3] > 0.05);
    }

    #[test]
    fn encoding_is_gamma_and_noise_is_seeded() {
        let lut = GammaLut::new();
        let fx = PostFx {
            blur_sigma_px: 0.0,
            noise_sigma: 0.0,
            gain: [1.0; 3],
            noise_seed: 1,
        };
        let out = encode(&[0.0, 0.5, 1.0], &fx, 1.0, &lut);
        assert_eq!(out[0], 0);
        assert_eq!(out[1], (255.0 * 0.5f32.powf(1.0 / 2.2) + 0.5) as u8);
        assert_eq!(out[2], 255);
        let noisy = PostFx {
            noise_sigma: 3.0,
            ..fx.clone()
        };
        let grey = vec![0.2f32; 3000];
        let a = encode(&grey, &noisy, 1.0, &lut);
        assert_eq!(a, encode(&grey, &noisy, 1.0, &lut));
        let other = PostFx {
            noise_seed: 2,
            ..noisy.clone()
        };
        assert_ne!(a, encode(&grey, &other, 1.0, &lut));
        let mean = a.iter().map(|&v| v as f64).sum::<f64>() / a.len() as f64;
        let sd =
            (a.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / a.len() as f64).sqrt();
        assert!((sd - 3.0).abs() < 0.5, "{sd}");
    }
}
