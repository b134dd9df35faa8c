//! The desired-keypoints JSON (`desired.keypoints` in a servo config, written by
//! `crossvs-perception desired`): parsed, checked and solved by PnP on the source car with
//! the fixed configuration's camera (`ConfigFile::desired_from_json`, the path
//! `load_inputs` takes). Round trip: a parsed file serialised again parses to the same JSON.
#![no_main]

use crossvs_fuzz::fixed_config;
use crossvs_servo::config::DesiredKeypointsJson;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(json) = serde_json::from_str::<DesiredKeypointsJson>(text) {
        let written = serde_json::to_string(&json).expect("serialises");
        let again: DesiredKeypointsJson = serde_json::from_str(&written).expect("parses again");
        assert_eq!(serde_json::to_string(&again).expect("serialises"), written);
    }
    let c = fixed_config();
    let _ = c.file.desired_from_json(text, "fuzz.json", &c.source_model);
});
