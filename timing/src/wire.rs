//! A [`KeypointFrame`] as bytes for the socket transports (little-endian, field by field,
//! the same 456 bytes iceoryx2 moves through shared memory).

use shm_schemas::{BoundingBox, Keypoint, KeypointFrame, MAX_KEYPOINTS};

/// Encoded size of a [`KeypointFrame`], bytes (equal to its in-memory size).
pub const FRAME_BYTES: usize = 48 + 24 + MAX_KEYPOINTS * 24;

/// Why bytes are not a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    /// The datagram is not [`FRAME_BYTES`] long.
    #[error("datagram of {0} bytes, a KeypointFrame has {FRAME_BYTES}")]
    WrongLength(usize),
}

struct Writer<'a> {
    buf: &'a mut [u8; FRAME_BYTES],
    at: usize,
}

impl Writer<'_> {
    fn put<const N: usize>(&mut self, bytes: [u8; N]) {
        self.buf[self.at..self.at + N].copy_from_slice(&bytes);
        self.at += N;
    }
}

struct Reader<'a> {
    buf: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        out.copy_from_slice(&self.buf[self.at..self.at + N]);
        self.at += N;
        out
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }
    fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.take())
    }
    fn f64(&mut self) -> f64 {
        f64::from_le_bytes(self.take())
    }
}

/// Writes `frame` into `buf`.
pub fn encode(frame: &KeypointFrame, buf: &mut [u8; FRAME_BYTES]) {
    let mut w = Writer { buf, at: 0 };
    w.put(frame.schema_version.to_le_bytes());
    w.put(frame.camera_id.to_le_bytes());
    w.put(frame.sequence.to_le_bytes());
    w.put(frame.capture_time_ns.to_le_bytes());
    w.put(frame.publish_time_ns.to_le_bytes());
    w.put(frame.image_width_px.to_le_bytes());
    w.put(frame.image_height_px.to_le_bytes());
    w.put(frame.keypoint_count.to_le_bytes());
    w.put(frame.reserved.to_le_bytes());
    let b = &frame.bbox;
    w.put(b.x_min_px.to_le_bytes());
    w.put(b.y_min_px.to_le_bytes());
    w.put(b.x_max_px.to_le_bytes());
    w.put(b.y_max_px.to_le_bytes());
    w.put(b.score.to_le_bytes());
    w.put(b.valid.to_le_bytes());
    for k in &frame.keypoints {
        w.put(k.u_px.to_le_bytes());
        w.put(k.v_px.to_le_bytes());
        w.put(k.confidence.to_le_bytes());
        w.put(k.flags.to_le_bytes());
    }
    debug_assert_eq!(w.at, FRAME_BYTES);
}

/// Reads a frame written by [`encode`].
pub fn decode(bytes: &[u8]) -> Result<KeypointFrame, WireError> {
    if bytes.len() != FRAME_BYTES {
        return Err(WireError::WrongLength(bytes.len()));
    }
    let mut r = Reader { buf: bytes, at: 0 };
    let mut frame = KeypointFrame {
        schema_version: r.u32(),
        camera_id: r.u32(),
        sequence: r.u64(),
        capture_time_ns: r.u64(),
        publish_time_ns: r.u64(),
        image_width_px: r.u32(),
        image_height_px: r.u32(),
        keypoint_count: r.u32(),
        reserved: r.u32(),
        bbox: BoundingBox {
            x_min_px: r.f32(),
            y_min_px: r.f32(),
            x_max_px: r.f32(),
            y_max_px: r.f32(),
            score: r.f32(),
            valid: r.u32(),
        },
        ..KeypointFrame::default()
    };
    for k in frame.keypoints.iter_mut() {
        *k = Keypoint {
            u_px: r.f64(),
            v_px: r.f64(),
            confidence: r.f32(),
            flags: r.u32(),
        };
    }
    Ok(frame)
}

/// A realistic frame: 14 detected car keypoints in a 856x480 image.
pub fn sample_frame() -> KeypointFrame {
    let mut frame = KeypointFrame {
        image_width_px: 856,
        image_height_px: 480,
        keypoint_count: 14,
        bbox: BoundingBox {
            x_min_px: 200.0,
            y_min_px: 150.0,
            x_max_px: 650.0,
            y_max_px: 380.0,
            score: 0.97,
            valid: 1,
        },
        ..KeypointFrame::default()
    };
    for (i, k) in frame.keypoints.iter_mut().take(14).enumerate() {
        let f = i as f64;
        *k = Keypoint::detected(210.0 + 30.0 * f, 160.0 + 15.0 * f, 0.9);
    }
    frame
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encoded_size_is_the_in_memory_size() {
        assert_eq!(FRAME_BYTES, core::mem::size_of::<KeypointFrame>());
    }

    #[test]
    fn round_trip_keeps_every_field() {
        let mut f = sample_frame();
        f.camera_id = 7;
        f.sequence = 0x0102_0304_0506_0708;
        f.capture_time_ns = 11;
        f.publish_time_ns = 12;
        f.reserved = 3;
        f.keypoints[15] = Keypoint {
            u_px: -1.5,
            v_px: 2.25,
            confidence: 0.5,
            flags: 0xdead_beef,
        };
        let mut buf = [0u8; FRAME_BYTES];
        encode(&f, &mut buf);
        assert_eq!(decode(&buf), Ok(f));
        // Known layout: sequence little-endian at byte 8, first keypoint's u at byte 72.
        assert_eq!(buf[8..16], [8, 7, 6, 5, 4, 3, 2, 1]);
        assert_eq!(buf[72..80], 210.0f64.to_le_bytes());
    }

    #[test]
    fn wrong_length_is_an_error() {
        assert_eq!(decode(&[0u8; 10]), Err(WireError::WrongLength(10)));
    }
}
