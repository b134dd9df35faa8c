//! Computes the core's code id (`firmware_core::CORE_ID`): a hash of this crate's own
//! sources, so that a flight log names the core that recorded it and a replay by another
//! core says so instead of diverging silently.

use std::path::{Path, PathBuf};

/// FNV-1a, 64 bits: enough to tell two versions of the sources apart (not a security hash),
/// and written here so the build needs no dependency.
struct Fnv(u64);

impl Fnv {
    fn write(&mut self, bytes: &[u8]) {
        for b in bytes {
            self.0 ^= u64::from(*b);
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
}

fn sources(dir: &Path, out: &mut Vec<PathBuf>) -> std::io::Result<()> {
    for entry in std::fs::read_dir(dir)? {
        let path = entry?.path();
        if path.is_dir() {
            sources(&path, out)?;
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
    Ok(())
}

fn main() -> std::io::Result<()> {
    let root = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").unwrap_or_default());
    let mut files = vec![root.join("Cargo.toml")];
    sources(&root.join("src"), &mut files)?;
    // Sorted by the path inside the crate: the id does not depend on where the checkout is
    // or on the order the file system lists the files in.
    let mut named: Vec<(String, PathBuf)> = files
        .into_iter()
        .map(|p| {
            let rel = p.strip_prefix(&root).unwrap_or(&p).to_string_lossy();
            (rel.replace('\\', "/"), p)
        })
        .collect();
    named.sort();
    let mut hash = Fnv(0xcbf2_9ce4_8422_2325);
    for (rel, path) in &named {
        let bytes = std::fs::read(path)?;
        hash.write(rel.as_bytes());
        hash.write(&(bytes.len() as u64).to_le_bytes());
        hash.write(&bytes);
        println!("cargo:rerun-if-changed={}", path.display());
    }
    // A file added or removed changes the folder's listing.
    println!("cargo:rerun-if-changed=src");
    println!("cargo:rustc-env=CROSSVS_CORE_ID=fnv1a64:{:016x}", hash.0);
    Ok(())
}
