//! The servo config equivalent to a scenario (`crossvs-sim config-from-scenario`, and the
//! config the multi-process demo writes): the scenario's camera, mount, `[servo]` section
//! (the same table, unchanged), source car, desired view and the simulated vehicle's
//! initial state.

use std::path::Path;

use crossvs_config::camera::{IntrinsicsToml, MountToml};
use crossvs_config::realtime::RealtimeOptions;
use crossvs_config::servo_config::{
    ConfigFile, ControlToml, DesiredToml, IpcToml, LinkKind, LinkToml, LogToml, SimLinkToml,
    SourceToml,
};
use crossvs_config::view::ViewToml;
use firmware_core::geometry::Pose;

use crossvs_world::scenario::{Scenario, ScenarioFile};
use crossvs_world::vehicle::Vehicle;

fn pose_parts(p: &Pose) -> ([f64; 3], [f64; 4]) {
    let t = p.translation.vector;
    let q = p.rotation.into_inner();
    ([t.x, t.y, t.z], [q.w, q.i, q.j, q.k])
}

/// The servo config equivalent to a scenario (camera, mount, gains, limits, thresholds,
/// source car, desired view, the simulated vehicle's initial state).
pub fn config_from_scenario(
    file: &ScenarioFile,
    scenario: &Scenario,
    scenario_dir: &Path,
    prefix: &str,
    rate_hz: Option<f64>,
) -> ConfigFile {
    let s = &scenario.servo;
    let k = &s.intrinsics;
    let d = &k.distortion;
    let (offset, mount_q) = pose_parts(&s.body_from_camera);
    let source_car = if file.source.car.contains('/') || file.source.car.ends_with(".toml") {
        scenario_dir.join(&file.source.car).display().to_string()
    } else {
        file.source.car.clone()
    };
    let (dp, dq) = pose_parts(&scenario.source_from_desired_camera);
    let initial = scenario.vehicle.state(0);
    let time_constant_s = match &scenario.vehicle {
        Vehicle::Quad(q) => q.time_constant_s,
        Vehicle::Free(_) => 0.0,
    };
    ConfigFile {
        rate_hz: rate_hz.unwrap_or(file.tick_rate_hz),
        duration_s: 0.0,
        realtime: RealtimeOptions::default(),
        ipc: IpcToml {
            prefix: prefix.to_string(),
        },
        camera: IntrinsicsToml {
            preset: None,
            fx: Some(k.fx),
            fy: Some(k.fy),
            cx: Some(k.cx),
            cy: Some(k.cy),
            width_px: Some(k.width_px),
            height_px: Some(k.height_px),
            distortion: Some([d.k1, d.k2, d.p1, d.p2, d.k3]),
        },
        mount: MountToml {
            forward_tilt_deg: None,
            orientation_wxyz: Some(mount_q),
            offset_m: offset,
        },
        control: ControlToml { mode: file.mode },
        // The scenario's own [servo] section, unchanged: both files resolve it alike.
        servo: file.servo.clone(),
        source: SourceToml { car: source_car },
        desired: DesiredToml {
            keypoints: None,
            view: Some(ViewToml {
                position_m: Some(dp),
                orientation_wxyz: Some(dq),
                ..ViewToml::default()
            }),
        },
        link: LinkToml {
            kind: LinkKind::Sim,
            sim: Some(SimLinkToml {
                initial_position_m: initial.position_m,
                initial_orientation_wxyz: initial.orientation_wxyz,
                time_constant_s,
                command_timeout_s: 0.5,
            }),
            bebop: None,
            mavlink: None,
            state_timeout_s: None,
        },
        log: LogToml::default(),
    }
}
