//! What one tick takes and gives: the inputs, the command and diagnostics, the servo state,
//! the hold reasons and what the command steers by.

use super::*;

/// Servo state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum ServoState {
    /// No usable view of the target yet.
    WaitingForTarget = 0,
    /// Performing the stereo initialisation manoeuvre.
    StereoInit = 1,
    /// Reconstructing and servoing.
    Servoing = 2,
    /// Error below the thresholds for the dwell time: servoing on with the small
    /// corrections that keep it there.
    Converged = 3,
}

impl ServoState {
    /// The state of a logged code (`state as u32`); `None` for a code no state has.
    pub const fn from_code(code: u32) -> Option<Self> {
        Some(match code {
            0 => Self::WaitingForTarget,
            1 => Self::StereoInit,
            2 => Self::Servoing,
            3 => Self::Converged,
            _ => return None,
        })
    }
}

/// Why the command is a hold.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum HoldReason {
    /// Not holding.
    None = 0,
    /// No keypoint frame yet.
    NoFrame = 1,
    /// The latest frame is older than the staleness timeout.
    StaleKeypoints = 2,
    /// Too few usable keypoints.
    TooFewKeypoints = 3,
    /// The latest frame failed validation.
    InvalidFrame = 4,
    /// The vehicle's state is invalid or not finite.
    InvalidVehicleState = 5,
    /// Waiting to be still before a stereo view.
    Settling = 6,
    /// Camera pose could not be estimated.
    TrackingLost = 7,
    /// The target could not be aligned to the canonical frame yet.
    NoAlignment = 8,
    /// The controller produced a non-finite command.
    NonFiniteCommand = 9,
    /// Reserved: a converged servo servos on (its value stays taken in flight logs).
    Converged = 10,
}

impl HoldReason {
    /// The reason of a logged code (`reason as u32`); `None` for a code no reason has.
    pub const fn from_code(code: u32) -> Option<Self> {
        Some(match code {
            0 => Self::None,
            1 => Self::NoFrame,
            2 => Self::StaleKeypoints,
            3 => Self::TooFewKeypoints,
            4 => Self::InvalidFrame,
            5 => Self::InvalidVehicleState,
            6 => Self::Settling,
            7 => Self::TrackingLost,
            8 => Self::NoAlignment,
            9 => Self::NonFiniteCommand,
            10 => Self::Converged,
            _ => return None,
        })
    }
}

/// One tick's inputs.
#[derive(Clone, Copy, Debug)]
pub struct TickInput<'a> {
    /// Tick time, monotonic nanoseconds (same clock as the frames' capture times).
    pub now_ns: u64,
    /// The latest keypoint frame received, if any (the same frame may come again: the servo
    /// acts on a frame once, by its sequence number and capture time).
    pub frame: Option<&'a KeypointFrame>,
    /// The vehicle's latest odometry.
    pub vehicle: &'a VehicleState,
}

/// Diagnostics of one tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ServoStatus {
    /// State after this tick.
    pub state: ServoState,
    /// Why the command is a hold (None when it is not).
    pub hold_reason: HoldReason,
    /// Sequence of the frame processed this tick, if a new one was.
    pub processed_frame: Option<u64>,
    /// Usable keypoints in the latest frame.
    pub keypoints_used: u32,
    /// Keypoints in the target's reconstruction.
    pub map_points: u32,
    /// How the target is aligned, if it is.
    pub alignment: Option<AlignmentMethod>,
    /// Current camera pose estimate in the world (odometry) frame.
    pub world_from_camera: Option<Pose>,
    /// Induced desired camera pose in the world frame.
    pub world_from_desired_camera: Option<Pose>,
    /// Estimated translation error, metres (NaN when unknown).
    pub position_error_m: f64,
    /// Estimated rotation error, radians (NaN when unknown).
    pub rotation_error_rad: f64,
    /// Estimated yaw error, radians (NaN when unknown).
    pub yaw_error_rad: f64,
    /// PnP reprojection RMS of the last tracked frame, pixels (NaN when unknown).
    pub reprojection_rms_px: f64,
    /// Frames rejected by validation since start.
    pub frames_rejected: u64,
    /// Ticks held on stale keypoints since start.
    pub stale_ticks: u64,
    /// Tracking failures since start.
    pub tracking_failures: u64,
    /// The alignment's uncertainty, canonical units (NaN when not aligned).
    pub alignment_uncertainty: f64,
    /// The low-pass filtered position error the convergence test reads, metres.
    pub filtered_position_error_m: f64,
    /// Spread of the position error estimate about its filtered value, metres.
    pub position_error_spread_m: f64,
    /// The convergence test's position threshold this tick, metres.
    pub converged_threshold_m: f64,
    /// Horizontal distance of the camera from the car's centre, metres (NaN when unknown).
    pub standoff_distance_m: f64,
    /// Radius of the disc round the car the camera keeps out of, metres (NaN when unknown).
    pub standoff_radius_m: f64,
    /// What the command is steering by.
    pub guidance: Guidance,
    /// The command's descent was taken out: the vehicle is below
    /// [`ServoConfig::min_altitude_m`].
    pub altitude_floor: bool,
}

/// What the servo's command is steering by.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
#[repr(u32)]
pub enum Guidance {
    /// Nothing (a hold) or the stereo manoeuvre.
    #[default]
    None = 0,
    /// PBVS straight to the induced pose.
    Pbvs = 1,
    /// PBVS with the heading turned to face the car (out of sight or aligned by template).
    FacingCar = 2,
    /// Round the standoff disc, facing the car.
    Detour = 3,
    /// Turning towards where the car was last seen (no map yet).
    Search = 4,
}

impl Guidance {
    /// The guidance of a logged code (`guidance as u32`); `None` for a code none has.
    pub const fn from_code(code: u32) -> Option<Self> {
        Some(match code {
            0 => Self::None,
            1 => Self::Pbvs,
            2 => Self::FacingCar,
            3 => Self::Detour,
            4 => Self::Search,
            _ => return None,
        })
    }
}

/// One tick's outputs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TickOutput {
    /// The velocity command for the vehicle.
    pub command: VelocityCommand,
    /// Diagnostics.
    pub status: ServoStatus,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_logged_code_reads_back_as_its_variant_and_no_other_code_does() {
        for code in 0..64 {
            if let Some(s) = ServoState::from_code(code) {
                assert_eq!(s as u32, code);
            }
            if let Some(h) = HoldReason::from_code(code) {
                assert_eq!(h as u32, code);
            }
            if let Some(g) = Guidance::from_code(code) {
                assert_eq!(g as u32, code);
            }
        }
        let states = (0..64).filter_map(ServoState::from_code).count();
        let reasons = (0..64).filter_map(HoldReason::from_code).count();
        let guidance = (0..64).filter_map(Guidance::from_code).count();
        assert_eq!((states, reasons, guidance), (4, 11, 5));
        assert_eq!(ServoState::from_code(3), Some(ServoState::Converged));
        assert_eq!(HoldReason::from_code(10), Some(HoldReason::Converged));
        assert_eq!(Guidance::from_code(3), Some(Guidance::Detour));
        assert_eq!(ServoState::from_code(u32::MAX), None);
    }
}
