#![doc = include_str!("../README.md")]
#![warn(missing_docs)]

pub mod bebop;
pub mod camera;
pub mod cars;
pub mod desired;
pub mod error;
pub mod exit_action;
pub mod mavlink;
pub mod realtime;
pub mod servo;
pub mod servo_config;
pub mod view;

pub use error::ConfigError;
