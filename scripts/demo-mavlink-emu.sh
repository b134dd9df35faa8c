#!/usr/bin/env bash
# The demo through MAVLink 2: crossvs-servo flies crossvs-mavlink-emu (an emulated PX4 in
# OFFBOARD, or with AUTOPILOT=ardupilot an ArduCopter in GUIDED, on the Bebop emulator's
# flight model) over UDP through its MAVLink link; the synthetic perception follows the
# emulator's true pose (iceoryx2); the run is judged against that true pose.
#   OUT=dir AUTOPILOT=px4|ardupilot ./scripts/demo-mavlink-emu.sh   (default out/demo-mavlink-px4)
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh
# shellcheck source=/dev/null
source .cache/env.sh
autopilot=${AUTOPILOT:-px4}
out=${OUT:-out/demo-mavlink-$autopilot}
./scripts/build.sh
# The demo prints its flight log's name (flight-N.mcap when an earlier flight's is there).
log=$(target/debug/crossvs-sim demo --mavlink-emulator --autopilot "$autopilot" \
    --scenario targets/processes/sim/scenarios/demo_side_to_front.toml --out "$out" |
    tee /dev/stderr | sed -n 's/^  flight log: //p')
target/debug/crossvs-servo log-stats "$log"
echo "emulator truth log: $out/emulator_truth.jsonl; flight log: $log"
