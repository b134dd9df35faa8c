//! The emulated autopilot's parameters, over the parameter protocol
//! (`PARAM_REQUEST_LIST`, `PARAM_REQUEST_READ`, `PARAM_SET`, answered with `PARAM_VALUE`):
//! the few that change what the emulator does, under the real autopilots' names, read from
//! and written to its [`EmuConfig`](super::EmuConfig).
//!
//! - PX4: `MIS_TAKEOFF_ALT` (m), `COM_OF_LOSS_T` (s), `COM_OBL_RC_ACT` (the offboard-loss
//!   action), `COM_DISARM_LAND`, `COM_DISARM_PRFLT` (s), `MAV_SYS_ID` (read only).
//!   Integers go bytewise (the int32's bits in the float, `MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE`).
//! - ArduPilot: `GUID_TIMEOUT` (s), `SYSID_THISMAV` (read only); integers are cast to the
//!   float (`PARAM_ENCODE_C_CAST`).
//!
//! A `PARAM_SET` out of range or of a read-only parameter is answered with the value
//! unchanged, as the autopilots do; a name not in the table gets no answer.

use super::{EmuConfig, OffboardLossAction};
use crate::autopilot::Autopilot;
use crate::codec::dialect::{MavMessage, MavParamType, PARAM_VALUE_DATA};

/// One parameter: its name, wire type, and how it maps to the configuration.
struct Param {
    name: &'static str,
    kind: MavParamType,
    get: fn(&EmuConfig) -> f64,
    set: Access,
}

/// How a `PARAM_SET` writes a parameter.
enum Access {
    /// Not at all.
    ReadOnly,
    /// A float field, taking finite values within `lo..=hi`.
    Range {
        field: fn(&mut EmuConfig) -> &mut f64,
        lo: f64,
        hi: f64,
    },
    /// A setter that says whether it took the value.
    Custom(fn(&mut EmuConfig, f64) -> bool),
}

impl Access {
    /// Writes `value`; false when it is refused.
    fn write(&self, config: &mut EmuConfig, value: f64) -> bool {
        match *self {
            Access::ReadOnly => false,
            Access::Range { field, lo, hi } => {
                let ok = value.is_finite() && (lo..=hi).contains(&value);
                if ok {
                    *field(config) = value;
                }
                ok
            }
            Access::Custom(set) => set(config, value),
        }
    }
}

const PX4: [Param; 6] = [
    Param {
        name: "MIS_TAKEOFF_ALT",
        kind: MavParamType::MAV_PARAM_TYPE_REAL32,
        get: |c| c.takeoff_altitude_m,
        set: Access::Range {
            field: |c| &mut c.takeoff_altitude_m,
            lo: 0.5,
            hi: 100.0,
        },
    },
    Param {
        name: "COM_OF_LOSS_T",
        kind: MavParamType::MAV_PARAM_TYPE_REAL32,
        get: |c| c.offboard_loss_s,
        set: Access::Range {
            field: |c| &mut c.offboard_loss_s,
            lo: 0.0,
            hi: 60.0,
        },
    },
    Param {
        name: "COM_OBL_RC_ACT",
        kind: MavParamType::MAV_PARAM_TYPE_INT32,
        get: |c| f64::from(c.offboard_loss_action.px4_value()),
        set: Access::Custom(|c, v| match OffboardLossAction::from_px4(v) {
            Some(a) => {
                c.offboard_loss_action = a;
                true
            }
            None => false,
        }),
    },
    Param {
        name: "COM_DISARM_LAND",
        kind: MavParamType::MAV_PARAM_TYPE_REAL32,
        get: |c| c.disarm_landed_s,
        set: Access::Range {
            field: |c| &mut c.disarm_landed_s,
            lo: 0.1,
            hi: 20.0,
        },
    },
    Param {
        name: "COM_DISARM_PRFLT",
        kind: MavParamType::MAV_PARAM_TYPE_REAL32,
        get: |c| c.disarm_preflight_s,
        set: Access::Range {
            field: |c| &mut c.disarm_preflight_s,
            lo: 0.1,
            hi: 30.0,
        },
    },
    Param {
        name: "MAV_SYS_ID",
        kind: MavParamType::MAV_PARAM_TYPE_INT32,
        get: |c| f64::from(c.system_id),
        set: Access::ReadOnly,
    },
];

const ARDUPILOT: [Param; 2] = [
    Param {
        name: "GUID_TIMEOUT",
        kind: MavParamType::MAV_PARAM_TYPE_REAL32,
        get: |c| c.guided_timeout_s,
        set: Access::Range {
            field: |c| &mut c.guided_timeout_s,
            lo: 0.1,
            hi: 5.0,
        },
    },
    Param {
        name: "SYSID_THISMAV",
        kind: MavParamType::MAV_PARAM_TYPE_INT16,
        get: |c| f64::from(c.system_id),
        set: Access::ReadOnly,
    },
];

fn table(autopilot: Autopilot) -> &'static [Param] {
    match autopilot {
        Autopilot::Px4 => &PX4,
        Autopilot::ArduPilot => &ARDUPILOT,
    }
}

fn is_integer(kind: MavParamType) -> bool {
    !matches!(
        kind,
        MavParamType::MAV_PARAM_TYPE_REAL32 | MavParamType::MAV_PARAM_TYPE_REAL64
    )
}

/// A value as `param_value` carries it: PX4 puts an integer's bits in the float, ArduPilot
/// casts it.
pub fn encode(autopilot: Autopilot, kind: MavParamType, value: f64) -> f32 {
    if !is_integer(kind) {
        return value as f32;
    }
    match autopilot {
        Autopilot::Px4 => f32::from_bits(value as i32 as u32),
        Autopilot::ArduPilot => value as f32,
    }
}

/// `param_value` back to a value, for a parameter of `kind`.
pub fn decode(autopilot: Autopilot, kind: MavParamType, wire: f32) -> f64 {
    if !is_integer(kind) {
        return f64::from(wire);
    }
    match autopilot {
        Autopilot::Px4 => f64::from(wire.to_bits() as i32),
        Autopilot::ArduPilot => f64::from(wire),
    }
}

/// The parameter protocol's side of the vehicle.
pub struct Params;

impl Params {
    /// How many parameters `autopilot` has here.
    pub fn count(autopilot: Autopilot) -> usize {
        table(autopilot).len()
    }

    /// The names, in index order.
    pub fn names(autopilot: Autopilot) -> Vec<&'static str> {
        table(autopilot).iter().map(|p| p.name).collect()
    }

    fn value(config: &EmuConfig, index: usize) -> Option<MavMessage> {
        let t = table(config.autopilot);
        let p = t.get(index)?;
        Some(MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: encode(config.autopilot, p.kind, (p.get)(config)),
            param_count: t.len() as u16,
            param_index: index as u16,
            param_id: p.name.into(),
            param_type: p.kind,
        }))
    }

    fn index(config: &EmuConfig, name: &[u8; 16], index: i16) -> Option<usize> {
        let t = table(config.autopilot);
        if index >= 0 {
            let i = usize::try_from(index).ok()?;
            return (i < t.len()).then_some(i);
        }
        let end = name.iter().position(|&b| b == 0).unwrap_or(16);
        let name = std::str::from_utf8(&name[..end]).ok()?;
        t.iter().position(|p| p.name == name)
    }

    /// `PARAM_REQUEST_LIST`: every parameter.
    pub fn list(config: &EmuConfig, out: &mut Vec<MavMessage>) {
        out.extend((0..Self::count(config.autopilot)).filter_map(|i| Self::value(config, i)));
    }

    /// `PARAM_REQUEST_READ` by name (`index` -1) or index.
    pub fn read(config: &EmuConfig, name: &[u8; 16], index: i16, out: &mut Vec<MavMessage>) {
        if let Some(m) = Self::index(config, name, index).and_then(|i| Self::value(config, i)) {
            out.push(m);
        }
    }

    /// `PARAM_SET`: the value if it is valid, then the parameter as it is now. True when it
    /// changed.
    pub fn set(
        config: &mut EmuConfig,
        name: &[u8; 16],
        kind: MavParamType,
        wire: f32,
        out: &mut Vec<MavMessage>,
    ) -> bool {
        let Some(i) = Self::index(config, name, -1) else {
            return false;
        };
        let p = &table(config.autopilot)[i];
        // A type that differs from the parameter's is read as the parameter's, as PX4 does
        // for a float sent to an integer parameter by a client that knows no better.
        let kind = if is_integer(kind) == is_integer(p.kind) {
            kind
        } else {
            p.kind
        };
        let value = decode(config.autopilot, kind, wire);
        let changed = !(is_integer(p.kind) && value.fract() != 0.0) && p.set.write(config, value);
        out.extend(Self::value(config, i));
        changed
    }
}
