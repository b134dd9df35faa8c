//! The camera's realism drawn per data-set image, for training that transfers to the
//! real camera: sensor noise, exposure and white-balance drift, defocus, motion blur and
//! the stream's H.264 compression, each on or off and at a level drawn at random.
//!
//! Drawn from the image's seed on a stream of its own ([`REALISM_STREAM`]), so the car,
//! paint, light, view and clutter of an image are the ones drawn without it.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::h264::H264Settings;
use crate::lens::{CameraMotion, Defocus};
use crate::photos::PhotoChoice;
use crate::sensor::{CameraEffects, SensorNoise};
use crate::texture::mix2;

/// Stream of the realism draws, mixed with the image's seed.
pub const REALISM_STREAM: u64 = 0x7ea1_15e0;

/// How often each effect is on, and its ranges.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct RealismRanges {
    /// Probability of sensor noise (shot + read).
    pub noise_probability: f64,
    /// Probability of a gain drawn off the nominal exposure and white balance.
    pub drift_probability: f64,
    /// Probability of defocus.
    pub defocus_probability: f64,
    /// Probability of motion blur.
    pub motion_probability: f64,
    /// Fastest drift of the drone while the shutter is open, m/s per axis.
    pub max_speed_m_s: f32,
    /// Fastest turn, rad/s per axis.
    pub max_rate_rad_s: f32,
    /// Probability of the H.264 round trip.
    pub compression_probability: f64,
    /// Bit rate range, bits per second (log-uniform).
    pub bitrate_bps: [u32; 2],
    /// Probability of a photo in place of the sky (where photos are loaded).
    pub backdrop_probability: f64,
    /// Probability of a photographed ground texture (where photos are loaded).
    pub ground_photo_probability: f64,
}

impl Default for RealismRanges {
    fn default() -> Self {
        Self {
            noise_probability: 0.85,
            drift_probability: 0.8,
            defocus_probability: 0.5,
            motion_probability: 0.5,
            max_speed_m_s: 4.0,
            max_rate_rad_s: 1.5,
            compression_probability: 0.7,
            bitrate_bps: [800_000, 3_000_000],
            backdrop_probability: 0.3,
            ground_photo_probability: 0.5,
        }
    }
}

impl RealismRanges {
    /// Every effect on in every image (for timing the worst case).
    pub fn everything() -> Self {
        Self {
            noise_probability: 1.0,
            drift_probability: 1.0,
            defocus_probability: 1.0,
            motion_probability: 1.0,
            compression_probability: 1.0,
            backdrop_probability: 1.0,
            ground_photo_probability: 1.0,
            ..Self::default()
        }
    }

    /// No effect at all (an ideal camera, no compression).
    pub fn none() -> Self {
        Self {
            noise_probability: 0.0,
            drift_probability: 0.0,
            defocus_probability: 0.0,
            motion_probability: 0.0,
            compression_probability: 0.0,
            backdrop_probability: 0.0,
            ground_photo_probability: 0.0,
            ..Self::default()
        }
    }
}

/// The realism of one image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Realism {
    /// The camera's effects (into the look).
    pub camera: CameraEffects,
    /// The H.264 round trip's settings, if the image takes one.
    pub compression: Option<H264Settings>,
}

impl Realism {
    /// The realism of the image with seed `image_seed`.
    pub fn for_image(image_seed: u64, ranges: &RealismRanges) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(mix2(image_seed, REALISM_STREAM));
        Self::random(&mut rng, ranges)
    }

    /// Drawn from `rng`: every draw is made whether its effect is on or not, so one
    /// probability does not shift the others' values.
    pub fn random<R: Rng>(rng: &mut R, ranges: &RealismRanges) -> Self {
        let mut camera = CameraEffects::random(rng);
        let noise_on = rng.random::<f64>() < ranges.noise_probability;
        let drift_on = rng.random::<f64>() < ranges.drift_probability;
        let defocus_on = rng.random::<f64>() < ranges.defocus_probability;
        let motion_on = rng.random::<f64>() < ranges.motion_probability;
        let compression_on = rng.random::<f64>() < ranges.compression_probability;
        // a still image at a random moment of a flight's drift
        let moment: u64 = rng.random_range(0..100_000);
        let motion = CameraMotion::random(
            rng,
            ranges.max_speed_m_s,
            ranges.max_rate_rad_s,
            camera.exposure_s,
        );
        let [lo, hi] = ranges.bitrate_bps.map(|b| f64::from(b.max(10_000)).ln());
        let bitrate = (lo + (hi - lo) * rng.random::<f64>()).exp();
        camera.photos = PhotoChoice::random(
            rng,
            ranges.backdrop_probability,
            ranges.ground_photo_probability,
        );
        if !noise_on {
            camera.noise = SensorNoise::NONE;
        }
        camera = camera.at_frame(moment);
        if !drift_on {
            camera.gain = [1.0; 3];
        }
        if !defocus_on {
            camera.defocus = Defocus::NONE;
        }
        camera.motion = if motion_on {
            motion
        } else {
            CameraMotion::NONE
        };
        let compression = compression_on.then_some(H264Settings {
            bitrate_bps: bitrate as u32,
            ..H264Settings::default()
        });
        Self {
            camera,
            compression,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn realism_is_a_function_of_the_seed_and_the_ranges() {
        let r = RealismRanges::default();
        assert_eq!(Realism::for_image(5, &r), Realism::for_image(5, &r));
        assert_ne!(Realism::for_image(5, &r), Realism::for_image(6, &r));
        let all = Realism::for_image(5, &RealismRanges::everything());
        assert!(all.camera.noise.is_on() && !all.camera.motion.is_still());
        assert!(all.compression.is_some());
        let b = all.compression.map(|c| c.bitrate_bps).unwrap_or(0);
        assert!((800_000..=3_000_000).contains(&b), "{b}");
        let none = Realism::for_image(5, &RealismRanges::none());
        assert!(none.camera.motion.is_still() && !none.camera.noise.is_on());
        assert_eq!(none.compression, None);
        // the share of images with each effect follows its probability
        let with_noise = (0..400)
            .filter(|&s| Realism::for_image(s, &r).camera.noise.is_on())
            .count();
        assert!((300..380).contains(&with_noise), "{with_noise}");
    }
}
