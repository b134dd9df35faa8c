//! crossvs-sim: the simulator's launcher. The processes of a simulated flight on iceoryx2
//! and the command line that starts them; the world, the renderer and the experiments are
//! libraries of their own (`crossvs-world`, `crossvs-render`, `crossvs-experiment`).
//!
//! - [`host`]: `crossvs-sim servo` (the servo hosted with its simulated vehicle) and
//!   `crossvs-sim vehicle` (the vehicle as a process);
//! - [`demo`]: the multi-process closed loop (perception, servo, vehicle or emulator) and
//!   its judge against the ground truth;
//! - [`lockstep`]: a run from pixels in lock step with the simulated clock;
//! - [`visual_sweep`]: the paper's cases flown from projected keypoints and from pixels.
#![deny(unsafe_code)]
#![warn(missing_docs)]

#[allow(unsafe_code)] // the demo's child processes: prctl, kill
pub mod demo;
pub mod host;
pub mod lockstep;
pub mod visual_sweep;
