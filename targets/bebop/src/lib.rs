//! crossvs-bebop.
