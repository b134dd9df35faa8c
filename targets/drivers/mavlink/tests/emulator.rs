//! The link flies the emulator (`crossvs-mavlink-emu`, a child process on 127.0.0.1), as
//! PX4 and as ArduPilot, through the servo's `VehicleLink`; checked against the
//! emulator's truth log.

mod common;

use std::time::{Duration, Instant};

use common::{clock, fly, link_config, Emu};
use crossvs_config::mavlink::OdometrySource;
use crossvs_mavlink::vehicle::MavlinkVehicle;
use crossvs_servo_host::VehicleLink;
use shm_schemas::vehicle_flags;

fn within(measured: f64, wanted: f64, fraction: f64) -> bool {
    (measured - wanted).abs() <= fraction * wanted.abs()
}

fn flight(extra: &[&str], odometry: OdometrySource) {
    let emu = Emu::start(extra);
    let config = link_config(emu.addr(), |t| {
        t.climb_to_m = Some(2.0);
        t.odometry = odometry;
    });
    let t0 = Instant::now();
    let mut vehicle = MavlinkVehicle::start(&config, clock(), &|| false).expect("start");
    println!("start-up took {:.1} s", t0.elapsed().as_secs_f64());
    let t = emu.truth();
    assert!(t.armed, "{t:?}");
    assert!(t.mode == "OFFBOARD" || t.mode == "GUIDED", "{t:?}");
    assert!((t.position_m[2] - 2.0).abs() < 0.1, "climbed to 2 m: {t:?}");
    let s = vehicle.state(crossvs_clock::monotonic_ns()).expect("state");
    let all = vehicle_flags::POSE_VALID | vehicle_flags::FLYING | vehicle_flags::LINK_UP;
    assert_eq!(s.flags & all, all);
    assert!((s.position_m[2] - 2.0).abs() < 0.1, "odometry z: {s:?}");
    assert!(
        crossvs_clock::monotonic_ns() - s.time_ns < 100_000_000,
        "fresh: {s:?}"
    );

    // Forward and left at once, turning left: each sign must come out right.
    fly(&mut vehicle, [0.6, 0.3, 0.0, 0.2], 5.0);
    let t = emu.truth();
    let hv = t.heading_velocity();
    println!(
        "heading-frame velocity {hv:?}, yaw rate {:.3}",
        t.yaw_rate_rad_s
    );
    assert!(within(hv[0], 0.6, 0.1) && within(hv[1], 0.3, 0.15), "{t:?}");
    assert!(within(t.yaw_rate_rad_s, 0.2, 0.1), "{t:?}");
    // Up and down.
    fly(&mut vehicle, [0.0, 0.0, 0.4, 0.0], 2.0);
    assert!(
        within(emu.truth().velocity_m_s[2], 0.4, 0.1),
        "{:?}",
        emu.truth()
    );
    fly(&mut vehicle, [0.0, 0.0, -0.3, 0.0], 2.0);
    assert!(
        within(emu.truth().velocity_m_s[2], -0.3, 0.1),
        "{:?}",
        emu.truth()
    );
    // The odometry's speed is the truth's, from the messages asked for.
    let s = vehicle.state(crossvs_clock::monotonic_ns()).unwrap();
    let speed = |v: [f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    assert!((speed(s.velocity_m_s) - speed(emu.truth().velocity_m_s)).abs() < 0.05);
    let counts = vehicle.link().odometry_counts();
    println!("odometry messages used: {counts:?}");
    match odometry {
        OdometrySource::Odometry => assert!(counts.odometry > 100 && counts.local_position == 0),
        OdometrySource::LocalPosition => {
            assert!(counts.local_position > 100 && counts.attitude > 100 && counts.odometry == 0)
        }
        OdometrySource::Auto => assert!(counts.odometry > 100),
    }
    // Hold: zero set-points, the vehicle stops.
    vehicle.hold(0).unwrap();
    fly(&mut vehicle, [0.0; 4], 3.0);
    let hv = emu.truth().heading_velocity();
    assert!(hv.iter().all(|v| v.abs() < 0.05), "{hv:?}");
    vehicle.finish().expect("land");
    let t = emu.wait_truth("disarmed", Duration::from_secs(10), |t| !t.armed);
    assert_eq!(t.flying_state, "Landed");
    assert!(t.position_m[2].abs() < 0.01, "{t:?}");
    assert_eq!(t.count("refused"), 0, "no command refused: {t:?}");
}

#[test]
fn px4_takes_off_enters_offboard_flies_each_axis_and_lands() {
    flight(&["--start-yaw-deg", "30"], OdometrySource::Auto);
}

#[test]
fn px4_odometry_only_flies_the_same() {
    flight(
        &["--odometry", "odometry", "--start-yaw-deg", "-120"],
        OdometrySource::Odometry,
    );
}

#[test]
fn ardupilot_guided_from_local_position_and_attitude() {
    flight(
        &["--autopilot", "ardupilot", "--odometry", "local-position"],
        OdometrySource::LocalPosition,
    );
}
