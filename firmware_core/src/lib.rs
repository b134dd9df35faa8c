#![no_std]
#![doc = include_str!("../README.md")]
#![forbid(unsafe_code)]
#![warn(missing_docs)]
#![cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::panic,
        clippy::indexing_slicing
    )
)]
// `!(x > limit)` is how this crate rejects NaN together with small values: keep it.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

// The test scenes shared with the integration tests name the crate by its public path.
#[cfg(test)]
extern crate self as firmware_core;

pub mod alignment;
pub mod bundle;
pub mod camera;
pub mod category;
pub mod convergence;
pub mod geometry;
pub mod guidance;
pub mod induction;
pub mod multiview;
pub mod pbvs;
pub mod pnp;
pub mod reconstruction;
pub mod servo;
pub mod symmetry;
pub mod triangulation;

pub use nalgebra;

/// Identifies this core's code: a hash of `firmware_core`'s own sources (its `src/` and
/// `Cargo.toml`, computed by its build script). A flight log stores it in its header, so a
/// replay names the core that recorded a log; two builds with the same id run the same
/// code, whatever the machine.
pub const CORE_ID: &str = env!("CROSSVS_CORE_ID");
