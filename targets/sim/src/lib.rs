//! crossvs-sim.
