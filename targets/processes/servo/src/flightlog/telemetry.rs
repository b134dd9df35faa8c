//! The readable telemetry channel: a JSON summary per tick (state, errors, command,
//! counters) for Foxglove's plots, and the names of the core's state and hold codes.

use shm_schemas::CommandFrame;

use crossvs_tick_record::TickRecord;

/// Topic of the JSON telemetry.
pub const TELEMETRY_TOPIC: &str = "crossvs/telemetry";
/// Schema name of the telemetry channel (schema encoding `jsonschema`).
pub(super) const TELEMETRY_SCHEMA: &str = "crossvs.Telemetry";

/// JSON Schema of a telemetry message.
pub(super) const TELEMETRY_JSON_SCHEMA: &str = r#"{
  "type": "object",
  "properties": {
    "tick": {"type": "integer"},
    "time_s": {"type": "number"},
    "state": {"type": "string"},
    "hold_reason": {"type": "string"},
    "keypoints_used": {"type": "integer"},
    "map_points": {"type": "integer"},
    "position_error_m": {"type": ["number", "null"]},
    "rotation_error_deg": {"type": ["number", "null"]},
    "yaw_error_deg": {"type": ["number", "null"]},
    "reprojection_rms_px": {"type": ["number", "null"]},
    "command": {"type": "object", "properties": {
      "frame": {"type": "string"}, "hold": {"type": "boolean"},
      "linear_m_s": {"type": "array", "items": {"type": "number"}},
      "angular_rad_s": {"type": "array", "items": {"type": "number"}}}},
    "vehicle_position_m": {"type": "array", "items": {"type": "number"}},
    "frame_age_ms": {"type": ["number", "null"]},
    "wake_latency_us": {"type": "number"},
    "core_us": {"type": "number"},
    "frames_rejected": {"type": "integer"},
    "stale_ticks": {"type": "integer"},
    "overruns": {"type": "integer"}
  }
}"#;

/// Readable name of a `ServoState as u32`.
pub fn state_name(state: u32) -> &'static str {
    match state {
        0 => "WaitingForTarget",
        1 => "StereoInit",
        2 => "Servoing",
        3 => "Converged",
        _ => "unknown",
    }
}

/// Readable name of a `HoldReason as u32`.
pub fn hold_reason_name(reason: u32) -> &'static str {
    match reason {
        0 => "None",
        1 => "NoFrame",
        2 => "StaleKeypoints",
        3 => "TooFewKeypoints",
        4 => "InvalidFrame",
        5 => "InvalidVehicleState",
        6 => "Settling",
        7 => "TrackingLost",
        8 => "NoAlignment",
        9 => "NonFiniteCommand",
        10 => "Converged",
        _ => "unknown",
    }
}

fn finite_or_null(v: f64) -> serde_json::Value {
    if v.is_finite() {
        serde_json::json!(v)
    } else {
        serde_json::Value::Null
    }
}

/// The telemetry message of a record.
pub(super) fn telemetry_json(r: &TickRecord) -> serde_json::Value {
    let o = &r.outputs;
    let frame_age =
        (r.has_frame == 1).then_some((r.now_ns as f64 - r.frame.capture_time_ns as f64) * 1e-6);
    serde_json::json!({
        "tick": r.tick,
        "time_s": r.now_ns as f64 * 1e-9,
        "state": state_name(o.state),
        "hold_reason": hold_reason_name(o.hold_reason),
        "keypoints_used": o.keypoints_used,
        "map_points": o.map_points,
        "position_error_m": finite_or_null(o.position_error_m),
        "rotation_error_deg": finite_or_null(o.rotation_error_rad.to_degrees()),
        "yaw_error_deg": finite_or_null(o.yaw_error_rad.to_degrees()),
        "reprojection_rms_px": finite_or_null(o.reprojection_rms_px),
        "command": {
            "frame": CommandFrame::name_of(o.command.frame),
            "hold": o.command.hold == 1,
            "linear_m_s": o.command.linear_m_s,
            "angular_rad_s": o.command.angular_rad_s,
        },
        "vehicle_position_m": r.vehicle.position_m,
        "frame_age_ms": frame_age,
        "wake_latency_us": r.wake_latency_ns as f64 * 1e-3,
        "core_us": r.core_ns as f64 * 1e-3,
        "frames_rejected": o.frames_rejected.saturating_add(r.frames_rejected_host),
        "stale_ticks": o.stale_ticks,
        "overruns": r.overruns,
    })
}
