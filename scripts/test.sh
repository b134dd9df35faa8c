#!/usr/bin/env bash
# The whole test suite, from a fresh machine: set-up, the shared build (scripts/build.sh),
# the architecture check, the READMEs' deterministic tables, every crate's tests (unit, workspace integration,
# pyparrot interop, iceoryx2 multi-process), doc tests and the no_std proof. CI runs the
# fuzz targets and the cross-machine replays after it (.ci/run).
set -euo pipefail
cd "$(dirname "$0")/.."

./scripts/setup.sh
# shellcheck source=/dev/null
source .cache/env.sh

started=$(date +%s)
step() { echo "test.sh: [$(($(date +%s) - started)) s] $*"; }

# Tests that cross processes start the project's binaries from target/debug: build them
# here, with the features they need (the build the demo scripts share, scripts/build.sh),
# and tell the tests not to run cargo themselves.
step "building the binaries (scripts/build.sh)"
./scripts/build.sh
export CROSSVS_TESTS_NO_BUILD=1
# The house is the one ARCHITECTURE.md describes (crates, layers, no import circle).
step "checking the architecture (scripts/check-architecture.py)"
python3 scripts/check-architecture.py
# The Debian package's systemd units: their syntax and the command lines they make (a
# second; the package itself, scripts/package.sh, is too slow for here).
step "checking the package's systemd units (packaging/check-units.sh)"
./packaging/check-units.sh
# The READMEs' deterministic tables must be what the code makes now (a stale one fails).
step "checking the READMEs' deterministic tables (scripts/figures.sh --check)"
CROSSVS_FIGURES_BIN_DIR=target/debug ./scripts/figures.sh --check
step "running the tests"
if cargo nextest --version >/dev/null 2>&1; then
    cargo nextest run --workspace --no-fail-fast
else
    cargo test --workspace --no-fail-fast
fi
step "doc tests"
cargo test --workspace --doc
step "no_std proof (scripts/check-nostd.sh)"
./scripts/check-nostd.sh
step "done"
