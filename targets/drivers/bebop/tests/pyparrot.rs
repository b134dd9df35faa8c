//! Interop with a real, independent ARSDK3 client: pyparrot (from PyPI) flies the
//! emulator on 127.0.0.1. The virtual environment is created once under
//! `target/pyparrot-venv` (`pip install pyparrot zeroconf untangle`); if PyPI cannot be
//! reached the test FAILS, it never skips.
//!
//! pyparrot hard-codes TCP 44444, so this test needs that port free on 127.0.0.1.

mod common;

use std::time::Duration;

use common::pyparrot::{free_udp_port, run_script, start_emu_on_44444};
use common::{read_log, state_sequence, temp_path};

#[test]
fn pyparrot_takes_off_sets_limits_flies_forward_and_lands() {
    let log = temp_path("pyparrot-pose.csv");
    // Heading 30 deg left of north, so "forward" is not a world axis.
    let heading_deg = 30.0f64;
    let args = ["--start-yaw-deg".to_string(), heading_deg.to_string()];
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let _emu = start_emu_on_44444(&log, &args);
    let (status, results) = run_script(
        "fly.py",
        &[free_udp_port().to_string()],
        Duration::from_secs(90),
    );
    assert!(
        status.success(),
        "pyparrot script failed: {status}, {results:?}"
    );
    assert!(results.contains(&"connect=ok".to_string()), "{results:?}");
    assert!(
        results.contains(&"after_takeoff=hovering".to_string())
            || results.contains(&"after_takeoff=flying".to_string()),
        "{results:?}"
    );
    assert!(
        results.contains(&"max_tilt=10.0".to_string()),
        "{results:?}"
    );
    assert!(
        results.contains(&"max_altitude=5.0".to_string()),
        "{results:?}"
    );
    assert!(
        results.contains(&"after_land=landed".to_string()),
        "{results:?}"
    );

    // The emulator's own record.
    std::thread::sleep(Duration::from_millis(100));
    let rows = read_log(&log);
    let states = state_sequence(&rows);
    println!("emulator states: {states:?}");
    let pos = |name: &str| states.iter().position(|s| s == name);
    let (to, hv, la) = (pos("takingoff"), pos("hovering"), pos("landing"));
    assert_eq!(states.first().map(String::as_str), Some("landed"));
    assert_eq!(states.last().map(String::as_str), Some("landed"));
    assert!(to.is_some() && hv > to && la > hv, "{states:?}");
    let takeoff_rows: Vec<_> = rows.iter().filter(|r| r.state == "takingoff").collect();
    let takeoff_s = takeoff_rows.last().unwrap().t_s - takeoff_rows[0].t_s;
    assert!(takeoff_s >= 1.5, "takingoff lasted {takeoff_s:.2} s");
    let last = rows.last().unwrap();
    assert_eq!(last.max_tilt_deg, 10.0);
    assert_eq!(last.max_altitude_m, 5.0);

    // It moved forward along its heading, at pitch 50 % of 10 deg.
    let flown: Vec<_> = rows.iter().filter(|r| r.pcmd[2] == 50).collect();
    assert!(!flown.is_empty(), "no PCMD pitch 50 applied");
    assert!(flown.iter().all(|r| r.pcmd[0] == 1 && r.pcmd[1] == 0));
    let start = flown[0].pos;
    let end = last.pos;
    let h = heading_deg.to_radians();
    let d = [end[0] - start[0], end[1] - start[1]];
    let forward = d[0] * h.cos() + d[1] * h.sin();
    let lateral = -d[0] * h.sin() + d[1] * h.cos();
    println!("moved {forward:.2} m forward, {lateral:.2} m sideways");
    assert!(forward > 1.5, "forward {forward:.2} m");
    assert!(lateral.abs() < 0.1 * forward, "lateral {lateral:.2} m");
    assert!(
        (last.yaw - h).abs() < 0.01,
        "heading kept: {:.3} vs {h:.3}",
        last.yaw
    );
}
