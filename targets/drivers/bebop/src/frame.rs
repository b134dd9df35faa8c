//! ARNetworkAL frames: the 7-byte header, several frames per UDP datagram, per-buffer
//! sequence numbers and the buffers the Bebop and Bebop 2 use.
//!
//! Header (all little-endian): `u8 type, u8 buffer_id, u8 seq, u32 size`, where `size`
//! counts the header too. A datagram may carry several frames back to back; a receiver
//! loops over them ([`FrameIter`]).

use thiserror::Error;

/// Length of the ARNetworkAL frame header, bytes.
pub const HEADER_LEN: usize = 7;

/// Largest frame this crate accepts or builds, bytes (a UDP datagram on the Bebop's
/// Wi-Fi never carries more; larger sizes are rejected before anything is allocated).
pub const MAX_FRAME_LEN: usize = 65_507;

/// Buffer ids used by the Bebop and Bebop 2.
pub mod buffer {
    /// Ping, both directions (payload: the sender's timespec).
    pub const PING: u8 = 0;
    /// Pong, both directions (the ping's payload echoed).
    pub const PONG: u8 = 1;
    /// Controller to drone, non-acknowledged commands (PCMD), `DATA`.
    pub const C2D_NONACK: u8 = 10;
    /// Controller to drone, acknowledged commands, `DATA_WITH_ACK` (150 ms, 5 retries).
    pub const C2D_ACK: u8 = 11;
    /// Controller to drone, emergency, `DATA_WITH_ACK` (150 ms, retried forever).
    pub const C2D_EMERGENCY: u8 = 12;
    /// Drone to controller, ARStream1 video, `DATA_LOW_LATENCY`.
    pub const D2C_VIDEO: u8 = 125;
    /// Drone to controller, events, `DATA_WITH_ACK` (must be acknowledged).
    pub const D2C_EVENT: u8 = 126;
    /// Drone to controller, navdata (frequent states), `DATA`.
    pub const D2C_NAVDATA: u8 = 127;
    /// Offset added to a buffer id to form the id of its acknowledgement buffer
    /// (11 -> 139, 12 -> 140, 126 -> 254).
    pub const ACK_OFFSET: u8 = 128;

    /// The id of the buffer that carries acknowledgements for `buffer_id`.
    pub const fn ack_of(buffer_id: u8) -> u8 {
        buffer_id.wrapping_add(ACK_OFFSET)
    }
}

/// ARNetworkAL frame type.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum FrameType {
    /// An acknowledgement (payload: one byte, the acknowledged seq).
    Ack = 1,
    /// Data, no acknowledgement.
    Data = 2,
    /// Low-latency data (video), no acknowledgement.
    DataLowLatency = 3,
    /// Data the receiver must acknowledge.
    DataWithAck = 4,
}

impl FrameType {
    /// The frame type for a wire value, if it is one of the four known ones.
    pub const fn from_u8(v: u8) -> Option<Self> {
        match v {
            1 => Some(Self::Ack),
            2 => Some(Self::Data),
            3 => Some(Self::DataLowLatency),
            4 => Some(Self::DataWithAck),
            _ => None,
        }
    }
}

/// One decoded frame, borrowing its payload from the datagram.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Frame<'a> {
    /// Frame type.
    pub frame_type: FrameType,
    /// Buffer id.
    pub buffer_id: u8,
    /// Sequence number on that buffer.
    pub seq: u8,
    /// Payload (everything after the header).
    pub payload: &'a [u8],
}

/// Why a frame could not be decoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Error)]
pub enum FrameDecodeError {
    /// Fewer than [`HEADER_LEN`] bytes remain.
    #[error("truncated header: {remaining} bytes left, a header needs 7")]
    TruncatedHeader {
        /// Bytes left in the datagram.
        remaining: usize,
    },
    /// The size field is smaller than the header itself.
    #[error("frame size {size} is smaller than the 7-byte header")]
    SizeTooSmall {
        /// Size field value.
        size: u32,
    },
    /// The size field runs past the end of the datagram.
    #[error("frame size {size} exceeds the {remaining} bytes left in the datagram")]
    SizeExceedsDatagram {
        /// Size field value.
        size: u32,
        /// Bytes left in the datagram.
        remaining: usize,
    },
    /// The type byte is none of 1..=4 (the frame is skipped, the rest still decoded).
    #[error("unknown frame type {frame_type} on buffer {buffer_id}")]
    UnknownType {
        /// Type byte.
        frame_type: u8,
        /// Buffer id.
        buffer_id: u8,
    },
}

/// Why a frame could not be built.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Error)]
pub enum FrameEncodeError {
    /// The payload would make the frame larger than [`MAX_FRAME_LEN`].
    #[error("payload of {len} bytes makes a frame larger than {MAX_FRAME_LEN} bytes")]
    PayloadTooLarge {
        /// Payload length.
        len: usize,
    },
}

/// Appends one frame to `out` (which may already hold other frames of the same datagram).
pub fn encode_frame(
    out: &mut Vec<u8>,
    frame_type: FrameType,
    buffer_id: u8,
    seq: u8,
    payload: &[u8],
) -> Result<(), FrameEncodeError> {
    let size = HEADER_LEN + payload.len();
    if size > MAX_FRAME_LEN {
        return Err(FrameEncodeError::PayloadTooLarge { len: payload.len() });
    }
    out.reserve(size);
    out.push(frame_type as u8);
    out.push(buffer_id);
    out.push(seq);
    out.extend_from_slice(&(size as u32).to_le_bytes());
    out.extend_from_slice(payload);
    Ok(())
}

/// Iterates over the frames of one datagram.
///
/// A frame with an unknown type yields an error and is skipped (its size is still
/// trustworthy); a malformed size yields an error and ends the iteration, since the
/// position of any later frame is then unknown. Never panics, never allocates.
#[derive(Clone, Debug)]
pub struct FrameIter<'a> {
    rest: &'a [u8],
}

impl<'a> FrameIter<'a> {
    /// Frames of `datagram`.
    pub const fn new(datagram: &'a [u8]) -> Self {
        Self { rest: datagram }
    }
}

impl<'a> Iterator for FrameIter<'a> {
    type Item = Result<Frame<'a>, FrameDecodeError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.rest.is_empty() {
            return None;
        }
        let rest = self.rest;
        if rest.len() < HEADER_LEN {
            self.rest = &[];
            return Some(Err(FrameDecodeError::TruncatedHeader {
                remaining: rest.len(),
            }));
        }
        let size = u32::from_le_bytes([rest[3], rest[4], rest[5], rest[6]]);
        if (size as usize) < HEADER_LEN {
            self.rest = &[];
            return Some(Err(FrameDecodeError::SizeTooSmall { size }));
        }
        if size as usize > rest.len() {
            self.rest = &[];
            return Some(Err(FrameDecodeError::SizeExceedsDatagram {
                size,
                remaining: rest.len(),
            }));
        }
        let (frame, tail) = rest.split_at(size as usize);
        self.rest = tail;
        let Some(frame_type) = FrameType::from_u8(frame[0]) else {
            return Some(Err(FrameDecodeError::UnknownType {
                frame_type: frame[0],
                buffer_id: frame[1],
            }));
        };
        Some(Ok(Frame {
            frame_type,
            buffer_id: frame[1],
            seq: frame[2],
            payload: &frame[HEADER_LEN..],
        }))
    }
}

/// What the receiver should do with a frame, by its sequence number.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SeqVerdict {
    /// New data: deliver it.
    Accept,
    /// Already seen (d == 0): drop it, but still acknowledge it if it asked for one.
    Duplicate,
    /// Older than the last accepted frame: drop it.
    Old,
}

/// The last accepted sequence number of every buffer, with libARNetwork's acceptance
/// rule: the first frame on a buffer is accepted whatever its seq; after that
/// `d = seq - last` (plus 256 when `d < -10`); accept when `d > 0`, `d == 0` is a
/// duplicate, anything else is old.
#[derive(Clone, Debug)]
pub struct SeqTracker {
    last: [Option<u8>; 256],
}

impl Default for SeqTracker {
    fn default() -> Self {
        Self { last: [None; 256] }
    }
}

impl SeqTracker {
    /// A tracker that has seen nothing.
    pub fn new() -> Self {
        Self::default()
    }

    /// Forgets every buffer (a new connection).
    pub fn reset(&mut self) {
        self.last = [None; 256];
    }

    /// Classifies `seq` on `buffer_id` and records it when accepted.
    pub fn check(&mut self, buffer_id: u8, seq: u8) -> SeqVerdict {
        let slot = &mut self.last[buffer_id as usize];
        let Some(last) = *slot else {
            *slot = Some(seq);
            return SeqVerdict::Accept;
        };
        let mut d = i32::from(seq) - i32::from(last);
        if d < -10 {
            d += 256;
        }
        if d > 0 {
            *slot = Some(seq);
            SeqVerdict::Accept
        } else if d == 0 {
            SeqVerdict::Duplicate
        } else {
            SeqVerdict::Old
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_layout() {
        let mut out = Vec::new();
        encode_frame(&mut out, FrameType::DataWithAck, 11, 0x2a, &[9, 8, 7]).unwrap();
        assert_eq!(out, [4, 11, 0x2a, 10, 0, 0, 0, 9, 8, 7]);
    }

    #[test]
    fn several_frames_per_datagram() {
        let mut out = Vec::new();
        encode_frame(&mut out, FrameType::Data, 127, 1, &[1, 2]).unwrap();
        encode_frame(&mut out, FrameType::Ack, 139, 2, &[5]).unwrap();
        encode_frame(&mut out, FrameType::DataWithAck, 126, 3, &[]).unwrap();
        let frames: Vec<_> = FrameIter::new(&out).collect();
        assert_eq!(frames.len(), 3);
        assert_eq!(
            frames[1],
            Ok(Frame {
                frame_type: FrameType::Ack,
                buffer_id: 139,
                seq: 2,
                payload: &[5]
            })
        );
        assert_eq!(frames[2].unwrap().payload, &[] as &[u8]);
    }

    #[test]
    fn malformed_sizes_end_the_datagram() {
        let bad = [2, 10, 0, 3, 0, 0, 0, 2, 10, 0, 7, 0, 0, 0];
        let frames: Vec<_> = FrameIter::new(&bad).collect();
        assert_eq!(frames, [Err(FrameDecodeError::SizeTooSmall { size: 3 })]);
        let bad = [2, 10, 0, 200, 0, 0, 0, 1];
        let frames: Vec<_> = FrameIter::new(&bad).collect();
        assert_eq!(
            frames,
            [Err(FrameDecodeError::SizeExceedsDatagram {
                size: 200,
                remaining: 8
            })]
        );
        let frames: Vec<_> = FrameIter::new(&[1, 2, 3]).collect();
        assert_eq!(
            frames,
            [Err(FrameDecodeError::TruncatedHeader { remaining: 3 })]
        );
    }

    #[test]
    fn unknown_type_is_skipped() {
        let mut out = vec![9, 10, 0, 8, 0, 0, 0, 0xff];
        encode_frame(&mut out, FrameType::Data, 10, 1, &[1]).unwrap();
        let frames: Vec<_> = FrameIter::new(&out).collect();
        assert_eq!(
            frames[0],
            Err(FrameDecodeError::UnknownType {
                frame_type: 9,
                buffer_id: 10
            })
        );
        assert!(frames[1].is_ok());
    }

    #[test]
    fn seq_acceptance_rule() {
        let mut t = SeqTracker::new();
        assert_eq!(
            t.check(127, 200),
            SeqVerdict::Accept,
            "first is always accepted"
        );
        assert_eq!(t.check(127, 200), SeqVerdict::Duplicate);
        assert_eq!(t.check(127, 201), SeqVerdict::Accept);
        assert_eq!(t.check(127, 195), SeqVerdict::Old);
        assert_eq!(t.check(127, 191), SeqVerdict::Old, "d = -10 is not wrapped");
        assert_eq!(
            t.check(127, 190),
            SeqVerdict::Accept,
            "d = -11 wraps to 245"
        );
        // Wrap-around.
        let mut t = SeqTracker::new();
        t.check(10, 254);
        assert_eq!(t.check(10, 255), SeqVerdict::Accept);
        assert_eq!(t.check(10, 0), SeqVerdict::Accept);
        assert_eq!(t.check(10, 1), SeqVerdict::Accept);
        assert_eq!(t.check(10, 0), SeqVerdict::Old, "d = -1 across the wrap");
        // The rule has no upper window: d = 249 counts as new.
        assert_eq!(t.check(10, 250), SeqVerdict::Accept);
        // Buffers are independent.
        assert_eq!(t.check(11, 250), SeqVerdict::Accept);
        t.reset();
        assert_eq!(t.check(10, 77), SeqVerdict::Accept);
    }
}
