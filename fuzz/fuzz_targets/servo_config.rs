//! The servo's config TOML: parsed (`ConfigFile::from_toml_str`), written back and parsed
//! again to the same text (`to_toml` round trip), then validated (`resolve_with`, with the
//! fixed source car and desired view so no file is read) and, when valid, the core built.
#![no_main]

use crossvs_config::servo_config::ConfigFile;
use crossvs_fuzz::fixed_config;
use crossvs_servo_host::build_servo;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(file) = ConfigFile::from_toml_str(text, "fuzz.toml") else {
        return;
    };
    if let Ok(written) = file.to_toml() {
        let again = ConfigFile::from_toml_str(&written, "written").expect("written TOML parses");
        assert_eq!(again.to_toml().expect("writes again"), written);
    }
    let fixed = fixed_config();
    if let Ok(resolved) = file.resolve_with(fixed.source_model, fixed.desired) {
        let _ = build_servo(&resolved);
    }
});
