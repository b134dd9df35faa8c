//! A sequence of datagrams through both ends of an ARSDK3 session (the controller's and
//! the drone's): sequence tracking, acknowledgements, pongs, retries and the message
//! decoder, with the timers polled between datagrams. Input: `u16 len (LE), len bytes`
//! per datagram; the time advances 10 ms per datagram.
#![no_main]

use crossvs_bebop::message::Message;
use crossvs_bebop::session::{Role, Session, SessionEvent};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut controller = Session::new(Role::Controller);
    let mut drone = Session::new(Role::Drone);
    // Something in flight on the acknowledged buffers, so acks and retries are reachable.
    let mut out = Vec::new();
    let _ = controller.send_message(0, &Message::TakeOff, &mut out);
    let _ = drone.send_message(0, &Message::AllStatesChanged, &mut out);
    let mut reply = Vec::new();
    let mut events = Vec::new();
    let mut rest = data;
    let mut now = 0u64;
    while let Some((len, tail)) = rest.split_first_chunk::<2>() {
        let len = usize::from(u16::from_le_bytes(*len)).min(tail.len());
        let (datagram, tail) = tail.split_at(len);
        rest = tail;
        now += 10_000_000;
        for session in [&mut controller, &mut drone] {
            reply.clear();
            events.clear();
            session.receive(now, datagram, &mut reply, &mut events);
            // Bounded output per datagram: at most an ack or a pong per 7-byte frame.
            assert!(events.len() <= datagram.len() / 7 + 1);
            assert!(reply.len() <= 2 * (datagram.len() + 8 * (datagram.len() / 7 + 1)));
            for e in &events {
                if let SessionEvent::Message { message, .. } = e {
                    let _ = Message::decode(&message.to_bytes()).expect("re-encoded decodes");
                }
            }
            reply.clear();
            events.clear();
            session.poll(now, &mut reply, &mut events);
            let _ = (session.stats(), session.pending(), session.last_rtt_ns());
        }
    }
});
