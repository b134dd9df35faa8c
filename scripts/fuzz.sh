#!/usr/bin/env bash
# Coverage-guided fuzzing of every decoder of untrusted bytes (fuzz/README.md).
#
#   scripts/fuzz.sh ci [SECONDS]     each target SECONDS (default 15) on the committed seeds
#   scripts/fuzz.sh long [SECONDS]   each target SECONDS (default 600), corpus kept in fuzz/corpus
#   scripts/fuzz.sh build            build the targets only
#
# FUZZ_TARGETS="a b" limits the run to those targets; FUZZ_RUNS=N also stops each target
# after N executions (whichever comes first: `FUZZ_RUNS=10000000 scripts/fuzz.sh long 36000`
# runs each to 10^7). FUZZ_SANITIZER=none builds and runs without AddressSanitizer (in
# target/no-sanitizer, beside the instrumented build): for targets whose code is safe Rust
# throughout, where the sanitizer only slows the search (fuzz/README.md). Installs what is missing
# (scripts/setup-fuzz.sh: the nightly toolchain, minimal profile, and cargo-fuzz).
# Targets run one at a time; the script fails when a target finds a crash, a leak or a
# timeout (the input is left in fuzz/artifacts/<target>/).
set -euo pipefail
cd "$(dirname "$0")/.."

mode=${1:-ci}
case "$mode" in
    ci) seconds=${2:-15} ;;
    long) seconds=${2:-600} ;;
    build) seconds=0 ;;
    *) echo "usage: $0 ci|long|build [SECONDS]" >&2; exit 2 ;;
esac

./scripts/setup-fuzz.sh

cd fuzz
sanitizer=()
if [ "${FUZZ_SANITIZER:-address}" = none ]; then
    sanitizer=(-s none)
    export CARGO_TARGET_DIR=target/no-sanitizer
fi
targets=${FUZZ_TARGETS:-$(cargo +nightly fuzz list)}
start=$(date +%s)
if [ -n "${FUZZ_TARGETS:-}" ]; then
    for t in $targets; do cargo +nightly fuzz build "${sanitizer[@]}" "$t"; done
else
    cargo +nightly fuzz build "${sanitizer[@]}"
fi
echo "fuzz: targets built in $(($(date +%s) - start)) s"
[ "$mode" = build ] && exit 0

mkdir -p target/logs
summary=()
failed=()
for t in $targets; do
    corpus="corpus/$t"
    mkdir -p "$corpus" "seeds/$t"
    # ci starts from the committed seeds alone, so a run is reproducible from a fresh clone.
    [ "$mode" = ci ] && rm -rf "${corpus:?}"/*
    log="target/logs/$t.log"
    echo "fuzz: $t for ${seconds} s${FUZZ_RUNS:+ or $FUZZ_RUNS executions}${sanitizer[*]:+ (no sanitizer)}"
    t0=$(date +%s)
    # New inputs go to the first folder (scratch); the seeds folder is only read.
    if cargo +nightly fuzz run "${sanitizer[@]}" "$t" "$corpus" "seeds/$t" -- \
        -max_total_time="$seconds" -rss_limit_mb=2048 -malloc_limit_mb=512 \
        -timeout=10 -print_final_stats=1 ${FUZZ_RUNS:+-runs="$FUZZ_RUNS"} >"$log" 2>&1; then
        status=ok
    else
        status=FAILED
        failed+=("$t")
        tail -n 40 "$log" >&2
    fi
    runs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -n 1)
    cov=$(grep -Eo 'cov: [0-9]+ ft: [0-9]+ corp: [0-9]+/[0-9]+[a-zA-Z]*' "$log" | tail -n 1 || true)
    summary+=("$(printf '%-24s %-6s %12s runs %6s s  %s' "$t" "$status" "${runs:-?}" "$(($(date +%s) - t0))" "${cov:-}")")
done

printf '%s\n' "fuzz: summary (logs in fuzz/target/logs/)" "${summary[@]}"
if ((${#failed[@]})); then
    echo "fuzz: FAILED: ${failed[*]} (inputs in fuzz/artifacts/)" >&2
    exit 1
fi
