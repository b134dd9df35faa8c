//! Frames from iceoryx2 shared memory: [`shm_schemas::CameraFrame`] samples on a service
//! such as `crossvs/frames` (the simulator's rendered camera, `crossvs-sim frames`).
//!
//! The service is opened as it exists or created with [`shm_schemas::frames_service`]'s
//! settings (subscriber buffer 1 with safe overflow: a reader that falls behind gets the
//! newest frame; frames it never saw are counted from the sequence numbers). A sample is
//! checked with [`CameraFrame::validate`] before its pixels are touched, then converted
//! straight from shared memory: an OpenCV header is laid over the sample's bytes (no copy)
//! and one colour conversion (RGB to the pipeline's BGR) writes the frame's own image. The
//! capture time, sequence and camera id come from the sample.

use std::time::{Duration, Instant};

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use opencv::core::{Mat, CV_8UC3};
use shm_schemas::{frames_service, CameraFrame, CameraFrameError};

use crate::frame::{Frame, SourceError};

/// How often a waiting reader looks for a sample.
const POLL: Duration = Duration::from_millis(1);

/// Checks `sample` (against the capture time of the previously accepted frame) and
/// converts its image to 8-bit BGR, continuous, the layout the pipeline takes. The
/// sample's bytes are read in place, once.
pub fn camera_frame_to_bgr(
    sample: &CameraFrame,
    previous_capture_ns: Option<u64>,
) -> Result<Mat, ConvertError> {
    sample.validate(previous_capture_ns)?;
    let bytes = sample.image_bytes();
    // Validated: width, height and stride are positive, each row fits the stride and
    // stride x height bytes fit the sample, so every value fits an i32 / usize.
    let (rows, cols) = (sample.height_px as i32, sample.width_px as i32);
    // SAFETY: the header points into `bytes` (`stride_bytes * height_px` bytes, every row
    // within them, checked above), lives only inside this function while `sample` is
    // borrowed, and is only read (cvt_color's source).
    let header = unsafe {
        Mat::new_rows_cols_with_data_unsafe(
            rows,
            cols,
            CV_8UC3,
            bytes.as_ptr().cast::<std::ffi::c_void>().cast_mut(),
            sample.stride_bytes as usize,
        )
    }?;
    let mut bgr = Mat::default();
    opencv::imgproc::cvt_color_def(&header, &mut bgr, opencv::imgproc::COLOR_RGB2BGR)?;
    drop(header);
    Ok(bgr)
}

/// Why a sample could not become a frame.
#[derive(Debug, thiserror::Error)]
pub enum ConvertError {
    /// The sample is malformed.
    #[error(transparent)]
    Invalid(#[from] CameraFrameError),
    /// OpenCV failed.
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
}

/// A subscriber to camera frames.
pub struct FrameSubscriber {
    // Field order matters: the port drops before the service, the service before the node.
    subscriber: Subscriber<ipc::Service, CameraFrame, ()>,
    service: PortFactory<ipc::Service, CameraFrame, ()>,
    _node: Node<ipc::Service>,
    name: String,
    last_capture_ns: Option<u64>,
    last_sequence: Option<u64>,
    dropped: u64,
    received: u64,
    seen_publisher: bool,
}

impl std::fmt::Debug for FrameSubscriber {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FrameSubscriber")
            .field("service", &self.name)
            .field("received", &self.received)
            .field("dropped", &self.dropped)
            .finish_non_exhaustive()
    }
}

fn ipc_error(name: &str, stage: &str, e: &dyn std::fmt::Debug) -> SourceError {
    SourceError::Iceoryx2 {
        service: name.to_string(),
        reason: format!("{stage}: {e:?}"),
    }
}

impl FrameSubscriber {
    /// Opens (or creates) the service `name` and a subscriber on it.
    pub fn open(name: &str) -> Result<Self, SourceError> {
        crate::publish::quiet_iceoryx2_logs();
        let service_name: ServiceName = name
            .try_into()
            .map_err(|e| ipc_error(name, "invalid service name", &e))?;
        let node_name: NodeName = "crossvs-perception-frames"
            .try_into()
            .map_err(|e| ipc_error(name, "node name", &e))?;
        // The binary handles SIGINT/SIGTERM itself.
        let node = NodeBuilder::new()
            .name(&node_name)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| ipc_error(name, "node creation", &e))?;
        let _ = node.try_cleanup_dead_nodes();
        let service = frames_service::open_or_create(&node, &service_name).map_err(|e| {
            ipc_error(
                name,
                "opening the service (a stale binary with another CameraFrame layout \
                     shows here as incompatible types)",
                &e,
            )
        })?;
        let subscriber = service
            .subscriber_builder()
            .create()
            .map_err(|e| ipc_error(name, "subscriber creation", &e))?;
        Ok(Self {
            subscriber,
            service,
            _node: node,
            name: name.to_string(),
            last_capture_ns: None,
            last_sequence: None,
            dropped: 0,
            received: 0,
            seen_publisher: false,
        })
    }

    /// The service's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Frames the publisher sent that this reader never saw (gaps in the sequence).
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    fn publishers(&self) -> usize {
        use iceoryx2::service::port_factory::PortFactory as _;
        self.service.dynamic_config().number_of_publishers()
    }

    /// The next frame: blocks until a sample arrives. `Ok(None)` once the publisher that
    /// was sending has gone and nothing is left to read; [`SourceError::OpenTimeout`] when
    /// no frame arrived within `first_timeout` of the first call; a malformed sample is
    /// [`SourceError::MalformedFrame`] (the next call goes on with the next sample).
    pub fn next_frame(&mut self, first_timeout: Duration) -> Result<Option<Frame>, SourceError> {
        let started = Instant::now();
        loop {
            let sample = self
                .subscriber
                .receive()
                .map_err(|e| ipc_error(&self.name, "receive", &e))?;
            if let Some(sample) = sample {
                return self.convert(sample.payload()).map(Some);
            }
            if self.publishers() > 0 {
                self.seen_publisher = true;
            } else if self.seen_publisher {
                // Gone: a last sample may have landed between receive and the count.
                return match self
                    .subscriber
                    .receive()
                    .map_err(|e| ipc_error(&self.name, "receive", &e))?
                {
                    Some(sample) => self.convert(sample.payload()).map(Some),
                    None => Ok(None),
                };
            }
            if self.received == 0 && started.elapsed() >= first_timeout {
                return Err(SourceError::OpenTimeout {
                    what: format!("iceoryx2 service `{}`", self.name),
                    seconds: first_timeout.as_secs_f64(),
                });
            }
            std::thread::sleep(POLL);
        }
    }

    fn convert(&mut self, sample: &CameraFrame) -> Result<Frame, SourceError> {
        let image = camera_frame_to_bgr(sample, self.last_capture_ns).map_err(|e| match e {
            ConvertError::Invalid(reason) => SourceError::MalformedFrame {
                service: self.name.clone(),
                sequence: sample.sequence,
                reason,
            },
            ConvertError::OpenCv(e) => SourceError::OpenCv(e),
        })?;
        if let Some(last) = self.last_sequence {
            self.dropped += sample.sequence.saturating_sub(last + 1);
        }
        self.last_sequence = Some(sample.sequence);
        self.last_capture_ns = Some(sample.capture_time_ns);
        self.received += 1;
        Ok(Frame {
            image,
            capture_time_ns: sample.capture_time_ns,
            index: sample.sequence,
            stream_time_ms: None,
            camera_id: Some(sample.camera_id),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::prelude::*;

    /// A zeroed frame on the heap, aligned as in shared memory.
    fn heap_frame() -> Vec<u64> {
        vec![0u64; std::mem::size_of::<CameraFrame>() / 8]
    }

    fn as_frame(words: &mut [u64]) -> &mut CameraFrame {
        shm_schemas::bytemuck::from_bytes_mut(shm_schemas::bytemuck::cast_slice_mut(words))
    }

    /// Pixel (i, j) of a test pattern: every channel different, every pixel distinct.
    fn rgb(i: usize, j: usize) -> [u8; 3] {
        [
            (i % 251) as u8,
            (j % 241) as u8,
            ((i * 7 + j * 3) % 256) as u8,
        ]
    }

    fn fill(f: &mut CameraFrame, w: usize, h: usize, stride: usize) {
        for j in 0..h {
            for i in 0..w {
                let o = j * stride + i * 3;
                f.pixels[o..o + 3].copy_from_slice(&rgb(i, j));
            }
        }
    }

    fn check_bgr(m: &Mat, w: usize, h: usize) {
        assert_eq!((m.cols(), m.rows(), m.typ()), (w as i32, h as i32, CV_8UC3));
        assert!(m.is_continuous());
        let data = m.data_bytes().unwrap();
        for j in 0..h {
            for i in 0..w {
                let [r, g, b] = rgb(i, j);
                let o = (j * w + i) * 3;
                assert_eq!(&data[o..o + 3], &[b, g, r], "pixel ({i}, {j})");
            }
        }
    }

    #[test]
    fn a_packed_bebop_frame_becomes_the_same_image_in_bgr() {
        let mut words = heap_frame();
        let f = as_frame(&mut words);
        f.set_rgb8_layout(856, 480).unwrap();
        f.capture_time_ns = 5;
        f.publish_time_ns = 6;
        fill(f, 856, 480, 856 * 3);
        check_bgr(&camera_frame_to_bgr(f, Some(5)).unwrap(), 856, 480);
    }

    #[test]
    fn a_padded_smaller_frame_honours_its_stride() {
        let mut words = heap_frame();
        let f = as_frame(&mut words);
        f.set_rgb8_layout(640, 368).unwrap();
        f.stride_bytes = 640 * 3 + 64;
        f.pixels.fill(0xee);
        fill(f, 640, 368, 640 * 3 + 64);
        check_bgr(&camera_frame_to_bgr(f, None).unwrap(), 640, 368);
    }

    #[test]
    fn malformed_samples_are_refused_with_the_reason() {
        let mut words = heap_frame();
        let good = |f: &mut CameraFrame| {
            f.set_rgb8_layout(856, 480).unwrap();
            f.capture_time_ns = 100;
            f.publish_time_ns = 100;
        };
        let f = as_frame(&mut words);
        // all zeros (a sample nobody filled in)
        let e = camera_frame_to_bgr(f, None).unwrap_err();
        assert!(matches!(
            e,
            ConvertError::Invalid(CameraFrameError::WrongSchemaVersion { found: 0 })
        ));
        type Case = (fn(&mut CameraFrame), &'static str);
        let cases: [Case; 6] = [
            (|f| f.schema_version = 9, "schema version 9, expected 1"),
            (|f| f.pixel_format = 2, "unknown pixel format 2"),
            (|f| f.height_px = 0, "empty image (856 x 0 px)"),
            (
                |f| f.stride_bytes = 100,
                "stride 100 bytes is shorter than a row",
            ),
            (
                |f| {
                    f.width_px = 1000;
                    f.stride_bytes = 3000;
                },
                "a 1000 x 480 px image with a 3000-byte stride does not fit",
            ),
            (
                |f| f.capture_time_ns = 10,
                "before the previous frame's 50 ns",
            ),
        ];
        for (spoil, message) in cases {
            good(f);
            assert!(camera_frame_to_bgr(f, Some(50)).is_ok());
            spoil(f);
            let e = camera_frame_to_bgr(f, Some(50)).unwrap_err();
            assert!(matches!(e, ConvertError::Invalid(_)), "{e:?}");
            assert!(e.to_string().contains(message), "{e} lacks {message:?}");
            let source = SourceError::MalformedFrame {
                service: "crossvs/frames".into(),
                sequence: 4,
                reason: match e {
                    ConvertError::Invalid(r) => r,
                    ConvertError::OpenCv(_) => unreachable!(),
                },
            };
            let text = source.to_string();
            assert!(
                text.starts_with("malformed frame 4 on `crossvs/frames`: ")
                    && text.contains(message),
                "{text}"
            );
        }
    }
}
