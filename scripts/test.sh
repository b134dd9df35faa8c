#!/usr/bin/env bash
# The whole test suite, from a fresh machine: set-up, every crate's tests (unit, workspace
# integration, pyparrot interop, iceoryx2 multi-process), doc tests, the no_std proof and a
# short run of every fuzz target on its seeds (CROSSVS_SKIP_FUZZ=1 leaves that out).
set -euo pipefail
cd "$(dirname "$0")/.."

./scripts/setup.sh
# shellcheck source=/dev/null
source .cache/env.sh

# Tests that cross processes start the project's binaries from target/debug: build them
# here, with the features they need (crossvs-sim's iceoryx2 perception, the emulator's
# iceoryx2 ground truth), and tell the tests not to run cargo themselves.
cargo build --workspace --bins --features crossvs-sim/ipc,crossvs-bebop/iceoryx2
export CROSSVS_TESTS_NO_BUILD=1
# The READMEs' deterministic tables must be what the code makes now (a stale one fails).
CROSSVS_FIGURES_BIN_DIR=target/debug ./scripts/figures.sh --check
if cargo nextest --version >/dev/null 2>&1; then
    cargo nextest run --workspace --no-fail-fast
else
    cargo test --workspace --no-fail-fast
fi
cargo test --workspace --doc
./scripts/check-nostd.sh
# Installs the nightly toolchain and cargo-fuzz when missing (scripts/setup-fuzz.sh).
if [ "${CROSSVS_SKIP_FUZZ:-0}" != 1 ]; then
    ./scripts/fuzz.sh ci
fi
