//! The Bebop emulator as the demo's vehicle: its command line and the servo's link to it.
use super::*;

/// The Bebop link settings of the emulator demo, built into the binary.
pub(super) const EMULATOR_CONFIG: &str = include_str!("../../../servo/config/demo_bebop_emu.toml");

/// How long the emulator may take to print its ready line.
pub(super) const EMULATOR_READY_TIMEOUT: Duration = Duration::from_secs(10);

/// `[link]` of [`EMULATOR_CONFIG`] pointed at an emulator on `127.0.0.1:tcp_port`,
/// climbing after take-off to the scenario's start altitude (`start_altitude_m` above the
/// ground, where the scenario's first view of the car is; none below 0.5 m), hovering on
/// exit, PCMDs also on new set-points when asked.
pub(super) fn emulator_link(
    tcp_port: u16,
    pcmd_on_new_setpoint: bool,
    start_altitude_m: f64,
) -> Result<LinkToml, DemoError> {
    let mut link = ConfigFile::from_toml_str(EMULATOR_CONFIG, "the built-in emulator config")?.link;
    if let Some(b) = link.bebop.as_mut() {
        b.arsdk.drone = ([127, 0, 0, 1], tcp_port).into();
        b.arsdk.d2c_port = 0;
        b.arsdk.pcmd_on_new_setpoint = pcmd_on_new_setpoint;
        b.on_exit = crossvs_config::servo_config::ExitAction::Hover;
        b.climb_to_m = (start_altitude_m >= 0.5).then_some(start_altitude_m);
    }
    Ok(link)
}

/// The command line of `crossvs-bebop-emu` for a scenario: on free ports on 127.0.0.1,
/// on the ground below the scenario vehicle's start with its heading, on iceoryx2,
/// publishing its true pose on `ground_truth_service`. Callers add their logs.
pub fn emulator_command(binary: &Path, scenario: &Scenario, ground_truth_service: &str) -> Command {
    let mut c = Command::new(binary);
    c.args(["--bind", "127.0.0.1", "--tcp-port", "0", "--c2d-port", "0"]);
    vehicle_args(&mut c, scenario, ground_truth_service);
    c
}

/// The arguments both emulators take for the simulated vehicle
/// (`crossvs_bebop::emu_args::VehicleArgs`): on the ground below the scenario vehicle's
/// start with its heading, publishing its true pose on `ground_truth_service`.
pub(super) fn vehicle_args(c: &mut Command, scenario: &Scenario, ground_truth_service: &str) {
    let start = scenario.vehicle.state(0);
    let body = body_pose(&start.position_m, &start.orientation_wxyz);
    let yaw_deg = firmware_core::geometry::yaw_of_x_axis(&body.rotation).to_degrees();
    c.arg("--start")
        .arg(start.position_m[0].to_string())
        .arg(start.position_m[1].to_string())
        .arg("0")
        .arg("--start-yaw-deg")
        .arg(yaw_deg.to_string())
        .arg("--iceoryx2")
        .arg("--ground-truth-service")
        .arg(ground_truth_service);
}

/// Starts the emulator where the scenario's vehicle starts (on the ground below it, same
/// heading), publishing its true pose on the run's ground-truth service; returns it with
/// its TCP handshake port (read from its ready line, `tcp=<port>`, in its log).
pub(super) fn start_emulator(
    binary: &Path,
    scenario: &Scenario,
    ground_truth_service: &str,
    out: &Path,
) -> Result<(ManagedChild, u16), DemoError> {
    let mut c = emulator_command(binary, scenario, ground_truth_service);
    c.arg("--pose-log").arg(out.join("emulator_pose.csv"));
    spawn_until_port("crossvs-bebop-emu", c, &out.join("emulator.log"), "tcp=")
}

/// Spawns the emulator `name` logging to `log` and waits for its ready line, the word
/// `<key><port>` (`tcp=`, `udp=`), in that log; returns it with the port. Fails when it
/// exits first or says nothing within [`EMULATOR_READY_TIMEOUT`].
pub(super) fn spawn_until_port(
    name: &str,
    command: Command,
    log: &Path,
    key: &str,
) -> Result<(ManagedChild, u16), DemoError> {
    let mut child = ManagedChild::spawn(name, command, log)?;
    let t0 = Instant::now();
    while t0.elapsed() < EMULATOR_READY_TIMEOUT {
        let text = std::fs::read_to_string(log).unwrap_or_default();
        let port = text
            .split_whitespace()
            .find_map(|w| w.strip_prefix(key))
            .and_then(|p| p.parse().ok());
        if let Some(port) = port {
            return Ok((child, port));
        }
        if let Some(status) = child.exited() {
            return Err(child.failure(name, status));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Err(DemoError::EmulatorNotReady(EMULATOR_READY_TIMEOUT))
}
