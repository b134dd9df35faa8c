//! The convergence test on a noisy estimate: first-order low-pass filters of the estimated
//! position and angle errors, and the spread of the position error about its filtered value.
//!
//! At 1 px of keypoint noise the per-frame estimate of the error jitters by a few
//! centimetres; a test on the raw value rarely holds for a whole dwell time even when the
//! camera sits at the goal. The filter's time constant is a fraction of the dwell.

/// Low-pass filtered error estimates.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct ErrorFilter {
    state: Option<FilterState>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct FilterState {
    position_m: f64,
    position_variance_m2: f64,
    angle_rad: f64,
}

impl ErrorFilter {
    /// Forgets everything.
    pub fn reset(&mut self) {
        self.state = None;
    }

    /// Feeds one estimate `dt_s` after the previous one, with time constant `tau_s`.
    /// Non-finite inputs are ignored.
    pub fn update(&mut self, position_m: f64, angle_rad: f64, dt_s: f64, tau_s: f64) {
        if !(position_m.is_finite() && angle_rad.is_finite()) {
            return;
        }
        let Some(s) = self.state.as_mut() else {
            self.state = Some(FilterState {
                position_m,
                position_variance_m2: 0.0,
                angle_rad,
            });
            return;
        };
        let alpha = if tau_s > 0.0 && dt_s.is_finite() && dt_s >= 0.0 {
            1.0 - libm::exp(-dt_s / tau_s)
        } else {
            1.0
        };
        let deviation = position_m - s.position_m;
        s.position_m += alpha * deviation;
        s.position_variance_m2 =
            (1.0 - alpha) * (s.position_variance_m2 + alpha * deviation * deviation);
        s.angle_rad += alpha * (angle_rad - s.angle_rad);
    }

    /// Filtered position error, metres (NaN before the first estimate).
    pub fn position_m(&self) -> f64 {
        self.state.map_or(f64::NAN, |s| s.position_m)
    }

    /// Spread (standard deviation) of the position error about its filtered value, metres.
    pub fn position_spread_m(&self) -> f64 {
        self.state
            .map_or(f64::NAN, |s| libm::sqrt(s.position_variance_m2.max(0.0)))
    }

    /// Filtered angle error (rotation in 6-DOF, |yaw| in 4-DOF), radians.
    pub fn angle_rad(&self) -> f64 {
        self.state.map_or(f64::NAN, |s| s.angle_rad)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn filters_noise_and_measures_its_spread() {
        let mut f = ErrorFilter::default();
        assert!(f.position_m().is_nan());
        // Alternating 4 and 6 cm at 30 Hz with a 0.5 s time constant.
        for k in 0..300 {
            let e = if k % 2 == 0 { 0.04 } else { 0.06 };
            f.update(e, 0.01, 1.0 / 30.0, 0.5);
        }
        assert!((f.position_m() - 0.05).abs() < 0.002);
        assert!((f.position_spread_m() - 0.01).abs() < 0.002);
        assert!((f.angle_rad() - 0.01).abs() < 1e-12);
        f.update(f64::NAN, 0.0, 0.1, 0.5);
        assert!(f.position_m().is_finite());
        f.reset();
        assert!(f.angle_rad().is_nan());
    }

    #[test]
    fn follows_a_step_with_its_time_constant() {
        let mut f = ErrorFilter::default();
        f.update(1.0, 0.0, 0.0, 0.5);
        for _ in 0..50 {
            f.update(0.0, 0.0, 0.01, 0.5);
        }
        // After one time constant: exp(-1) of the step remains.
        assert!((f.position_m() - libm::exp(-1.0)).abs() < 1e-9);
    }
}
