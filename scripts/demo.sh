#!/usr/bin/env bash
# The main job: a closed-loop cross-instance servo run on the simulated drone (side view of
# one car -> front view of another), printing the result and where the plots are.
#   OUT=dir ./scripts/demo.sh      (default out/demo)
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh
# shellcheck source=/dev/null
source .cache/env.sh
out=${OUT:-out/demo}
cargo build --release -p crossvs-sim --bin crossvs-sim
exec target/release/crossvs-sim demo --out "$out"
