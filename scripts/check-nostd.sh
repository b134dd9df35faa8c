#!/usr/bin/env bash
# Proves firmware_core is no_std and allocation-free:
#  1. its normal dependency tree turns on no `std` (or `alloc`) feature;
#  2. a freestanding `#![no_std] #![no_main]` binary that runs a servo tick links against
#     nothing but `core` and runs;
#  3. negative control: the same probe with nalgebra's `std` turned on must FAIL to link.
set -euo pipefail
cd "$(dirname "$0")/.."

echo "== no_std check 1: firmware_core's feature tree"
tree=$(cargo tree -e normal,features -p firmware_core)
if grep -E 'feature "(std|alloc)"' <<<"$tree"; then
    echo "FAIL: firmware_core's dependency tree turns on std or alloc" >&2
    exit 1
fi
echo "ok: no std or alloc feature"

echo "== no_std check 2: freestanding probe links and runs"
probe=targets/embedded/nostd_probe
(cd "$probe" && cargo build --quiet --target x86_64-unknown-linux-gnu)
bin="$probe/target/x86_64-unknown-linux-gnu/debug/crossvs-nostd-probe"
if nm "$bin" | grep -E ' U ' ; then
    echo "FAIL: the probe has undefined symbols" >&2
    exit 1
fi
"$bin" || { echo "FAIL: the probe exited with $?" >&2; exit 1; }
echo "ok: probe linked without std/alloc and ran a servo tick"

echo "== no_std check 3 (negative control): probe with nalgebra/std must not link"
if out=$(cd "$probe" && cargo build --quiet --target x86_64-unknown-linux-gnu --features std-control 2>&1); then
    echo "FAIL: the probe linked with std turned on: the check cannot fail" >&2
    exit 1
fi
grep -q 'duplicate lang item' <<<"$out" || { echo "FAIL: unexpected error: $out" >&2; exit 1; }
echo "ok: with std the probe fails as expected (duplicate lang item)"
