#!/usr/bin/env bash
# Re-records the reference flight log (tests/data/reference.mcap) on this machine and
# rewrites the bare-metal replay's test vectors from it (tests/data/README.md). Needed
# after a deliberate change of the core's outputs, when the workspace test
# `reference_log` reports the log diverged.
set -euo pipefail
cd "$(dirname "$0")/.."
[ -f .cache/env.sh ] && source .cache/env.sh
# The same build as scripts/test.sh's (the same features: nothing is rebuilt).
cargo build --workspace --bins --features crossvs-bebop/iceoryx2
out=$(mktemp -d)
rc=0
target/debug/crossvs-sim demo --scenario tests/data/reference_scenario.toml --out "$out" --no-plots || rc=$?
# Exit 3: not converged, as expected of a 4 s flight.
[ $rc -eq 0 ] || [ $rc -eq 3 ] || exit $rc
cp "$out/flight.mcap" tests/data/reference.mcap
rm -rf "$out"
CROSSVS_BLESS=1 CROSSVS_TESTS_NO_BUILD=1 cargo nextest run --workspace -E 'binary(reference_log)'
ls -l tests/data/reference.mcap tests/data/reference.ticks tests/data/reference_setup.rs
