//! Puts `memory.x` where cortex-m-rt's `link.x` finds it, and rebuilds when the test
//! vectors change.

use std::path::PathBuf;

fn main() -> std::io::Result<()> {
    let out = PathBuf::from(std::env::var_os("OUT_DIR").unwrap_or_default());
    std::fs::copy("memory.x", out.join("memory.x"))?;
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed=memory.x");
    println!("cargo:rerun-if-changed=../../../tests/data/reference.ticks");
    println!("cargo:rerun-if-changed=../../../tests/data/reference_setup.rs");
    Ok(())
}
