//! MAVLink 2 frames in and out, sans-IO: [`Encoder`] turns messages into signed or unsigned
//! frames, [`Decoder`] turns datagrams (UDP) or byte chunks (serial) into [`Frame`]s and
//! counts what it drops. The framing, CRC extras and signatures are the `mavlink`
//! crate's (`MAVLinkV2MessageRaw`, `MavlinkReader`, `SigningData`); this module only
//! decides what is accepted and counts the rest.
//!
//! The wire dialect is `ardupilotmega` (which includes `common`, so PX4's messages too):
//! a frame whose message id the dialect does not know fails its CRC (no CRC extra) and is
//! dropped as garbage.

use std::collections::VecDeque;
use std::io::Read;

use mavlink::{
    MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavHeader, MavlinkReader, MavlinkVersion, Message,
    SigningConfig, SigningData,
};

pub use mavlink::dialects::ardupilotmega as dialect;
pub use mavlink::dialects::ardupilotmega::MavMessage;

/// The incompatibility flag of a signed MAVLink 2 frame.
pub const IFLAG_SIGNED: u8 = mavlink::consts::v2::IFLAG_SIGNED;

/// Why a signing key could not be read.
#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    /// The key file could not be read.
    #[error("cannot read the signing key {path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Neither 64 hex digits nor 32 bytes.
    #[error("a signing key is 64 hex digits or 32 raw bytes (found {len} bytes of another kind)")]
    Format {
        /// The file's length.
        len: usize,
    },
}

/// A key from a key file's bytes: 64 hex digits (whitespace around them ignored) or 32
/// raw bytes.
pub fn parse_key(bytes: &[u8]) -> Result<[u8; 32], KeyError> {
    let text = std::str::from_utf8(bytes).map(str::trim).unwrap_or("");
    let mut key = [0u8; 32];
    if text.len() == 64 && text.bytes().all(|b| b.is_ascii_hexdigit()) {
        for (i, k) in key.iter_mut().enumerate() {
            *k = u8::from_str_radix(&text[2 * i..2 * i + 2], 16)
                .map_err(|_| KeyError::Format { len: bytes.len() })?;
        }
        return Ok(key);
    }
    if bytes.len() == 32 {
        key.copy_from_slice(bytes);
        return Ok(key);
    }
    Err(KeyError::Format { len: bytes.len() })
}

/// Reads a key file (see [`parse_key`]).
pub fn load_key(path: &std::path::Path) -> Result<[u8; 32], KeyError> {
    let bytes = std::fs::read(path).map_err(|source| KeyError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_key(&bytes)
}

/// A signing set-up: the key, this side's link id and whether unsigned frames are
/// accepted.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SigningKey {
    /// The 32-byte secret.
    pub key: [u8; 32],
    /// Link id written into this side's signatures.
    pub link_id: u8,
    /// Accept unsigned (and MAVLink 1) frames.
    pub allow_unsigned: bool,
}

impl SigningKey {
    fn data(&self) -> SigningData {
        SigningData::from_config(SigningConfig::new(
            self.key,
            self.link_id,
            true,
            self.allow_unsigned,
        ))
    }
}

/// Serialises messages as MAVLink 2 frames from one system and component, with one
/// sequence counter, signed when a key is set.
pub struct Encoder {
    system_id: u8,
    component_id: u8,
    sequence: u8,
    signing: Option<SigningData>,
    frames: u64,
}

impl std::fmt::Debug for Encoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Encoder")
            .field("system_id", &self.system_id)
            .field("component_id", &self.component_id)
            .field("sequence", &self.sequence)
            .field("signed", &self.signing.is_some())
            .finish()
    }
}

impl Encoder {
    /// An encoder for messages from `system_id`/`component_id`.
    pub fn new(system_id: u8, component_id: u8, signing: Option<SigningKey>) -> Self {
        Self {
            system_id,
            component_id,
            sequence: 0,
            signing: signing.map(|s| s.data()),
            frames: 0,
        }
    }

    /// Frames encoded so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Whether frames are signed.
    pub fn signs(&self) -> bool {
        self.signing.is_some()
    }

    /// Appends one frame carrying `message` to `out`; returns the frame's length.
    pub fn encode(&mut self, message: &MavMessage, out: &mut Vec<u8>) -> usize {
        let header = MavHeader {
            system_id: u32::from(self.system_id),
            component_id: self.component_id,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        self.frames += 1;
        let mut raw = MAVLinkV2MessageRaw::new();
        match &self.signing {
            Some(signing) => {
                raw.serialize_message_for_signing(header, message);
                signing.sign_message(&mut raw);
            }
            None => raw.serialize_message(header, message),
        }
        let bytes = raw.raw_bytes();
        out.extend_from_slice(bytes);
        bytes.len()
    }
}

/// One accepted message.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Sender, sequence.
    pub header: MavHeader,
    /// The decoded message.
    pub message: MavMessage,
    /// It carried a signature (verified when the decoder has a key).
    pub signed: bool,
    /// MAVLink 1 or 2.
    pub version: MavlinkVersion,
}

/// What a [`Decoder`] saw and dropped.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DecodeStats {
    /// Datagrams (or chunks) fed.
    pub datagrams: u64,
    /// Bytes fed.
    pub bytes: u64,
    /// Frames accepted.
    pub frames: u64,
    /// Datagrams with bytes that were no valid frame (noise, truncated or corrupted frames,
    /// unknown message ids); not counted for serial chunks, whose frames may span chunks.
    pub garbage_datagrams: u64,
    /// Bytes in no valid frame (datagrams only).
    pub garbage_bytes: u64,
    /// Valid frames without a signature refused (signing on, unsigned not allowed),
    /// MAVLink 1 included.
    pub unsigned_refused: u64,
    /// Signed frames whose signature was wrong or replayed, refused.
    pub bad_signature: u64,
    /// CRC-valid frames whose payload did not decode (an enum value out of range).
    pub undecodable: u64,
}

/// Bytes pushed by the caller, read by the stream reader; empty reads end a pass.
#[derive(Default)]
struct Feed {
    bytes: VecDeque<u8>,
}

impl Read for Feed {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = buf.len().min(self.bytes.len());
        for (b, v) in buf.iter_mut().zip(self.bytes.drain(..n)) {
            *b = v;
        }
        Ok(n)
    }
}

/// Turns received bytes into frames, checking signatures when a key is set.
pub struct Decoder {
    signing: Option<SigningData>,
    allow_unsigned: bool,
    stats: DecodeStats,
    stream: Option<MavlinkReader<Feed>>,
}

impl std::fmt::Debug for Decoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Decoder")
            .field("verifies", &self.signing.is_some())
            .field("stats", &self.stats)
            .finish()
    }
}

impl Decoder {
    /// A decoder; with `signing`, unsigned frames are refused unless it allows them, and
    /// signed ones must verify.
    pub fn new(signing: Option<SigningKey>) -> Self {
        Self {
            allow_unsigned: signing.is_none_or(|s| s.allow_unsigned),
            signing: signing.map(|s| s.data()),
            stats: DecodeStats::default(),
            stream: None,
        }
    }

    /// What was seen and dropped so far.
    pub fn stats(&self) -> DecodeStats {
        self.stats
    }

    /// Decodes one datagram (its frames must be whole); accepted frames go to `out`.
    pub fn datagram(&mut self, bytes: &[u8], out: &mut Vec<Frame>) {
        self.stats.datagrams += 1;
        self.stats.bytes += bytes.len() as u64;
        let mut reader = MavlinkReader::new(bytes);
        let mut framed = 0usize;
        while let Ok(raw) = reader.read_any_raw_message::<MavMessage>() {
            framed += raw_len(&raw);
            self.accept(raw, out);
        }
        let garbage = bytes.len().saturating_sub(framed);
        if garbage > 0 {
            self.stats.garbage_datagrams += 1;
            self.stats.garbage_bytes += garbage as u64;
        }
    }

    /// Decodes a chunk of a byte stream (serial): a frame may span chunks.
    pub fn stream(&mut self, bytes: &[u8], out: &mut Vec<Frame>) {
        self.stats.datagrams += 1;
        self.stats.bytes += bytes.len() as u64;
        let mut reader = self
            .stream
            .take()
            .unwrap_or_else(|| MavlinkReader::new(Feed::default()));
        reader.get_mut().bytes.extend(bytes);
        while let Ok(raw) = reader.read_any_raw_message::<MavMessage>() {
            self.accept(raw, out);
        }
        self.stream = Some(reader);
    }

    fn accept(&mut self, raw: MAVLinkMessageRaw, out: &mut Vec<Frame>) {
        let signed = match &raw {
            MAVLinkMessageRaw::V1(_) => false,
            MAVLinkMessageRaw::V2(r) => r.incompatibility_flags() & IFLAG_SIGNED != 0,
        };
        if let Some(signing) = &self.signing {
            let believed = match &raw {
                MAVLinkMessageRaw::V2(r) if signed => signing.verify_signature(r),
                _ => self.allow_unsigned,
            };
            if !believed {
                if signed {
                    self.stats.bad_signature += 1;
                } else {
                    self.stats.unsigned_refused += 1;
                }
                return;
            }
        }
        let version = raw.version();
        match MavMessage::parse(version, raw.message_id(), raw.payload()) {
            Ok(message) => {
                self.stats.frames += 1;
                out.push(Frame {
                    header: MavHeader {
                        system_id: raw.system_id(),
                        component_id: raw.component_id(),
                        sequence: raw.sequence(),
                    },
                    message,
                    signed,
                    version,
                });
            }
            Err(_) => self.stats.undecodable += 1,
        }
    }
}

fn raw_len(raw: &MAVLinkMessageRaw) -> usize {
    match raw {
        MAVLinkMessageRaw::V1(r) => r.raw_bytes().len(),
        MAVLinkMessageRaw::V2(r) => r.raw_bytes().len(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dialect::{MavAutopilot, MavModeFlag, MavState, MavType, HEARTBEAT_DATA};

    fn heartbeat(custom_mode: u32) -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        })
    }

    fn key(allow_unsigned: bool) -> SigningKey {
        SigningKey {
            key: [7; 32],
            link_id: 2,
            allow_unsigned,
        }
    }

    #[test]
    fn frames_round_trip_with_sequence_and_sender() {
        let mut e = Encoder::new(1, 191, None);
        let mut d = Decoder::new(None);
        let mut bytes = Vec::new();
        e.encode(&heartbeat(1), &mut bytes);
        e.encode(&heartbeat(2), &mut bytes);
        assert_eq!(bytes[0], 0xFD, "MAVLink 2");
        let mut out = Vec::new();
        d.datagram(&bytes, &mut out);
        assert_eq!(out.len(), 2);
        assert_eq!(out[0].message, heartbeat(1));
        assert_eq!(out[1].header.sequence, 1);
        assert_eq!(
            (out[1].header.system_id, out[1].header.component_id),
            (1, 191)
        );
        assert!(!out[0].signed);
        assert_eq!(d.stats().garbage_datagrams, 0);
        assert_eq!(d.stats().frames, 2);
    }

    #[test]
    fn garbage_is_counted_and_valid_frames_around_it_survive() {
        let mut e = Encoder::new(1, 1, None);
        let mut d = Decoder::new(None);
        let mut out = Vec::new();
        d.datagram(b"\xfd\x09 not mavlink at all", &mut out);
        let mut bytes = b"noise".to_vec();
        e.encode(&heartbeat(3), &mut bytes);
        bytes.extend_from_slice(b"\xfe\x01tail");
        d.datagram(&bytes, &mut out);
        // A corrupted frame: one payload byte flipped.
        let mut bad = Vec::new();
        e.encode(&heartbeat(4), &mut bad);
        bad[12] ^= 0x40;
        d.datagram(&bad, &mut out);
        assert_eq!(out.len(), 1);
        let s = d.stats();
        assert_eq!((s.datagrams, s.garbage_datagrams, s.frames), (3, 3, 1));
        assert_eq!(s.garbage_bytes, 21 + 5 + 6 + bad.len() as u64);
    }

    #[test]
    fn signed_frames_verify_and_unsigned_or_forged_ones_are_refused() {
        let mut signer = Encoder::new(1, 1, Some(key(false)));
        let mut plain = Encoder::new(1, 1, None);
        let mut wrong = Encoder::new(
            1,
            1,
            Some(SigningKey {
                key: [8; 32],
                ..key(false)
            }),
        );
        let mut d = Decoder::new(Some(key(false)));
        let mut out = Vec::new();
        let mut b = Vec::new();
        signer.encode(&heartbeat(1), &mut b);
        assert_eq!(b[2] & IFLAG_SIGNED, IFLAG_SIGNED);
        d.datagram(&b, &mut out);
        // The same signed frame again: a replay, refused.
        d.datagram(&b, &mut out);
        let mut u = Vec::new();
        plain.encode(&heartbeat(2), &mut u);
        d.datagram(&u, &mut out);
        let mut w = Vec::new();
        wrong.encode(&heartbeat(3), &mut w);
        d.datagram(&w, &mut out);
        assert_eq!(out.len(), 1);
        assert!(out[0].signed);
        let s = d.stats();
        assert_eq!(
            (s.unsigned_refused, s.bad_signature, s.garbage_datagrams),
            (1, 2, 0)
        );
        // Allowed unsigned: the plain frame passes, a forged signature still does not.
        let mut lax = Decoder::new(Some(key(true)));
        let mut out = Vec::new();
        let mut u = Vec::new();
        plain.encode(&heartbeat(5), &mut u);
        lax.datagram(&u, &mut out);
        let mut w = Vec::new();
        wrong.encode(&heartbeat(6), &mut w);
        lax.datagram(&w, &mut out);
        assert_eq!(out.len(), 1);
        assert_eq!(lax.stats().bad_signature, 1);
    }

    #[test]
    fn a_stream_reassembles_frames_split_across_chunks() {
        let mut e = Encoder::new(1, 1, Some(key(false)));
        let mut d = Decoder::new(Some(key(false)));
        let mut bytes = b"\x00\x01".to_vec();
        for m in 0..5 {
            e.encode(&heartbeat(m), &mut bytes);
        }
        let mut out = Vec::new();
        for chunk in bytes.chunks(7) {
            d.stream(chunk, &mut out);
        }
        assert_eq!(out.len(), 5);
        assert_eq!(out[4].message, heartbeat(4));
    }

    #[test]
    fn keys_are_hex_or_raw() {
        let hex = "00".repeat(31) + "ff\n";
        let k = parse_key(hex.as_bytes()).unwrap();
        assert_eq!((k[0], k[31]), (0, 255));
        assert_eq!(parse_key(&[9u8; 32]).unwrap(), [9; 32]);
        assert!(parse_key(b"short").is_err());
        assert!(parse_key(&[b'g'; 64]).is_err());
    }
}
