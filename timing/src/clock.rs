//! The clock every figure is measured with: CLOCK_MONOTONIC, nanoseconds (`crossvs_clock`,
//! the one definition every process shares).

pub use crossvs_clock::monotonic_ns;

/// Nanoseconds per second.
pub const NS_PER_S: u64 = 1_000_000_000;
