//! The MAVLink emulator as the demo's vehicle: `crossvs-mavlink-emu` (an emulated PX4, or
//! ArduPilot) on the Bebop emulator's flight model, and the servo's MAVLink link to it.
use super::*;

/// The MAVLink link settings of the emulator demo, built into the binary.
pub(super) const MAVLINK_EMULATOR_CONFIG: &str =
    include_str!("../../../servo/config/demo_mavlink_emu.toml");

/// Which autopilot `crossvs-mavlink-emu` behaves as.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum EmulatedAutopilot {
    /// PX4: take-off in AUTO.TAKEOFF, then OFFBOARD after a set-point stream.
    #[default]
    Px4,
    /// ArduCopter: GUIDED, take-off, velocity set-points.
    ArduPilot,
}

impl EmulatedAutopilot {
    /// Its `--autopilot` value.
    pub fn arg(self) -> &'static str {
        match self {
            Self::Px4 => "px4",
            Self::ArduPilot => "ardupilot",
        }
    }
}

/// `crossvs-mavlink-emu` as the demo's vehicle.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct MavlinkEmulator {
    /// The binary (built with its `iceoryx2` feature).
    pub binary: PathBuf,
    /// Which autopilot it behaves as.
    pub autopilot: EmulatedAutopilot,
}

/// `[link]` of [`MAVLINK_EMULATOR_CONFIG`] pointed at an emulator on `127.0.0.1:udp_port`,
/// for `autopilot`, climbing after take-off to the scenario's start altitude (none below
/// 0.5 m), hovering on exit (PX4 Hold, ArduPilot GUIDED at zero velocity) so that the final
/// pose is the one the servo reached.
pub(super) fn mavlink_emulator_link(
    udp_port: u16,
    autopilot: EmulatedAutopilot,
    start_altitude_m: f64,
) -> Result<LinkToml, DemoError> {
    let mut link = ConfigFile::from_toml_str(
        MAVLINK_EMULATOR_CONFIG,
        "the built-in MAVLink emulator config",
    )?
    .link;
    if let Some(m) = link.mavlink.as_mut() {
        m.connection = format!("udpout:127.0.0.1:{udp_port}");
        m.autopilot = match autopilot {
            EmulatedAutopilot::Px4 => crossvs_config::mavlink::AutopilotKind::Px4,
            EmulatedAutopilot::ArduPilot => crossvs_config::mavlink::AutopilotKind::Ardupilot,
        };
        m.on_exit = crossvs_config::servo_config::ExitAction::Hover;
        m.climb_to_m = (start_altitude_m >= 0.5).then_some(start_altitude_m);
    }
    Ok(link)
}

/// The command line of `crossvs-mavlink-emu` for a scenario: on a free UDP port on
/// 127.0.0.1, on the ground below the scenario vehicle's start with its heading, publishing
/// its true pose on `ground_truth_service`. Callers add their logs.
pub fn mavlink_emulator_command(
    emulator: &MavlinkEmulator,
    scenario: &Scenario,
    ground_truth_service: &str,
) -> Command {
    let mut c = Command::new(&emulator.binary);
    c.args([
        "--bind",
        "127.0.0.1",
        "--port",
        "0",
        "--autopilot",
        emulator.autopilot.arg(),
    ]);
    vehicle_args(&mut c, scenario, ground_truth_service);
    c
}

/// Starts the MAVLink emulator where the scenario's vehicle starts, publishing its true
/// pose on the run's ground-truth service and writing its truth log
/// (`emulator_truth.jsonl`); returns it with its UDP port (read from its ready line,
/// `udp=<port>`, in its log).
pub(super) fn start_mavlink_emulator(
    emulator: &MavlinkEmulator,
    scenario: &Scenario,
    ground_truth_service: &str,
    out: &Path,
) -> Result<(ManagedChild, u16), DemoError> {
    let mut c = mavlink_emulator_command(emulator, scenario, ground_truth_service);
    c.arg("--truth-log").arg(out.join("emulator_truth.jsonl"));
    spawn_until_port("crossvs-mavlink-emu", c, &out.join("emulator.log"), "udp=")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mavlink_emulator_link_is_the_built_in_config_pointed_at_the_emulator() {
        let link = mavlink_emulator_link(14_777, EmulatedAutopilot::ArduPilot, 2.0).unwrap();
        assert_eq!(link.kind, LinkKind::Mavlink);
        let m = link.mavlink.unwrap();
        assert_eq!(m.connection, "udpout:127.0.0.1:14777");
        assert_eq!(
            m.autopilot,
            crossvs_config::mavlink::AutopilotKind::Ardupilot
        );
        assert_eq!(m.climb_to_m, Some(2.0));
        assert_eq!(m.on_exit, crossvs_config::servo_config::ExitAction::Hover);
        assert!(m.take_off);
        let low = mavlink_emulator_link(14_777, EmulatedAutopilot::Px4, 0.2).unwrap();
        let m = low.mavlink.unwrap();
        assert_eq!(m.climb_to_m, None);
        assert_eq!(m.autopilot, crossvs_config::mavlink::AutopilotKind::Px4);
        // It resolves: the state timeout, the connection, the limits.
        m.resolve("link.mavlink", 200_000_000).unwrap();
    }
}
