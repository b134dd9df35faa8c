#!/usr/bin/env bash
# The one build that the demo scripts and the test suite share: every binary of the
# workspace, in the dev profile (the workspace at opt-level 1, dependencies at 2, line
# tables only), with the features the multi-process runs need (crossvs-sim's iceoryx2
# perception and servo host, the emulators' iceoryx2 ground truth: crossvs-bebop-emu and
# crossvs-mavlink-emu). Binaries land in
# target/debug/. Run after scripts/setup.sh (it needs .cache/env.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=/dev/null
source .cache/env.sh
cargo build --workspace --bins --features crossvs-bebop/iceoryx2,crossvs-mavlink/iceoryx2
