//! The ARNetwork layer over one UDP link, sans-IO: per-buffer sequence numbers, the
//! acknowledgement and retry policy of each buffer, ping/pong and link-loss bookkeeping.
//!
//! Time is an input (`now_ns`, any monotonic nanosecond clock); bytes to send are
//! appended to a caller-owned datagram buffer; what arrived comes out as
//! [`SessionEvent`]s. The same type serves the controller ([`Role::Controller`]) and the
//! emulated drone ([`Role::Drone`]); the roles differ only in their outgoing buffers.
//!
//! Acknowledged buffers send one frame at a time, in order: the next queued frame leaves
//! when the previous one is acknowledged or given up (after its retries).

use std::collections::VecDeque;

use thiserror::Error;

use crate::frame::{
    buffer, encode_frame, FrameDecodeError, FrameEncodeError, FrameIter, FrameType, SeqTracker,
    SeqVerdict,
};
use crate::message::{Message, MessageDecodeError};

/// Interval between pings, ns (libARNetwork: at most every 500 ms).
pub const PING_INTERVAL_NS: u64 = 500_000_000;
/// Frames an acknowledged buffer may queue before [`SessionError::QueueFull`].
pub const MAX_QUEUED_PER_BUFFER: usize = 64;

/// What happens when an acknowledged frame is not acknowledged in time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RetryPolicy {
    /// Not acknowledged: send once.
    None,
    /// Resend after `timeout_ns`, at most `max_retries` times (`None`: forever).
    Retry {
        /// Time to wait for the ack, ns.
        timeout_ns: u64,
        /// Resends before giving up; `None` retries forever.
        max_retries: Option<u32>,
    },
}

/// One outgoing buffer's configuration.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BufferConfig {
    /// Buffer id.
    pub id: u8,
    /// Frame type its frames carry.
    pub frame_type: FrameType,
    /// Retry policy (only for [`FrameType::DataWithAck`]).
    pub retry: RetryPolicy,
}

const RETRY_150MS_5: RetryPolicy = RetryPolicy::Retry {
    timeout_ns: 150_000_000,
    max_retries: Some(5),
};

/// The controller's outgoing buffers on a Bebop: 10 (PCMD, plain data), 11 (acknowledged,
/// 150 ms, 5 retries), 12 (emergency, 150 ms, retried forever).
pub const CONTROLLER_BUFFERS: [BufferConfig; 3] = [
    BufferConfig {
        id: buffer::C2D_NONACK,
        frame_type: FrameType::Data,
        retry: RetryPolicy::None,
    },
    BufferConfig {
        id: buffer::C2D_ACK,
        frame_type: FrameType::DataWithAck,
        retry: RETRY_150MS_5,
    },
    BufferConfig {
        id: buffer::C2D_EMERGENCY,
        frame_type: FrameType::DataWithAck,
        retry: RetryPolicy::Retry {
            timeout_ns: 150_000_000,
            max_retries: None,
        },
    },
];

/// The drone's outgoing buffers: 127 (navdata, plain data), 126 (events, acknowledged,
/// 150 ms, 5 retries).
pub const DRONE_BUFFERS: [BufferConfig; 2] = [
    BufferConfig {
        id: buffer::D2C_NAVDATA,
        frame_type: FrameType::Data,
        retry: RetryPolicy::None,
    },
    BufferConfig {
        id: buffer::D2C_EVENT,
        frame_type: FrameType::DataWithAck,
        retry: RETRY_150MS_5,
    },
];

/// Which side of the link a session is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    /// The controller (sends on 10, 11, 12).
    Controller,
    /// The drone (sends on 126, 127).
    Drone,
}

/// Why something could not be sent.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Error)]
pub enum SessionError {
    /// This role has no such outgoing buffer.
    #[error("buffer {0} is not an outgoing buffer of this side")]
    UnknownBuffer(u8),
    /// The acknowledged buffer already holds [`MAX_QUEUED_PER_BUFFER`] frames.
    #[error("buffer {0} queue is full ({MAX_QUEUED_PER_BUFFER} frames waiting for acks)")]
    QueueFull(u8),
    /// The frame could not be built.
    #[error(transparent)]
    Encode(#[from] FrameEncodeError),
}

/// Something that arrived or happened on the link.
#[derive(Clone, Debug, PartialEq)]
pub enum SessionEvent {
    /// A new message (duplicates and old frames are not delivered).
    Message {
        /// Buffer it came on.
        buffer_id: u8,
        /// The message.
        message: Message,
    },
    /// A frame of ours was acknowledged.
    Acked {
        /// Our buffer.
        buffer_id: u8,
        /// Its seq.
        seq: u8,
    },
    /// A frame of ours ran out of retries and was given up.
    Dropped {
        /// Our buffer.
        buffer_id: u8,
        /// Its seq.
        seq: u8,
    },
    /// A pong answered one of our pings.
    Pong {
        /// Round-trip time, ns.
        rtt_ns: u64,
    },
    /// A frame that could not be decoded.
    BadFrame(FrameDecodeError),
    /// A frame whose command payload could not be decoded.
    BadMessage {
        /// Buffer it came on.
        buffer_id: u8,
        /// Why.
        error: MessageDecodeError,
    },
}

/// Counters for monitoring.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SessionStats {
    /// Frames received (all kinds).
    pub frames_in: u64,
    /// Frames sent (all kinds, retries included).
    pub frames_out: u64,
    /// Resends of unacknowledged frames.
    pub retries: u64,
    /// Frames given up after their retries.
    pub dropped: u64,
    /// Duplicate frames received.
    pub duplicates: u64,
    /// Old (out-of-order) frames received and dropped.
    pub old: u64,
    /// Undecodable frames or payloads.
    pub malformed: u64,
}

#[derive(Debug)]
struct InFlight {
    seq: u8,
    payload: Vec<u8>,
    sent_ns: u64,
    retries: u32,
}

#[derive(Debug)]
struct OutBuffer {
    cfg: BufferConfig,
    queue: VecDeque<Vec<u8>>,
    in_flight: Option<InFlight>,
}

/// The ARNetwork state of one link.
#[derive(Debug)]
pub struct Session {
    role: Role,
    out: Vec<OutBuffer>,
    next_seq: [u8; 256],
    seq_in: SeqTracker,
    last_rx_ns: Option<u64>,
    last_ping_ns: Option<u64>,
    stats: SessionStats,
    last_rtt_ns: Option<u64>,
}

impl Session {
    /// A fresh session for `role`.
    pub fn new(role: Role) -> Self {
        let cfgs: &[BufferConfig] = match role {
            Role::Controller => &CONTROLLER_BUFFERS,
            Role::Drone => &DRONE_BUFFERS,
        };
        Self {
            role,
            out: cfgs
                .iter()
                .map(|&cfg| OutBuffer {
                    cfg,
                    queue: VecDeque::new(),
                    in_flight: None,
                })
                .collect(),
            next_seq: [0; 256],
            seq_in: SeqTracker::new(),
            last_rx_ns: None,
            last_ping_ns: None,
            stats: SessionStats::default(),
            last_rtt_ns: None,
        }
    }

    /// Forgets everything (a new connection): queues, in-flight frames, sequence numbers.
    pub fn reset(&mut self) {
        *self = Self::new(self.role);
    }

    /// Forgets the sequence numbers received so far, keeping everything else: a peer
    /// that connected again starts its buffers anew, and its first frame on each buffer
    /// is then accepted whatever its seq.
    pub fn reset_incoming(&mut self) {
        self.seq_in.reset();
    }

    /// This session's role.
    pub fn role(&self) -> Role {
        self.role
    }

    /// Counters.
    pub fn stats(&self) -> SessionStats {
        self.stats
    }

    /// When the last frame arrived, ns (`None`: nothing yet).
    pub fn last_rx_ns(&self) -> Option<u64> {
        self.last_rx_ns
    }

    /// The last measured ping round trip, ns.
    pub fn last_rtt_ns(&self) -> Option<u64> {
        self.last_rtt_ns
    }

    /// Nothing has arrived for `timeout_ns` (counting from `since_ns` when nothing ever
    /// arrived, e.g. the connection time).
    pub fn is_silent(&self, now_ns: u64, since_ns: u64, timeout_ns: u64) -> bool {
        now_ns.saturating_sub(self.last_rx_ns.unwrap_or(since_ns).max(since_ns)) >= timeout_ns
    }

    /// Frames waiting on acknowledged buffers (in flight included).
    pub fn pending(&self) -> usize {
        self.out
            .iter()
            .map(|b| b.queue.len() + usize::from(b.in_flight.is_some()))
            .sum()
    }

    fn take_seq(&mut self, buffer_id: u8) -> u8 {
        let s = self.next_seq[buffer_id as usize];
        self.next_seq[buffer_id as usize] = s.wrapping_add(1);
        s
    }

    /// Sends `payload` on `buffer_id`, appending the frame to `datagram` now or, on an
    /// acknowledged buffer busy with an earlier frame, queueing it.
    pub fn send(
        &mut self,
        now_ns: u64,
        buffer_id: u8,
        payload: &[u8],
        datagram: &mut Vec<u8>,
    ) -> Result<(), SessionError> {
        let idx = self
            .out
            .iter()
            .position(|b| b.cfg.id == buffer_id)
            .ok_or(SessionError::UnknownBuffer(buffer_id))?;
        let cfg = self.out[idx].cfg;
        if cfg.frame_type != FrameType::DataWithAck {
            let seq = self.take_seq(buffer_id);
            encode_frame(datagram, cfg.frame_type, buffer_id, seq, payload)?;
            self.stats.frames_out += 1;
            return Ok(());
        }
        if payload.len() + crate::frame::HEADER_LEN > crate::frame::MAX_FRAME_LEN {
            return Err(FrameEncodeError::PayloadTooLarge { len: payload.len() }.into());
        }
        let b = &mut self.out[idx];
        if b.queue.len() >= MAX_QUEUED_PER_BUFFER {
            return Err(SessionError::QueueFull(buffer_id));
        }
        b.queue.push_back(payload.to_vec());
        self.start_next(idx, now_ns, datagram);
        Ok(())
    }

    /// Sends a typed message on its default buffer ([`Message::default_buffer`]).
    pub fn send_message(
        &mut self,
        now_ns: u64,
        message: &Message,
        datagram: &mut Vec<u8>,
    ) -> Result<(), SessionError> {
        let payload = message.to_bytes();
        self.send(now_ns, message.default_buffer(), &payload, datagram)
    }

    fn start_next(&mut self, idx: usize, now_ns: u64, datagram: &mut Vec<u8>) {
        if self.out[idx].in_flight.is_some() {
            return;
        }
        let Some(payload) = self.out[idx].queue.pop_front() else {
            return;
        };
        let id = self.out[idx].cfg.id;
        let seq = self.take_seq(id);
        // Length was checked when queued.
        if encode_frame(datagram, FrameType::DataWithAck, id, seq, &payload).is_ok() {
            self.stats.frames_out += 1;
        }
        self.out[idx].in_flight = Some(InFlight {
            seq,
            payload,
            sent_ns: now_ns,
            retries: 0,
        });
    }

    /// Handles one received datagram: acknowledgements and pongs to send go to `reply`,
    /// what arrived to `events`.
    pub fn receive(
        &mut self,
        now_ns: u64,
        datagram: &[u8],
        reply: &mut Vec<u8>,
        events: &mut Vec<SessionEvent>,
    ) {
        for frame in FrameIter::new(datagram) {
            let frame = match frame {
                Ok(f) => f,
                Err(e) => {
                    self.stats.malformed += 1;
                    events.push(SessionEvent::BadFrame(e));
                    continue;
                }
            };
            self.stats.frames_in += 1;
            self.last_rx_ns = Some(now_ns);
            match frame.frame_type {
                FrameType::Ack => {
                    let acked_buffer = frame.buffer_id.wrapping_sub(buffer::ACK_OFFSET);
                    let Some(&acked_seq) = frame.payload.first() else {
                        continue;
                    };
                    let Some(idx) = self.out.iter().position(|b| b.cfg.id == acked_buffer) else {
                        continue;
                    };
                    if self.out[idx]
                        .in_flight
                        .as_ref()
                        .is_some_and(|f| f.seq == acked_seq)
                    {
                        self.out[idx].in_flight = None;
                        events.push(SessionEvent::Acked {
                            buffer_id: acked_buffer,
                            seq: acked_seq,
                        });
                        self.start_next(idx, now_ns, reply);
                    }
                }
                FrameType::Data | FrameType::DataLowLatency | FrameType::DataWithAck => {
                    if frame.buffer_id == buffer::PING {
                        let seq = self.take_seq(buffer::PONG);
                        if encode_frame(reply, FrameType::Data, buffer::PONG, seq, frame.payload)
                            .is_ok()
                        {
                            self.stats.frames_out += 1;
                        }
                        continue;
                    }
                    if frame.buffer_id == buffer::PONG {
                        if let Some(sent) = decode_timespec(frame.payload) {
                            if sent <= now_ns {
                                self.last_rtt_ns = Some(now_ns - sent);
                                events.push(SessionEvent::Pong {
                                    rtt_ns: now_ns - sent,
                                });
                            }
                        }
                        continue;
                    }
                    let verdict = self.seq_in.check(frame.buffer_id, frame.seq);
                    if frame.frame_type == FrameType::DataWithAck && verdict != SeqVerdict::Old {
                        let ack_buffer = buffer::ack_of(frame.buffer_id);
                        let seq = self.take_seq(ack_buffer);
                        if encode_frame(reply, FrameType::Ack, ack_buffer, seq, &[frame.seq])
                            .is_ok()
                        {
                            self.stats.frames_out += 1;
                        }
                    }
                    match verdict {
                        SeqVerdict::Duplicate => self.stats.duplicates += 1,
                        SeqVerdict::Old => self.stats.old += 1,
                        SeqVerdict::Accept => {
                            if frame.buffer_id == buffer::D2C_VIDEO {
                                continue;
                            }
                            match Message::decode(frame.payload) {
                                Ok(message) => events.push(SessionEvent::Message {
                                    buffer_id: frame.buffer_id,
                                    message,
                                }),
                                Err(error) => {
                                    self.stats.malformed += 1;
                                    events.push(SessionEvent::BadMessage {
                                        buffer_id: frame.buffer_id,
                                        error,
                                    });
                                }
                            }
                        }
                    }
                }
            }
        }
    }

    /// Timers: resends unacknowledged frames whose timeout passed (giving up after their
    /// retries) and sends a ping every [`PING_INTERVAL_NS`]. Call it often (every 25 ms).
    pub fn poll(&mut self, now_ns: u64, datagram: &mut Vec<u8>, events: &mut Vec<SessionEvent>) {
        for idx in 0..self.out.len() {
            let cfg = self.out[idx].cfg;
            let RetryPolicy::Retry {
                timeout_ns,
                max_retries,
            } = cfg.retry
            else {
                continue;
            };
            let Some(f) = self.out[idx].in_flight.as_mut() else {
                continue;
            };
            if now_ns.saturating_sub(f.sent_ns) < timeout_ns {
                continue;
            }
            if max_retries.is_some_and(|m| f.retries >= m) {
                let seq = f.seq;
                self.out[idx].in_flight = None;
                self.stats.dropped += 1;
                events.push(SessionEvent::Dropped {
                    buffer_id: cfg.id,
                    seq,
                });
                self.start_next(idx, now_ns, datagram);
                continue;
            }
            f.retries += 1;
            f.sent_ns = now_ns;
            if encode_frame(datagram, FrameType::DataWithAck, cfg.id, f.seq, &f.payload).is_ok() {
                self.stats.frames_out += 1;
                self.stats.retries += 1;
            }
        }
        if self
            .last_ping_ns
            .is_none_or(|t| now_ns.saturating_sub(t) >= PING_INTERVAL_NS)
        {
            self.last_ping_ns = Some(now_ns);
            let seq = self.take_seq(buffer::PING);
            if encode_frame(
                datagram,
                FrameType::Data,
                buffer::PING,
                seq,
                &encode_timespec(now_ns),
            )
            .is_ok()
            {
                self.stats.frames_out += 1;
            }
        }
    }
}

/// A ping payload: `i64 sec, i64 nsec` of `t_ns`.
pub fn encode_timespec(t_ns: u64) -> [u8; 16] {
    let mut b = [0u8; 16];
    b[..8].copy_from_slice(&((t_ns / 1_000_000_000) as i64).to_le_bytes());
    b[8..].copy_from_slice(&((t_ns % 1_000_000_000) as i64).to_le_bytes());
    b
}

/// The time in a ping payload, ns (`None` if malformed or negative).
pub fn decode_timespec(b: &[u8]) -> Option<u64> {
    if b.len() < 16 {
        return None;
    }
    let sec = i64::from_le_bytes(b[..8].try_into().ok()?);
    let nsec = i64::from_le_bytes(b[8..16].try_into().ok()?);
    if sec < 0 || !(0..1_000_000_000).contains(&nsec) {
        return None;
    }
    (sec as u64)
        .checked_mul(1_000_000_000)?
        .checked_add(nsec as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn ack_buffer_is_sent_in_order_and_retried() {
        let mut c = Session::new(Role::Controller);
        let mut d = Session::new(Role::Drone);
        let mut dg = Vec::new();
        c.send_message(0, &Message::TakeOff, &mut dg).unwrap();
        c.send_message(0, &Message::SetMaxTilt(10.0), &mut dg)
            .unwrap();
        // Only the first one is in flight.
        let frames: Vec<_> = FrameIter::new(&dg).collect();
        assert_eq!(frames.len(), 1);
        assert_eq!(c.pending(), 2);
        // Lost: resent after 150 ms with the same seq.
        let mut retry = Vec::new();
        let mut ev = Vec::new();
        c.poll(100 * MS, &mut retry, &mut ev);
        assert!(FrameIter::new(&retry).all(|f| f.unwrap().buffer_id == buffer::PING));
        retry.clear();
        c.poll(150 * MS, &mut retry, &mut ev);
        let f: Vec<_> = FrameIter::new(&retry).map(|f| f.unwrap()).collect();
        assert_eq!(f.len(), 1);
        assert_eq!((f[0].buffer_id, f[0].seq), (11, 0));
        // The drone sees it twice, delivers once, acks both.
        let mut acks = Vec::new();
        let mut dev = Vec::new();
        d.receive(151 * MS, &dg, &mut acks, &mut dev);
        d.receive(152 * MS, &retry, &mut acks, &mut dev);
        assert_eq!(
            dev,
            [SessionEvent::Message {
                buffer_id: 11,
                message: Message::TakeOff
            }]
        );
        let a: Vec<_> = FrameIter::new(&acks).map(|f| f.unwrap()).collect();
        assert_eq!(a.len(), 2);
        assert!(a
            .iter()
            .all(|f| f.frame_type == FrameType::Ack && f.buffer_id == 139 && f.payload == [0]));
        // The ack releases the next frame.
        let mut next = Vec::new();
        c.receive(153 * MS, &acks, &mut next, &mut ev);
        assert!(ev.contains(&SessionEvent::Acked {
            buffer_id: 11,
            seq: 0
        }));
        let n: Vec<_> = FrameIter::new(&next).map(|f| f.unwrap()).collect();
        assert_eq!((n[0].buffer_id, n[0].seq), (11, 1));
    }

    #[test]
    fn gives_up_after_five_retries_but_emergency_never() {
        let mut c = Session::new(Role::Controller);
        let mut dg = Vec::new();
        let mut ev = Vec::new();
        c.send_message(0, &Message::Landing, &mut dg).unwrap();
        c.send_message(0, &Message::Emergency, &mut dg).unwrap();
        for i in 1..=20 {
            c.poll(i * 150 * MS, &mut dg, &mut ev);
        }
        assert_eq!(
            ev,
            [SessionEvent::Dropped {
                buffer_id: 11,
                seq: 0
            }]
        );
        assert_eq!(c.stats().retries, 5 + 20);
        assert_eq!(c.pending(), 1, "emergency still in flight");
    }

    #[test]
    fn ping_is_echoed_as_pong() {
        let mut c = Session::new(Role::Controller);
        let mut d = Session::new(Role::Drone);
        let mut ping = Vec::new();
        let mut ev = Vec::new();
        c.poll(1_000 * MS, &mut ping, &mut ev);
        let mut pong = Vec::new();
        d.receive(1_001 * MS, &ping, &mut pong, &mut ev);
        let p: Vec<_> = FrameIter::new(&pong).map(|f| f.unwrap()).collect();
        assert_eq!(p[0].buffer_id, buffer::PONG);
        assert_eq!(p[0].payload, encode_timespec(1_000 * MS));
        c.receive(1_004 * MS, &pong, &mut Vec::new(), &mut ev);
        assert_eq!(ev, [SessionEvent::Pong { rtt_ns: 4 * MS }]);
        assert!(!c.is_silent(1_500 * MS, 0, 1_000 * MS));
        assert!(c.is_silent(2_004 * MS, 0, 1_000 * MS));
    }

    #[test]
    fn unknown_buffer_and_full_queue() {
        let mut c = Session::new(Role::Controller);
        let mut dg = Vec::new();
        assert_eq!(
            c.send(0, 127, &[], &mut dg),
            Err(SessionError::UnknownBuffer(127))
        );
        for _ in 0..=MAX_QUEUED_PER_BUFFER {
            c.send(0, 11, &[0, 4, 0, 0], &mut dg).unwrap();
        }
        assert_eq!(
            c.send(0, 11, &[0, 4, 0, 0], &mut dg),
            Err(SessionError::QueueFull(11))
        );
    }
}
