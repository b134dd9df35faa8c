//! What the fuzz targets share: the fixed servo configuration, a vehicle link that hands the
//! core whatever state the input holds, the byte format of a tick sequence, and a fixed
//! flight-log header. `examples/make_seeds.rs` writes the seed corpora with the same code.

use std::path::Path;
use std::sync::OnceLock;

use crossvs_config::servo_config::{ConfigFile, Resolved};
use crossvs_servo::flightlog::LogHeader;
use crossvs_servo_host::build_servo;
use crossvs_servo_host::{LinkError, VehicleLink};
use firmware_core::servo::Servo;
use shm_schemas::{KeypointFrame, VehicleState, VelocityCommand};

/// The configuration every target that runs the core uses: the repository's simulated
/// 4-DOF quadcopter (built-in source car, desired view given as a pose: no file is read).
pub const FIXED_CONFIG_TOML: &str = include_str!("../../targets/processes/servo/config/sim_4dof.toml");

/// [`FIXED_CONFIG_TOML`], resolved once.
pub fn fixed_config() -> &'static Resolved {
    static CONFIG: OnceLock<Resolved> = OnceLock::new();
    CONFIG.get_or_init(|| {
        ConfigFile::from_toml_str(FIXED_CONFIG_TOML, "sim_4dof.toml")
            .and_then(|f| f.resolve(Path::new(".")))
            .unwrap_or_else(|e| panic!("the fixed fuzz configuration must resolve: {e}"))
    })
}

/// A fresh core for [`fixed_config`] (built once, cloned per input, so that every input
/// starts from the same state and a crash reproduces from its input alone).
pub fn fresh_servo() -> Box<Servo> {
    static SERVO: OnceLock<Box<Servo>> = OnceLock::new();
    SERVO
        .get_or_init(|| {
            build_servo(fixed_config())
                .unwrap_or_else(|e| panic!("the fixed fuzz configuration must build: {e}"))
        })
        .clone()
}

/// A vehicle link whose odometry is whatever the input says; it checks every command the
/// host sends against what a vehicle must be able to rely on.
pub struct FixedLink {
    /// The state `state()` returns.
    pub vehicle: VehicleState,
    /// Largest linear speed the configuration allows, m/s.
    pub max_linear_m_s: f64,
    /// Largest angular speed the configuration allows, rad/s.
    pub max_angular_rad_s: f64,
    /// Commands sent.
    pub sent: u64,
}

impl FixedLink {
    /// A link for the fixed configuration's limits.
    pub fn new(config: &Resolved) -> Self {
        Self {
            vehicle: VehicleState::default(),
            max_linear_m_s: config.servo.limits.max_linear_m_s,
            max_angular_rad_s: config.servo.limits.max_angular_rad_s,
            sent: 0,
        }
    }
}

fn norm(v: &[f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

impl VehicleLink for FixedLink {
    fn state(&mut self, _now_ns: u64) -> Result<VehicleState, LinkError> {
        Ok(self.vehicle)
    }

    fn send(&mut self, command: &VelocityCommand) -> Result<(), LinkError> {
        // The core's promises: a command a vehicle can decode, finite, within the limits.
        assert_eq!(command.validate(), Ok(()), "{command:?}");
        assert!(
            norm(&command.linear_m_s) <= self.max_linear_m_s * (1.0 + 1e-9) + 1e-12,
            "linear speed beyond the limit: {command:?}"
        );
        assert!(
            norm(&command.angular_rad_s) <= self.max_angular_rad_s * (1.0 + 1e-9) + 1e-12,
            "angular speed beyond the limit: {command:?}"
        );
        self.sent += 1;
        Ok(())
    }

    fn hold(&mut self, _now_ns: u64) -> Result<(), LinkError> {
        Ok(())
    }
}

/// One tick of a `shm_tick` input.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Step {
    /// Time since the previous tick, microseconds.
    pub dt_us: u32,
    /// Stamp the frame and the state with the tick's time (a live publisher), instead of
    /// the times their bytes hold.
    pub restamp: bool,
    /// A sample received on `crossvs/keypoints` before this tick, raw bytes.
    pub frame: Option<KeypointFrame>,
    /// A new vehicle state (else the previous one stays), raw bytes.
    pub vehicle: Option<VehicleState>,
}

const STEP_FRAME: u8 = 1;
const STEP_VEHICLE: u8 = 2;
const STEP_RESTAMP: u8 = 4;

/// Bytes of a [`KeypointFrame`] sample.
pub const FRAME_BYTES: usize = std::mem::size_of::<KeypointFrame>();
/// Bytes of a [`VehicleState`] sample.
pub const VEHICLE_BYTES: usize = std::mem::size_of::<VehicleState>();

/// Splits an input into steps: `u8 flags, u32 dt_us (LE)`, then the frame's bytes when
/// `flags & 1`, the vehicle state's when `flags & 2` (`flags & 4`: restamp; other bits
/// are ignored). A step cut short ends the input. The samples are read as shared memory holds them (any bit
/// pattern is a value: the types are `bytemuck::Pod`).
pub fn parse_steps(mut data: &[u8]) -> Vec<Step> {
    let mut steps = Vec::new();
    while let Some((&flags, rest)) = data.split_first() {
        let Some((dt, rest)) = rest.split_first_chunk::<4>() else {
            break;
        };
        let mut rest = rest;
        let mut take = |n: usize| -> Option<&[u8]> {
            let (head, tail) = rest.split_at_checked(n)?;
            rest = tail;
            Some(head)
        };
        let frame = if flags & STEP_FRAME != 0 {
            match take(FRAME_BYTES) {
                Some(b) => Some(bytemuck::pod_read_unaligned::<KeypointFrame>(b)),
                None => break,
            }
        } else {
            None
        };
        let vehicle = if flags & STEP_VEHICLE != 0 {
            match take(VEHICLE_BYTES) {
                Some(b) => Some(bytemuck::pod_read_unaligned::<VehicleState>(b)),
                None => break,
            }
        } else {
            None
        };
        steps.push(Step {
            dt_us: u32::from_le_bytes(*dt),
            restamp: flags & STEP_RESTAMP != 0,
            frame,
            vehicle,
        });
        data = rest;
    }
    steps
}

/// The bytes [`parse_steps`] reads back as `steps`.
pub fn encode_steps(steps: &[Step]) -> Vec<u8> {
    let mut out = Vec::new();
    for s in steps {
        let flags = (u8::from(s.frame.is_some()) * STEP_FRAME)
            | (u8::from(s.vehicle.is_some()) * STEP_VEHICLE)
            | (u8::from(s.restamp) * STEP_RESTAMP);
        out.push(flags);
        out.extend_from_slice(&s.dt_us.to_le_bytes());
        if let Some(f) = &s.frame {
            out.extend_from_slice(bytemuck::bytes_of(f));
        }
        if let Some(v) = &s.vehicle {
            out.extend_from_slice(bytemuck::bytes_of(v));
        }
    }
    out
}

/// Start of a `shm_tick` input's clock, ns (1 s: capture times before it stay positive).
pub const START_NS: u64 = 1_000_000_000;

/// A flight-log header for [`fixed_config`] with a short config text (keeps seeds small).
pub fn fixed_header() -> LogHeader {
    let c = fixed_config();
    LogHeader::new(
        "rate_hz = 50.0\n".into(),
        "fuzz.toml".into(),
        c.source_model,
        c.desired.source_from_camera,
    )
}
