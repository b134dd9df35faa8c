#!/usr/bin/env bash
# The demo through the real ARSDK3 wire protocol: crossvs-servo flies crossvs-bebop-emu (the
# emulated Bebop 2) over UDP through its Bebop link; the synthetic perception follows the
# emulator's true pose (iceoryx2); the run is judged against that true pose.
#   OUT=dir ./scripts/demo-bebop-emu.sh      (default out/demo-bebop)
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh
# shellcheck source=/dev/null
source .cache/env.sh
out=${OUT:-out/demo-bebop}
./scripts/build.sh
# The demo prints its flight log's name (flight-N.mcap when an earlier flight's is there).
log=$(target/debug/crossvs-sim demo --bebop-emulator \
    --scenario targets/processes/sim/scenarios/demo_side_to_front.toml --out "$out" |
    tee /dev/stderr | sed -n 's/^  flight log: //p')
target/debug/crossvs-servo log-stats "$log"
echo "emulator ground truth: $out/emulator_pose.csv; flight log: $log"
