//! A config with each kind of error, given to `crossvs-servo run`: a clear error that names
//! the field (or the line), a non-zero exit, and nothing flown: no flight log written, and
//! with a Bebop link, no handshake with the drone (`crossvs-bebop-emu` running beside it
//! hears nothing).

use std::time::Duration;

use crossvs_config::servo_config::{ConfigFile, DesiredToml};
use crossvs_tests::{
    emulator_link, servo_config, spawn_emulator, spawn_servo_run, temp_dir, unique_prefix,
    write_config, write_scenario,
};

/// One broken config: how it is broken, and what its error must say.
struct Case {
    name: &'static str,
    edit: Box<dyn Fn(&mut ConfigFile)>,
    /// Text edit of the written TOML, after `edit`.
    text: Box<dyn Fn(String) -> String>,
    says: &'static [&'static str],
}

fn case(
    name: &'static str,
    edit: impl Fn(&mut ConfigFile) + 'static,
    says: &'static [&'static str],
) -> Case {
    Case {
        name,
        edit: Box::new(edit),
        text: Box::new(|t| t),
        says,
    }
}

fn text_case(
    name: &'static str,
    text: impl Fn(String) -> String + 'static,
    says: &'static [&'static str],
) -> Case {
    Case {
        name,
        edit: Box::new(|_| {}),
        text: Box::new(text),
        says,
    }
}

/// `text` with its first line starting `key =` replaced by `line`.
fn replace_line(text: &str, key: &str, line: &str) -> String {
    let mut done = false;
    text.lines()
        .map(|l| {
            if !done && l.starts_with(&format!("{key} =")) {
                done = true;
                line.to_string()
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn a_config_with_each_kind_of_error_is_refused_naming_the_field_and_nothing_flies() {
    let dir = temp_dir("faults-config");
    let scenario = write_scenario(&dir, "");
    let prefix = unique_prefix("faults-config");
    let emulator = spawn_emulator(&scenario, &prefix, &dir);
    let port = emulator.tcp_port;
    let cases = [
        text_case(
            "TOML syntax",
            |t| format!("{t}\nrate_hz = = 5\n"),
            &["line", "rate_hz"],
        ),
        text_case(
            "unknown field",
            |t| t.replacen("[servo]\n", "[servo]\nmin_keypionts = 6\n", 1),
            &["min_keypionts"],
        ),
        text_case(
            "wrong type",
            |t| replace_line(&t, "rate_hz", "rate_hz = \"fast\""),
            &["rate_hz"],
        ),
        text_case(
            "missing section",
            |t| t.replacen("[source]\n", "[no_source]\n", 1),
            &["no_source"],
        ),
        case("out of range", |c| c.rate_hz = 0.0, &["rate_hz"]),
        case(
            "out of range, nested",
            |c| c.servo.gain = Some(-1.0),
            &["servo.gain"],
        ),
        case(
            "not a number",
            |c| c.servo.min_confidence = Some(f32::NAN),
            &["servo.min_confidence"],
        ),
        case(
            "unknown car",
            |c| c.source.car = "no_such_car".into(),
            &["source.car", "no_such_car"],
        ),
        case(
            "missing file",
            |c| {
                c.desired = DesiredToml {
                    keypoints: Some("missing.json".into()),
                    view: None,
                }
            },
            &["missing.json"],
        ),
        case(
            "bad drone link setting",
            move |c| {
                c.link = emulator_link(port);
                if let Some(b) = c.link.bebop.as_mut() {
                    b.arsdk.pcmd_period_ms = 0;
                }
            },
            &["pcmd_period_ms"],
        ),
        case(
            "bad drone safety limit",
            move |c| {
                c.link = emulator_link(port);
                if let Some(b) = c.link.bebop.as_mut() {
                    b.arsdk.safety.max_speed_m_s = -1.0;
                }
            },
            &["max_speed_m_s"],
        ),
    ];
    for (i, c) in cases.iter().enumerate() {
        let mut config = servo_config(&scenario, &prefix);
        (c.edit)(&mut config);
        let path = write_config(&dir, &format!("bad{i}.toml"), &config);
        let text = (c.text)(std::fs::read_to_string(&path).unwrap());
        std::fs::write(&path, text).unwrap();
        let log = dir.join(format!("flight{i}.mcap"));
        let mut servo = spawn_servo_run(&path, &log, &format!("bad{i}"), &dir);
        let status = servo
            .wait_exit(Duration::from_secs(20))
            .unwrap_or_else(|| panic!("{}: the servo did not exit", c.name));
        let out = servo.output();
        // The error, from its first line to the end (a parser's message shows the line).
        let error = out
            .find("error:")
            .map(|i| &out[i..])
            .unwrap_or_else(|| panic!("{}: no error in\n{out}", c.name));
        println!(
            "{:<24} exit {:?}: {}",
            c.name,
            status.code(),
            error.lines().next().unwrap_or("").trim()
        );
        assert!(!status.success(), "{}: exit {status}\n{out}", c.name);
        for s in c.says {
            assert!(
                error.contains(s),
                "{}: the error does not say {s:?}: {error}",
                c.name
            );
        }
        assert!(!log.exists(), "{}: a flight log was written", c.name);
    }
    // Nothing flown: the drone never heard from the servo.
    std::thread::sleep(Duration::from_millis(200));
    let emu_out = emulator.proc.output();
    assert!(!emu_out.contains("handshake"), "{emu_out}");
    drop(emulator);
    let _ = std::fs::remove_dir_all(&dir);
}
