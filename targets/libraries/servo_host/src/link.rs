//! The vehicle link: how the servo reads the vehicle's odometry and sends it velocity
//! set-points. The servo defines the trait; the Bebop (ARSDK3) link, a vehicle process over
//! iceoryx2 (`crossvs_servo::ipc::IpcLink`) and the simulator's in-process vehicle
//! (`crossvs_experiment::link::SimLink`) implement it.

use crossvs_tick_record::Delivery;
use shm_schemas::{CommandRefusal, GroundTruthPose, VehicleState, VelocityCommand};

/// Why a link call failed.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum LinkError {
    /// The vehicle refused the command (wrong frame, not finite).
    #[error("command refused: {0}")]
    Refused(#[from] CommandRefusal),
    /// No odometry for too long.
    #[error("no vehicle state for {age_ns} ns")]
    StateTimeout {
        /// Age of the latest state, ns.
        age_ns: u64,
    },
    /// The link is down.
    #[error("the link is down")]
    Down,
}

/// A vehicle the servo drives. Calls never block for long: the loop calls `state` and
/// `send` once per tick.
pub trait VehicleLink {
    /// The latest odometry at `now_ns` (monotonic). An error makes the core hold.
    fn state(&mut self, now_ns: u64) -> Result<VehicleState, LinkError>;
    /// Sends a velocity set-point.
    fn send(&mut self, command: &VelocityCommand) -> Result<(), LinkError>;
    /// Zero velocity now (used on shutdown and faults).
    fn hold(&mut self, now_ns: u64) -> Result<(), LinkError>;
    /// The vehicle's true pose, for simulators only.
    fn ground_truth(&self) -> Option<GroundTruthPose> {
        None
    }
    /// The latest [`Delivery`]; `None` for links whose `send` is the delivery.
    fn last_delivery(&self) -> Option<Delivery> {
        None
    }
}
