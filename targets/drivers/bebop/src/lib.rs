#![doc = include_str!("../README.md")]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod client;
pub mod convert;
pub mod emu;
pub mod emu_args;
pub mod frame;
pub mod handshake;
pub mod message;
pub mod session;
pub mod tracking;
pub mod truth;
