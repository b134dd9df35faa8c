//! The velocity set-point a vehicle receives ([`VelocityCommand`]), the frame it is
//! expressed in ([`CommandFrame`], carried as a `u32`; [`UnknownCommandFrame`] for any
//! other value), and why it is rejected ([`VelocityCommandError`]) or refused by a vehicle
//! ([`CommandRefusal`]).

use core::fmt;

use crate::derives::*;
use crate::validate;

/// Frame a [`VelocityCommand`] is expressed in. Not itself a shared-memory type: the
/// message carries it as a `u32` ([`VelocityCommand::frame`]), since another process (or a
/// bit flip) can write any value there and an unknown enum discriminant would be undefined
/// behaviour in the reader. Decode with [`CommandFrame::try_from`].
#[repr(u32)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum CommandFrame {
    /// Body frame (FLU); only `linear_m_s` and `angular_rad_s[2]` (yaw rate) are used:
    /// the 4-DOF quadcopter command.
    #[default]
    Body = 0,
    /// Camera frame (x right, y down, z optical axis): a full 6-DOF twist.
    Camera = 1,
}

impl CommandFrame {
    /// The value [`VelocityCommand::frame`] carries for this frame.
    pub const fn code(self) -> u32 {
        self as u32
    }

    /// Readable name of a raw [`VelocityCommand::frame`] value (`"unknown"` for any other).
    pub const fn name_of(code: u32) -> &'static str {
        match code {
            0 => "body",
            1 => "camera",
            _ => "unknown",
        }
    }
}

impl From<CommandFrame> for u32 {
    fn from(frame: CommandFrame) -> Self {
        frame.code()
    }
}

// `command.frame == CommandFrame::Body` reads as before the field became a `u32`; an
// unknown value equals no frame.
impl PartialEq<CommandFrame> for u32 {
    fn eq(&self, frame: &CommandFrame) -> bool {
        *self == frame.code()
    }
}

impl PartialEq<u32> for CommandFrame {
    fn eq(&self, code: &u32) -> bool {
        self.code() == *code
    }
}

/// A [`VelocityCommand::frame`] value that names no [`CommandFrame`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct UnknownCommandFrame {
    /// The value found.
    pub value: u32,
}

impl fmt::Display for UnknownCommandFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "unknown velocity command frame {} (0 body, 1 camera)",
            self.value
        )
    }
}

impl core::error::Error for UnknownCommandFrame {}

impl TryFrom<u32> for CommandFrame {
    type Error = UnknownCommandFrame;

    fn try_from(value: u32) -> Result<Self, Self::Error> {
        match value {
            0 => Ok(Self::Body),
            1 => Ok(Self::Camera),
            _ => Err(UnknownCommandFrame { value }),
        }
    }
}

/// Why a [`VelocityCommand`] was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VelocityCommandError {
    /// `frame` names no [`CommandFrame`].
    UnknownFrame(UnknownCommandFrame),
    /// `hold` is neither 0 nor 1.
    BadHoldFlag {
        /// The value found.
        value: u32,
    },
    /// A velocity component is NaN or infinite.
    NonFinite,
}

impl fmt::Display for VelocityCommandError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::UnknownFrame(e) => e.fmt(f),
            Self::BadHoldFlag { value } => {
                write!(f, "velocity command hold flag {value}, expected 0 or 1")
            }
            Self::NonFinite => f.write_str("velocity command is not finite"),
        }
    }
}

impl core::error::Error for VelocityCommandError {}

impl From<UnknownCommandFrame> for VelocityCommandError {
    fn from(e: UnknownCommandFrame) -> Self {
        Self::UnknownFrame(e)
    }
}

/// Why a vehicle refuses a command ([`VelocityCommand::check_for`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CommandRefusal {
    /// The command is in a frame this vehicle does not take.
    WrongFrame {
        /// The frame this vehicle takes.
        expected: CommandFrame,
        /// The command's `frame` value, which may name no frame.
        found: u32,
    },
    /// A component is NaN or infinite.
    NonFinite,
}

impl fmt::Display for CommandRefusal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::WrongFrame { expected, found } => write!(
                f,
                "this vehicle takes {expected:?}-frame commands, got frame {found}"
            ),
            Self::NonFinite => f.write_str("the command is not finite"),
        }
    }
}

impl core::error::Error for CommandRefusal {}

/// A velocity set-point for the vehicle.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Default, Pod, Zeroable)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(iceoryx2::prelude::ZeroCopySend),
    type_name("crossvs/VelocityCommand/v1")
)]
pub struct VelocityCommand {
    /// The tick that produced it, monotonic nanoseconds.
    pub time_ns: u64,
    /// Which frame the vectors are in: a [`CommandFrame`] as `u32` (0 body, 1 camera);
    /// read it with [`VelocityCommand::frame`].
    pub frame: u32,
    /// 1 when this is a deliberate hold (all zeros), 0 otherwise.
    pub hold: u32,
    /// Linear velocity, m/s.
    pub linear_m_s: [f64; 3],
    /// Angular velocity, rad/s.
    pub angular_rad_s: [f64; 3],
}

impl VelocityCommand {
    /// A set-point (not a hold) in `frame`.
    pub const fn new(
        time_ns: u64,
        frame: CommandFrame,
        linear_m_s: [f64; 3],
        angular_rad_s: [f64; 3],
    ) -> Self {
        Self {
            time_ns,
            frame: frame.code(),
            hold: 0,
            linear_m_s,
            angular_rad_s,
        }
    }

    /// Zero velocity, flagged as a hold.
    pub const fn hold(time_ns: u64, frame: CommandFrame) -> Self {
        Self {
            time_ns,
            frame: frame.code(),
            hold: 1,
            linear_m_s: [0.0; 3],
            angular_rad_s: [0.0; 3],
        }
    }

    /// The frame, or the unknown value another process wrote.
    pub fn frame(&self) -> Result<CommandFrame, UnknownCommandFrame> {
        CommandFrame::try_from(self.frame)
    }

    /// Checks what a vehicle must not guess at: a known frame, a hold flag of 0 or 1, finite
    /// velocities.
    pub fn validate(&self) -> Result<(), VelocityCommandError> {
        self.frame()?;
        if !validate::is_flag(self.hold) {
            return Err(VelocityCommandError::BadHoldFlag { value: self.hold });
        }
        if !self.is_finite() {
            return Err(VelocityCommandError::NonFinite);
        }
        Ok(())
    }

    /// What every vehicle checks before it moves: the command is in the one frame it takes
    /// (`expected`) and finite.
    pub fn check_for(&self, expected: CommandFrame) -> Result<(), CommandRefusal> {
        if self.frame != expected.code() {
            return Err(CommandRefusal::WrongFrame {
                expected,
                found: self.frame,
            });
        }
        if !self.is_finite() {
            return Err(CommandRefusal::NonFinite);
        }
        Ok(())
    }

    /// True when no component of either velocity is NaN or infinite.
    fn is_finite(&self) -> bool {
        validate::all_finite(self.linear_m_s.into_iter().chain(self.angular_rad_s))
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use crate::test_support::{camera_command, from_raw};
    use crate::Telemetry;
    use core::mem::{offset_of, size_of};
    use std::string::ToString;

    #[test]
    fn an_unknown_command_frame_in_raw_bytes_is_a_typed_error() {
        let mut bytes = [0u8; size_of::<VelocityCommand>()];
        bytes.copy_from_slice(bytemuck::bytes_of(&camera_command()));
        let at = offset_of!(VelocityCommand, frame);
        bytes[at..at + 4].copy_from_slice(&7u32.to_le_bytes());
        let c: VelocityCommand = from_raw(&bytes);
        assert_eq!(c.frame, 7);
        assert_eq!(c.frame(), Err(UnknownCommandFrame { value: 7 }));
        assert_eq!(
            c.validate(),
            Err(VelocityCommandError::UnknownFrame(UnknownCommandFrame {
                value: 7
            }))
        );
        assert_eq!(
            c.validate().unwrap_err().to_string(),
            "unknown velocity command frame 7 (0 body, 1 camera)"
        );
        for bad in [2, u32::MAX, 0x8000_0000] {
            assert_eq!(
                CommandFrame::try_from(bad),
                Err(UnknownCommandFrame { value: bad })
            );
            assert_eq!(CommandFrame::name_of(bad), "unknown");
        }

        // The same inside a Telemetry sample.
        let t = Telemetry {
            command: camera_command(),
            ..Telemetry::default()
        };
        let mut bytes = [0u8; size_of::<Telemetry>()];
        bytes.copy_from_slice(bytemuck::bytes_of(&t));
        let at = offset_of!(Telemetry, command) + offset_of!(VelocityCommand, frame);
        bytes[at..at + 4].copy_from_slice(&3u32.to_le_bytes());
        let t: Telemetry = from_raw(&bytes);
        assert_eq!(t.command.frame(), Err(UnknownCommandFrame { value: 3 }));
    }

    #[test]
    fn the_command_frame_keeps_the_bytes_of_the_former_enum() {
        // 0 body, 1 camera, little-endian u32 at offset 8: what the `repr(C)` enum wrote.
        let c = camera_command();
        assert_eq!(&bytemuck::bytes_of(&c)[8..12], &1u32.to_le_bytes());
        let h = VelocityCommand::hold(9, CommandFrame::Body);
        assert_eq!(&bytemuck::bytes_of(&h)[8..12], &0u32.to_le_bytes());
        assert_eq!((h.hold, h.frame()), (1, Ok(CommandFrame::Body)));
        for f in [CommandFrame::Body, CommandFrame::Camera] {
            assert_eq!(CommandFrame::try_from(u32::from(f)), Ok(f));
        }
        assert_eq!(CommandFrame::name_of(CommandFrame::Camera.code()), "camera");
        assert!(c.frame == CommandFrame::Camera && c.frame != CommandFrame::Body);
        assert!(CommandFrame::Camera == c.frame);
        assert!(7u32 != CommandFrame::Body && 7u32 != CommandFrame::Camera);
        assert_eq!(VelocityCommand::default().frame(), Ok(CommandFrame::Body));
    }

    #[test]
    fn a_vehicle_refuses_another_frame_and_non_finite_values() {
        let ok = VelocityCommand::new(5, CommandFrame::Body, [0.1, 0.0, -0.2], [0.0, 0.0, 0.3]);
        assert_eq!(ok.check_for(CommandFrame::Body), Ok(()));
        assert_eq!(
            ok.check_for(CommandFrame::Camera),
            Err(CommandRefusal::WrongFrame {
                expected: CommandFrame::Camera,
                found: 0
            })
        );
        let unknown = VelocityCommand { frame: 7, ..ok };
        assert_eq!(
            unknown.check_for(CommandFrame::Body),
            Err(CommandRefusal::WrongFrame {
                expected: CommandFrame::Body,
                found: 7
            })
        );
        for i in 0..6 {
            let mut c = ok;
            let v = if i < 3 {
                &mut c.linear_m_s[i]
            } else {
                &mut c.angular_rad_s[i - 3]
            };
            *v = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY][i % 3];
            assert_eq!(
                c.check_for(CommandFrame::Body),
                Err(CommandRefusal::NonFinite)
            );
        }
    }

    #[test]
    fn command_validation_rejects_a_bad_hold_flag_and_non_finite_values() {
        assert_eq!(camera_command().validate(), Ok(()));
        assert_eq!(
            VelocityCommand::hold(0, CommandFrame::Camera).validate(),
            Ok(())
        );
        let mut c = camera_command();
        c.hold = 2;
        assert_eq!(
            c.validate(),
            Err(VelocityCommandError::BadHoldFlag { value: 2 })
        );
        let mut c = camera_command();
        c.angular_rad_s[1] = f64::INFINITY;
        assert_eq!(c.validate(), Err(VelocityCommandError::NonFinite));
    }
}
