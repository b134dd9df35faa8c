//! The demo's one-line status on the terminal, from the servo's telemetry.
use super::*;

/// The demo's live status: rewritten in place on a terminal, a line every few seconds in a
/// log file.
#[derive(Default)]
pub(super) struct StatusLine {
    shown_at_s: Option<f64>,
    on_terminal: Option<bool>,
}

impl StatusLine {
    pub(super) fn show(&mut self, elapsed_s: f64, duration_s: f64, t: Option<&Telemetry>) {
        use std::io::{IsTerminal as _, Write as _};
        let terminal = *self
            .on_terminal
            .get_or_insert_with(|| std::io::stderr().is_terminal());
        let every = if terminal { 0.5 } else { 5.0 };
        if self.shown_at_s.is_some_and(|s| elapsed_s - s < every) {
            return;
        }
        self.shown_at_s = Some(elapsed_s);
        let what = match t {
            None => "waiting for the servo's telemetry".to_string(),
            Some(t) => {
                let mut s = format!(
                    "{}, {} keypoints",
                    crossvs_servo::flightlog::state_name(t.state),
                    t.keypoints_used
                );
                if t.hold_reason != 0 {
                    s += &format!(
                        ", holding: {}",
                        crossvs_servo::flightlog::hold_reason_name(t.hold_reason)
                    );
                }
                if t.position_error_m.is_finite() {
                    s += &format!(
                        ", servo's error {:.2} m {:.1} deg yaw",
                        t.position_error_m,
                        t.yaw_error_rad.to_degrees()
                    );
                }
                if t.frames_rejected > 0 {
                    s += &format!(", {} frames rejected", t.frames_rejected);
                }
                s
            }
        };
        let line = format!(
            "[{elapsed_s:5.1} s of at most {duration_s:.0} s, {:.0} s left] {what}",
            (duration_s - elapsed_s).max(0.0)
        );
        let mut err = std::io::stderr().lock();
        let _ = if terminal {
            write!(err, "\r{line:<110}")
        } else {
            writeln!(err, "{line}")
        };
        let _ = err.flush();
    }

    pub(super) fn finish(&self) {
        if self.on_terminal == Some(true) {
            eprintln!();
        }
    }
}
