//! Typed ARSDK3 commands and states: the payload of a DATA frame.
//!
//! Every payload starts with `u8 project, u8 class, u16 command` (little-endian), then the
//! arguments: enums are `i32`, strings NUL-terminated, `float` is `f32`, `double` is `f64`.
//! Only the commands and states this project uses are typed; anything else decodes to
//! [`Message::Unknown`] so a newer drone never breaks the link.

use thiserror::Error;

use crate::frame::buffer;

/// Longest string argument accepted, bytes without the NUL (dates and times are ~25).
pub const MAX_STRING_LEN: usize = 256;

/// Project ids.
pub mod project {
    /// `common`.
    pub const COMMON: u8 = 0;
    /// `ardrone3` (Bebop, Bebop 2).
    pub const ARDRONE3: u8 = 1;
}

/// `ardrone3` class ids.
pub mod ardrone3_class {
    /// Piloting commands.
    pub const PILOTING: u8 = 0;
    /// Piloting settings (max altitude, max tilt).
    pub const PILOTING_SETTINGS: u8 = 2;
    /// Piloting states (flying state, speed, attitude, altitude, position).
    pub const PILOTING_STATE: u8 = 4;
    /// Piloting settings states (`*Changed`).
    pub const PILOTING_SETTINGS_STATE: u8 = 6;
    /// Speed settings.
    pub const SPEED_SETTINGS: u8 = 11;
    /// Speed settings states.
    pub const SPEED_SETTINGS_STATE: u8 = 12;
    /// Media streaming.
    pub const MEDIA_STREAMING: u8 = 21;
    /// Media streaming state.
    pub const MEDIA_STREAMING_STATE: u8 = 22;
    /// GPS settings.
    pub const GPS_SETTINGS: u8 = 23;
    /// Piloting events.
    pub const PILOTING_EVENT: u8 = 34;
}

/// `common` class ids.
pub mod common_class {
    /// Settings.
    pub const SETTINGS: u8 = 2;
    /// Settings state.
    pub const SETTINGS_STATE: u8 = 3;
    /// Common commands.
    pub const COMMON: u8 = 4;
    /// Common state.
    pub const COMMON_STATE: u8 = 5;
}

/// The drone's flying state (`PilotingState.FlyingStateChanged`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FlyingState {
    /// On the ground, motors off.
    Landed = 0,
    /// Taking off.
    TakingOff = 1,
    /// Airborne, holding still.
    Hovering = 2,
    /// Airborne, moving.
    Flying = 3,
    /// Landing.
    Landing = 4,
    /// Motors cut.
    Emergency = 5,
    /// Waiting for a hand launch.
    UserTakeOff = 6,
    /// Motors ramping up.
    MotorRamping = 7,
    /// Emergency landing.
    EmergencyLanding = 8,
}

impl FlyingState {
    /// The state for a wire value.
    pub const fn from_i32(v: i32) -> Option<Self> {
        Some(match v {
            0 => Self::Landed,
            1 => Self::TakingOff,
            2 => Self::Hovering,
            3 => Self::Flying,
            4 => Self::Landing,
            5 => Self::Emergency,
            6 => Self::UserTakeOff,
            7 => Self::MotorRamping,
            8 => Self::EmergencyLanding,
            _ => return None,
        })
    }

    /// True when the drone is in the air and accepts PCMD (hovering or flying).
    pub const fn is_airborne(self) -> bool {
        matches!(self, Self::Hovering | Self::Flying)
    }
}

/// One PCMD (`ardrone3.Piloting.PCMD`): the piloting set-point the drone's own
/// controller tracks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Pcmd {
    /// 1 to apply roll and pitch, 0 to ignore them.
    pub flag: u8,
    /// Percent of MaxTilt, -100..=100, + tilts right.
    pub roll: i8,
    /// Percent of MaxTilt, -100..=100, + is nose down (forward).
    pub pitch: i8,
    /// Percent of MaxRotationSpeed, -100..=100, + is clockwise seen from above.
    pub yaw: i8,
    /// Percent of MaxVerticalSpeed, -100..=100, + is up.
    pub gaz: i8,
    /// Timestamp and sequence number (clients send 0).
    pub timestamp_and_seq: u32,
}

impl Pcmd {
    /// All zeros: hover.
    pub const HOVER: Self = Self {
        flag: 0,
        roll: 0,
        pitch: 0,
        yaw: 0,
        gaz: 0,
        timestamp_and_seq: 0,
    };

    /// True when the PCMD asks for no motion.
    pub const fn is_hover(&self) -> bool {
        (self.flag == 0 || (self.roll == 0 && self.pitch == 0)) && self.yaw == 0 && self.gaz == 0
    }
}

/// A setting's value with its bounds (`f32 current, min, max`), as the `*Changed` states
/// report it.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct SettingRange {
    /// Current value.
    pub current: f32,
    /// Smallest allowed value.
    pub min: f32,
    /// Largest allowed value.
    pub max: f32,
}

/// A typed ARSDK3 message (command or state).
#[derive(Clone, Debug, PartialEq)]
pub enum Message {
    // ---- ardrone3.Piloting (commands) ----
    /// Flat trim (calibrate on level ground).
    FlatTrim,
    /// Take off.
    TakeOff,
    /// Piloting set-point, sent every 25 ms.
    Pcmd(Pcmd),
    /// Land.
    Landing,
    /// Cut the motors (buffer 12).
    Emergency,
    /// Start (`true`) or stop returning home.
    NavigateHome(bool),
    /// Relative move: dX, dY, dZ (m, body, NED-like: z down), dPsi (rad).
    MoveBy {
        /// Forward, m.
        dx: f32,
        /// Right, m.
        dy: f32,
        /// Down, m.
        dz: f32,
        /// Heading change, rad.
        dpsi: f32,
    },
    // ---- ardrone3.PilotingSettings ----
    /// Max altitude, m.
    SetMaxAltitude(f32),
    /// Max tilt, degrees.
    SetMaxTilt(f32),
    // ---- ardrone3.SpeedSettings ----
    /// Max vertical speed, m/s.
    SetMaxVerticalSpeed(f32),
    /// Max rotation (yaw) speed, deg/s.
    SetMaxRotationSpeed(f32),
    /// Hull protection present.
    SetHullProtection(bool),
    /// Max pitch/roll rotation speed, deg/s.
    SetMaxPitchRollRotationSpeed(f32),
    // ---- ardrone3.MediaStreaming / GPSSettings ----
    /// Enable (`true`) or disable the video stream.
    VideoEnable(bool),
    /// Delay before returning home after a disconnection, s.
    SetReturnHomeDelay(u16),
    // ---- common ----
    /// Ask for every setting state.
    AllSettings,
    /// Ask for every state.
    AllStates,
    /// Controller's date (ISO-8601).
    CurrentDate(String),
    /// Controller's time (ISO-8601).
    CurrentTime(String),

    // ---- ardrone3.PilotingSettingsState ----
    /// Max altitude changed, m.
    MaxAltitudeChanged(SettingRange),
    /// Max tilt changed, degrees.
    MaxTiltChanged(SettingRange),
    // ---- ardrone3.SpeedSettingsState ----
    /// Max vertical speed changed, m/s.
    MaxVerticalSpeedChanged(SettingRange),
    /// Max rotation speed changed, deg/s.
    MaxRotationSpeedChanged(SettingRange),
    /// Hull protection changed.
    HullProtectionChanged(bool),
    /// Max pitch/roll rotation speed changed, deg/s.
    MaxPitchRollRotationSpeedChanged(SettingRange),
    // ---- ardrone3.PilotingState ----
    /// Flat trim done.
    FlatTrimChanged,
    /// Flying state changed (an unknown wire value is kept raw).
    FlyingStateChanged(Result<FlyingState, i32>),
    /// Return-home state: `state` and `reason` enums, raw.
    NavigateHomeStateChanged {
        /// State enum (0 available, 1 in progress, 2 unavailable, 3 pending).
        state: i32,
        /// Reason enum.
        reason: i32,
    },
    /// GPS position (500 = no fix).
    PositionChanged {
        /// Latitude, degrees.
        latitude: f64,
        /// Longitude, degrees.
        longitude: f64,
        /// Altitude, m.
        altitude: f64,
    },
    /// Speed in the NED world frame, m/s (`speed_z > 0` is down).
    SpeedChanged {
        /// North, m/s.
        speed_x: f32,
        /// East, m/s.
        speed_y: f32,
        /// Down, m/s.
        speed_z: f32,
    },
    /// Attitude, rad (NED convention: yaw is the heading, clockwise from north).
    AttitudeChanged {
        /// Roll, rad (+ right wing down).
        roll: f32,
        /// Pitch, rad (+ nose up).
        pitch: f32,
        /// Yaw, rad.
        yaw: f32,
    },
    /// Altitude above the take-off point, m.
    AltitudeChanged(f64),
    // ---- ardrone3.PilotingEvent ----
    /// A moveBy finished.
    MoveByEnd {
        /// Forward moved, m.
        dx: f32,
        /// Right moved, m.
        dy: f32,
        /// Down moved, m.
        dz: f32,
        /// Heading changed, rad.
        dpsi: f32,
        /// Error enum (0 ok).
        error: i32,
    },
    // ---- ardrone3.MediaStreamingState ----
    /// Video state: 0 enabled, 1 disabled, 2 error.
    VideoEnableChanged(i32),
    // ---- common states ----
    /// All settings have been sent.
    AllSettingsChanged,
    /// All states have been sent.
    AllStatesChanged,
    /// Battery charge, percent.
    BatteryStateChanged(u8),
    /// Wi-Fi signal strength, dBm.
    WifiSignalChanged(i16),
    /// A message this crate does not type (its arguments are not kept).
    Unknown {
        /// Project id.
        project: u8,
        /// Class id.
        class: u8,
        /// Command id.
        command: u16,
    },
}

/// Why a command payload could not be decoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Error)]
pub enum MessageDecodeError {
    /// Fewer than 4 bytes: no `project, class, command` header.
    #[error("payload of {len} bytes has no 4-byte command header")]
    TooShort {
        /// Payload length.
        len: usize,
    },
    /// The arguments end early.
    #[error("{project}.{class}.{command}: arguments truncated (needed {needed} bytes, {available} left)")]
    Truncated {
        /// Project id.
        project: u8,
        /// Class id.
        class: u8,
        /// Command id.
        command: u16,
        /// Bytes the next argument needs.
        needed: usize,
        /// Bytes left.
        available: usize,
    },
    /// A string argument has no NUL within [`MAX_STRING_LEN`] bytes or is not UTF-8.
    #[error("{project}.{class}.{command}: bad string argument")]
    BadString {
        /// Project id.
        project: u8,
        /// Class id.
        class: u8,
        /// Command id.
        command: u16,
    },
}

/// Little-endian argument reader over one payload.
struct Reader<'a> {
    bytes: &'a [u8],
    key: (u8, u8, u16),
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], MessageDecodeError> {
        if self.bytes.len() < n {
            let (project, class, command) = self.key;
            return Err(MessageDecodeError::Truncated {
                project,
                class,
                command,
                needed: n,
                available: self.bytes.len(),
            });
        }
        let (head, tail) = self.bytes.split_at(n);
        self.bytes = tail;
        Ok(head)
    }
    fn arr<const N: usize>(&mut self) -> Result<[u8; N], MessageDecodeError> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N)?);
        Ok(a)
    }
    fn u8(&mut self) -> Result<u8, MessageDecodeError> {
        Ok(self.take(1)?[0])
    }
    fn i8(&mut self) -> Result<i8, MessageDecodeError> {
        Ok(self.u8()? as i8)
    }
    fn u16(&mut self) -> Result<u16, MessageDecodeError> {
        Ok(u16::from_le_bytes(self.arr()?))
    }
    fn i16(&mut self) -> Result<i16, MessageDecodeError> {
        Ok(i16::from_le_bytes(self.arr()?))
    }
    fn u32(&mut self) -> Result<u32, MessageDecodeError> {
        Ok(u32::from_le_bytes(self.arr()?))
    }
    fn i32(&mut self) -> Result<i32, MessageDecodeError> {
        Ok(i32::from_le_bytes(self.arr()?))
    }
    fn f32(&mut self) -> Result<f32, MessageDecodeError> {
        Ok(f32::from_le_bytes(self.arr()?))
    }
    fn f64(&mut self) -> Result<f64, MessageDecodeError> {
        Ok(f64::from_le_bytes(self.arr()?))
    }
    fn range(&mut self) -> Result<SettingRange, MessageDecodeError> {
        Ok(SettingRange {
            current: self.f32()?,
            min: self.f32()?,
            max: self.f32()?,
        })
    }
    fn string(&mut self) -> Result<String, MessageDecodeError> {
        let (project, class, command) = self.key;
        let bad = MessageDecodeError::BadString {
            project,
            class,
            command,
        };
        let window = &self.bytes[..self.bytes.len().min(MAX_STRING_LEN + 1)];
        let nul = window.iter().position(|&b| b == 0).ok_or(bad)?;
        let s = std::str::from_utf8(&window[..nul]).map_err(|_| bad)?;
        let owned = s.to_owned();
        self.bytes = &self.bytes[nul + 1..];
        Ok(owned)
    }
}

impl Message {
    /// Decodes one command payload. Never panics; allocates only for string arguments,
    /// at most [`MAX_STRING_LEN`] bytes each.
    pub fn decode(payload: &[u8]) -> Result<Self, MessageDecodeError> {
        if payload.len() < 4 {
            return Err(MessageDecodeError::TooShort { len: payload.len() });
        }
        let project = payload[0];
        let class = payload[1];
        let command = u16::from_le_bytes([payload[2], payload[3]]);
        let mut r = Reader {
            bytes: &payload[4..],
            key: (project, class, command),
        };
        use ardrone3_class as a;
        use common_class as c;
        let m = match (project, class, command) {
            (project::ARDRONE3, a::PILOTING, 0) => Self::FlatTrim,
            (project::ARDRONE3, a::PILOTING, 1) => Self::TakeOff,
            (project::ARDRONE3, a::PILOTING, 2) => Self::Pcmd(Pcmd {
                flag: r.u8()?,
                roll: r.i8()?,
                pitch: r.i8()?,
                yaw: r.i8()?,
                gaz: r.i8()?,
                timestamp_and_seq: r.u32()?,
            }),
            (project::ARDRONE3, a::PILOTING, 3) => Self::Landing,
            (project::ARDRONE3, a::PILOTING, 4) => Self::Emergency,
            (project::ARDRONE3, a::PILOTING, 5) => Self::NavigateHome(r.u8()? != 0),
            (project::ARDRONE3, a::PILOTING, 7) => Self::MoveBy {
                dx: r.f32()?,
                dy: r.f32()?,
                dz: r.f32()?,
                dpsi: r.f32()?,
            },
            (project::ARDRONE3, a::PILOTING_SETTINGS, 0) => Self::SetMaxAltitude(r.f32()?),
            (project::ARDRONE3, a::PILOTING_SETTINGS, 1) => Self::SetMaxTilt(r.f32()?),
            (project::ARDRONE3, a::SPEED_SETTINGS, 0) => Self::SetMaxVerticalSpeed(r.f32()?),
            (project::ARDRONE3, a::SPEED_SETTINGS, 1) => Self::SetMaxRotationSpeed(r.f32()?),
            (project::ARDRONE3, a::SPEED_SETTINGS, 2) => Self::SetHullProtection(r.u8()? != 0),
            (project::ARDRONE3, a::SPEED_SETTINGS, 4) => {
                Self::SetMaxPitchRollRotationSpeed(r.f32()?)
            }
            (project::ARDRONE3, a::MEDIA_STREAMING, 0) => Self::VideoEnable(r.u8()? != 0),
            (project::ARDRONE3, a::GPS_SETTINGS, 4) => Self::SetReturnHomeDelay(r.u16()?),
            (project::ARDRONE3, a::PILOTING_SETTINGS_STATE, 0) => {
                Self::MaxAltitudeChanged(r.range()?)
            }
            (project::ARDRONE3, a::PILOTING_SETTINGS_STATE, 1) => Self::MaxTiltChanged(r.range()?),
            (project::ARDRONE3, a::SPEED_SETTINGS_STATE, 0) => {
                Self::MaxVerticalSpeedChanged(r.range()?)
            }
            (project::ARDRONE3, a::SPEED_SETTINGS_STATE, 1) => {
                Self::MaxRotationSpeedChanged(r.range()?)
            }
            (project::ARDRONE3, a::SPEED_SETTINGS_STATE, 2) => {
                Self::HullProtectionChanged(r.u8()? != 0)
            }
            (project::ARDRONE3, a::SPEED_SETTINGS_STATE, 4) => {
                Self::MaxPitchRollRotationSpeedChanged(r.range()?)
            }
            (project::ARDRONE3, a::PILOTING_STATE, 0) => Self::FlatTrimChanged,
            (project::ARDRONE3, a::PILOTING_STATE, 1) => {
                let v = r.i32()?;
                Self::FlyingStateChanged(FlyingState::from_i32(v).ok_or(v))
            }
            (project::ARDRONE3, a::PILOTING_STATE, 3) => Self::NavigateHomeStateChanged {
                state: r.i32()?,
                reason: r.i32()?,
            },
            (project::ARDRONE3, a::PILOTING_STATE, 4) => Self::PositionChanged {
                latitude: r.f64()?,
                longitude: r.f64()?,
                altitude: r.f64()?,
            },
            (project::ARDRONE3, a::PILOTING_STATE, 5) => Self::SpeedChanged {
                speed_x: r.f32()?,
                speed_y: r.f32()?,
                speed_z: r.f32()?,
            },
            (project::ARDRONE3, a::PILOTING_STATE, 6) => Self::AttitudeChanged {
                roll: r.f32()?,
                pitch: r.f32()?,
                yaw: r.f32()?,
            },
            (project::ARDRONE3, a::PILOTING_STATE, 8) => Self::AltitudeChanged(r.f64()?),
            (project::ARDRONE3, a::PILOTING_EVENT, 0) => Self::MoveByEnd {
                dx: r.f32()?,
                dy: r.f32()?,
                dz: r.f32()?,
                dpsi: r.f32()?,
                error: r.i32()?,
            },
            (project::ARDRONE3, a::MEDIA_STREAMING_STATE, 0) => Self::VideoEnableChanged(r.i32()?),
            (project::COMMON, c::SETTINGS, 0) => Self::AllSettings,
            (project::COMMON, c::SETTINGS_STATE, 0) => Self::AllSettingsChanged,
            (project::COMMON, c::COMMON, 0) => Self::AllStates,
            (project::COMMON, c::COMMON, 1) => Self::CurrentDate(r.string()?),
            (project::COMMON, c::COMMON, 2) => Self::CurrentTime(r.string()?),
            (project::COMMON, c::COMMON_STATE, 0) => Self::AllStatesChanged,
            (project::COMMON, c::COMMON_STATE, 1) => Self::BatteryStateChanged(r.u8()?),
            (project::COMMON, c::COMMON_STATE, 7) => Self::WifiSignalChanged(r.i16()?),
            _ => Self::Unknown {
                project,
                class,
                command,
            },
        };
        Ok(m)
    }

    /// `(project, class, command)` of this message.
    pub fn key(&self) -> (u8, u8, u16) {
        use ardrone3_class as a;
        use common_class as c;
        const D: u8 = project::ARDRONE3;
        const C: u8 = project::COMMON;
        match self {
            Self::FlatTrim => (D, a::PILOTING, 0),
            Self::TakeOff => (D, a::PILOTING, 1),
            Self::Pcmd(_) => (D, a::PILOTING, 2),
            Self::Landing => (D, a::PILOTING, 3),
            Self::Emergency => (D, a::PILOTING, 4),
            Self::NavigateHome(_) => (D, a::PILOTING, 5),
            Self::MoveBy { .. } => (D, a::PILOTING, 7),
            Self::SetMaxAltitude(_) => (D, a::PILOTING_SETTINGS, 0),
            Self::SetMaxTilt(_) => (D, a::PILOTING_SETTINGS, 1),
            Self::SetMaxVerticalSpeed(_) => (D, a::SPEED_SETTINGS, 0),
            Self::SetMaxRotationSpeed(_) => (D, a::SPEED_SETTINGS, 1),
            Self::SetHullProtection(_) => (D, a::SPEED_SETTINGS, 2),
            Self::SetMaxPitchRollRotationSpeed(_) => (D, a::SPEED_SETTINGS, 4),
            Self::VideoEnable(_) => (D, a::MEDIA_STREAMING, 0),
            Self::SetReturnHomeDelay(_) => (D, a::GPS_SETTINGS, 4),
            Self::AllSettings => (C, c::SETTINGS, 0),
            Self::AllStates => (C, c::COMMON, 0),
            Self::CurrentDate(_) => (C, c::COMMON, 1),
            Self::CurrentTime(_) => (C, c::COMMON, 2),
            Self::MaxAltitudeChanged(_) => (D, a::PILOTING_SETTINGS_STATE, 0),
            Self::MaxTiltChanged(_) => (D, a::PILOTING_SETTINGS_STATE, 1),
            Self::MaxVerticalSpeedChanged(_) => (D, a::SPEED_SETTINGS_STATE, 0),
            Self::MaxRotationSpeedChanged(_) => (D, a::SPEED_SETTINGS_STATE, 1),
            Self::HullProtectionChanged(_) => (D, a::SPEED_SETTINGS_STATE, 2),
            Self::MaxPitchRollRotationSpeedChanged(_) => (D, a::SPEED_SETTINGS_STATE, 4),
            Self::FlatTrimChanged => (D, a::PILOTING_STATE, 0),
            Self::FlyingStateChanged(_) => (D, a::PILOTING_STATE, 1),
            Self::NavigateHomeStateChanged { .. } => (D, a::PILOTING_STATE, 3),
            Self::PositionChanged { .. } => (D, a::PILOTING_STATE, 4),
            Self::SpeedChanged { .. } => (D, a::PILOTING_STATE, 5),
            Self::AttitudeChanged { .. } => (D, a::PILOTING_STATE, 6),
            Self::AltitudeChanged(_) => (D, a::PILOTING_STATE, 8),
            Self::MoveByEnd { .. } => (D, a::PILOTING_EVENT, 0),
            Self::VideoEnableChanged(_) => (D, a::MEDIA_STREAMING_STATE, 0),
            Self::AllSettingsChanged => (C, c::SETTINGS_STATE, 0),
            Self::AllStatesChanged => (C, c::COMMON_STATE, 0),
            Self::BatteryStateChanged(_) => (C, c::COMMON_STATE, 1),
            Self::WifiSignalChanged(_) => (C, c::COMMON_STATE, 7),
            Self::Unknown {
                project,
                class,
                command,
            } => (*project, *class, *command),
        }
    }

    /// Appends the payload (header and arguments) to `out`.
    ///
    /// Strings longer than [`MAX_STRING_LEN`] are cut at a character boundary so the peer
    /// can decode them; [`Message::Unknown`] encodes as its header alone.
    pub fn encode(&self, out: &mut Vec<u8>) {
        let (p, c, cmd) = self.key();
        out.push(p);
        out.push(c);
        out.extend_from_slice(&cmd.to_le_bytes());
        let f32s = |out: &mut Vec<u8>, vs: &[f32]| {
            for v in vs {
                out.extend_from_slice(&v.to_le_bytes());
            }
        };
        match self {
            Self::FlatTrim
            | Self::TakeOff
            | Self::Landing
            | Self::Emergency
            | Self::AllSettings
            | Self::AllStates
            | Self::FlatTrimChanged
            | Self::AllSettingsChanged
            | Self::AllStatesChanged
            | Self::Unknown { .. } => {}
            Self::Pcmd(p) => {
                out.extend_from_slice(&[
                    p.flag,
                    p.roll as u8,
                    p.pitch as u8,
                    p.yaw as u8,
                    p.gaz as u8,
                ]);
                out.extend_from_slice(&p.timestamp_and_seq.to_le_bytes());
            }
            Self::NavigateHome(b)
            | Self::SetHullProtection(b)
            | Self::VideoEnable(b)
            | Self::HullProtectionChanged(b) => out.push(u8::from(*b)),
            Self::MoveBy { dx, dy, dz, dpsi } => f32s(out, &[*dx, *dy, *dz, *dpsi]),
            Self::SetMaxAltitude(v)
            | Self::SetMaxTilt(v)
            | Self::SetMaxVerticalSpeed(v)
            | Self::SetMaxRotationSpeed(v)
            | Self::SetMaxPitchRollRotationSpeed(v) => f32s(out, &[*v]),
            Self::SetReturnHomeDelay(v) => out.extend_from_slice(&v.to_le_bytes()),
            Self::CurrentDate(s) | Self::CurrentTime(s) => {
                let mut end = s.len().min(MAX_STRING_LEN);
                while !s.is_char_boundary(end) {
                    end -= 1;
                }
                // An interior NUL would end the string early on the peer: stop there.
                let bytes = &s.as_bytes()[..end];
                let bytes = &bytes[..bytes.iter().position(|&b| b == 0).unwrap_or(end)];
                out.extend_from_slice(bytes);
                out.push(0);
            }
            Self::MaxAltitudeChanged(r)
            | Self::MaxTiltChanged(r)
            | Self::MaxVerticalSpeedChanged(r)
            | Self::MaxRotationSpeedChanged(r)
            | Self::MaxPitchRollRotationSpeedChanged(r) => f32s(out, &[r.current, r.min, r.max]),
            Self::FlyingStateChanged(s) => {
                let v = match s {
                    Ok(s) => *s as i32,
                    Err(raw) => *raw,
                };
                out.extend_from_slice(&v.to_le_bytes());
            }
            Self::NavigateHomeStateChanged { state, reason } => {
                out.extend_from_slice(&state.to_le_bytes());
                out.extend_from_slice(&reason.to_le_bytes());
            }
            Self::PositionChanged {
                latitude,
                longitude,
                altitude,
            } => {
                for v in [latitude, longitude, altitude] {
                    out.extend_from_slice(&v.to_le_bytes());
                }
            }
            Self::SpeedChanged {
                speed_x,
                speed_y,
                speed_z,
            } => f32s(out, &[*speed_x, *speed_y, *speed_z]),
            Self::AttitudeChanged { roll, pitch, yaw } => f32s(out, &[*roll, *pitch, *yaw]),
            Self::AltitudeChanged(v) => out.extend_from_slice(&v.to_le_bytes()),
            Self::MoveByEnd {
                dx,
                dy,
                dz,
                dpsi,
                error,
            } => {
                f32s(out, &[*dx, *dy, *dz, *dpsi]);
                out.extend_from_slice(&error.to_le_bytes());
            }
            Self::VideoEnableChanged(v) => out.extend_from_slice(&v.to_le_bytes()),
            Self::BatteryStateChanged(v) => out.push(*v),
            Self::WifiSignalChanged(v) => out.extend_from_slice(&v.to_le_bytes()),
        }
    }

    /// The payload as a new vector.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut v = Vec::with_capacity(16);
        self.encode(&mut v);
        v
    }

    /// The buffer the sender puts this message on (from the ARSDK XML): PCMD on the
    /// non-ack buffer 10, Emergency on 12, other commands on the ack buffer 11; the
    /// frequent states (position, speed, attitude, altitude, battery) on navdata 127,
    /// other states on the event buffer 126.
    pub fn default_buffer(&self) -> u8 {
        match self {
            Self::Pcmd(_) => buffer::C2D_NONACK,
            Self::Emergency => buffer::C2D_EMERGENCY,
            Self::PositionChanged { .. }
            | Self::SpeedChanged { .. }
            | Self::AttitudeChanged { .. }
            | Self::AltitudeChanged(_)
            | Self::BatteryStateChanged(_)
            | Self::WifiSignalChanged(_) => buffer::D2C_NAVDATA,
            m if m.is_state() => buffer::D2C_EVENT,
            _ => buffer::C2D_ACK,
        }
    }

    /// True for drone-to-controller states and events, false for commands.
    pub fn is_state(&self) -> bool {
        let (p, c, _) = self.key();
        match p {
            project::ARDRONE3 => matches!(
                c,
                ardrone3_class::PILOTING_STATE
                    | ardrone3_class::PILOTING_SETTINGS_STATE
                    | ardrone3_class::SPEED_SETTINGS_STATE
                    | ardrone3_class::MEDIA_STREAMING_STATE
                    | ardrone3_class::PILOTING_EVENT
                    | 24 // GPSSettingsState
            ),
            project::COMMON => {
                matches!(c, common_class::SETTINGS_STATE | common_class::COMMON_STATE)
            }
            _ => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_commands_are_kept_as_unknown() {
        assert_eq!(
            Message::decode(&[1, 25, 3, 0, 9, 9, 9]),
            Ok(Message::Unknown {
                project: 1,
                class: 25,
                command: 3
            })
        );
    }

    #[test]
    fn truncated_arguments_are_an_error() {
        assert_eq!(
            Message::decode(&[1, 0, 2, 0, 1, 0, 0]),
            Err(MessageDecodeError::Truncated {
                project: 1,
                class: 0,
                command: 2,
                needed: 1,
                available: 0
            })
        );
        assert_eq!(
            Message::decode(&[1, 0]),
            Err(MessageDecodeError::TooShort { len: 2 })
        );
    }

    #[test]
    fn strings_are_bounded_and_checked() {
        let mut p = vec![0, 4, 1, 0];
        p.extend(std::iter::repeat_n(b'a', MAX_STRING_LEN + 5));
        p.push(0);
        assert!(matches!(
            Message::decode(&p),
            Err(MessageDecodeError::BadString { .. })
        ));
        let p = [0, 4, 2, 0, 0xff, 0xfe, 0];
        assert!(matches!(
            Message::decode(&p),
            Err(MessageDecodeError::BadString { .. })
        ));
        let long = Message::CurrentDate("é".repeat(200));
        match Message::decode(&long.to_bytes()).unwrap() {
            Message::CurrentDate(s) => assert!(s.len() <= MAX_STRING_LEN && s.starts_with('é')),
            other => panic!("{other:?}"),
        }
    }
}
