#!/usr/bin/env bash
# Regenerates every deterministic table (and its plot) in the READMEs from the current code:
# the seeded, simulated sweeps, whose numbers repeat bit for bit on any machine and build
# profile. `--check` writes nothing and fails when a README shows other numbers than the
# code makes (CI runs it). See scripts/figures.py for the block format.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ -z "${CROSSVS_FIGURES_BIN_DIR:-}" ]; then
    cargo build --release -p crossvs-sim --bin crossvs-sim
    CROSSVS_FIGURES_BIN_DIR=target/release
fi
exec python3 scripts/figures.py --bin-dir "$CROSSVS_FIGURES_BIN_DIR" "$@"
