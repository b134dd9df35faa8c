//! The core's outputs flattened as the flight log holds them (as `crossvs-servo` flattens
//! them when it writes a record), and the first field whose bits differ.

use firmware_core::geometry::Pose;
use firmware_core::servo::TickOutput;

use crate::ticks::Outputs;

fn pose_array(p: &Pose) -> [f64; 7] {
    let t = p.translation.vector;
    let q = p.rotation.into_inner();
    [t.x, t.y, t.z, q.w, q.i, q.j, q.k]
}

/// A tick's outputs in the log's terms.
pub fn flatten(out: &TickOutput) -> Outputs {
    let s = &out.status;
    Outputs {
        command: out.command,
        state: s.state as u32,
        hold_reason: s.hold_reason as u32,
        processed_frame: s.processed_frame.unwrap_or(u64::MAX),
        keypoints_used: s.keypoints_used,
        map_points: s.map_points,
        alignment: s.alignment.map_or(0, |a| a as u32),
        pose_flags: u32::from(s.world_from_camera.is_some())
            | u32::from(s.world_from_desired_camera.is_some()) << 1,
        world_from_camera: s.world_from_camera.as_ref().map_or([0.0; 7], pose_array),
        world_from_desired: s
            .world_from_desired_camera
            .as_ref()
            .map_or([0.0; 7], pose_array),
        errors: [
            s.position_error_m,
            s.rotation_error_rad,
            s.yaw_error_rad,
            s.reprojection_rms_px,
        ],
        counters: [s.frames_rejected, s.stale_ticks, s.tracking_failures],
    }
}

/// Where two outputs first differ: the field's name (an index into an array field) and
/// both bit patterns, logged then replayed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Difference {
    /// Field name.
    pub field: &'static str,
    /// Index into an array field (0 for a scalar).
    pub index: usize,
    /// The logged bits.
    pub logged: u64,
    /// The replayed bits.
    pub replayed: u64,
}

/// The first field whose bits differ, in the log's field order.
pub fn first_difference(logged: &Outputs, replayed: &Outputs) -> Option<Difference> {
    let (a, b) = (logged, replayed);
    let f = |v: &[f64]| -> [u64; 7] {
        let mut out = [0; 7];
        for (o, x) in out.iter_mut().zip(v) {
            *o = x.to_bits();
        }
        out
    };
    let u = |v: u32| [u64::from(v), 0, 0, 0, 0, 0, 0];
    let w = |v: u64| [v, 0, 0, 0, 0, 0, 0];
    let fields: [(&'static str, [u64; 7], [u64; 7]); 18] = [
        (
            "command.time_ns",
            w(a.command.time_ns),
            w(b.command.time_ns),
        ),
        ("command.frame", u(a.command.frame), u(b.command.frame)),
        ("command.hold", u(a.command.hold), u(b.command.hold)),
        (
            "command.linear_m_s",
            f(&a.command.linear_m_s),
            f(&b.command.linear_m_s),
        ),
        (
            "command.angular_rad_s",
            f(&a.command.angular_rad_s),
            f(&b.command.angular_rad_s),
        ),
        ("state", u(a.state), u(b.state)),
        ("hold_reason", u(a.hold_reason), u(b.hold_reason)),
        (
            "processed_frame",
            w(a.processed_frame),
            w(b.processed_frame),
        ),
        ("keypoints_used", u(a.keypoints_used), u(b.keypoints_used)),
        ("map_points", u(a.map_points), u(b.map_points)),
        ("alignment", u(a.alignment), u(b.alignment)),
        ("pose_flags", u(a.pose_flags), u(b.pose_flags)),
        (
            "world_from_camera",
            f(&a.world_from_camera),
            f(&b.world_from_camera),
        ),
        (
            "world_from_desired",
            f(&a.world_from_desired),
            f(&b.world_from_desired),
        ),
        (
            "errors (position, rotation, yaw, rms)",
            f(&a.errors),
            f(&b.errors),
        ),
        ("frames_rejected", w(a.counters[0]), w(b.counters[0])),
        ("stale_ticks", w(a.counters[1]), w(b.counters[1])),
        ("tracking_failures", w(a.counters[2]), w(b.counters[2])),
    ];
    fields.iter().find_map(|(field, x, y)| {
        let index = x.iter().zip(y).position(|(p, q)| p != q)?;
        Some(Difference {
            field,
            index,
            logged: x[index],
            replayed: y[index],
        })
    })
}
