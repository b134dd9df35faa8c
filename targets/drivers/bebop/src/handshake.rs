//! The TCP JSON connection handshake (libARDiscovery), sans-IO.
//!
//! The controller connects to TCP 44444 and sends ONE JSON object (no terminator) with
//! its `d2c_port`; the drone answers one JSON object followed by exactly one NUL byte
//! and closes. `status` 0 is success, -3999 busy (another controller), -3998 not ready,
//! -3997 bad id. Afterwards the controller sends UDP to the drone's `c2d_port` and the
//! drone sends UDP to the controller's IP (the TCP peer's) at `d2c_port`.
//!
//! The drone-side parser is lenient, as real clients are sloppy: ports may be numbers or
//! strings, a trailing comma before `}` is accepted, trailing NULs and whitespace are
//! ignored. Input is bounded by [`MAX_HANDSHAKE_LEN`]; serde_json limits nesting depth.

use serde::Serialize;
use serde_json::Value;
use thiserror::Error;

/// Largest handshake message accepted, bytes (real ones are ~200).
pub const MAX_HANDSHAKE_LEN: usize = 4096;

/// Handshake status: success.
pub const STATUS_OK: i32 = 0;
/// Handshake status: another controller is connected.
pub const STATUS_BUSY: i32 = -3999;
/// Handshake status: the drone is not ready.
pub const STATUS_NOT_READY: i32 = -3998;
/// Handshake status: bad controller id.
pub const STATUS_BAD_ID: i32 = -3997;

/// Why a handshake message was rejected.
#[derive(Debug, Error, Clone, PartialEq, Eq)]
pub enum HandshakeError {
    /// Longer than [`MAX_HANDSHAKE_LEN`].
    #[error("handshake message longer than {MAX_HANDSHAKE_LEN} bytes")]
    TooLong,
    /// Not a JSON object (even after the lenient clean-up).
    #[error("handshake is not a JSON object: {0}")]
    NotJson(String),
    /// A required field is missing or has the wrong type.
    #[error("handshake field `{field}` is missing or invalid")]
    BadField {
        /// Field name.
        field: &'static str,
    },
    /// The drone refused the connection.
    #[error("drone refused the connection: status {status} ({})", status_text(*status))]
    Refused {
        /// The status the drone sent.
        status: i32,
    },
}

/// A human-readable meaning of a handshake status.
pub fn status_text(status: i32) -> &'static str {
    match status {
        STATUS_OK => "ok",
        STATUS_BUSY => "busy: another controller is connected",
        STATUS_NOT_READY => "not ready",
        STATUS_BAD_ID => "bad id",
        _ => "unknown status",
    }
}

/// What the controller sends.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct ConnectRequest {
    /// UDP port on the controller that receives drone-to-controller frames.
    pub d2c_port: u16,
    /// Controller type, e.g. `"computer"`.
    pub controller_type: String,
    /// Controller name.
    pub controller_name: String,
    /// Controller's RTP video port (Bebop 2).
    pub arstream2_client_stream_port: u16,
    /// Controller's RTCP video port (Bebop 2).
    pub arstream2_client_control_port: u16,
}

impl ConnectRequest {
    /// A request with the usual video ports (55004/55005).
    pub fn new(d2c_port: u16, controller_name: &str) -> Self {
        Self {
            d2c_port,
            controller_type: "computer".into(),
            controller_name: controller_name.into(),
            arstream2_client_stream_port: 55004,
            arstream2_client_control_port: 55005,
        }
    }

    /// The bytes to write to the TCP stream (one JSON object, no terminator).
    pub fn to_bytes(&self) -> Vec<u8> {
        // Serialising a struct of strings and integers cannot fail.
        serde_json::to_vec(self).unwrap_or_default()
    }

    /// Drone side: parses a controller's request leniently. Only `d2c_port` is required.
    pub fn parse(bytes: &[u8]) -> Result<Self, HandshakeError> {
        let obj = parse_lenient_object(bytes)?;
        let d2c_port =
            port_field(&obj, "d2c_port")?.ok_or(HandshakeError::BadField { field: "d2c_port" })?;
        let text = |k: &str| {
            obj.get(k)
                .and_then(Value::as_str)
                .map(|s| s.chars().take(64).collect())
                .unwrap_or_default()
        };
        Ok(Self {
            d2c_port,
            controller_type: text("controller_type"),
            controller_name: text("controller_name"),
            arstream2_client_stream_port: port_field(&obj, "arstream2_client_stream_port")?
                .unwrap_or(55004),
            arstream2_client_control_port: port_field(&obj, "arstream2_client_control_port")?
                .unwrap_or(55005),
        })
    }
}

/// What the drone answers (the fields a real Bebop sends).
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct ConnectResponse {
    /// 0 ok, or one of the `STATUS_*` errors.
    pub status: i32,
    /// UDP port on the drone that receives controller-to-drone frames.
    pub c2d_port: u16,
    /// ARStream1 fragment size.
    pub arstream_fragment_size: i32,
    /// ARStream1 fragments per frame.
    pub arstream_fragment_maximum_number: i32,
    /// ARStream1 ack interval.
    pub arstream_max_ack_interval: i32,
    /// Update port.
    pub c2d_update_port: i32,
    /// User port.
    pub c2d_user_port: i32,
    /// QoS mode (0).
    pub qos_mode: i32,
    /// Drone's RTP port.
    pub arstream2_server_stream_port: i32,
    /// Drone's RTCP port.
    pub arstream2_server_control_port: i32,
    /// Max RTP packet size.
    pub arstream2_max_packet_size: i32,
    /// Max latency.
    pub arstream2_max_latency: i32,
    /// Max network latency, ms.
    pub arstream2_max_network_latency: i32,
    /// Max bitrate.
    pub arstream2_max_bitrate: i32,
    /// SPS/PPS.
    pub arstream2_parameter_sets: String,
}

impl ConnectResponse {
    /// The answer a Bebop 2 gives, with `status` and `c2d_port`.
    pub fn new(status: i32, c2d_port: u16) -> Self {
        Self {
            status,
            c2d_port,
            arstream_fragment_size: 65000,
            arstream_fragment_maximum_number: 4,
            arstream_max_ack_interval: -1,
            c2d_update_port: 51,
            c2d_user_port: 21,
            qos_mode: 0,
            arstream2_server_stream_port: 5004,
            arstream2_server_control_port: 5005,
            arstream2_max_packet_size: 1500,
            arstream2_max_latency: 0,
            arstream2_max_network_latency: 200,
            arstream2_max_bitrate: -1,
            arstream2_parameter_sets: String::new(),
        }
    }

    /// The bytes to write in ONE write: the JSON object and exactly one NUL.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut v = serde_json::to_vec(self).unwrap_or_default();
        v.push(0);
        v
    }
}

/// What a controller needs from the drone's answer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConnectAccepted {
    /// UDP port on the drone for controller-to-drone frames.
    pub c2d_port: u16,
    /// QoS mode the drone asks for.
    pub qos_mode: i32,
}

/// Controller side: parses the drone's answer (trailing NUL optional). A non-zero
/// status is [`HandshakeError::Refused`].
pub fn parse_response(bytes: &[u8]) -> Result<ConnectAccepted, HandshakeError> {
    let obj = parse_lenient_object(bytes)?;
    let status = obj
        .get("status")
        .and_then(as_i64_lenient)
        .and_then(|v| i32::try_from(v).ok())
        .ok_or(HandshakeError::BadField { field: "status" })?;
    if status != STATUS_OK {
        return Err(HandshakeError::Refused { status });
    }
    let c2d_port =
        port_field(&obj, "c2d_port")?.ok_or(HandshakeError::BadField { field: "c2d_port" })?;
    let qos_mode = obj
        .get("qos_mode")
        .and_then(as_i64_lenient)
        .and_then(|v| i32::try_from(v).ok())
        .unwrap_or(0);
    Ok(ConnectAccepted { c2d_port, qos_mode })
}

/// Where the first complete JSON object in `bytes` ends (index one past its `}`), or
/// `None` if it is not complete yet. Braces inside strings are ignored. Use it to know
/// when a request read from TCP in pieces is whole.
pub fn object_end(bytes: &[u8]) -> Option<usize> {
    let mut depth = 0usize;
    let mut in_string = false;
    let mut escaped = false;
    let mut started = false;
    for (i, &b) in bytes.iter().enumerate() {
        if in_string {
            if escaped {
                escaped = false;
            } else if b == b'\\' {
                escaped = true;
            } else if b == b'"' {
                in_string = false;
            }
            continue;
        }
        match b {
            b'"' => in_string = true,
            b'{' => {
                depth += 1;
                started = true;
            }
            b'}' if started => {
                depth = depth.saturating_sub(1);
                if depth == 0 {
                    return Some(i + 1);
                }
            }
            _ => {}
        }
    }
    None
}

fn as_i64_lenient(v: &Value) -> Option<i64> {
    match v {
        Value::Number(n) => n
            .as_i64()
            .or_else(|| n.as_f64().filter(|f| f.fract() == 0.0).map(|f| f as i64)),
        Value::String(s) => s.trim().parse().ok(),
        _ => None,
    }
}

fn port_field(
    obj: &serde_json::Map<String, Value>,
    field: &'static str,
) -> Result<Option<u16>, HandshakeError> {
    match obj.get(field) {
        None | Some(Value::Null) => Ok(None),
        Some(v) => as_i64_lenient(v)
            .and_then(|p| u16::try_from(p).ok())
            .filter(|&p| p != 0)
            .map(Some)
            .ok_or(HandshakeError::BadField { field }),
    }
}

/// Removes commas that directly precede `}` or `]` (outside strings).
fn strip_trailing_commas(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut in_string = false;
    let mut escaped = false;
    let mut pending_comma: Option<String> = None;
    for ch in text.chars() {
        if in_string {
            out.push(ch);
            if escaped {
                escaped = false;
            } else if ch == '\\' {
                escaped = true;
            } else if ch == '"' {
                in_string = false;
            }
            continue;
        }
        if let Some(p) = pending_comma.as_mut() {
            if ch.is_whitespace() {
                p.push(ch);
                continue;
            }
            let p = pending_comma.take().unwrap_or_default();
            if ch == '}' || ch == ']' {
                out.push_str(&p[1..]);
            } else {
                out.push_str(&p);
            }
        }
        match ch {
            ',' => pending_comma = Some(String::from(",")),
            '"' => {
                in_string = true;
                out.push(ch);
            }
            _ => out.push(ch),
        }
    }
    if let Some(p) = pending_comma {
        out.push_str(&p);
    }
    out
}

fn parse_lenient_object(bytes: &[u8]) -> Result<serde_json::Map<String, Value>, HandshakeError> {
    if bytes.len() > MAX_HANDSHAKE_LEN {
        return Err(HandshakeError::TooLong);
    }
    let end = bytes
        .iter()
        .rposition(|&b| b != 0 && !b.is_ascii_whitespace())
        .map_or(0, |i| i + 1);
    let text = std::str::from_utf8(&bytes[..end])
        .map_err(|e| HandshakeError::NotJson(format!("not UTF-8: {e}")))?;
    let cleaned = strip_trailing_commas(text);
    match serde_json::from_str::<Value>(&cleaned) {
        Ok(Value::Object(m)) => Ok(m),
        Ok(_) => Err(HandshakeError::NotJson("not an object".into())),
        Err(e) => Err(HandshakeError::NotJson(e.to_string())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn request_round_trip() {
        let r = ConnectRequest::new(43210, "crossvs");
        let bytes = r.to_bytes();
        assert_eq!(object_end(&bytes), Some(bytes.len()));
        assert_eq!(ConnectRequest::parse(&bytes), Ok(r));
    }

    #[test]
    fn lenient_request() {
        let sloppy = br#" {"d2c_port": "43210", "controller_type":"computer",
            "controller_name":"py, {x}", "qos_mode": 1, } "#;
        let r = ConnectRequest::parse(sloppy).unwrap();
        assert_eq!(r.d2c_port, 43210);
        assert_eq!(r.controller_name, "py, {x}");
        assert_eq!(object_end(sloppy), Some(sloppy.len() - 1));
        let with_nul = b"{\"d2c_port\":1234}\0";
        assert_eq!(ConnectRequest::parse(with_nul).unwrap().d2c_port, 1234);
    }

    #[test]
    fn bad_requests() {
        assert!(matches!(
            ConnectRequest::parse(b"{\"d2c_port\": 70000}"),
            Err(HandshakeError::BadField { field: "d2c_port" })
        ));
        assert!(matches!(
            ConnectRequest::parse(b"{}"),
            Err(HandshakeError::BadField { field: "d2c_port" })
        ));
        assert!(matches!(
            ConnectRequest::parse(b"[1,2]"),
            Err(HandshakeError::NotJson(_))
        ));
        assert!(matches!(
            ConnectRequest::parse(&[b' '; MAX_HANDSHAKE_LEN + 1]),
            Err(HandshakeError::TooLong)
        ));
        assert_eq!(object_end(b"{\"a\": \"}\""), None);
    }

    #[test]
    fn response_layout_and_parse() {
        let bytes = ConnectResponse::new(STATUS_OK, 54321).to_bytes();
        assert_eq!(bytes.last(), Some(&0));
        assert_eq!(bytes.iter().filter(|&&b| b == 0).count(), 1);
        let v: Value = serde_json::from_slice(&bytes[..bytes.len() - 1]).unwrap();
        assert_eq!(v["status"], 0);
        assert_eq!(v["c2d_port"], 54321);
        assert_eq!(v["arstream2_parameter_sets"], "");
        assert_eq!(
            parse_response(&bytes),
            Ok(ConnectAccepted {
                c2d_port: 54321,
                qos_mode: 0
            })
        );
        let busy = ConnectResponse::new(STATUS_BUSY, 54321).to_bytes();
        assert_eq!(
            parse_response(&busy),
            Err(HandshakeError::Refused {
                status: STATUS_BUSY
            })
        );
    }
}
