//! Where the command steers once the servo has a map and an induced pose: PBVS to the goal,
//! round the car when the straight line passes it, facing the car when it is out of sight,
//! turning towards its last sighting before there is a map.

use super::*;

/// Heading of the optical axis about world +z; `None` when it is vertical.
pub(super) fn optical_heading(world_from_camera: &Pose) -> Option<f64> {
    let axis = world_from_camera.rotation * Vector3::z();
    (libm::hypot(axis.x, axis.y) > 1e-6).then(|| libm::atan2(axis.y, axis.x))
}

/// A pure turn about world +z at `rate`, in the configured command frame.
pub(super) fn yaw_twist(
    config: &ServoConfig,
    world_from_camera: &Pose,
    rate: f64,
) -> Option<Twist> {
    let angular = match config.mode {
        ControlMode::Quadcopter4Dof => Vector3::new(0.0, 0.0, rate),
        ControlMode::FreeCamera6Dof => {
            world_from_camera.rotation.inverse() * Vector3::new(0.0, 0.0, rate)
        }
    };
    let t = Twist {
        linear: Vector3::zeros(),
        angular,
    };
    t.is_finite().then_some(t)
}

/// `target`'s position with an orientation that looks from `from` at `centre`: the
/// 4-DOF heading that points the optical axis there, or (6-DOF) a look-at without roll.
pub(super) fn facing(
    target: &Pose,
    from: &Vector3<f64>,
    centre: &Vector3<f64>,
    config: &ServoConfig,
) -> Pose {
    let Some(heading) = heading_towards(from, centre) else {
        return *target;
    };
    let rotation = match config.mode {
        ControlMode::Quadcopter4Dof => {
            let axis_body = config.body_from_camera.rotation * Vector3::z();
            let yaw = heading - libm::atan2(axis_body.y, axis_body.x);
            yaw_rotation(yaw) * config.body_from_camera.rotation
        }
        ControlMode::FreeCamera6Dof => {
            let z = (centre - from).normalize();
            let x = z.cross(&Vector3::z());
            if !(x.norm() > 1e-6) {
                return *target;
            }
            let x = x.normalize();
            let y = z.cross(&x);
            rotation_from_matrix(&Matrix3::from_columns(&[x, y, z]))
        }
    };
    Pose::from_parts(target.translation, rotation)
}

impl Servo {
    /// Without a map: once the car has been out of sight for `search_after_ns`, turn
    /// towards where it was last seen, at most `search_max_turn_rad` in all, then hold.
    pub(super) fn search_twist(&mut self, now_ns: u64, odometry_camera: &Pose) -> Option<Twist> {
        let (bearing, seen_ns) = self.last_sighting?;
        if now_ns.saturating_sub(seen_ns) < self.config.search_after_ns {
            return None;
        }
        let heading = optical_heading(odometry_camera)?;
        if let Some(prev) = self.search.last_heading {
            self.search.turned_rad += libm::fabs(wrap_angle(heading - prev));
        }
        self.search.last_heading = Some(heading);
        let remaining = wrap_angle(bearing - heading);
        if self.search.turned_rad >= self.config.search_max_turn_rad
            || libm::fabs(remaining) < SEARCH_DONE_RAD
        {
            return None;
        }
        yaw_twist(
            &self.config,
            odometry_camera,
            remaining.signum() * self.config.limits.max_angular_rad_s,
        )
    }

    /// PBVS towards the desired pose, or towards a detour waypoint round the car, facing
    /// the car whenever it is out of sight or the path goes round it; the result never
    /// heads into the standoff disc. Converged still servos (small corrections keep it there).
    pub(super) fn guide(
        &mut self,
        current: &Pose,
        desired: &Pose,
        alignment: &Alignment,
        car_in_view: bool,
        status: &mut ServoStatus,
    ) -> Result<Twist, HoldReason> {
        let points = self.completed_map(alignment);
        let disc = standoff_disc(
            &points,
            &alignment.canonical_from_object,
            &desired.translation.vector,
            self.config.standoff_margin_m,
        );
        let here = current.translation.vector;
        let goal = desired.translation.vector;
        let mut target = *desired;
        // An alignment by template is a guess: far from the goal, look at the car to see
        // more of it rather than at where the guess says the goal looks.
        let mut face_car = !car_in_view
            || (alignment.method == AlignmentMethod::Template
                && status.position_error_m > TEMPLATE_FACING_DISTANCE_M);
        if let Some(disc) = &disc {
            status.standoff_distance_m = distance_from_centre(disc, &here);
            status.standoff_radius_m = disc.radius_m;
            // The path keeps a margin beyond the disc (the vehicle lags its command, the disc
            // grows as the far side is reconstructed); the command itself never enters it.
            let path_disc = StandoffDisc {
                radius_m: (disc.radius_m * PATH_CLEARANCE)
                    .min(0.95 * distance_from_centre(disc, &goal))
                    .max(disc.radius_m),
                ..*disc
            };
            if segment_blocked(&path_disc, &here, &goal) {
                let side = *self
                    .detour_side
                    .get_or_insert_with(|| detour_side(&path_disc, &here, &goal));
                let waypoint = detour_waypoint(&path_disc, &here, &goal, side, DETOUR_STEP_RAD);
                target = Pose::from_parts(Translation3::from(waypoint), desired.rotation);
                face_car = true;
                status.guidance = Guidance::Detour;
            } else {
                self.detour_side = None;
            }
        }
        if face_car {
            if let Some(d) = &disc {
                target = facing(&target, &here, &d.centre, &self.config);
            }
            if status.guidance == Guidance::Pbvs {
                status.guidance = Guidance::FacingCar;
            }
        }
        if status.guidance == Guidance::None {
            status.guidance = Guidance::Pbvs;
        }
        let twist = self.pbvs(current, &target, face_car.then_some(FACING_GAIN));
        Ok(match &disc {
            Some(disc) => self.keep_out_of(disc, current, &twist),
            None => twist,
        })
    }

    /// The map completed by the category's symmetry, as the alignment saw it.
    pub(super) fn completed_map(&self, alignment: &Alignment) -> KeypointSet {
        let points = if self.aligned_on_confident {
            self.reconstruction.confident_points()
        } else {
            self.reconstruction.points()
        };
        if alignment.method != AlignmentMethod::Symmetry {
            return points;
        }
        let up = Vector3::z();
        let up = self.config.upright_target.then_some(&up);
        match fit_symmetry_plane(
            &points,
            self.category.symmetry_pairs,
            self.category.lengthwise_pairs,
            up,
        ) {
            Some(plane) => complete_by_symmetry(&points, self.category.symmetry_pairs, &plane).0,
            None => points,
        }
    }

    /// The control law of the configured mode towards `target`; `turn_gain` replaces the
    /// gain of the rotation part when given (facing the car must keep up with the motion
    /// round it, which the PBVS gain alone lags by tens of degrees).
    pub(super) fn pbvs(&self, current: &Pose, target: &Pose, turn_gain: Option<f64>) -> Twist {
        let error = PoseError::between(current, target);
        let mut twist = match self.config.mode {
            ControlMode::FreeCamera6Dof => {
                let lambda = self.config.gain.gain(error.inf_norm());
                pbvs_6dof(&error, lambda)
            }
            ControlMode::Quadcopter4Dof => {
                let body_from_camera = self.config.body_from_camera;
                let level_current = LevelPose::from_camera(current, &body_from_camera);
                let level_target = LevelPose::from_camera(target, &body_from_camera);
                let yaw_error = wrap_angle(level_current.yaw - level_target.yaw);
                let e = (level_current.position - level_target.position)
                    .amax()
                    .max(libm::fabs(yaw_error));
                let lambda = self.config.gain.gain(e);
                // The error is rotated into the estimate's own level frame, which is the
                // body's frame whatever the odometry's drift.
                pbvs_4dof(&level_current, &level_target, lambda)
            }
        };
        if let Some(k) = turn_gain {
            twist.angular = match self.config.mode {
                ControlMode::FreeCamera6Dof => -error.theta_u * k,
                ControlMode::Quadcopter4Dof => {
                    let body_from_camera = self.config.body_from_camera;
                    let yaw_error = wrap_angle(
                        LevelPose::from_camera(current, &body_from_camera).yaw
                            - LevelPose::from_camera(target, &body_from_camera).yaw,
                    );
                    Vector3::new(0.0, 0.0, -yaw_error * k)
                }
            };
        }
        twist
    }

    /// `twist` without the velocity that would take the camera into the disc within a
    /// second.
    pub(super) fn keep_out_of(&self, disc: &StandoffDisc, current: &Pose, twist: &Twist) -> Twist {
        // The linear velocity in the world frame, whatever the command frame.
        let to_world = match self.config.mode {
            ControlMode::FreeCamera6Dof => current.rotation,
            ControlMode::Quadcopter4Dof => {
                yaw_rotation(LevelPose::from_camera(current, &self.config.body_from_camera).yaw)
            }
        };
        let v_world = to_world * twist.linear;
        let kept = keep_out(
            disc,
            &current.translation.vector,
            &v_world,
            KEEP_OUT_LOOKAHEAD_S,
        );
        Twist {
            linear: to_world.inverse() * kept,
            angular: twist.angular,
        }
    }
}
