#!/usr/bin/env bash
# Installs what the fuzz targets need (fuzz/README.md); safe to run again:
#  - the nightly toolchain, minimal profile (cargo-fuzz builds with -Zsanitizer=address
#    and SanitizerCoverage, which are nightly-only flags);
#  - cargo-fuzz, pinned (built from crates.io: about 1.5 minutes on 2 cores).
set -euo pipefail

CARGO_FUZZ_VERSION=0.13.2

if ! rustup run nightly rustc --version >/dev/null 2>&1; then
    echo "setup-fuzz: installing the nightly toolchain (minimal profile)"
    rustup toolchain install nightly --profile minimal
fi
if ! cargo fuzz --version 2>/dev/null | grep -q "$CARGO_FUZZ_VERSION"; then
    echo "setup-fuzz: installing cargo-fuzz $CARGO_FUZZ_VERSION"
    start=$(date +%s)
    cargo install cargo-fuzz --locked --version "$CARGO_FUZZ_VERSION"
    echo "setup-fuzz: cargo-fuzz installed in $(($(date +%s) - start)) s"
fi
