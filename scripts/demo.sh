#!/usr/bin/env bash
# The main job: the multi-process closed-loop demo on the simulated drone. The simulated
# quadcopter (crossvs-sim vehicle), the synthetic perception and the flight binary
# (crossvs-servo run) run as separate processes over
# iceoryx2; a camera drone servos from the side view of one car to the front view given on
# another. Prints the result and where the plots, CSV and flight log are.
#   OUT=dir ./scripts/demo.sh      (default out/demo)
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh
# shellcheck source=/dev/null
source .cache/env.sh
out=${OUT:-out/demo}
# The build the tests use too (scripts/build.sh), so ./scripts/test.sh afterwards builds
# only the tests.
./scripts/build.sh
exec target/debug/crossvs-sim demo --vehicle-process \
    --scenario targets/processes/sim/scenarios/demo_side_to_front.toml --out "$out"
