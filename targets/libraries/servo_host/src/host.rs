//! The loop body: frames in, the vehicle link's state, one core tick, the command out, and
//! the tick's record. [`ServoHost::tick`] does not allocate; the flight binary's process
//! loop (`crossvs-servo run`) adds the clock, iceoryx2 and the flight log around it.

use firmware_core::category::CAR;
use firmware_core::servo::{Servo, ServoConfigError, TickInput, TickOutput};
use shm_schemas::{FrameTimeLimit, KeypointFrame, Telemetry, VehicleState};

use crossvs_clock::monotonic_ns;
use crossvs_config::servo_config::Resolved;
use crossvs_tick_record::{CoreOutputs, TickRecord};

use crate::link::VehicleLink;

/// `TickRecord::link_flags`: the link's state failed.
pub const LINK_STATE_FAILED: u32 = 1 << 0;
/// `TickRecord::link_flags`: sending the command failed.
pub const LINK_SEND_FAILED: u32 = 1 << 1;

/// Runs the core on a logged tick's inputs; the whole output (command and status).
pub fn tick_on_record(servo: &mut Servo, record: &TickRecord) -> TickOutput {
    servo.tick(&TickInput {
        now_ns: record.now_ns,
        frame: (record.has_frame == 1).then_some(&record.frame),
        vehicle: &record.vehicle,
    })
}

/// Runs the core on a logged tick's inputs (replay): the outputs as logged.
pub fn replay_tick(servo: &mut Servo, record: &TickRecord) -> CoreOutputs {
    CoreOutputs::from_tick_output(&tick_on_record(servo, record))
}

/// Builds the core for a resolved configuration (boxed: the servo is large).
pub fn build_servo(config: &Resolved) -> Result<Box<Servo>, ServoConfigError> {
    Servo::new(config.servo, &CAR, &config.source_model, &config.desired).map(Box::new)
}

/// Host-side timings of a tick, measured by the loop.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TickTiming {
    /// The tick's deadline, monotonic ns.
    pub deadline_ns: u64,
    /// How late the loop woke, ns.
    pub wake_latency_ns: u64,
    /// The previous tick's work, ns.
    pub previous_work_ns: u64,
    /// Overruns so far.
    pub overruns: u64,
    /// Skipped deadlines so far.
    pub skipped: u64,
}

/// The servo core with the host's frame handling and counters.
pub struct ServoHost {
    servo: Box<Servo>,
    latest: Option<KeypointFrame>,
    pending: Option<KeypointFrame>,
    last_capture_ns: Option<u64>,
    tick: u64,
    frames_received: u64,
    frames_rejected: u64,
}

impl ServoHost {
    /// A host around a built core.
    pub fn new(servo: Box<Servo>) -> Self {
        Self {
            servo,
            latest: None,
            pending: None,
            last_capture_ns: None,
            tick: 0,
            frames_received: 0,
            frames_rejected: 0,
        }
    }

    /// The core.
    pub fn servo(&self) -> &Servo {
        &self.servo
    }

    /// Ticks so far.
    pub fn ticks(&self) -> u64 {
        self.tick
    }

    /// Frames offered (received) so far.
    pub fn frames_received(&self) -> u64 {
        self.frames_received
    }

    /// Frames rejected by the host so far.
    pub fn frames_rejected(&self) -> u64 {
        self.frames_rejected
    }

    /// Offers a frame received from perception (call for every sample drained this tick;
    /// the latest valid one wins). Frames that [`KeypointFrame::admit`] refuses before the
    /// clock is read (invalid, or captured before the previous accepted frame) are counted
    /// and dropped.
    pub fn offer_frame(&mut self, frame: &KeypointFrame) {
        self.frames_received += 1;
        let previous = self
            .pending
            .map(|f| f.capture_time_ns)
            .or(self.last_capture_ns);
        if frame.admit(previous, FrameTimeLimit::NONE).is_err() {
            self.frames_rejected += 1;
            return;
        }
        self.pending = Some(*frame);
    }

    /// One tick at `now_ns` (read after the frames were drained): the pending frame meets
    /// [`KeypointFrame::admit`] again with the clock known, and one captured or published
    /// after `now_ns` is from a wrong clock and rejected; the link's state, the core, the
    /// command sent. Returns the tick's record. Does not allocate.
    pub fn tick<L: VehicleLink + ?Sized>(
        &mut self,
        now_ns: u64,
        link: &mut L,
        timing: &TickTiming,
    ) -> TickRecord {
        if let Some(frame) = self.pending.take() {
            // Valid against the previous accepted frame already (offer_frame checked it
            // against that or an earlier pending one): only the clock can refuse it here.
            if frame
                .admit(self.last_capture_ns, FrameTimeLimit::at(now_ns))
                .is_err()
            {
                self.frames_rejected += 1;
            } else {
                self.last_capture_ns = Some(frame.capture_time_ns);
                self.latest = Some(frame);
            }
        }
        let mut link_flags = 0;
        let vehicle = match link.state(now_ns) {
            Ok(s) => s,
            Err(_) => {
                link_flags |= LINK_STATE_FAILED;
                VehicleState {
                    time_ns: now_ns,
                    flags: 0,
                    ..VehicleState::default()
                }
            }
        };
        let t0 = monotonic_ns();
        let out = self.servo.tick(&TickInput {
            now_ns,
            frame: self.latest.as_ref(),
            vehicle: &vehicle,
        });
        let core_ns = monotonic_ns().saturating_sub(t0);
        if link.send(&out.command).is_err() {
            link_flags |= LINK_SEND_FAILED;
            // Best effort: the link refused the command, ask it to stop.
            let _ = link.hold(now_ns);
        }
        let record = TickRecord {
            tick: self.tick,
            now_ns,
            deadline_ns: timing.deadline_ns,
            wake_latency_ns: timing.wake_latency_ns,
            previous_work_ns: timing.previous_work_ns,
            core_ns,
            has_frame: u32::from(self.latest.is_some()),
            link_flags,
            frames_received: self.frames_received,
            frames_rejected_host: self.frames_rejected,
            overruns: timing.overruns,
            skipped: timing.skipped,
            frame: self.latest.unwrap_or_default(),
            vehicle,
            outputs: CoreOutputs::from_tick_output(&out),
            delivery: link.last_delivery().unwrap_or_default(),
        };
        self.tick += 1;
        record
    }
}

/// The Telemetry message of a tick.
pub fn telemetry(record: &TickRecord) -> Telemetry {
    let o = &record.outputs;
    Telemetry {
        tick: record.tick,
        time_ns: record.now_ns,
        frame_sequence: if record.has_frame == 1 {
            record.frame.sequence
        } else {
            u64::MAX
        },
        state: o.state,
        hold_reason: o.hold_reason,
        keypoints_used: o.keypoints_used,
        map_points: o.map_points,
        position_error_m: o.position_error_m,
        rotation_error_rad: o.rotation_error_rad,
        yaw_error_rad: o.yaw_error_rad,
        reprojection_rms_px: o.reprojection_rms_px,
        command: o.command,
        tick_duration_ns: record.core_ns,
        frames_rejected: o
            .frames_rejected
            .saturating_add(record.frames_rejected_host),
        stale_ticks: o.stale_ticks,
        overruns: record.overruns,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::LinkError;
    use crossvs_config::servo_config::ConfigFile;
    use firmware_core::servo::HoldReason;
    use shm_schemas::{vehicle_flags, Keypoint, VehicleState, VelocityCommand};
    use std::path::Path;

    /// A vehicle standing still at the config's initial pose, taking every command.
    struct StillLink(VehicleState);

    impl VehicleLink for StillLink {
        fn state(&mut self, now_ns: u64) -> Result<VehicleState, LinkError> {
            Ok(VehicleState {
                time_ns: now_ns,
                ..self.0
            })
        }
        fn send(&mut self, _: &VelocityCommand) -> Result<(), LinkError> {
            Ok(())
        }
        fn hold(&mut self, _: u64) -> Result<(), LinkError> {
            Ok(())
        }
    }

    fn host() -> (ServoHost, StillLink, Resolved) {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../processes/servo/config");
        let (file, _) = ConfigFile::load(&dir.join("sim_4dof.toml")).unwrap();
        let r = file.resolve(&dir).unwrap();
        let sim = file.link.sim.as_ref().unwrap();
        let link = StillLink(VehicleState {
            flags: vehicle_flags::POSE_VALID | vehicle_flags::FLYING | vehicle_flags::LINK_UP,
            position_m: sim.initial_position_m,
            orientation_wxyz: sim.initial_orientation_wxyz,
            ..VehicleState::default()
        });
        (ServoHost::new(build_servo(&r).unwrap()), link, r)
    }

    fn frame(sequence: u64, capture: u64, publish: u64) -> KeypointFrame {
        let mut f = KeypointFrame {
            sequence,
            capture_time_ns: capture,
            publish_time_ns: publish,
            image_width_px: 856,
            image_height_px: 480,
            keypoint_count: 14,
            ..KeypointFrame::default()
        };
        for (i, k) in f.keypoints.iter_mut().take(14).enumerate() {
            *k = Keypoint::detected(100.0 + 40.0 * i as f64, 200.0 + 5.0 * i as f64, 0.9);
        }
        f
    }

    #[test]
    fn frames_from_the_future_or_going_back_are_rejected_and_never_reach_the_core() {
        let (mut h, mut link, _) = host();
        let t = TickTiming::default();
        let now = 10_000_000_000;
        h.offer_frame(&frame(0, now + 1_000, now + 2_000));
        let r = h.tick(now, &mut link, &t);
        assert_eq!(r.has_frame, 0);
        assert_eq!(r.frames_rejected_host, 1);
        assert_eq!(r.outputs.hold_reason, HoldReason::NoFrame as u32);
        h.offer_frame(&frame(1, now, now + 10));
        let r = h.tick(now + 20_000_000, &mut link, &t);
        assert_eq!(r.has_frame, 1);
        assert_eq!(r.frame.sequence, 1);
        // Captured before the accepted one; and a NaN keypoint.
        h.offer_frame(&frame(2, now - 5, now + 30_000_000));
        let mut bad = frame(3, now + 30_000_000, now + 30_000_000);
        bad.keypoints[4].v_px = f64::NAN;
        h.offer_frame(&bad);
        let r = h.tick(now + 40_000_000, &mut link, &t);
        assert_eq!(r.frame.sequence, 1);
        assert_eq!(r.frames_rejected_host, 3);
        assert_eq!(telemetry(&r).frames_rejected, 3);
        assert_eq!(r.frames_received, 4);
    }

    #[test]
    fn a_stale_frame_holds_within_the_timeout_plus_one_tick() {
        let (mut h, mut link, cfg) = host();
        let period = cfg.period_ns;
        let t = TickTiming::default();
        let capture = 5_000_000_000;
        h.offer_frame(&frame(0, capture, capture + 1_000));
        let mut now = capture + period;
        let mut first_stale = None;
        while now < capture + cfg.servo.stale_timeout_ns + 3 * period {
            let r = h.tick(now, &mut link, &t);
            if r.outputs.hold_reason == HoldReason::StaleKeypoints as u32 {
                first_stale.get_or_insert(now);
                assert_eq!(r.outputs.command.hold, 1);
                assert_eq!(r.outputs.command.linear_m_s, [0.0; 3]);
            } else {
                assert!(now - capture <= cfg.servo.stale_timeout_ns);
            }
            now += period;
        }
        let first = first_stale.expect("a stale hold");
        assert!(first - capture <= cfg.servo.stale_timeout_ns + period);
    }
}
