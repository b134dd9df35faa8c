#!/usr/bin/env bash
# The demo through the real ARSDK3 wire protocol: crossvs-servo flies crossvs-bebop-emu (the
# emulated Bebop 2) over UDP; the synthetic perception follows the emulator's true pose
# (iceoryx2). The emulator starts where the demo scenario starts (7.5 m left of the car).
#   OUT=dir ./scripts/demo-bebop-emu.sh      (default out/demo-bebop)
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh
# shellcheck source=/dev/null
source .cache/env.sh
out=${OUT:-out/demo-bebop}
mkdir -p "$out"
cargo build --release -p crossvs-servo -p crossvs-sim -p crossvs-bebop \
    --features crossvs-sim/ipc,crossvs-bebop/iceoryx2 --bins
pids=()
cleanup() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done; wait 2>/dev/null || true; }
trap cleanup EXIT INT TERM
target/release/crossvs-bebop-emu --tcp-port 47444 --c2d-port 0 --start -0.109 7.486 0 \
    --start-yaw-deg -90 --iceoryx2 --pose-log "$out/emulator_pose.csv" > "$out/emulator.log" 2>&1 &
pids+=($!)
sleep 1
target/release/crossvs-sim keypoints --scenario targets/sim/scenarios/demo_side_to_front.toml \
    > "$out/perception.log" 2>&1 &
pids+=($!)
sleep 1
target/release/crossvs-servo run --config targets/servo/config/demo_bebop_emu.toml \
    --log "$out/flight.mcap" --duration-s 70 2>&1 | tee "$out/servo.log" | grep -v INFO || true
target/release/crossvs-servo log-stats "$out/flight.mcap"
echo "emulator ground truth: $out/emulator_pose.csv; flight log: $out/flight.mcap"
