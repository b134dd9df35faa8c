//! The desired-keypoints JSON (`desired.keypoints` in a servo config, written by
//! `crossvs-perception desired`): parsed, checked and solved by PnP on the source car with
//! the fixed configuration's camera (`ConfigFile::desired_from_json`, the path
//! `load_inputs` takes). Round trip: a file the loader accepts (`from_json_str`), written
//! again, is accepted again with the same JSON.
#![no_main]

use crossvs_fuzz::fixed_config;
use crossvs_config::desired::DesiredKeypoints as DesiredKeypointsJson;
use libfuzzer_sys::fuzz_target;
use serde_json::Value;

/// Equal JSON, numbers within a few ulps: serde_json (without its `float_roundtrip`
/// feature) may read a printed f64 back one ulp off.
fn close(a: &Value, b: &Value) -> bool {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => match (x.as_f64(), y.as_f64()) {
            (Some(x), Some(y)) => {
                x == y || (x - y).abs() <= 4.0 * f64::EPSILON * x.abs().max(y.abs())
            }
            _ => x == y,
        },
        (Value::Array(x), Value::Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(x, y)| close(x, y))
        }
        (Value::Object(x), Value::Object(y)) => {
            x.len() == y.len() && x.iter().all(|(k, v)| y.get(k).is_some_and(|w| close(v, w)))
        }
        _ => a == b,
    }
}

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(json) = DesiredKeypointsJson::from_json_str(text, "fuzz.json") {
        let written = serde_json::to_value(&json).expect("serialises");
        let again = DesiredKeypointsJson::from_json_str(&written.to_string(), "written")
            .expect("what was accepted, written again, is accepted again");
        let again = serde_json::to_value(&again).expect("serialises");
        assert!(close(&again, &written), "{again} / {written}");
    }
    let c = fixed_config();
    let _ = c.file.desired_from_json(text, "fuzz.json", &c.source_model);
});
