//! The TCP JSON handshake: the drone's lenient parser of the controller's request, the
//! controller's parser of the drone's answer, and the object-end scanner. Round trips: a
//! parsed request re-serialised parses to the same request; an accepted answer rebuilt as
//! the drone would send it parses to the same acceptance.
#![no_main]

use crossvs_bebop::handshake::{object_end, parse_response, ConnectRequest, ConnectResponse};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Some(end) = object_end(data) {
        assert!(end >= 1 && end <= data.len() && data[end - 1] == b'}');
    }
    if let Ok(request) = ConnectRequest::parse(data) {
        let again = ConnectRequest::parse(&request.to_bytes()).expect("re-serialised parses");
        assert_eq!(again, request);
    }
    if let Ok(accepted) = parse_response(data) {
        let mut answer = ConnectResponse::new(0, accepted.c2d_port);
        answer.qos_mode = accepted.qos_mode;
        let again = parse_response(&answer.to_bytes()).expect("re-serialised parses");
        assert_eq!(again, accepted);
    }
});
