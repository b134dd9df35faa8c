#![doc = include_str!("../README.md")]
#![warn(missing_docs)]

pub mod bebop_link;
pub mod bench;
pub mod config;
pub mod demo;
pub mod flightlog;
pub mod host;
pub mod ipc;
pub mod link;
pub mod rate;
pub mod replay;
pub mod ring;
pub mod run;
pub mod signals;
