//! The Bebop 2's video stream as perception sees it: an H.264 round trip (encode, decode)
//! of rendered 8-bit RGB frames at a Bebop-like bit rate, through a real codec (OpenH264,
//! built from source by the `openh264` crate: no system library).
//!
//! The Bebop 2 streams 856 x 480 H.264 at 30 fps over RTP; its live stream runs at a
//! bit rate of the order of 1 to 3 Mbit/s. [`DEFAULT_BITRATE_BPS`] is 1.5 Mbit/s, the
//! middle of that band; the data sets draw the bit rate per image.
//!
//! Two uses:
//! - [`H264Stream`]: one encoder and decoder for a sequence of frames (a flight): the
//!   rate control and the inter-frame prediction carry over between frames, an intra
//!   frame every [`H264Settings::intra_period`] frames, as a live stream does;
//! - [`round_trip_still`]: one image alone (a data-set image), through a fresh codec, so
//!   the result depends on that image and its settings only (deterministic, independent
//!   of the order images are rendered in).

use openh264::decoder::Decoder;
use openh264::encoder::{
    BitRate, Complexity, Encoder, EncoderConfig, FrameRate, IntraFramePeriod, RateControlMode,
    UsageType,
};
use openh264::formats::{RgbSliceU8, YUVBuffer, YUVSource};
use openh264::OpenH264API;

/// The default bit rate, bits per second (the middle of the Bebop's 1-3 Mbit/s).
pub const DEFAULT_BITRATE_BPS: u32 = 1_500_000;

/// Why a round trip failed.
#[derive(Debug, thiserror::Error)]
pub enum H264Error {
    /// The codec refused the frame or its settings.
    #[error("H.264 codec: {0}")]
    Codec(String),
    /// The frame's buffer does not match its size, or the size is odd or zero.
    #[error("H.264 needs an even, non-zero size and width x height x 3 bytes: {width} x {height}, {bytes} bytes")]
    Size {
        /// Width, pixels.
        width: usize,
        /// Height, pixels.
        height: usize,
        /// The buffer's length.
        bytes: usize,
    },
    /// The decoder returned no picture for an encoded frame.
    #[error("the H.264 decoder returned no picture")]
    NoPicture,
}

fn codec_err(e: openh264::Error) -> H264Error {
    H264Error::Codec(e.to_string())
}

/// Encoder settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct H264Settings {
    /// Target bit rate, bits per second.
    pub bitrate_bps: u32,
    /// Frame rate the rate control budgets for, Hz.
    pub frame_rate_hz: f32,
    /// Frames between intra frames (streams only).
    pub intra_period: u32,
}

impl Default for H264Settings {
    fn default() -> Self {
        Self {
            bitrate_bps: DEFAULT_BITRATE_BPS,
            frame_rate_hz: 30.0,
            intra_period: 30,
        }
    }
}

impl H264Settings {
    fn encoder_config(&self) -> EncoderConfig {
        EncoderConfig::new()
            .bitrate(BitRate::from_bps(self.bitrate_bps.max(10_000)))
            .max_frame_rate(FrameRate::from_hz(self.frame_rate_hz.clamp(1.0, 120.0)))
            .rate_control_mode(RateControlMode::Bitrate)
            .usage_type(UsageType::CameraVideoRealTime)
            .complexity(Complexity::Low)
            // the rate control holds the bit rate by skipping frames when over budget (a
            // skipped frame shows the previous picture again, as a receiver does)
            .skip_frames(true)
            .intra_frame_period(IntraFramePeriod::from_num_frames(self.intra_period.max(1)))
            // one thread: the same bytes on every machine
            .num_threads(1)
    }
}

/// An encoder and a decoder for a sequence of frames of one size.
pub struct H264Stream {
    encoder: Encoder,
    decoder: Decoder,
    yuv: YUVBuffer,
    width: usize,
    height: usize,
    bitstream: Vec<u8>,
    /// The last decoded picture (shown again for a skipped frame).
    last: Vec<u8>,
}

impl std::fmt::Debug for H264Stream {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("H264Stream")
            .field("width", &self.width)
            .field("height", &self.height)
            .finish_non_exhaustive()
    }
}

impl H264Stream {
    /// A stream of `width x height` frames (both even).
    pub fn new(width: usize, height: usize, settings: &H264Settings) -> Result<Self, H264Error> {
        if width == 0 || height == 0 || width % 2 == 1 || height % 2 == 1 {
            return Err(H264Error::Size {
                width,
                height,
                bytes: 0,
            });
        }
        let encoder =
            Encoder::with_api_config(OpenH264API::from_source(), settings.encoder_config())
                .map_err(codec_err)?;
        let decoder = Decoder::new().map_err(codec_err)?;
        Ok(Self {
            encoder,
            decoder,
            yuv: YUVBuffer::new(width, height),
            width,
            height,
            bitstream: Vec::new(),
            last: Vec::new(),
        })
    }

    /// Encodes the packed RGB frame `rgb` and replaces it by its decoded picture (the
    /// previous one where the rate control skipped the frame); returns the frame's encoded
    /// size, bytes (0 for a skipped frame).
    pub fn round_trip(&mut self, rgb: &mut [u8]) -> Result<usize, H264Error> {
        let (w, h) = (self.width, self.height);
        if rgb.len() != w * h * 3 {
            return Err(H264Error::Size {
                width: w,
                height: h,
                bytes: rgb.len(),
            });
        }
        self.yuv.read_rgb8(RgbSliceU8::new(rgb, (w, h)));
        self.bitstream.clear();
        self.encoder
            .encode(&self.yuv)
            .map_err(codec_err)?
            .write_vec(&mut self.bitstream);
        let bytes = self.bitstream.len();
        if bytes == 0 {
            if self.last.len() != rgb.len() {
                return Err(H264Error::NoPicture);
            }
            rgb.copy_from_slice(&self.last);
            return Ok(0);
        }
        let picture = self.decoder.decode(&self.bitstream).map_err(codec_err)?;
        match picture {
            Some(yuv) if yuv.dimensions() == (w, h) => {
                yuv.write_rgb8(rgb);
                self.last.clear();
                self.last.extend_from_slice(rgb);
                Ok(bytes)
            }
            _ => Err(H264Error::NoPicture),
        }
    }
}

/// One image alone through a fresh encoder and decoder at `settings` (an intra frame);
/// returns its encoded size, bytes.
pub fn round_trip_still(
    rgb: &mut [u8],
    width: usize,
    height: usize,
    settings: &H264Settings,
) -> Result<usize, H264Error> {
    H264Stream::new(width, height, settings)?.round_trip(rgb)
}

/// Peak signal-to-noise ratio of `b` against `a` (8-bit), dB (infinite when equal).
pub fn psnr(a: &[u8], b: &[u8]) -> f64 {
    let n = a.len().min(b.len()).max(1);
    let se: f64 = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| (f64::from(x) - f64::from(y)).powi(2))
        .sum();
    let mse = se / n as f64;
    if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (255.0f64 * 255.0 / mse).log10()
    }
}

/// Blockiness of a packed RGB image: the mean squared step between horizontal neighbours
/// across the edges of a `block`-pixel grid (columns `k * block - 1 | k * block`) over the
/// mean squared step between neighbours inside the blocks. About 1 for a natural image;
/// above 1 where a block transform left its edges.
pub fn block_edge_ratio(rgb: &[u8], width: usize, height: usize, block: usize) -> f64 {
    if block < 2 || width < 2 * block || rgb.len() < width * height * 3 {
        return 1.0;
    }
    let (mut edge, mut edge_n, mut inner, mut inner_n) = (0.0f64, 0u64, 0.0f64, 0u64);
    for y in 0..height {
        for x in 1..width {
            let (a, b) = ((y * width + x - 1) * 3, (y * width + x) * 3);
            let step: f64 = (0..3)
                .map(|c| (f64::from(rgb[a + c]) - f64::from(rgb[b + c])).powi(2))
                .sum();
            if x % block == 0 {
                edge += step;
                edge_n += 1;
            } else {
                inner += step;
                inner_n += 1;
            }
        }
    }
    let inner_mean = inner / inner_n.max(1) as f64;
    if inner_mean == 0.0 {
        return 1.0;
    }
    (edge / edge_n.max(1) as f64) / inner_mean
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::ViewParams;
    use crate::scene::Look;
    use crate::{Renderer, Scene};
    use firmware_core::camera::CameraIntrinsics;
    use rand::SeedableRng;

    /// A rendered 856 x 480 frame of a car in its scene.
    fn frame(seed: u64, azimuth_deg: f64) -> Vec<u8> {
        let car = crossvs_world::cars::builtin_car("hatchback").unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let look = Look::random(&mut rng, [0.4, 0.05, 0.04]).without_sensor_effects();
        let view = ViewParams {
            distance_m: 6.0,
            azimuth_deg,
            elevation_deg: 20.0,
            roll_deg: 0.0,
            pitch_deg: 0.0,
            yaw_deg: 0.0,
        };
        let pose = view.pose(&car.centroid()).unwrap();
        let mut r = Renderer::new(CameraIntrinsics::bebop2(), 2).unwrap();
        let scene = Scene {
            car: &car,
            world_from_camera: pose,
            look: &look,
        };
        r.render(&scene).unwrap().image.data
    }

    #[test]
    fn a_round_trip_at_the_bebop_bit_rate_is_lossy_blocky_and_deterministic() {
        let (w, h) = (856, 480);
        let input = frame(2, 30.0);
        let mut out = input.clone();
        let bytes = round_trip_still(&mut out, w, h, &H264Settings::default()).unwrap();
        let quality = psnr(&input, &out);
        // lossy, yet the picture survives: PSNR of a real stream at 1-3 Mbit/s
        assert!((26.0..48.0).contains(&quality), "PSNR {quality} dB");
        assert!(bytes > 1_000 && bytes < 400_000, "{bytes} bytes");
        // the block transforms leave their edges: more energy across the 4 x 4 and
        // 8 x 8 grids than inside the blocks, more than in the input
        for block in [4, 8] {
            let before = block_edge_ratio(&input, w, h, block);
            let after = block_edge_ratio(&out, w, h, block);
            assert!(after > before * 1.02, "{block}: {before} -> {after}");
        }
        // the same input gives the same bytes
        let mut again = input.clone();
        round_trip_still(&mut again, w, h, &H264Settings::default()).unwrap();
        assert!(again == out);
        // a lower bit rate costs quality
        let mut low = input.clone();
        let low_settings = H264Settings {
            bitrate_bps: 300_000,
            ..H264Settings::default()
        };
        round_trip_still(&mut low, w, h, &low_settings).unwrap();
        assert!(
            psnr(&input, &low) < quality,
            "{} vs {quality}",
            psnr(&input, &low)
        );
    }

    #[test]
    fn a_stream_codes_frame_after_frame() {
        let (w, h) = (856, 480);
        let mut stream = H264Stream::new(w, h, &H264Settings::default()).unwrap();
        for (k, az) in [30.0, 30.5, 31.0].into_iter().enumerate() {
            let input = frame(3, az);
            let mut out = input.clone();
            let bytes = stream.round_trip(&mut out).unwrap();
            assert!(bytes > 0 || k > 0, "frame {k}");
            assert!(
                psnr(&input, &out) > 24.0,
                "frame {k}: {}",
                psnr(&input, &out)
            );
        }
        assert!(matches!(
            H264Stream::new(855, 480, &H264Settings::default()),
            Err(H264Error::Size { .. })
        ));
        assert!(matches!(
            stream.round_trip(&mut [0u8; 10]),
            Err(H264Error::Size { .. })
        ));
    }
}
