//! Paint colours with disjoint ranges per split.
//!
//! The hue circle is cut into twelve 30-degree bands. Validation paints use bands 2 and 8
//! (60-90 and 240-270 degrees: yellow-green, blue-violet), test paints bands 5 and 11
//! (150-180 and 330-360: green-cyan, crimson), training paints the other eight. Held-out
//! paints are saturated (HSV saturation at least 0.35); training paints are either
//! chromatic (saturation at least 0.2, training bands only) or achromatic (saturation
//! below 0.12: white, greys, black, any hue). The three ranges do not intersect in HSV.

use rand::Rng;

use super::Split;
use crate::scene::{hsv_to_linear, Rgb};

/// Width of a hue band, degrees.
pub const BAND_DEG: f32 = 30.0;
/// The validation split's hue bands (index k covers `[30 k, 30 k + 30)` degrees).
pub const VAL_BANDS: [u32; 2] = [2, 8];
/// The test split's hue bands.
pub const TEST_BANDS: [u32; 2] = [5, 11];
/// Share of achromatic paints in training.
pub const ACHROMATIC_SHARE: f32 = 0.3;

/// The hue bands a split paints with.
pub fn bands(split: Split) -> Vec<u32> {
    match split {
        Split::Val => VAL_BANDS.to_vec(),
        Split::Test => TEST_BANDS.to_vec(),
        Split::Train => (0..12)
            .filter(|b| !VAL_BANDS.contains(b) && !TEST_BANDS.contains(b))
            .collect(),
    }
}

/// The split's hue ranges in degrees, `[from, to)`.
pub fn hue_ranges_deg(split: Split) -> Vec<[f32; 2]> {
    bands(split)
        .into_iter()
        .map(|b| [b as f32 * BAND_DEG, (b + 1) as f32 * BAND_DEG])
        .collect()
}

/// An HSV paint colour (hue degrees, saturation, value) for `split`, or from every hue
/// when `split` is `None`.
pub fn random_hsv<R: Rng>(rng: &mut R, split: Option<Split>) -> [f32; 3] {
    let mut u = |lo: f32, hi: f32| lo + (hi - lo) * rng.random::<f32>();
    match split {
        None => [u(0.0, 360.0), u(0.0, 1.0), u(0.15, 0.95)],
        Some(Split::Train) => {
            if u(0.0, 1.0) < ACHROMATIC_SHARE {
                [u(0.0, 360.0), u(0.0, 0.12), u(0.08, 0.95)]
            } else {
                let b = bands(Split::Train);
                let band = b[((u(0.0, 1.0) * b.len() as f32) as usize).min(b.len() - 1)];
                [
                    (band as f32 + u(0.0, 0.999)) * BAND_DEG,
                    u(0.2, 1.0),
                    u(0.15, 0.95),
                ]
            }
        }
        Some(s) => {
            let b = bands(s);
            let band = b[((u(0.0, 1.0) * b.len() as f32) as usize).min(b.len() - 1)];
            [
                (band as f32 + u(0.0, 0.999)) * BAND_DEG,
                u(0.35, 1.0),
                u(0.2, 0.95),
            ]
        }
    }
}

/// A random paint (linear RGB) for `split` (see [`random_hsv`]).
pub fn random_paint<R: Rng>(rng: &mut R, split: Option<Split>) -> Rgb {
    let [h, s, v] = random_hsv(rng, split);
    hsv_to_linear(h, s, v)
}

/// Which split's colour range an HSV colour belongs to (`None`: no split's).
pub fn split_of_hsv(hsv: [f32; 3]) -> Option<Split> {
    let [h, s, _] = hsv;
    if s < 0.12 {
        return Some(Split::Train);
    }
    let band = ((h.rem_euclid(360.0) / BAND_DEG) as u32).min(11);
    if s >= 0.35 && VAL_BANDS.contains(&band) {
        Some(Split::Val)
    } else if s >= 0.35 && TEST_BANDS.contains(&band) {
        Some(Split::Test)
    } else if s >= 0.2 && bands(Split::Train).contains(&band) {
        Some(Split::Train)
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn every_split_paints_only_in_its_own_range() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for split in [Split::Train, Split::Val, Split::Test] {
            for _ in 0..2000 {
                let c = random_hsv(&mut rng, Some(split));
                assert_eq!(split_of_hsv(c), Some(split), "{split:?} {c:?}");
            }
        }
        assert_eq!(bands(Split::Train).len(), 8);
    }
}
