#![doc = include_str!("../README.md")]
#![warn(missing_docs)]

pub mod bebop_link;
pub mod flightlog;
pub mod ipc;
pub mod log_stats;
pub mod preflight;
pub mod rate;
pub mod replay;
pub mod ring;
pub mod run;
pub mod signals;
