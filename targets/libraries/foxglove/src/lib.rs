//! Foxglove's well-known message schemas in their JSON Schema encoding, and the crossvs
//! messages in them, so that the MCAP logs (the servo's flight log, the perception's frame
//! log) open in Foxglove with images, keypoints, poses and the 3D scene.
//!
//! Channels written with these schemas use message encoding [`MESSAGE_ENCODING`] and schema
//! encoding [`SCHEMA_ENCODING`]. Time stamps are CLOCK_MONOTONIC nanoseconds, the clock of
//! every crossvs process, so logs of one flight line up when opened together.
#![warn(missing_docs)]

pub mod check;
pub mod messages;
pub mod schemas;

/// How every crossvs log is written: unchunked and uncompressed, profile `crossvs`. A
/// chunk reaches the file only when it is closed, so a crash would lose the whole open
/// chunk (hundreds of ticks or frames) and a reader would see none of it; unchunked, each
/// record is on disk once the writer flushes.
pub fn log_write_options() -> mcap::WriteOptions {
    mcap::WriteOptions::new()
        .compression(None)
        .use_chunks(false)
        .profile("crossvs")
}

/// MCAP message encoding of the Foxglove channels.
pub const MESSAGE_ENCODING: &str = "json";
/// MCAP schema encoding of the Foxglove channels.
pub const SCHEMA_ENCODING: &str = "jsonschema";
