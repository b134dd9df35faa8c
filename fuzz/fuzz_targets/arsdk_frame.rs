//! One UDP datagram through the ARNetworkAL frame decoder and the ARSDK3 message decoder,
//! with both round trips: a decoded frame re-encodes to exactly its bytes (the header is
//! canonical), and a decoded message re-encodes to bytes that decode and re-encode to
//! themselves, starting with the same command header and no longer than the payload.
#![no_main]

use crossvs_bebop::frame::{encode_frame, FrameIter, HEADER_LEN};
use crossvs_bebop::message::Message;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|datagram: &[u8]| {
    let mut at = 0usize;
    let mut reencoded = Vec::new();
    for frame in FrameIter::new(datagram) {
        let Ok(frame) = frame else {
            // An unknown type skips its frame (its size is trusted); other errors end it.
            let size = datagram
                .get(at + 3..at + HEADER_LEN)
                .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize);
            match size {
                Some(s) if s >= HEADER_LEN && at + s <= datagram.len() => at += s,
                _ => at = datagram.len(),
            }
            continue;
        };
        let size = HEADER_LEN + frame.payload.len();
        reencoded.clear();
        encode_frame(
            &mut reencoded,
            frame.frame_type,
            frame.buffer_id,
            frame.seq,
            frame.payload,
        )
        .expect("a decoded frame fits a frame");
        assert_eq!(reencoded, &datagram[at..at + size]);
        at += size;

        let Ok(message) = Message::decode(frame.payload) else {
            continue;
        };
        let once = message.to_bytes();
        assert_eq!(once[..4], frame.payload[..4], "{message:?}");
        assert!(once.len() <= frame.payload.len(), "{message:?}");
        let again = Message::decode(&once).expect("an encoded message decodes");
        assert_eq!(again.to_bytes(), once, "{message:?} / {again:?}");
        assert_eq!(again.key(), message.key());
        let _ = (message.default_buffer(), message.is_state());
    }
    assert_eq!(
        at,
        datagram.len(),
        "the iterator must account for every byte"
    );
});
