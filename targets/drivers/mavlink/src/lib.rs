#![doc = include_str!("../README.md")]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub use mavlink;

pub mod autopilot;
pub mod codec;
pub mod convert;
pub mod emu;
pub mod link;
pub mod odometry;
pub mod session;
pub mod transport;
pub mod vehicle;
