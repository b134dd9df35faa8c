//! `crossvs-servo replay LOG`: reruns the core on a flight log's inputs (the config, source
//! model and desired view from its header) and checks that every output is bit-identical.

use std::path::Path;

use crate::flightlog::{read_log, LogContents, LogEnd, LogError};
use crossvs_config::servo_config::{ConfigFile, Resolved};
use crossvs_config::ConfigError;
use crossvs_servo_host::{build_servo, replay_tick};
use crossvs_tick_record::CoreOutputs;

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

/// The first field where two outputs differ bit for bit (the record's field order).
pub fn first_difference(
    tick: u64,
    logged: &CoreOutputs,
    replayed: &CoreOutputs,
) -> Option<Divergence> {
    crossvs_tick_record::first_difference(logged, replayed).map(|d| Divergence {
        tick,
        field: d.name.to_string(),
        logged: d.logged.to_string(),
        replayed: d.replayed.to_string(),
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
