//! `crossvs-servo replay LOG`: reruns the core on a flight log's inputs (the config, source
//! model and desired view from its header) and checks that every output is bit-identical.

use std::path::Path;

use crate::config::{ConfigError, ConfigFile, Resolved};
use crate::flightlog::{read_log, CoreOutputs, LogContents, LogEnd, LogError};
use crate::host::{build_servo, replay_tick};

/// Why a log could not be replayed.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The log could not be read or has the wrong format or header.
    #[error(transparent)]
    Log(#[from] LogError),
    /// The config in the header is invalid.
    #[error("the log's config: {0}")]
    Config(#[from] ConfigError),
    /// The core refused the config.
    #[error("the log's config: {0}")]
    Servo(firmware_core::servo::ServoConfigError),
    /// Ticks are not consecutive (records were dropped) or time went backwards.
    #[error("record {index}: {message}")]
    Sequence {
        /// Index of the record in the file.
        index: usize,
        /// What is wrong.
        message: String,
    },
}

/// The first output that differs.
#[derive(Clone, Debug, PartialEq)]
pub struct Divergence {
    /// Tick number.
    pub tick: u64,
    /// Field name, e.g. `command.linear_m_s[0]`.
    pub field: String,
    /// The logged value.
    pub logged: String,
    /// The replayed value.
    pub replayed: String,
}

impl std::fmt::Display for Divergence {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "tick {}: {} logged {} replayed {}",
            self.tick, self.field, self.logged, self.replayed
        )
    }
}

/// The result of a replay.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayReport {
    /// Ticks replayed.
    pub ticks: u64,
    /// The first divergence, if any.
    pub divergence: Option<Divergence>,
    /// The log's build id differs from this build's.
    pub other_build: Option<String>,
    /// The log was recorded by another core (its `core_id`, `"unknown"` when it has none):
    /// the core's code differs from this build's, so its outputs may differ too.
    pub other_core: Option<String>,
    /// Whether the log was finished or where it was cut (the ticks before the cut are
    /// replayed).
    pub log_end: LogEnd,
}

enum V {
    U(u64),
    F(f64),
}

fn fields(o: &CoreOutputs) -> Vec<(String, V)> {
    let mut v = vec![
        ("command.time_ns".to_string(), V::U(o.command.time_ns)),
        (
            "command.frame".to_string(),
            V::U(u64::from(o.command.frame)),
        ),
        ("command.hold".to_string(), V::U(u64::from(o.command.hold))),
    ];
    for (i, x) in o.command.linear_m_s.iter().enumerate() {
        v.push((format!("command.linear_m_s[{i}]"), V::F(*x)));
    }
    for (i, x) in o.command.angular_rad_s.iter().enumerate() {
        v.push((format!("command.angular_rad_s[{i}]"), V::F(*x)));
    }
    v.push(("state".into(), V::U(u64::from(o.state))));
    v.push(("hold_reason".into(), V::U(u64::from(o.hold_reason))));
    v.push(("processed_frame".into(), V::U(o.processed_frame)));
    v.push(("keypoints_used".into(), V::U(u64::from(o.keypoints_used))));
    v.push(("map_points".into(), V::U(u64::from(o.map_points))));
    v.push(("alignment".into(), V::U(u64::from(o.alignment))));
    v.push(("pose_flags".into(), V::U(u64::from(o.pose_flags))));
    for (i, x) in o.world_from_camera.iter().enumerate() {
        v.push((format!("world_from_camera[{i}]"), V::F(*x)));
    }
    for (i, x) in o.world_from_desired.iter().enumerate() {
        v.push((format!("world_from_desired[{i}]"), V::F(*x)));
    }
    v.push(("position_error_m".into(), V::F(o.position_error_m)));
    v.push(("rotation_error_rad".into(), V::F(o.rotation_error_rad)));
    v.push(("yaw_error_rad".into(), V::F(o.yaw_error_rad)));
    v.push(("reprojection_rms_px".into(), V::F(o.reprojection_rms_px)));
    v.push(("frames_rejected".into(), V::U(o.frames_rejected)));
    v.push(("stale_ticks".into(), V::U(o.stale_ticks)));
    v.push(("tracking_failures".into(), V::U(o.tracking_failures)));
    v
}

fn show(v: &V) -> String {
    match v {
        V::U(u) => u.to_string(),
        V::F(f) => format!("{f:e} (bits {:016x})", f.to_bits()),
    }
}

/// The first field where two outputs differ bit for bit.
pub fn first_difference(
    tick: u64,
    logged: &CoreOutputs,
    replayed: &CoreOutputs,
) -> Option<Divergence> {
    fields(logged)
        .into_iter()
        .zip(fields(replayed))
        .find(|((_, a), (_, b))| match (a, b) {
            (V::U(x), V::U(y)) => x != y,
            (V::F(x), V::F(y)) => x.to_bits() != y.to_bits(),
            _ => true,
        })
        .map(|((name, a), (_, b))| Divergence {
            tick,
            field: name,
            logged: show(&a),
            replayed: show(&b),
        })
}

/// The configuration of the log's servo: its config text, source model and desired view
/// from the header (no other file is read).
pub fn resolved_for_log(log: &LogContents) -> Result<Resolved, ReplayError> {
    let file = ConfigFile::from_toml_str(&log.header.config_toml, "the log's config_toml")?;
    Ok(file.resolve_with(
        log.header.source_model,
        firmware_core::servo::DesiredView {
            source_from_camera: log.header.desired_source_from_camera,
        },
    )?)
}

/// A fresh core configured as the log's servo was ([`resolved_for_log`]).
pub fn servo_for_log(log: &LogContents) -> Result<Box<firmware_core::servo::Servo>, ReplayError> {
    build_servo(&resolved_for_log(log)?).map_err(ReplayError::Servo)
}

/// Replays log contents already read.
pub fn replay_contents(log: &LogContents, path: &Path) -> Result<ReplayReport, ReplayError> {
    log.header.check_compatible(path)?;
    let mut servo = servo_for_log(log)?;
    let mut previous: Option<(u64, u64)> = None;
    for (index, r) in log.records.iter().enumerate() {
        if let Some((tick, now)) = previous {
            if r.tick != tick + 1 {
                return Err(ReplayError::Sequence {
                    index,
                    message: format!(
                        "tick {} follows tick {tick}: records are missing (dropped by a full ring?), \
                         the log cannot be replayed exactly",
                        r.tick
                    ),
                });
            }
            if r.now_ns <= now {
                return Err(ReplayError::Sequence {
                    index,
                    message: format!(
                        "tick time {} ns is not after the previous {now} ns",
                        r.now_ns
                    ),
                });
            }
        } else if r.tick != 0 {
            return Err(ReplayError::Sequence {
                index,
                message: format!("the log starts at tick {}, not 0", r.tick),
            });
        }
        previous = Some((r.tick, r.now_ns));
        let out = replay_tick(&mut servo, r);
        if let Some(d) = first_difference(r.tick, &r.outputs, &out) {
            return Ok(ReplayReport {
                ticks: index as u64 + 1,
                divergence: Some(d),
                other_build: other_build(log),
                other_core: other_core(log),
                log_end: log.end,
            });
        }
    }
    Ok(ReplayReport {
        ticks: log.records.len() as u64,
        divergence: None,
        other_build: other_build(log),
        other_core: other_core(log),
        log_end: log.end,
    })
}

/// The core's outputs for every logged tick, recomputed (no comparison, no sequence
/// checks): for comparing two replays with each other.
pub fn replay_outputs(log: &LogContents) -> Result<Vec<CoreOutputs>, ReplayError> {
    let mut servo = servo_for_log(log)?;
    Ok(log
        .records
        .iter()
        .map(|r| replay_tick(&mut servo, r))
        .collect())
}

fn other_build(log: &LogContents) -> Option<String> {
    (log.header.build_id != crate::flightlog::BUILD_ID).then(|| log.header.build_id.clone())
}

fn other_core(log: &LogContents) -> Option<String> {
    log.header.other_core().map(str::to_string)
}

/// Reads and replays a flight log.
pub fn replay(path: &Path) -> Result<ReplayReport, ReplayError> {
    let log = read_log(path)?;
    replay_contents(&log, path)
}
