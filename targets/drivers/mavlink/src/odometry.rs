//! The vehicle's odometry as the servo's [`VehicleState`]: from `ODOMETRY` (331) or from
//! `LOCAL_POSITION_NED` (32) + `ATTITUDE` (30), whichever the vehicle sends
//! ([`OdometrySource::Auto`] prefers `ODOMETRY` while it is fresh), in the odometry frame
//! of [`crate::convert::OdomFrame`] (FLU at the arming point).
//!
//! **Time.** Each sample is stamped with when it was measured, on the receiver's clock:
//! the autopilot's boot time (`time_boot_ms`, `time_usec`) plus an offset estimated by
//! [`TimeSync`] (the smallest `receive - remote` seen, allowed to grow by 100 ppm of
//! elapsed time for clock drift), so a sample's age includes its transport delay and the
//! servo's capture-time odometry works as with the Bebop. A remote clock that jumps back
//! (an autopilot reboot) restarts the estimate.

use shm_schemas::{vehicle_flags, VehicleState};

use crate::codec::dialect::{MavFrame, ATTITUDE_DATA, LOCAL_POSITION_NED_DATA, ODOMETRY_DATA};
use crate::convert::{
    frd_to_flu, quat_frd_ned_to_flu_nwu, quat_from_rpy, quat_normalized, quat_rotate,
    rpy_from_quat, OdomFrame,
};
pub use crossvs_config::mavlink::OdometrySource;

/// A sample older than this is not used, ns (also: ODOMETRY is preferred while younger).
pub const FRESH_NS: u64 = 500_000_000;
/// How fast the offset estimate may grow, per unit of elapsed time (clock drift).
const DRIFT_PER_NS: f64 = 1e-4;
/// A remote clock this far behind its previous value restarted, ns.
const REBOOT_NS: i128 = 1_000_000_000;

/// Maps a remote clock (the autopilot's boot time) onto the receiver's clock.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TimeSync {
    offset_ns: Option<i128>,
    last_rx_ns: u64,
    last_remote_ns: i128,
}

impl TimeSync {
    /// A sample measured at `remote_ns` (remote clock), received at `rx_ns`: its time on
    /// the receiver's clock (never after `rx_ns`).
    pub fn observe(&mut self, rx_ns: u64, remote_ns: u64) -> u64 {
        let remote = i128::from(remote_ns);
        let off = i128::from(rx_ns) - remote;
        let est = match self.offset_ns {
            Some(est) if remote + REBOOT_NS >= self.last_remote_ns => {
                let dt = rx_ns.saturating_sub(self.last_rx_ns) as f64;
                let grown = est + (dt * DRIFT_PER_NS) as i128;
                grown.min(off)
            }
            _ => off,
        };
        self.offset_ns = Some(est);
        self.last_rx_ns = rx_ns;
        self.last_remote_ns = remote;
        (remote + est).clamp(0, i128::from(rx_ns)) as u64
    }

    /// The current offset estimate (receiver minus remote), ns.
    pub fn offset_ns(&self) -> Option<i128> {
        self.offset_ns
    }
}

/// One pose sample in the MAVLink frames.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NedSample {
    /// When measured, receiver's clock, ns.
    pub time_ns: u64,
    /// When received, ns.
    pub rx_ns: u64,
    /// Local NED position, m.
    pub position_ned: [f64; 3],
    /// Local NED velocity, m/s.
    pub velocity_ned: [f64; 3],
    /// FRD -> NED, `[w, x, y, z]`.
    pub q_ned: [f64; 4],
    /// FRD body rates, rad/s.
    pub rates_frd: [f64; 3],
}

/// Odometry messages received, counted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct OdometryCounts {
    /// `ODOMETRY` used.
    pub odometry: u64,
    /// `LOCAL_POSITION_NED` used.
    pub local_position: u64,
    /// `ATTITUDE` used.
    pub attitude: u64,
    /// Messages refused: non-finite values, a frame the link does not know.
    pub refused: u64,
}

/// The latest odometry and the frame it is reported in.
#[derive(Clone, Debug, Default)]
pub struct Odometry {
    source: OdometrySource,
    boot_sync: TimeSync,
    usec_sync: TimeSync,
    odometry: Option<NedSample>,
    local: Option<(u64, u64, [f64; 3], [f64; 3])>,
    attitude: Option<(u64, [f64; 4], [f64; 3])>,
    frame: Option<OdomFrame>,
    counts: OdometryCounts,
}

fn finite<const N: usize>(v: [f64; N]) -> Option<[f64; N]> {
    v.iter().all(|x| x.is_finite()).then_some(v)
}

impl Odometry {
    /// Odometry from `source`.
    pub fn new(source: OdometrySource) -> Self {
        Self {
            source,
            ..Self::default()
        }
    }

    /// Counters.
    pub fn counts(&self) -> OdometryCounts {
        self.counts
    }

    /// An `ODOMETRY` message received at `rx_ns`.
    pub fn on_odometry(&mut self, rx_ns: u64, m: &ODOMETRY_DATA) {
        if self.source == OdometrySource::LocalPosition {
            return;
        }
        let local_frame = matches!(
            m.frame_id,
            MavFrame::MAV_FRAME_LOCAL_NED | MavFrame::MAV_FRAME_LOCAL_FRD
        );
        #[allow(deprecated)]
        let body_velocity = matches!(
            m.child_frame_id,
            MavFrame::MAV_FRAME_BODY_FRD | MavFrame::MAV_FRAME_BODY_NED
        );
        let local_velocity = m.child_frame_id == MavFrame::MAV_FRAME_LOCAL_NED;
        let q = quat_normalized(m.q.map(f64::from));
        let p = finite([m.x, m.y, m.z].map(f64::from));
        let v = finite([m.vx, m.vy, m.vz].map(f64::from));
        let w = finite([m.rollspeed, m.pitchspeed, m.yawspeed].map(f64::from));
        let (Some(q), Some(p), Some(v), Some(w), true, true) =
            (q, p, v, w, local_frame, body_velocity || local_velocity)
        else {
            self.counts.refused += 1;
            return;
        };
        let velocity_ned = if body_velocity { quat_rotate(q, v) } else { v };
        let time_ns = self
            .usec_sync
            .observe(rx_ns, m.time_usec.saturating_mul(1000));
        self.odometry = Some(NedSample {
            time_ns,
            rx_ns,
            position_ned: p,
            velocity_ned,
            q_ned: q,
            rates_frd: w,
        });
        self.counts.odometry += 1;
    }

    /// A `LOCAL_POSITION_NED` message received at `rx_ns`.
    pub fn on_local_position(&mut self, rx_ns: u64, m: &LOCAL_POSITION_NED_DATA) {
        if self.source == OdometrySource::Odometry {
            return;
        }
        let (Some(p), Some(v)) = (
            finite([m.x, m.y, m.z].map(f64::from)),
            finite([m.vx, m.vy, m.vz].map(f64::from)),
        ) else {
            self.counts.refused += 1;
            return;
        };
        let t = self
            .boot_sync
            .observe(rx_ns, u64::from(m.time_boot_ms) * 1_000_000);
        self.local = Some((t, rx_ns, p, v));
        self.counts.local_position += 1;
    }

    /// An `ATTITUDE` message received at `rx_ns`.
    pub fn on_attitude(&mut self, rx_ns: u64, m: &ATTITUDE_DATA) {
        if self.source == OdometrySource::Odometry {
            return;
        }
        let (Some([r, p, y]), Some(w)) = (
            finite([m.roll, m.pitch, m.yaw].map(f64::from)),
            finite([m.rollspeed, m.pitchspeed, m.yawspeed].map(f64::from)),
        ) else {
            self.counts.refused += 1;
            return;
        };
        self.boot_sync
            .observe(rx_ns, u64::from(m.time_boot_ms) * 1_000_000);
        self.attitude = Some((rx_ns, quat_from_rpy(r, p, y), w));
        self.counts.attitude += 1;
    }

    /// The newest usable sample at `now_ns`, in the MAVLink frames.
    pub fn latest(&self, now_ns: u64) -> Option<NedSample> {
        let fresh = |rx_ns: u64| now_ns.saturating_sub(rx_ns) <= FRESH_NS;
        if let Some(o) = self.odometry.filter(|o| fresh(o.rx_ns)) {
            return Some(o);
        }
        let (t, rx, p, v) = self.local.filter(|l| fresh(l.1))?;
        let (att_rx, q, w) = self.attitude.filter(|a| fresh(a.0))?;
        Some(NedSample {
            time_ns: t,
            rx_ns: rx.max(att_rx),
            position_ned: p,
            velocity_ned: v,
            q_ned: q,
            rates_frd: w,
        })
    }

    /// Anchors the odometry frame at the latest pose (the link calls it on arming).
    pub fn anchor(&mut self, now_ns: u64) {
        if let Some(s) = self.latest(now_ns) {
            let yaw = rpy_from_quat(s.q_ned)[2];
            self.frame = Some(OdomFrame::at(s.position_ned, yaw));
        }
    }

    /// The odometry frame (anchored at the first sample if never armed).
    pub fn frame(&self) -> Option<OdomFrame> {
        self.frame
    }

    /// Height above the anchor, m.
    pub fn altitude_m(&self, now_ns: u64) -> Option<f64> {
        let s = self.latest(now_ns)?;
        let f = self
            .frame
            .unwrap_or_else(|| OdomFrame::at(s.position_ned, 0.0));
        Some(f.position(s.position_ned)[2])
    }

    /// The servo's state at `now_ns`: `POSE_VALID` when a fresh sample exists (flags
    /// other than `POSE_VALID` are the caller's); `None` before any sample.
    pub fn state(&mut self, now_ns: u64) -> Option<VehicleState> {
        let s = self.latest(now_ns)?;
        let frame = *self
            .frame
            .get_or_insert_with(|| OdomFrame::at(s.position_ned, rpy_from_quat(s.q_ned)[2]));
        Some(VehicleState {
            time_ns: s.time_ns,
            flags: vehicle_flags::POSE_VALID,
            battery_percent: 0,
            position_m: frame.position(s.position_ned),
            orientation_wxyz: frame.orientation(quat_frd_ned_to_flu_nwu(s.q_ned)),
            velocity_m_s: frame.vector(s.velocity_ned),
            angular_velocity_rad_s: frd_to_flu(s.rates_frd),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    fn lpn(t_ms: u32, p: [f32; 3], v: [f32; 3]) -> LOCAL_POSITION_NED_DATA {
        LOCAL_POSITION_NED_DATA {
            time_boot_ms: t_ms,
            x: p[0],
            y: p[1],
            z: p[2],
            vx: v[0],
            vy: v[1],
            vz: v[2],
        }
    }

    fn att(t_ms: u32, yaw: f32, yawspeed: f32) -> ATTITUDE_DATA {
        ATTITUDE_DATA {
            time_boot_ms: t_ms,
            roll: 0.0,
            pitch: 0.0,
            yaw,
            rollspeed: 0.0,
            pitchspeed: 0.0,
            yawspeed,
        }
    }

    fn odom(t_us: u64, p: [f32; 3], v_body: [f32; 3], yaw: f64) -> ODOMETRY_DATA {
        let q = quat_from_rpy(0.0, 0.0, yaw).map(|c| c as f32);
        ODOMETRY_DATA {
            time_usec: t_us,
            x: p[0],
            y: p[1],
            z: p[2],
            q,
            vx: v_body[0],
            vy: v_body[1],
            vz: v_body[2],
            rollspeed: 0.0,
            pitchspeed: 0.0,
            yawspeed: 0.1,
            pose_covariance: [f32::NAN; 21],
            velocity_covariance: [f32::NAN; 21],
            frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
            child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
        }
    }

    fn close<const N: usize>(a: [f64; N], b: [f64; N], tol: f64) {
        for i in 0..N {
            assert!((a[i] - b[i]).abs() < tol, "{a:?} != {b:?}");
        }
    }

    #[test]
    fn time_sync_takes_the_fastest_delivery_and_follows_drift_and_reboots() {
        let mut s = TimeSync::default();
        // Remote 1.000 s received at 5.010 s (10 ms late), then 1.020 s received on time
        // +2 ms: the offset is the smallest delay seen.
        assert_eq!(s.observe(5_010_000_000, 1_000_000_000), 5_010_000_000);
        assert_eq!(s.observe(5_022_000_000, 1_020_000_000), 5_022_000_000);
        let t = s.observe(5_060_000_000, 1_040_000_000);
        assert!((5_042_000_000..5_042_010_000).contains(&t), "{t}");
        // Never later than the reception.
        assert!(s.observe(5_070_000_000, 1_100_000_000) <= 5_070_000_000);
        // A reboot: the remote clock starts again near 0.
        let t = s.observe(9_000_000_000, 5_000_000);
        assert_eq!(t, 9_000_000_000);
        assert_eq!(s.offset_ns(), Some(8_995_000_000));
    }

    #[test]
    fn local_position_and_attitude_become_flu_odometry_with_their_times() {
        let mut o = Odometry::new(OdometrySource::Auto);
        assert!(o.state(0).is_none());
        // Heading east at (1, 2, -3) NED, moving east 1 m/s, climbing 0.5 m/s, turning
        // clockwise 0.2 rad/s.
        o.on_local_position(1_000_000_000, &lpn(100, [1.0, 2.0, -3.0], [0.0, 1.0, -0.5]));
        assert!(o.state(1_000_000_000).is_none(), "no attitude yet");
        o.on_attitude(1_001_000_000, &att(101, FRAC_PI_2 as f32, 0.2));
        o.anchor(1_001_000_000);
        let s = o.state(1_002_000_000).unwrap();
        assert_eq!(s.time_ns, 1_000_000_000);
        assert_eq!(s.flags, vehicle_flags::POSE_VALID);
        close(s.position_m, [0.0; 3], 1e-6);
        close(s.velocity_m_s, [1.0, 0.0, 0.5], 1e-6);
        close(s.angular_velocity_rad_s, [0.0, 0.0, -0.2], 1e-6);
        close(s.orientation_wxyz, [1.0, 0.0, 0.0, 0.0], 1e-6);
        // 2 m further east, 1 m higher: 2 m forward, 1 m up.
        o.on_local_position(1_100_000_000, &lpn(200, [1.0, 4.0, -4.0], [0.0; 3]));
        o.on_attitude(1_100_000_000, &att(200, FRAC_PI_2 as f32, 0.0));
        let s = o.state(1_100_000_000).unwrap();
        close(s.position_m, [2.0, 0.0, 1.0], 1e-6);
        assert!((o.altitude_m(1_100_000_000).unwrap() - 1.0).abs() < 1e-6);
        // Stale after half a second.
        assert!(o.state(1_700_000_000).is_none());
    }

    #[test]
    fn odometry_is_preferred_and_its_body_velocity_rotated() {
        let mut o = Odometry::new(OdometrySource::Auto);
        o.on_local_position(1_000_000_000, &lpn(1000, [9.0, 9.0, 9.0], [0.0; 3]));
        o.on_attitude(1_000_000_000, &att(1000, 0.0, 0.0));
        // Heading east, 1 m/s forward in the body frame = 1 m/s east.
        o.on_odometry(
            1_000_000_000,
            &odom(1_000_000, [0.0, 0.0, -1.0], [1.0, 0.0, 0.0], FRAC_PI_2),
        );
        let n = o.latest(1_000_000_000).unwrap();
        close(n.velocity_ned, [0.0, 1.0, 0.0], 1e-6);
        let s = o.state(1_000_000_000).unwrap();
        // Anchored at this sample: forward in odometry.
        close(s.velocity_m_s, [1.0, 0.0, 0.0], 1e-6);
        close(s.angular_velocity_rad_s, [0.0, 0.0, -0.1], 1e-6);
        assert_eq!(o.counts().odometry, 1);
        // A frame the link does not know is refused.
        let mut bad = odom(1_000_100, [0.0; 3], [0.0; 3], 0.0);
        bad.frame_id = MavFrame::MAV_FRAME_GLOBAL;
        o.on_odometry(1_000_100_000, &bad);
        assert_eq!(o.counts().refused, 1);
        // Sources can be pinned.
        let mut only = Odometry::new(OdometrySource::LocalPosition);
        only.on_odometry(0, &odom(0, [0.0; 3], [0.0; 3], 0.0));
        assert!(only.latest(0).is_none());
        let mut only = Odometry::new(OdometrySource::Odometry);
        only.on_local_position(0, &lpn(0, [0.0; 3], [0.0; 3]));
        only.on_attitude(0, &att(0, 0.0, 0.0));
        assert!(only.latest(0).is_none());
    }

    #[test]
    fn non_finite_samples_are_refused() {
        let mut o = Odometry::new(OdometrySource::Auto);
        o.on_local_position(0, &lpn(0, [f32::NAN, 0.0, 0.0], [0.0; 3]));
        o.on_attitude(0, &att(0, f32::INFINITY, 0.0));
        let mut z = odom(0, [0.0; 3], [0.0; 3], 0.0);
        z.q = [0.0; 4];
        o.on_odometry(0, &z);
        assert_eq!(o.counts().refused, 3);
        assert!(o.latest(0).is_none());
    }
}
