//! Tileable value-noise textures and a small deterministic hash.

/// The SplitMix64 finaliser: a well-mixed 64-bit hash of a 64-bit value.
pub fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A hash of two values (order matters).
pub fn mix2(a: u64, b: u64) -> u64 {
    mix64(mix64(a) ^ b.rotate_left(17))
}

fn unit(h: u64) -> f32 {
    (h >> 40) as f32 / (1u64 << 24) as f32
}

/// `floor` without a library call (the baseline x86-64 target has no rounding
/// instruction); exact for `|x| < 2^31`, saturating beyond.
#[inline]
pub(crate) fn fast_floor(x: f32) -> i64 {
    let i = x as i64;
    if (i as f32) > x {
        i - 1
    } else {
        i
    }
}

/// A square tileable noise texture with values in about `[0, 1]`, sampled bilinearly with
/// wrap-around.
#[derive(Clone, Debug, PartialEq)]
pub struct NoiseTexture {
    size: usize,
    data: Vec<f32>,
}

impl NoiseTexture {
    /// Sum of value-noise octaves `(cells across the texture, weight)` on a `size x size`
    /// texture (`size` a power of two, each cell count dividing it), normalised to `[0, 1]`.
    pub fn new(seed: u64, size: usize, octaves: &[(usize, f32)]) -> Self {
        let size = size.next_power_of_two().max(4);
        let mut data = vec![0.0f32; size * size];
        let total: f32 = octaves.iter().map(|o| o.1).sum::<f32>().max(1e-6);
        for (k, &(cells, weight)) in octaves.iter().enumerate() {
            let cells = cells.clamp(1, size);
            let lattice: Vec<f32> = (0..cells * cells)
                .map(|i| unit(mix2(seed ^ ((k as u64) << 48), i as u64)))
                .collect();
            let per = size as f32 / cells as f32;
            for j in 0..size {
                let fy = j as f32 / per;
                let (y0, ty) = (fy.floor() as usize % cells, fy.fract());
                let y1 = (y0 + 1) % cells;
                let sy = ty * ty * (3.0 - 2.0 * ty);
                for i in 0..size {
                    let fx = i as f32 / per;
                    let (x0, tx) = (fx.floor() as usize % cells, fx.fract());
                    let x1 = (x0 + 1) % cells;
                    let sx = tx * tx * (3.0 - 2.0 * tx);
                    let a = lattice[y0 * cells + x0];
                    let b = lattice[y0 * cells + x1];
                    let c = lattice[y1 * cells + x0];
                    let d = lattice[y1 * cells + x1];
                    let v = (a + (b - a) * sx) + ((c + (d - c) * sx) - (a + (b - a) * sx)) * sy;
                    data[j * size + i] += v * weight / total;
                }
            }
        }
        Self { size, data }
    }

    /// Bilinear sample at texel coordinates `(u, v)` (any real numbers; the texture repeats).
    #[inline]
    pub fn sample(&self, u: f32, v: f32) -> f32 {
        let n = self.size;
        let mask = n - 1;
        let (iu, iv) = (fast_floor(u), fast_floor(v));
        let (tu, tv) = (u - iu as f32, v - iv as f32);
        // wrap through the two's complement so negative coordinates tile too
        let x0 = (iu as usize) & mask;
        let y0 = (iv as usize) & mask;
        let (x1, y1) = ((x0 + 1) & mask, (y0 + 1) & mask);
        let a = self.data[y0 * n + x0];
        let b = self.data[y0 * n + x1];
        let c = self.data[y1 * n + x0];
        let d = self.data[y1 * n + x1];
        let top = a + (b - a) * tu;
        let bottom = c + (d - c) * tu;
        top + (bottom - top) * tv
    }

    /// The texel holding `(u, v)`, unfiltered (the texture repeats).
    #[inline]
    pub fn sample_nearest(&self, u: f32, v: f32) -> f32 {
        let mask = self.size - 1;
        let x = (fast_floor(u) as usize) & mask;
        let y = (fast_floor(v) as usize) & mask;
        self.data[y * self.size + x]
    }

    /// Side length in texels.
    pub fn size(&self) -> usize {
        self.size
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_deterministic_tileable_and_in_range() {
        let a = NoiseTexture::new(3, 64, &[(4, 1.0), (16, 0.5)]);
        let b = NoiseTexture::new(3, 64, &[(4, 1.0), (16, 0.5)]);
        assert_eq!(a, b);
        let c = NoiseTexture::new(4, 64, &[(4, 1.0), (16, 0.5)]);
        assert_ne!(a, c);
        for &(u, v) in &[(0.3f32, 0.7f32), (-5.5, 100.25), (63.9, 0.0)] {
            let s = a.sample(u, v);
            assert!((0.0..=1.0).contains(&s));
            assert!((s - a.sample(u + 64.0, v - 128.0)).abs() < 1e-4);
        }
    }
}
