//! Placeholder, replaced by the emulator.
fn main() {}
