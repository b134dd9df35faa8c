//! What differs between PX4 and ArduPilot on the wire: their flight modes (the
//! heartbeat's `custom_mode`), the mode the link flies in (PX4 OFFBOARD, ArduPilot
//! GUIDED) and how a mode is asked for (`MAV_CMD_DO_SET_MODE`); and the names of
//! `COMMAND_ACK` results.
//!
//! **PX4** packs `custom_mode` as `main_mode << 16 | sub_mode << 24` (px4_custom_mode.h):
//! main modes 1 MANUAL, 2 ALTCTL, 3 POSCTL, 4 AUTO, 5 ACRO, 6 OFFBOARD, 7 STABILIZED;
//! AUTO's sub modes 1 READY, 2 TAKEOFF, 3 LOITER (Hold), 4 MISSION, 5 RTL, 6 LAND,
//! 8 FOLLOW_TARGET, 9 PRECLAND.
//!
//! **ArduCopter**'s `custom_mode` is its mode number (`COPTER_MODE_*`: 0 STABILIZE,
//! 2 ALT_HOLD, 4 GUIDED, 5 LOITER, 6 RTL, 9 LAND, 17 BRAKE, ...).

use crate::codec::dialect::{CopterMode, MavAutopilot, MavResult};
use num_traits::FromPrimitive;

/// The flight stack on the other end.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Autopilot {
    /// PX4.
    Px4,
    /// ArduPilot (Copter).
    ArduPilot,
}

impl Autopilot {
    /// From a heartbeat's `autopilot` field; `None` for anything else (a GCS, a camera).
    pub fn from_heartbeat(a: MavAutopilot) -> Option<Self> {
        match a {
            MavAutopilot::MAV_AUTOPILOT_PX4 => Some(Self::Px4),
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => Some(Self::ArduPilot),
            _ => None,
        }
    }

    /// What its heartbeat says.
    pub fn mav_autopilot(self) -> MavAutopilot {
        match self {
            Self::Px4 => MavAutopilot::MAV_AUTOPILOT_PX4,
            Self::ArduPilot => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        }
    }

    /// Its name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Px4 => "PX4",
            Self::ArduPilot => "ArduPilot",
        }
    }

    /// The mode the servo flies in: PX4 OFFBOARD, ArduPilot GUIDED.
    pub fn control_mode(self) -> u32 {
        match self {
            Self::Px4 => px4::OFFBOARD,
            Self::ArduPilot => CopterMode::COPTER_MODE_GUIDED as u32,
        }
    }

    /// Holding position: PX4 AUTO.LOITER (Hold); ArduPilot's GUIDED holds position by
    /// itself once the set-points stop, so GUIDED.
    pub fn hold_mode(self) -> u32 {
        match self {
            Self::Px4 => px4::AUTO_LOITER,
            Self::ArduPilot => CopterMode::COPTER_MODE_GUIDED as u32,
        }
    }

    /// Landing: PX4 AUTO.LAND, ArduPilot LAND.
    pub fn land_mode(self) -> u32 {
        match self {
            Self::Px4 => px4::AUTO_LAND,
            Self::ArduPilot => CopterMode::COPTER_MODE_LAND as u32,
        }
    }

    /// Whether `custom_mode` is the servo's mode.
    pub fn in_control_mode(self, custom_mode: u32) -> bool {
        match self {
            // PX4 leaves the sub mode 0 in OFFBOARD; compare the main mode only.
            Self::Px4 => px4::main_mode(custom_mode) == px4::MAIN_OFFBOARD,
            Self::ArduPilot => custom_mode == self.control_mode(),
        }
    }

    /// `MAV_CMD_DO_SET_MODE` parameters 1-3 for `custom_mode`: base mode
    /// `MAV_MODE_FLAG_CUSTOM_MODE_ENABLED`, then PX4's main and sub mode, or ArduPilot's
    /// mode number.
    pub fn set_mode_params(self, custom_mode: u32) -> [f32; 3] {
        match self {
            Self::Px4 => [
                1.0,
                f32::from(px4::main_mode(custom_mode)),
                f32::from(px4::sub_mode(custom_mode)),
            ],
            Self::ArduPilot => [1.0, custom_mode as f32, 0.0],
        }
    }

    /// The `custom_mode` a `MAV_CMD_DO_SET_MODE` asks for (the emulator).
    pub fn mode_from_params(self, p2: f32, p3: f32) -> Option<u32> {
        let whole = |p: f32| ((0.0..=255.0).contains(&p) && p.fract() == 0.0).then_some(p as u32);
        match self {
            Self::Px4 => Some(px4::custom_mode(
                whole(p2)? as u8,
                whole(p3).unwrap_or(0) as u8,
            )),
            Self::ArduPilot => whole(p2),
        }
    }

    /// A mode's name (`OFFBOARD`, `AUTO_LOITER`, `GUIDED`, ...); unknown modes as
    /// `custom_mode` in hex.
    pub fn mode_name(self, custom_mode: u32) -> String {
        match self {
            Self::Px4 => px4::name(custom_mode)
                .map(str::to_string)
                .unwrap_or_else(|| format!("0x{custom_mode:08x}")),
            Self::ArduPilot => CopterMode::from_u32(custom_mode)
                .map(|m| {
                    format!("{m:?}")
                        .trim_start_matches("COPTER_MODE_")
                        .to_string()
                })
                .unwrap_or_else(|| format!("mode {custom_mode}")),
        }
    }
}

/// PX4's `custom_mode` encoding.
pub mod px4 {
    /// Main mode MANUAL.
    pub const MAIN_MANUAL: u8 = 1;
    /// Main mode ALTCTL.
    pub const MAIN_ALTCTL: u8 = 2;
    /// Main mode POSCTL.
    pub const MAIN_POSCTL: u8 = 3;
    /// Main mode AUTO.
    pub const MAIN_AUTO: u8 = 4;
    /// Main mode OFFBOARD.
    pub const MAIN_OFFBOARD: u8 = 6;
    /// AUTO sub mode READY.
    pub const SUB_READY: u8 = 1;
    /// AUTO sub mode TAKEOFF.
    pub const SUB_TAKEOFF: u8 = 2;
    /// AUTO sub mode LOITER (Hold).
    pub const SUB_LOITER: u8 = 3;
    /// AUTO sub mode RTL.
    pub const SUB_RTL: u8 = 5;
    /// AUTO sub mode LAND.
    pub const SUB_LAND: u8 = 6;

    /// `custom_mode` of a main and sub mode.
    pub const fn custom_mode(main: u8, sub: u8) -> u32 {
        ((main as u32) << 16) | ((sub as u32) << 24)
    }

    /// OFFBOARD.
    pub const OFFBOARD: u32 = custom_mode(MAIN_OFFBOARD, 0);
    /// POSCTL (Position).
    pub const POSCTL: u32 = custom_mode(MAIN_POSCTL, 0);
    /// AUTO.TAKEOFF.
    pub const AUTO_TAKEOFF: u32 = custom_mode(MAIN_AUTO, SUB_TAKEOFF);
    /// AUTO.LOITER (Hold).
    pub const AUTO_LOITER: u32 = custom_mode(MAIN_AUTO, SUB_LOITER);
    /// AUTO.LAND.
    pub const AUTO_LAND: u32 = custom_mode(MAIN_AUTO, SUB_LAND);
    /// AUTO.RTL.
    pub const AUTO_RTL: u32 = custom_mode(MAIN_AUTO, SUB_RTL);

    /// The main mode of a `custom_mode`.
    pub const fn main_mode(custom_mode: u32) -> u8 {
        (custom_mode >> 16) as u8
    }

    /// The sub mode of a `custom_mode`.
    pub const fn sub_mode(custom_mode: u32) -> u8 {
        (custom_mode >> 24) as u8
    }

    /// The mode's name, as PX4's `px4_custom_mode.h` spells it.
    pub fn name(custom_mode: u32) -> Option<&'static str> {
        let sub = sub_mode(custom_mode);
        Some(match main_mode(custom_mode) {
            MAIN_MANUAL => "MANUAL",
            MAIN_ALTCTL => "ALTCTL",
            MAIN_POSCTL => "POSCTL",
            MAIN_AUTO => match sub {
                SUB_READY => "AUTO_READY",
                SUB_TAKEOFF => "AUTO_TAKEOFF",
                SUB_LOITER => "AUTO_LOITER",
                4 => "AUTO_MISSION",
                SUB_RTL => "AUTO_RTL",
                SUB_LAND => "AUTO_LAND",
                8 => "AUTO_FOLLOW_TARGET",
                9 => "AUTO_PRECLAND",
                _ => return None,
            },
            5 => "ACRO",
            MAIN_OFFBOARD => "OFFBOARD",
            7 => "STABILIZED",
            _ => return None,
        })
    }
}

/// A `COMMAND_ACK` result's name (`MAV_RESULT_DENIED` -> `DENIED`).
pub fn result_name(r: MavResult) -> &'static str {
    match r {
        MavResult::MAV_RESULT_ACCEPTED => "ACCEPTED",
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED => "TEMPORARILY_REJECTED",
        MavResult::MAV_RESULT_DENIED => "DENIED",
        MavResult::MAV_RESULT_UNSUPPORTED => "UNSUPPORTED",
        MavResult::MAV_RESULT_FAILED => "FAILED",
        MavResult::MAV_RESULT_IN_PROGRESS => "IN_PROGRESS",
        MavResult::MAV_RESULT_CANCELLED => "CANCELLED",
        MavResult::MAV_RESULT_COMMAND_LONG_ONLY => "COMMAND_LONG_ONLY",
        MavResult::MAV_RESULT_COMMAND_INT_ONLY => "COMMAND_INT_ONLY",
        MavResult::MAV_RESULT_COMMAND_UNSUPPORTED_MAV_FRAME => "COMMAND_UNSUPPORTED_MAV_FRAME",
        MavResult::MAV_RESULT_NOT_IN_CONTROL => "NOT_IN_CONTROL",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn px4_modes_pack_as_px4_does() {
        // OFFBOARD: main 6 in the third byte.
        assert_eq!(px4::OFFBOARD, 0x0006_0000);
        // AUTO.LOITER: main 4, sub 3 in the top byte.
        assert_eq!(px4::AUTO_LOITER, 0x0304_0000);
        assert_eq!(Autopilot::Px4.mode_name(px4::AUTO_TAKEOFF), "AUTO_TAKEOFF");
        assert_eq!(Autopilot::Px4.mode_name(0x0009_0000), "0x00090000");
        assert!(Autopilot::Px4.in_control_mode(px4::OFFBOARD));
        assert!(!Autopilot::Px4.in_control_mode(px4::AUTO_LOITER));
        assert_eq!(
            Autopilot::Px4.set_mode_params(px4::OFFBOARD),
            [1.0, 6.0, 0.0]
        );
        assert_eq!(
            Autopilot::Px4.set_mode_params(px4::AUTO_LAND),
            [1.0, 4.0, 6.0]
        );
        assert_eq!(
            Autopilot::Px4.mode_from_params(4.0, 3.0),
            Some(px4::AUTO_LOITER)
        );
        assert_eq!(Autopilot::Px4.mode_from_params(f32::NAN, 0.0), None);
    }

    #[test]
    fn ardupilot_modes_are_numbers() {
        let a = Autopilot::ArduPilot;
        assert_eq!(a.control_mode(), 4);
        assert_eq!(a.mode_name(4), "GUIDED");
        assert_eq!(a.mode_name(9), "LAND");
        assert_eq!(a.mode_name(99), "mode 99");
        assert_eq!(a.set_mode_params(4), [1.0, 4.0, 0.0]);
        assert_eq!(a.mode_from_params(9.0, 0.0), Some(9));
        assert!(a.in_control_mode(4) && !a.in_control_mode(5));
        assert_eq!(
            Autopilot::from_heartbeat(MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA),
            Some(a)
        );
        assert_eq!(
            Autopilot::from_heartbeat(MavAutopilot::MAV_AUTOPILOT_INVALID),
            None
        );
    }

    #[test]
    fn results_have_names() {
        assert_eq!(result_name(MavResult::MAV_RESULT_DENIED), "DENIED");
        assert_eq!(
            result_name(MavResult::MAV_RESULT_TEMPORARILY_REJECTED),
            "TEMPORARILY_REJECTED"
        );
    }
}
