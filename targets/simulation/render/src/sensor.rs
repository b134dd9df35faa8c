//! The Bebop's camera as a camera, not an ideal one: what its sensor and its auto exposure
//! do to the light that reaches them.
//!
//! - **Sensor noise** ([`SensorNoise`]), in linear space before gamma, per channel: shot
//!   noise (Poisson in the electrons collected, so its variance grows with the signal)
//!   plus read noise (constant), approximated by a normal draw of the same variance:
//!   `var(v) = v / full_well_e + (read_noise_e / full_well_e)^2` for a linear value `v`
//!   (1.0 = a full well);
//! - **exposure and white-balance drift** ([`Drift`]): the auto exposure and auto white
//!   balance of a flying camera breathe as the view changes. Modelled as a smooth seeded
//!   function of time (a sum of a few slow sinusoids), evaluated once per frame
//!   ([`Drift::gains_at`]) into the frame's per-channel [`CameraEffects::gain`].
//!
//! The lens effects (motion blur, defocus) are in [`crate::lens`]; the stream's H.264
//! compression in [`crate::h264`]. Everything here is drawn per image or per flight from a
//! seed ([`CameraEffects::random`]) and costs a multiply-add, a square root and a hash per
//! pixel (no per-pixel `exp`, `powf` or trigonometry).

use rand::Rng;

use super::lens::{CameraMotion, Defocus};
use super::photos::PhotoChoice;
use super::scene::Rgb;
use super::texture::mix64;

/// Frames per second of the Bebop 2's video stream (the time base of [`Drift`]).
pub const FRAME_RATE_HZ: f64 = 30.0;

/// Shot and read noise of the sensor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorNoise {
    /// Electrons at a linear value of 1.0 (after gain: a high ISO is a small well).
    /// Zero or less turns the noise off.
    pub full_well_e: f32,
    /// Read noise, electrons (standard deviation).
    pub read_noise_e: f32,
}

impl SensorNoise {
    /// No noise.
    pub const NONE: Self = Self {
        full_well_e: 0.0,
        read_noise_e: 0.0,
    };

    /// Whether the noise is on.
    pub fn is_on(&self) -> bool {
        self.full_well_e > 0.0 && self.full_well_e.is_finite()
    }

    /// `(1 / full_well_e, (read_noise_e / full_well_e)^2)`: the shot-noise slope and the
    /// read-noise floor of the variance, in linear units.
    pub fn variance_terms(&self) -> (f32, f32) {
        if !self.is_on() {
            return (0.0, 0.0);
        }
        let k = 1.0 / self.full_well_e;
        let r = self.read_noise_e.max(0.0) * k;
        (k, r * r)
    }

    /// The noise's standard deviation by table ([`SD_TABLE_SIZE`] bins over `[0, 1]`,
    /// each at its bin's centre): a lookup per value instead of a square root.
    pub fn sd_table(&self) -> SdTable {
        let (k, floor) = self.variance_terms();
        SdTable(std::array::from_fn(|i| {
            let v = (i as f32 + 0.5) / SD_TABLE_SIZE as f32;
            (k * v + floor).sqrt()
        }))
    }

    /// The model's variance of a linear value `v`.
    pub fn variance(&self, v: f32) -> f32 {
        let (k, floor) = self.variance_terms();
        k * v.max(0.0) + floor
    }
}

/// Bins of [`SensorNoise::sd_table`].
pub const SD_TABLE_SIZE: usize = 1024;

/// The noise's standard deviation per bin of linear value (values above 1 use the last
/// bin: they clip to white anyway).
#[derive(Clone, Debug)]
pub struct SdTable([f32; SD_TABLE_SIZE]);

impl SdTable {
    /// The standard deviation at linear value `v`.
    #[inline]
    pub fn at(&self, v: f32) -> f32 {
        // `as` saturates: negative values and NaN land in bin 0
        let i = (v * SD_TABLE_SIZE as f32) as usize;
        self.0[i.min(SD_TABLE_SIZE - 1)]
    }
}

/// Slow drift of the auto exposure and the auto white balance over a flight.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Drift {
    /// Amplitude of the exposure drift, stops (0 = none).
    pub exposure_stops: f32,
    /// Amplitude of the white-balance drift: the red and blue gains' relative swing
    /// (0 = none).
    pub white_balance: f32,
    /// Typical period of the drift, seconds.
    pub period_s: f32,
    /// Seed of the drift's phases and frequencies.
    pub seed: u64,
}

impl Drift {
    /// No drift.
    pub const NONE: Self = Self {
        exposure_stops: 0.0,
        white_balance: 0.0,
        period_s: 8.0,
        seed: 0,
    };

    /// A unit-amplitude smooth signal of time for `stream` (three sinusoids with seeded
    /// phases and frequencies between 0.5 and 2 times `1 / period_s`, scaled so the sum
    /// stays within `[-1, 1]`).
    fn signal(&self, stream: u64, t_s: f64) -> f64 {
        let period = f64::from(self.period_s).max(0.1);
        let mut sum = 0.0;
        for k in 0..3u64 {
            let h = mix64(self.seed ^ mix64(stream * 8 + k + 1));
            let phase = (h & 0xffff) as f64 / 65536.0 * std::f64::consts::TAU;
            let speed = 0.5 + 1.5 * ((h >> 16) & 0xffff) as f64 / 65536.0;
            sum += (std::f64::consts::TAU * speed * t_s / period + phase).sin();
        }
        sum / 3.0
    }

    /// Per-channel gains at time `t_s` of the flight: exposure times white balance
    /// (green fixed by the white balance, red and blue swinging in opposite directions
    /// as a colour temperature does). Evaluated once per frame.
    pub fn gains_at(&self, t_s: f64) -> Rgb {
        let exposure = (f64::from(self.exposure_stops) * self.signal(0, t_s)).exp2();
        let wb = f64::from(self.white_balance) * self.signal(1, t_s);
        let tint = 0.3 * f64::from(self.white_balance) * self.signal(2, t_s);
        [
            (exposure * (1.0 + wb)) as f32,
            (exposure * (1.0 + tint)) as f32,
            (exposure * (1.0 - wb)) as f32,
        ]
    }
}

/// The camera's effects on one frame: sensor noise, the frame's drifted gains, the lens
/// (defocus) and the camera's own motion during the exposure (motion blur). The default
/// is an ideal camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraEffects {
    /// Shot and read noise.
    pub noise: SensorNoise,
    /// The drift of exposure and white balance over a flight (turned into `gain` per frame
    /// by the frame sequence, [`crate::frames`]).
    pub drift: Drift,
    /// This frame's per-channel gains from the drift (multiplying the look's exposure and
    /// white balance).
    pub gain: Rgb,
    /// The lens' depth of field.
    pub defocus: Defocus,
    /// The camera's motion while the shutter is open (motion blur).
    pub motion: CameraMotion,
    /// How long the shutter is open, seconds (turns a flight's velocity into `motion`).
    pub exposure_s: f32,
    /// Real photographs in view (data sets; drawn only where a
    /// [`crate::photos::PhotoLibrary`] is loaded into the renderer).
    pub photos: PhotoChoice,
}

impl Default for CameraEffects {
    fn default() -> Self {
        Self::IDEAL
    }
}

fn uniform<R: Rng>(rng: &mut R, lo: f32, hi: f32) -> f32 {
    lo + (hi - lo) * rng.random::<f32>()
}

impl CameraEffects {
    /// An ideal camera: no noise, no drift, unit gains, everything in focus, no motion.
    pub const IDEAL: Self = Self {
        noise: SensorNoise::NONE,
        drift: Drift::NONE,
        gain: [1.0; 3],
        defocus: Defocus::NONE,
        motion: CameraMotion::NONE,
        exposure_s: 0.0,
        photos: PhotoChoice::NONE,
    };

    /// Whether anything differs from an ideal camera.
    pub fn is_ideal(&self) -> bool {
        *self == Self::IDEAL
    }

    /// Noise, drift and focus drawn at random, in the ranges of a small drone camera in
    /// daylight (no motion: that comes from the flight, or [`CameraMotion::random`]):
    /// a full well of 400 to 6,000 electrons (high to low gain), 2 to 8 electrons of read
    /// noise; exposure drift up to 0.35 stops and white-balance drift up to 8 % over 4 to
    /// 15 s; focus at 3 m to infinity with up to 1.5 px of blur per dioptre; a shutter
    /// of 1/2000 to 1/60 s (log-uniform: daylight, the auto exposure's range).
    pub fn random<R: Rng>(rng: &mut R) -> Self {
        let full_well_e = 2f32.powf(uniform(rng, 400f32.log2(), 6000f32.log2()));
        let noise = SensorNoise {
            full_well_e,
            read_noise_e: uniform(rng, 2.0, 8.0),
        };
        let drift = Drift {
            exposure_stops: uniform(rng, 0.0, 0.35),
            white_balance: uniform(rng, 0.0, 0.08),
            period_s: uniform(rng, 4.0, 15.0),
            seed: rng.random(),
        };
        let defocus = Defocus {
            // 1 / focus distance: 0 (infinity) to 1/3 m
            focus_dioptres: uniform(rng, 0.0, 1.0 / 3.0),
            blur_px_per_dioptre: uniform(rng, 0.0, 1.5),
        };
        let exposure_s = 2f32.powf(uniform(
            rng,
            (1.0f32 / 2000.0).log2(),
            (1.0f32 / 60.0).log2(),
        ));
        Self {
            noise,
            drift,
            gain: [1.0; 3],
            defocus,
            motion: CameraMotion::NONE,
            exposure_s,
            photos: PhotoChoice::NONE,
        }
    }

    /// The same effects at frame `sequence` of a stream at [`FRAME_RATE_HZ`]: the drift's
    /// gains at that time.
    pub fn at_frame(mut self, sequence: u64) -> Self {
        self.gain = self.drift.gains_at(sequence as f64 / FRAME_RATE_HZ);
        self
    }
}

/// One draw of shot plus read noise added to the linear value `v`, from 21 bits of a
/// hash (`var_slope`, `var_floor` from [`SensorNoise::variance_terms`]).
#[inline]
pub fn noisy(v: f32, var_slope: f32, var_floor: f32, bits: u64) -> f32 {
    let sd = (var_slope * v.max(0.0) + var_floor).sqrt();
    v + sd * gauss_from_bits(bits)
}

/// A cheap approximately standard-normal draw from 21 hash bits: the sum of three 7-bit
/// uniforms, centred and scaled to unit variance (a bell shape bounded at 3 sigma).
#[inline]
pub fn gauss_from_bits(h: u64) -> f32 {
    let a = (h & 0x7f) as f32;
    let b = ((h >> 7) & 0x7f) as f32;
    let c = ((h >> 14) & 0x7f) as f32;
    // each (x + 0.5) / 128 is U(0, 1) with variance 1/12; three sum to mean 1.5, variance 1/4
    (((a + b + c) + 1.5) / 128.0 - 1.5) * 2.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn noise_variance_follows_shot_plus_read_noise() {
        let noise = SensorNoise {
            full_well_e: 1000.0,
            read_noise_e: 5.0,
        };
        let (slope, floor) = noise.variance_terms();
        // independent truth: Poisson electrons n ~ P(v * well), read noise N(0, r^2):
        // var(n / well) = v / well + r^2 / well^2
        for v in [0.0f32, 0.02, 0.1, 0.4, 0.9] {
            let expected = v / 1000.0 + 25.0 / 1e6;
            assert!((noise.variance(v) - expected).abs() < 1e-9);
            let n = 200_000u64;
            let (mut s, mut s2) = (0.0f64, 0.0f64);
            for i in 0..n {
                let x = f64::from(noisy(v, slope, floor, mix64(i ^ 0xabc)) - v);
                s += x;
                s2 += x * x;
            }
            let mean = s / n as f64;
            let var = s2 / n as f64 - mean * mean;
            let rel = (var / f64::from(expected) - 1.0).abs();
            assert!(rel < 0.02, "v {v}: variance {var} vs {expected}");
            assert!(mean.abs() < 4.0 * (f64::from(expected) / n as f64).sqrt());
        }
    }

    #[test]
    fn the_table_follows_the_model() {
        let noise = SensorNoise {
            full_well_e: 800.0,
            read_noise_e: 4.0,
        };
        let table = noise.sd_table();
        for v in [0.01f32, 0.1, 0.5, 0.99] {
            let truth = noise.variance(v).sqrt();
            assert!((table.at(v) / truth - 1.0).abs() < 0.03, "{v}");
        }
        assert_eq!(SensorNoise::NONE.sd_table().at(0.5), 0.0);
    }

    #[test]
    fn drift_is_smooth_bounded_and_seeded() {
        let drift = Drift {
            exposure_stops: 0.3,
            white_balance: 0.05,
            period_s: 6.0,
            seed: 9,
        };
        let mut prev = drift.gains_at(0.0);
        let (mut lo, mut hi) = (f32::MAX, f32::MIN);
        for f in 1..3000 {
            let g = drift.gains_at(f as f64 / FRAME_RATE_HZ);
            // the fastest component (twice 1 / period) moves the exposure by at most
            // 0.3 stops x ln 2 x 2 pi x 2 / 6 s / 30 fps ~ 1.5 % a frame, and the white
            // balance by 0.05 x 2 pi x 2 / 6 / 30 ~ 0.4 %
            for c in 0..3 {
                assert!((g[c] / prev[c] - 1.0).abs() < 0.025, "frame {f}");
            }
            lo = lo.min(g[1]);
            hi = hi.max(g[1]);
            prev = g;
        }
        // the exposure swings, within its amplitude (x 1.015 for the tint)
        assert!(hi / lo > 1.1 && hi <= 2f32.powf(0.3) * 1.016 && lo >= 2f32.powf(-0.3) / 1.016);
        assert_eq!(drift.gains_at(1.5), drift.gains_at(1.5));
        let other = Drift { seed: 10, ..drift };
        assert_ne!(drift.gains_at(1.5), other.gains_at(1.5));
        assert_eq!(Drift::NONE.gains_at(3.0), [1.0; 3]);
    }

    #[test]
    fn random_effects_are_seeded() {
        let a = CameraEffects::random(&mut rand_chacha::ChaCha8Rng::seed_from_u64(3));
        let b = CameraEffects::random(&mut rand_chacha::ChaCha8Rng::seed_from_u64(3));
        assert_eq!(a, b);
        assert!(a.noise.is_on() && !a.is_ideal());
        assert!(CameraEffects::default().is_ideal());
    }
}
