//! The simulator's scenario TOML: parsed (`ScenarioFile::from_toml_str`), written back and
//! parsed again to the same text, then validated with two built-in cars
//! (`resolve_with_cars`: no car file is read).
#![no_main]

use std::sync::OnceLock;

use crossvs_world::cars::{builtin_car, CarModel};
use crossvs_world::scenario::ScenarioFile;
use libfuzzer_sys::fuzz_target;

fn cars() -> &'static (CarModel, CarModel) {
    static CARS: OnceLock<(CarModel, CarModel)> = OnceLock::new();
    CARS.get_or_init(|| {
        let car = |n| builtin_car(n).unwrap_or_else(|e| panic!("built-in car {n}: {e}"));
        (car("sedan_compact"), car("suv_large"))
    })
}

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(file) = ScenarioFile::from_toml_str(text, "fuzz.toml") else {
        return;
    };
    if let Ok(written) = toml::to_string(&file) {
        let again = ScenarioFile::from_toml_str(&written, "written").expect("written TOML parses");
        assert_eq!(toml::to_string(&again).expect("writes again"), written);
    }
    let (source, target) = cars();
    let _ = file.resolve_with_cars(source.clone(), target.clone());
});
