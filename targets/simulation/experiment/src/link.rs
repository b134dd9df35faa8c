//! The simulated vehicle as a servo vehicle link: [`SimLink`] advances the free 6-DOF camera
//! or the 4-DOF quadcopter (first-order lag) of [`crossvs_world::vehicle`] to the time of
//! each call: on the simulated clock in a run ([`crate::run`]), in real time inside the
//! process that hosts the servo loop (`crossvs-sim servo`, `crossvs-sim vehicle`).

use crossvs_config::servo_config::SimLinkConfig;
use crossvs_servo_host::{LinkError, VehicleLink};
use firmware_core::geometry::yaw_of_x_axis;
use firmware_core::servo::ControlMode;
use shm_schemas::{CommandFrame, CommandRefusal, GroundTruthPose, VehicleState, VelocityCommand};

use crossvs_world::vehicle::{FreeCamera, Quadcopter, Vehicle, VehicleError};

/// The vehicle's refusal in the link's terms.
fn refusal(e: VehicleError) -> LinkError {
    match e {
        VehicleError::Refused(r) => LinkError::Refused(r),
        VehicleError::BadTimeStep => LinkError::Refused(CommandRefusal::NonFinite),
    }
}

/// The simulated vehicle, integrated from the last command over the real time between
/// calls; it stops when no command arrived for the configured timeout.
#[derive(Clone, Debug)]
pub struct SimLink {
    vehicle: Vehicle,
    frame: CommandFrame,
    command: VelocityCommand,
    last_command_ns: Option<u64>,
    last_step_ns: Option<u64>,
    command_timeout_ns: u64,
    sequence: u64,
}

impl SimLink {
    /// A vehicle for the control mode, at rest at the configured initial pose (`body_from_camera`
    /// is the quadcopter's camera mount; ignored for the free camera).
    pub fn new(
        config: &SimLinkConfig,
        mode: ControlMode,
        body_from_camera: firmware_core::geometry::Pose,
    ) -> Self {
        let vehicle = match mode {
            ControlMode::FreeCamera6Dof => {
                Vehicle::Free(FreeCamera::new(config.initial_world_from_body))
            }
            ControlMode::Quadcopter4Dof => {
                let p = config.initial_world_from_body.translation.vector;
                let yaw = yaw_of_x_axis(&config.initial_world_from_body.rotation);
                Vehicle::Quad(Quadcopter::new(
                    p,
                    yaw,
                    config.time_constant_s,
                    body_from_camera,
                ))
            }
        };
        Self::with_vehicle(vehicle, config.command_timeout_ns)
    }

    /// A link to `vehicle` as it is; it stops when no command arrived for
    /// `command_timeout_ns`.
    pub fn with_vehicle(vehicle: Vehicle, command_timeout_ns: u64) -> Self {
        let frame = match vehicle {
            Vehicle::Free(_) => CommandFrame::Camera,
            Vehicle::Quad(_) => CommandFrame::Body,
        };
        Self {
            vehicle,
            frame,
            command: VelocityCommand::hold(0, frame),
            last_command_ns: None,
            last_step_ns: None,
            command_timeout_ns,
            sequence: 0,
        }
    }

    /// The simulated vehicle.
    pub fn vehicle(&self) -> &Vehicle {
        &self.vehicle
    }

    /// The simulated vehicle, to push it (a scenario's disturbances).
    pub fn vehicle_mut(&mut self) -> &mut Vehicle {
        &mut self.vehicle
    }

    /// Moves the vehicle on the latest command (a hold once it timed out) from the last
    /// step to `now_ns`; the first call only starts the clock. [`VehicleLink::state`] does
    /// this itself; a simulator calls it first to see the world at `now_ns`.
    pub fn advance(&mut self, now_ns: u64) -> Result<(), LinkError> {
        let Some(prev) = self.last_step_ns else {
            self.last_step_ns = Some(now_ns);
            return Ok(());
        };
        if now_ns <= prev {
            return Ok(());
        }
        let timed_out = self
            .last_command_ns
            .is_none_or(|t| now_ns.saturating_sub(t) > self.command_timeout_ns);
        let command = if timed_out {
            VelocityCommand::hold(now_ns, self.frame)
        } else {
            self.command
        };
        self.vehicle
            .apply(&command, (now_ns - prev) as f64 * 1e-9)
            .map_err(refusal)?;
        self.last_step_ns = Some(now_ns);
        self.sequence += 1;
        Ok(())
    }
}

impl VehicleLink for SimLink {
    fn state(&mut self, now_ns: u64) -> Result<VehicleState, LinkError> {
        self.advance(now_ns)?;
        Ok(self.vehicle.state(now_ns))
    }

    fn send(&mut self, command: &VelocityCommand) -> Result<(), LinkError> {
        command.check_for(self.frame)?;
        self.command = *command;
        self.last_command_ns = Some(command.time_ns);
        Ok(())
    }

    fn hold(&mut self, now_ns: u64) -> Result<(), LinkError> {
        self.advance(now_ns)?;
        self.command = VelocityCommand::hold(now_ns, self.frame);
        self.last_command_ns = Some(now_ns);
        Ok(())
    }

    fn ground_truth(&self) -> Option<GroundTruthPose> {
        let s = self.vehicle.state(self.last_step_ns.unwrap_or(0));
        Some(GroundTruthPose {
            time_ns: s.time_ns,
            sequence: self.sequence,
            position_m: s.position_m,
            orientation_wxyz: s.orientation_wxyz,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use firmware_core::geometry::Pose;
    use firmware_core::nalgebra::{Translation3, UnitQuaternion, Vector3};

    fn config() -> SimLinkConfig {
        SimLinkConfig {
            initial_world_from_body: Pose::from_parts(
                Translation3::new(1.0, 2.0, 1.5),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.3),
            ),
            time_constant_s: 0.0,
            command_timeout_ns: 500_000_000,
        }
    }

    #[test]
    fn the_quadcopter_moves_on_commands_and_stops_on_timeout() {
        let mount = crossvs_world::vehicle::forward_camera_mount(10.0, [0.1, 0.0, 0.0]);
        let mut link = SimLink::new(&config(), ControlMode::Quadcopter4Dof, mount);
        let s0 = link.state(1_000_000_000).unwrap();
        assert_eq!(s0.position_m, [1.0, 2.0, 1.5]);
        let cmd = VelocityCommand {
            time_ns: 1_000_000_000,
            frame: CommandFrame::Body.code(),
            hold: 0,
            linear_m_s: [1.0, 0.0, 0.0],
            angular_rad_s: [0.0; 3],
        };
        link.send(&cmd).unwrap();
        let s1 = link.state(1_200_000_000).unwrap();
        // 0.2 s at 1 m/s along the heading 0.3 rad.
        assert!((s1.position_m[0] - (1.0 + 0.2 * 0.3f64.cos())).abs() < 1e-9);
        assert!((s1.position_m[1] - (2.0 + 0.2 * 0.3f64.sin())).abs() < 1e-9);
        // No command for longer than the timeout: it stops.
        let s2 = link.state(2_000_000_000).unwrap();
        let s3 = link.state(3_000_000_000).unwrap();
        assert_eq!(s2.position_m, s3.position_m);
        let gt = link.ground_truth().unwrap();
        assert_eq!(gt.position_m, s3.position_m);
        // Camera-frame commands are refused by the quadcopter.
        let wrong = VelocityCommand {
            frame: CommandFrame::Camera.code(),
            ..cmd
        };
        assert!(link.send(&wrong).is_err());
    }

    #[test]
    fn hold_stops_the_free_camera() {
        let mut link = SimLink::new(&config(), ControlMode::FreeCamera6Dof, Pose::identity());
        link.state(0).unwrap();
        let cmd = VelocityCommand {
            time_ns: 0,
            frame: CommandFrame::Camera.code(),
            hold: 0,
            linear_m_s: [0.0, 0.0, 0.5],
            angular_rad_s: [0.0; 3],
        };
        link.send(&cmd).unwrap();
        let moved = link.state(100_000_000).unwrap();
        link.hold(100_000_000).unwrap();
        let held = link.state(300_000_000).unwrap();
        assert_ne!(
            moved.position_m,
            <[f64; 3]>::from(config().initial_world_from_body.translation.vector)
        );
        assert_eq!(moved.position_m, held.position_m);
    }
}
