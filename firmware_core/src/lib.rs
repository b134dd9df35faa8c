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
