//! crossvs-experiment: the paper's synthetic experiments (section IV-A), deterministic for
//! a seed. A run flies the servo's own loop body (`crossvs_servo_host::ServoHost`) on the
//! simulated clock, so what it measures is what the flight binary flies.
//!
//! - [`run`]: one closed-loop run;
//! - [`tick`]: a run's time series, one [`tick::RunTick`] a tick (the servo's tick record
//!   beside the simulator's truth);
//! - [`link`]: the simulated vehicle as the servo's vehicle link;
//! - [`truth`]: the ground truth a run is judged against;
//! - [`result`]: a run's summary (`result.json`);
//! - [`timeseries`]: its time series (`timeseries.csv`);
//! - [`output`]: a run's directory (the two files and the plots);
//! - [`sweep`]: the Figure 8 experiment (final errors against keypoint noise);
//! - [`plots`]: PNG plots like the paper's Figures 6-8;
//! - [`servo_config`]: the servo config equivalent to a scenario;
//! - [`error`]: why a run could not be carried out.
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod error;
pub mod link;
pub mod output;
pub mod plots;
pub mod result;
pub mod run;
pub mod servo_config;
pub mod sweep;
pub mod tick;
pub mod timeseries;
pub mod truth;
