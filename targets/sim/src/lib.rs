//! crossvs-sim: the synthetic world and the paper's synthetic experiments (section IV-A),
//! in one process, deterministic for a seed. See the crate's README for the scenario and
//! result formats.
//!
//! - [`cars`]: the generator of the ten built-in cars (the car file format is
//!   `crossvs_config::cars`, re-exported);
//! - [`world`]: cars placed in the world, viewpoints, and the synthetic keypoint detector;
//! - [`vehicle`]: the free 6-DOF camera and the 4-DOF quadcopter;
//! - [`scenario`]: scenario files and their validation;
//! - [`experiment`]: one closed-loop servo run, its ground truth, result and time series;
//! - [`sweep`]: the Figure 8 experiment (final errors against keypoint noise);
//! - [`plots`]: PNG plots like the paper's Figures 6-8;
//! - [`procedural`]: procedurally varied car shapes, distinct from the built-in ten;
//! - [`render`]: a pure-Rust renderer of car scenes with keypoint labels from its z-buffer;
//! - [`dataset`]: keypoint data sets (PNG images, COCO keypoint annotations);
//! - [`servo_config`]: the servo config equivalent to a scenario;
//! - with the `ipc` feature, the simulator hosting the servo: [`link`] (the simulated
//!   vehicle as the servo's vehicle link), [`host`] (`crossvs-sim servo` and `crossvs-sim
//!   vehicle`), [`demo`] (the multi-process closed loop), [`visual_sweep`] (the paper's
//!   cases flown from projected keypoints and from pixels).
#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod cars;
pub mod dataset;
#[cfg(feature = "ipc")]
#[allow(unsafe_code)] // the demo's child processes: prctl, kill
pub mod demo;
pub mod experiment;
pub mod frames;
#[cfg(feature = "ipc")]
pub mod host;
#[cfg(feature = "ipc")]
pub mod link;
#[cfg(feature = "ipc")]
pub mod lockstep;
pub mod plots;
pub mod procedural;
pub mod render;
pub mod scenario;
pub mod servo_config;
pub mod sweep;
pub mod vehicle;
#[cfg(feature = "ipc")]
pub mod visual_sweep;
pub mod world;
