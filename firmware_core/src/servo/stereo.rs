//! The stereo initialisation: still, a sideways move of a known baseline, still again; the
//! two views, with their odometry poses, give the first metric map.

use super::*;

impl Servo {
    /// The sideways move along the camera's x axis, in the command frame.
    pub(super) fn stereo_twist(&self) -> Twist {
        // Each restart tries the other side: a failed move may have lost the car there.
        let v = self.config.stereo_speed_m_s * self.stereo_side;
        match self.config.mode {
            ControlMode::FreeCamera6Dof => Twist {
                linear: Vector3::new(v, 0.0, 0.0),
                angular: Vector3::zeros(),
            },
            ControlMode::Quadcopter4Dof => {
                let x_cam_in_body = self.config.body_from_camera.rotation * Vector3::x();
                let horizontal = Vector3::new(x_cam_in_body.x, x_cam_in_body.y, 0.0);
                let n = horizontal.norm();
                let dir = if n > 1e-6 {
                    horizontal / n
                } else {
                    Vector3::new(0.0, -1.0, 0.0)
                };
                Twist {
                    linear: dir * v,
                    angular: Vector3::zeros(),
                }
            }
        }
    }

    pub(super) fn stereo_step(
        &mut self,
        input: &TickInput<'_>,
        fresh: Option<&ViewObservation>,
        odometry_camera: &Pose,
        capture_camera: &Pose,
    ) -> Result<Twist, HoldReason> {
        let now = input.now_ns;
        let still = speed(input.vehicle) < self.config.still_speed_m_s;
        let capture = self.last_frame.map_or(0, |(_, t)| t);
        match self.stereo {
            StereoPhase::FirstView { still_since_ns } => {
                let since = if still {
                    still_since_ns.or(Some(now))
                } else {
                    None
                };
                self.stereo = StereoPhase::FirstView {
                    still_since_ns: since,
                };
                match (since, fresh) {
                    (Some(t0), Some(obs)) if capture >= t0 => {
                        self.first_view = Some(StereoView {
                            observation: *obs,
                            world_from_camera: *capture_camera,
                        });
                        self.stereo = StereoPhase::Moving {
                            start_position: odometry_camera.translation.vector,
                            started_ns: now,
                        };
                        Ok(self.stereo_twist())
                    }
                    _ => Err(HoldReason::Settling),
                }
            }
            StereoPhase::Moving {
                start_position,
                started_ns,
            } => {
                let moved = (odometry_camera.translation.vector - start_position).norm();
                if now.saturating_sub(started_ns) > self.config.stereo_timeout_ns {
                    self.restart();
                    return Err(HoldReason::Settling);
                }
                if moved >= self.config.stereo_baseline_m {
                    self.stereo = StereoPhase::SecondView {
                        still_since_ns: None,
                        started_ns,
                    };
                    Err(HoldReason::Settling)
                } else {
                    Ok(self.stereo_twist())
                }
            }
            StereoPhase::SecondView {
                still_since_ns,
                started_ns,
            } => {
                if now.saturating_sub(started_ns) > self.config.stereo_timeout_ns {
                    self.restart();
                    return Err(HoldReason::Settling);
                }
                let since = if still {
                    still_since_ns.or(Some(now))
                } else {
                    None
                };
                self.stereo = StereoPhase::SecondView {
                    still_since_ns: since,
                    started_ns,
                };
                let (Some(t0), Some(obs), Some(first)) = (since, fresh, self.first_view) else {
                    return Err(HoldReason::Settling);
                };
                if capture < t0 {
                    return Err(HoldReason::Settling);
                }
                match self.reconstruction.initialize(
                    &first.observation,
                    &first.world_from_camera,
                    obs,
                    capture_camera,
                ) {
                    Ok(_) => {
                        self.state = ServoState::Servoing;
                        self.last_estimate = Some((*capture_camera, *capture_camera));
                        self.consecutive_failures = 0;
                        Err(HoldReason::Settling)
                    }
                    Err(_) => {
                        self.tracking_failures += 1;
                        self.restart();
                        Err(HoldReason::Settling)
                    }
                }
            }
        }
    }
}
