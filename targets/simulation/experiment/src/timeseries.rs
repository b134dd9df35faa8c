//! `timeseries.csv`: one row per tick, the servo's record beside the simulator's truth.

use std::fmt::Write as _;

use firmware_core::alignment::AlignmentMethod;
use firmware_core::geometry::Pose;
use firmware_core::nalgebra::Vector3;
use firmware_core::servo::{Guidance, HoldReason, ServoState};

use crate::result::code_name;
use crate::tick::RunTick;

/// Header of `timeseries.csv`.
pub const CSV_HEADER: &str = "tick,time_s,state,hold_reason,hold,\
cam_x_m,cam_y_m,cam_z_m,cam_qw,cam_qx,cam_qy,cam_qz,\
est_x_m,est_y_m,est_z_m,est_qw,est_qx,est_qy,est_qz,\
est_desired_x_m,est_desired_y_m,est_desired_z_m,\
cmd_frame,cmd_vx,cmd_vy,cmd_vz,cmd_wx,cmd_wy,cmd_wz,\
position_error_m,rotation_error_deg,yaw_error_deg,keypoint_error_px,\
est_position_error_m,est_rotation_error_deg,est_yaw_error_deg,\
keypoints_detected,keypoints_used,map_points,reprojection_rms_px,map_error_m,keyframes,\
alignment,alignment_uncertainty,guidance,est_filtered_position_error_m,est_position_error_spread_m,\
est_standoff_distance_m,standoff_radius_m";

fn push_pose(s: &mut String, p: Option<&Pose>) {
    match p {
        Some(p) => {
            let t = p.translation.vector;
            let q = p.rotation.into_inner();
            for v in [t.x, t.y, t.z, q.w, q.i, q.j, q.k] {
                let _ = write!(s, ",{}", num(v));
            }
        }
        None => s.push_str(",,,,,,,"),
    }
}

/// A number for the CSV: shortest exact decimal, scientific for tiny and huge magnitudes.
fn num(v: f64) -> String {
    let a = v.abs();
    if a != 0.0 && !(1e-4..1e15).contains(&a) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

fn opt(v: f64) -> String {
    if v.is_finite() {
        num(v)
    } else {
        String::new()
    }
}

/// The time series as CSV ([`CSV_HEADER`], one row per tick; empty cells where unknown).
pub fn to_csv(records: &[RunTick]) -> String {
    let mut s = String::with_capacity(records.len() * 400);
    s.push_str(CSV_HEADER);
    s.push('\n');
    let deg = 180.0 / std::f64::consts::PI;
    for r in records {
        let o = r.outputs();
        let _ = write!(
            s,
            "{},{},{},{},{}",
            r.record.tick,
            r.time_s,
            code_name(ServoState::from_code(o.state), o.state),
            code_name(HoldReason::from_code(o.hold_reason), o.hold_reason),
            o.command.hold
        );
        push_pose(&mut s, Some(&r.world_from_camera));
        push_pose(&mut s, r.estimated_world_from_camera().as_ref());
        match r.estimated_world_from_desired() {
            Some(p) => {
                let t: Vector3<f64> = p.translation.vector;
                let _ = write!(s, ",{},{},{}", num(t.x), num(t.y), num(t.z));
            }
            None => s.push_str(",,,"),
        }
        let c = &o.command;
        let _ = write!(s, ",{:?}", c.frame);
        for v in c.linear_m_s.iter().chain(c.angular_rad_s.iter()) {
            let _ = write!(s, ",{}", num(*v));
        }
        let e = &r.errors;
        let _ = write!(
            s,
            ",{},{},{},{},{},{},{}",
            num(e.position_m),
            num(e.rotation_deg),
            num(e.yaw_deg),
            opt(e.keypoint_px),
            opt(o.position_error_m),
            opt(o.rotation_error_rad * deg),
            opt(o.yaw_error_rad * deg)
        );
        let _ = write!(
            s,
            ",{},{},{},{},{},{}",
            r.keypoints_detected(),
            o.keypoints_used,
            o.map_points,
            opt(o.reprojection_rms_px),
            opt(r.map_error_m),
            r.keyframes
        );
        let _ = writeln!(
            s,
            ",{},{},{},{},{},{},{}",
            AlignmentMethod::from_code(o.alignment).map_or(String::new(), |a| format!("{a:?}")),
            opt(o.alignment_uncertainty),
            code_name(Guidance::from_code(o.guidance), o.guidance),
            opt(o.filtered_position_error_m),
            opt(o.position_error_spread_m),
            opt(o.standoff_distance_m),
            opt(o.standoff_radius_m)
        );
    }
    s
}
