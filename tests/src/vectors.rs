//! The reference flight log (`tests/data/reference.mcap`) as test vectors for a core that
//! has no file system, no TOML and no MCAP reader: the bare-metal replay
//! (`targets/embedded/m7_replay`) includes them in its image.
//!
//! - [`setup_source`]: Rust source (`tests/data/reference_setup.rs`) with the servo's
//!   configuration as the log's header resolves it, the source model and the desired view,
//!   every float as its IEEE-754 bit pattern.
//! - [`ticks_bytes`]: `tests/data/reference.ticks`, the ticks file of `crossvs-tick-record`
//!   (its header, then every tick record exactly as the log's `crossvs/tick` channel holds
//!   it).
//!
//! Both are derived from the log only; the workspace test `reference_log` checks that the
//! committed files are what the committed log gives.

use std::fmt::Write as _;

use crossvs_servo::flightlog::LogContents;
use crossvs_servo::replay::{resolved_for_log, ReplayError};
use crossvs_tick_record::{ticks_header, RECORD_SIZE, TICKS_HEADER_SIZE};
use firmware_core::geometry::Pose;
use firmware_core::pbvs::GainSchedule;
use firmware_core::pnp::RobustLoss;
use firmware_core::servo::{ControlMode, ServoConfig};

/// The log's tick records as a ticks file (see the module docs).
pub fn ticks_bytes(log: &LogContents) -> Vec<u8> {
    let mut out = Vec::with_capacity(TICKS_HEADER_SIZE + log.records.len() * RECORD_SIZE);
    out.extend_from_slice(&ticks_header(log.records.len() as u32));
    let mut buf = [0u8; RECORD_SIZE];
    for r in &log.records {
        r.encode(&mut buf);
        out.extend_from_slice(&buf);
    }
    out
}

/// A float as an exact Rust expression, its decimal value beside it for people.
fn f64_expr(v: f64) -> String {
    format!("f64::from_bits(0x{:016x}) /* {v:e} */", v.to_bits())
}

fn f32_expr(v: f32) -> String {
    format!("f32::from_bits(0x{:08x}) /* {v:e} */", v.to_bits())
}

fn pose_expr(p: &Pose) -> String {
    let t = p.translation.vector;
    let q = p.rotation.into_inner();
    format!(
        "pose([{}, {}, {}], [{}, {}, {}, {}])",
        f64_expr(t.x),
        f64_expr(t.y),
        f64_expr(t.z),
        f64_expr(q.w),
        f64_expr(q.i),
        f64_expr(q.j),
        f64_expr(q.k)
    )
}

/// `ServoConfig` as a Rust expression. Every struct is taken apart field by field without
/// `..`, so a field added to the core's config fails to compile here (and the generated
/// struct literals fail in the replay crate) instead of being left out.
fn config_expr(c: &ServoConfig) -> String {
    let ServoConfig {
        intrinsics,
        body_from_camera,
        mode,
        gain,
        limits,
        stale_timeout_ns,
        min_keypoints,
        min_confidence,
        stereo_baseline_m,
        stereo_speed_m_s,
        still_speed_m_s,
        stereo_timeout_ns,
        converged_position_m,
        converged_rotation_rad,
        converged_dwell_ns,
        max_tracking_failures,
        reconstruction,
        upright_target,
        converged_relative_position,
        convergence_filter_ns,
        dead_reckoning_timeout_ns,
        search_after_ns,
        search_max_turn_rad,
        standoff_margin_m,
        pose_filter_ns,
        min_altitude_m,
    } = *c;
    let firmware_core::camera::CameraIntrinsics {
        fx,
        fy,
        cx,
        cy,
        width_px,
        height_px,
        distortion,
    } = intrinsics;
    let firmware_core::camera::Distortion { k1, k2, p1, p2, k3 } = distortion;
    let mode = match mode {
        ControlMode::FreeCamera6Dof => "ControlMode::FreeCamera6Dof",
        ControlMode::Quadcopter4Dof => "ControlMode::Quadcopter4Dof",
    };
    let gain = match gain {
        GainSchedule::Constant { lambda } => {
            format!("GainSchedule::Constant {{ lambda: {} }}", f64_expr(lambda))
        }
        GainSchedule::Adaptive {
            at_zero,
            at_infinity,
            slope_at_zero,
        } => format!(
            "GainSchedule::Adaptive {{ at_zero: {}, at_infinity: {}, slope_at_zero: {} }}",
            f64_expr(at_zero),
            f64_expr(at_infinity),
            f64_expr(slope_at_zero)
        ),
    };
    let firmware_core::pbvs::VelocityLimits {
        max_linear_m_s,
        max_angular_rad_s,
        max_linear_accel_m_s2,
        max_angular_accel_rad_s2,
    } = limits;
    let firmware_core::reconstruction::ReconstructionConfig {
        triangulation,
        bundle,
        pnp,
        keyframe_min_baseline_m,
        keyframe_min_angle_rad,
        min_init_points,
        new_point_min_parallax_rad,
        max_outlier_frames,
        max_refine_rms,
        keyframes_on_odometry,
        ray_gate_rad,
        ray_min_conditioning,
        max_rejected_sightings,
        ray_noise_rad,
        max_point_sigma_m,
    } = reconstruction;
    let firmware_core::triangulation::TriangulationConfig {
        min_parallax_rad,
        max_reprojection_error,
        min_depth_m,
        max_depth_m,
    } = triangulation;
    let firmware_core::bundle::BundleConfig {
        max_iterations,
        robust_scale: ba_robust_scale,
        initial_lambda,
        min_depth_m: ba_min_depth_m,
        function_tolerance,
    } = bundle;
    let firmware_core::pnp::PnpConfig {
        max_refine_iterations,
        outlier_threshold,
        robust_scale,
        min_inliers,
        robust_loss,
        max_hypotheses,
        ransac_confidence,
    } = pnp;
    let robust_loss = match robust_loss {
        RobustLoss::Huber => "RobustLoss::Huber",
        RobustLoss::Cauchy => "RobustLoss::Cauchy",
    };
    let f = f64_expr;
    format!(
        "ServoConfig {{
        intrinsics: CameraIntrinsics {{
            fx: {}, fy: {}, cx: {}, cy: {},
            width_px: {width_px}, height_px: {height_px},
            distortion: Distortion {{ k1: {}, k2: {}, p1: {}, p2: {}, k3: {} }},
        }},
        body_from_camera: {},
        mode: {mode},
        gain: {gain},
        limits: VelocityLimits {{
            max_linear_m_s: {}, max_angular_rad_s: {},
            max_linear_accel_m_s2: {}, max_angular_accel_rad_s2: {},
        }},
        stale_timeout_ns: {stale_timeout_ns},
        min_keypoints: {min_keypoints},
        min_confidence: {},
        stereo_baseline_m: {},
        stereo_speed_m_s: {},
        still_speed_m_s: {},
        stereo_timeout_ns: {stereo_timeout_ns},
        converged_position_m: {},
        converged_rotation_rad: {},
        converged_dwell_ns: {converged_dwell_ns},
        max_tracking_failures: {max_tracking_failures},
        reconstruction: ReconstructionConfig {{
            triangulation: TriangulationConfig {{
                min_parallax_rad: {}, max_reprojection_error: {},
                min_depth_m: {}, max_depth_m: {},
            }},
            bundle: BundleConfig {{
                max_iterations: {max_iterations}, robust_scale: {}, initial_lambda: {},
                min_depth_m: {}, function_tolerance: {},
            }},
            pnp: PnpConfig {{
                max_refine_iterations: {max_refine_iterations}, outlier_threshold: {},
                robust_scale: {}, min_inliers: {min_inliers}, robust_loss: {robust_loss},
                max_hypotheses: {max_hypotheses}, ransac_confidence: {},
            }},
            keyframe_min_baseline_m: {},
            keyframe_min_angle_rad: {},
            min_init_points: {min_init_points},
            new_point_min_parallax_rad: {},
            max_outlier_frames: {max_outlier_frames},
            max_refine_rms: {},
            keyframes_on_odometry: {keyframes_on_odometry},
            ray_gate_rad: {},
            ray_min_conditioning: {},
            max_rejected_sightings: {max_rejected_sightings},
            ray_noise_rad: {},
            max_point_sigma_m: {},
        }},
        upright_target: {upright_target},
        converged_relative_position: {},
        convergence_filter_ns: {convergence_filter_ns},
        dead_reckoning_timeout_ns: {dead_reckoning_timeout_ns},
        search_after_ns: {search_after_ns},
        search_max_turn_rad: {},
        standoff_margin_m: {},
        pose_filter_ns: {pose_filter_ns},
        min_altitude_m: {},
    }}",
        f(fx),
        f(fy),
        f(cx),
        f(cy),
        f(k1),
        f(k2),
        f(p1),
        f(p2),
        f(k3),
        pose_expr(&body_from_camera),
        f(max_linear_m_s),
        f(max_angular_rad_s),
        f(max_linear_accel_m_s2),
        f(max_angular_accel_rad_s2),
        f32_expr(min_confidence),
        f(stereo_baseline_m),
        f(stereo_speed_m_s),
        f(still_speed_m_s),
        f(converged_position_m),
        f(converged_rotation_rad),
        f(min_parallax_rad),
        f(max_reprojection_error),
        f(min_depth_m),
        f(max_depth_m),
        f(ba_robust_scale),
        f(initial_lambda),
        f(ba_min_depth_m),
        f(function_tolerance),
        f(outlier_threshold),
        f(robust_scale),
        f(ransac_confidence),
        f(keyframe_min_baseline_m),
        f(keyframe_min_angle_rad),
        f(new_point_min_parallax_rad),
        f(max_refine_rms),
        f(ray_gate_rad),
        f(ray_min_conditioning),
        f(ray_noise_rad),
        f(max_point_sigma_m),
        f(converged_relative_position),
        f(search_max_turn_rad),
        f(standoff_margin_m),
        f(min_altitude_m),
    )
}

/// The Rust source of `tests/data/reference_setup.rs` for a log (see the module docs).
pub fn setup_source(log: &LogContents) -> Result<String, ReplayError> {
    let resolved = resolved_for_log(log)?;
    let mut model = String::new();
    for p in &resolved.source_model {
        match p {
            Some(p) => {
                let _ = writeln!(
                    model,
                    "        Some(Point3::new({}, {}, {})),",
                    f64_expr(p.x),
                    f64_expr(p.y),
                    f64_expr(p.z)
                );
            }
            None => model.push_str("        None,\n"),
        }
    }
    Ok(format!(
        "// The reference flight log's setup (tests/data/reference.mcap), generated by
// crossvs-tests' `vectors::setup_source`: do not edit; see tests/data/README.md.

/// The log's build id.
pub const LOG_BUILD_ID: &str = {build:?};
/// The log's core id (`firmware_core::CORE_ID` of the core that recorded it).
pub const LOG_CORE_ID: &str = {core:?};
/// Bytes of one tick record in `reference.ticks`.
pub const RECORD_SIZE: usize = {RECORD_SIZE};

/// The servo's configuration, as the log's header resolves it.
pub fn config() -> ServoConfig {{
    {config}
}}

/// The source car's model.
pub fn source_model() -> KeypointSet {{
    [
{model}    ]
}}

/// The desired view.
pub fn desired() -> DesiredView {{
    DesiredView {{
        source_from_camera: {desired},
    }}
}}

fn pose(t: [f64; 3], q_wxyz: [f64; 4]) -> Pose {{
    Pose::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::new_unchecked(Quaternion::new(q_wxyz[0], q_wxyz[1], q_wxyz[2], q_wxyz[3])),
    )
}}
",
        build = log.header.build_id,
        core = log.header.core_id,
        config = config_expr(&resolved.servo),
        desired = pose_expr(&resolved.desired.source_from_camera),
    ))
}
