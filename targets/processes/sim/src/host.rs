//! The simulator hosting the servo: the servo's own loop (`crossvs_servo::run`) with the
//! simulated vehicle in the same process (`crossvs-sim servo`), and the simulated vehicle
//! as its own process over iceoryx2 (`crossvs-sim vehicle`, for `link.kind =
//! "sim_process"`, flown by `crossvs-servo run`).

use crossvs_clock::Clock;
use crossvs_config::servo_config::Resolved;
use crossvs_servo::ipc::IpcError;
use crossvs_servo::rate::RateLoop;
use crossvs_servo::run::{run_with_link, RunError, RunOptions, RunSummary};
use crossvs_servo::signals;
use crossvs_servo_host::VehicleLink;

use crossvs_experiment::link::SimLink;

/// `crossvs-sim servo`: the servo loop of a `link.kind = "sim"` config with its simulated
/// vehicle in this process, on `clock`.
pub fn run_servo(
    config: &Resolved,
    options: &RunOptions,
    clock: &dyn Clock,
) -> Result<RunSummary, RunError> {
    let sim = config.sim_link.ok_or(RunError::NoLink)?;
    let mut link = SimLink::new(&sim, config.servo.mode, config.servo.body_from_camera);
    run_with_link(config, options, &mut link, clock)
}

/// `crossvs-sim vehicle`: the simulated vehicle of the config (`[link.sim]`) as its
/// own process. At `rate_hz` it applies the latest VelocityCommand from
/// `<prefix>/velocity_command`, integrates, and publishes VehicleState on
/// `<prefix>/vehicle_state` and the true pose on `<prefix>/sim/ground_truth`; it stops
/// by itself when commands stop (`command_timeout_s`). Runs until SIGINT/SIGTERM; returns
/// the number of commands the vehicle refused.
pub fn run_vehicle(
    config: &Resolved,
    node_name: &str,
    rate_hz: f64,
    clock: &dyn Clock,
) -> Result<u64, RunError> {
    use crossvs_servo::ipc::{create_node, publisher, send, subscriber};
    use shm_schemas::{GroundTruthPose, VehicleState, VelocityCommand};
    let sim = config.sim_link.ok_or(RunError::NoLink)?;
    let mut link = SimLink::new(&sim, config.servo.mode, config.servo.body_from_camera);
    let node = create_node(node_name)?;
    let commands = subscriber::<VelocityCommand>(&node, &config.services.velocity_command)?;
    let states = publisher::<VehicleState>(&node, &config.services.vehicle_state)?;
    let truth = publisher::<GroundTruthPose>(&node, &config.services.ground_truth)?;
    let mut rate = RateLoop::at_rate(rate_hz).map_err(|e| {
        RunError::Ipc(IpcError::Setup {
            what: "vehicle rate".into(),
            message: e.to_string(),
        })
    })?;
    let mut refused = 0u64;
    while !signals::stop_requested() {
        rate.wait_on(clock);
        let mut latest = None;
        while let Ok(Some(c)) = commands.receive() {
            latest = Some(*c.payload());
        }
        let now = clock.now_ns();
        // Integrate up to now under the previous command, then take the new one.
        let state = link.state(now);
        if let Some(c) = latest {
            if link.send(&c).is_err() {
                refused += 1;
            }
        }
        if let Ok(s) = state {
            send(&states, &s);
        }
        if let Some(g) = link.ground_truth() {
            send(&truth, &g);
        }
    }
    Ok(refused)
}
