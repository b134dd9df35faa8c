//! The monotonic clock every crossvs timestamp uses: `crossvs_clock` (one definition for
//! every process), re-exported for perception's modules.

pub use crossvs_clock::{monotonic_ns, Clock, Monotonic};
