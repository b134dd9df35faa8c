//! The flight log: one [`TickRecord`] per tick (every core input and output plus host
//! timings), in an MCAP file, written by a writer thread from a preallocated ring so the
//! loop never blocks on disk.
//!
//! # File layout (format version [`FORMAT_VERSION`])
//! - A Metadata record `crossvs.header`, first in the data section: `format_version`,
//!   `schema_version` (shm_schemas), `record_size`, `build_id`, `core_id` (the hash of
//!   firmware_core's sources, `firmware_core::CORE_ID`), `config_toml` (the config
//!   file's text), `config_path`, `source_model_bits` and `desired_pose_bits` (the resolved
//!   source model and desired view as IEEE-754 bit patterns, so replay needs no other file
//!   and is bit-exact), plus readable copies.
//! - Channel `crossvs/tick`, message encoding `crossvs-tick-le`, schema
//!   `crossvs/TickRecord/v1` (encoding `crossvs-layout`, the schema data is the field list of
//!   [`TICK_LAYOUT`]): one message per tick, the record as fixed-size little-endian bytes,
//!   fields in the order of [`TICK_LAYOUT`]. `log_time` = the tick time, `publish_time` =
//!   the capture time of the frame the tick saw (the tick time when none), `sequence` = the
//!   tick number (low 32 bits). This is what replay reads.
//! - Channel `crossvs/telemetry`, encoding `json` with a JSON Schema: a readable summary
//!   per tick (state, errors, command, counters) for Foxglove's plots.
//! - Channels in Foxglove's well-known schemas (JSON, see [`foxglove`]): the keypoints as
//!   image annotations, the estimated, desired and odometry poses as frame transforms, and
//!   a 3D scene of the reconstructed car and the camera path.
//!
//! Raw bytes keep replay exact (every f64 bit); the JSON channels are for people, and the
//! reader skips them.
//!
//! # A black box
//! - A log is never overwritten or shared: [`FlightLog::start`] and [`write_log`] create
//!   the file with `O_EXCL` and refuse a path that exists ([`LogError::Exists`], naming
//!   it); [`FlightLog::start_at_free_name`] (a default name, e.g. the config's `log.path`)
//!   takes the first free name of `NAME.mcap`, `NAME-2.mcap`, `NAME-3.mcap`, ... instead.
//! - Records are not chunked: each tick is its own MCAP record in the data section, so a
//!   file cut anywhere (a crash, a kill, a full disk) holds every record before the cut.
//!   [`read_log`] reads it linearly and stops at the first incomplete record;
//!   [`LogContents::end`] says whether the writer finished the file or where it was cut.
//! - Flush policy: the writer thread hands what it drained to the OS after every batch
//!   (at most ~5 ms behind the loop) and `fdatasync`s at most once per [`SYNC_EVERY`] and
//!   at the end. [`FlightLog::written`] and [`LogSummary::records`] count records handed
//!   to the OS: readable by any process, and kept if this one dies (a power cut can lose
//!   those since the last sync).
//!
//! # Modules
//! One concern each: [`record`] (the tick channel; the record and its codec are
//! `crossvs-tick-record`'s), [`header`] (the header and build id),
//! [`telemetry`] (the readable JSON channel), [`foxglove`] (the Foxglove channels), [`writer`] (files, the MCAP writer and the
//! writer thread), [`reader`] (the linear reader). Their public items are re-exported here.
//!
//! [`TickRecord`]: crossvs_tick_record::TickRecord
//! [`TICK_LAYOUT`]: crossvs_tick_record::TICK_LAYOUT

use std::path::PathBuf;

pub mod foxglove;
pub mod header;
pub mod reader;
pub mod record;
pub mod telemetry;
pub mod writer;

#[cfg(test)]
mod tests;

pub use header::{LogHeader, BUILD_ID, FORMAT_VERSION, HEADER_NAME};
pub use reader::{read_log, read_log_bytes, LogContents, LogEnd};
pub use record::{TICK_ENCODING, TICK_TOPIC};
pub use telemetry::{hold_reason_name, state_name, TELEMETRY_TOPIC};
pub use writer::{
    create_at_free_name, create_new, free_name, write_log, FlightLog, LogSummary, McapLogWriter,
    SYNC_EVERY,
};

/// Why the flight log failed.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    /// The file could not be created: one is already at the path (logs are never
    /// overwritten or shared), no free name was left next to the default one, or the file
    /// system refused.
    #[error("flight log {path}: {source}")]
    Create {
        /// The file.
        path: PathBuf,
        /// Why.
        source: crossvs_log::file::NewFileError,
    },
    /// File I/O.
    #[error("flight log {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The MCAP library.
    #[error("flight log {path}: MCAP: {source}{}", os_cause(source))]
    Mcap {
        /// The file.
        path: PathBuf,
        /// The MCAP error.
        source: mcap::McapError,
    },
    /// The writer thread panicked.
    #[error("flight log {path}: the writer thread panicked; the log is truncated")]
    WriterPanicked {
        /// The file.
        path: PathBuf,
    },
    /// The file is not a crossvs flight log of this format.
    #[error("flight log {path}: {message}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

/// The OS error under an MCAP I/O error (`": File too large (os error 27)"`), which mcap's
/// own message leaves out.
fn os_cause(e: &mcap::McapError) -> String {
    match e {
        mcap::McapError::Io(io) => format!(": {io}"),
        _ => String::new(),
    }
}
