//! crossvs-world: the simulator's world, deterministic for a seed.
//!
//! - [`cars`]: the generator of the ten built-in cars (the car file format is
//!   `crossvs_config::cars`);
//! - [`procedural`]: procedurally varied car shapes, distinct from the built-in ten;
//! - [`world`]: cars placed in the world, viewpoints, and the synthetic keypoint camera;
//! - [`vehicle`]: the free 6-DOF camera and the 4-DOF quadcopter;
//! - [`scenario`]: scenario files, their validation and disturbances.
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod cars;
pub mod procedural;
pub mod scenario;
pub mod vehicle;
pub mod world;
