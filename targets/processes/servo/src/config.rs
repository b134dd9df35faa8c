//! The servo's configuration file: its format, checks and resolution live in
//! `crossvs_config::servo_config` (the crate that owns every file format); re-exported here
//! for the servo's own modules and its users.

pub use crossvs_config::servo_config::*;
pub use crossvs_config::ConfigError;
