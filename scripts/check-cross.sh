#!/usr/bin/env bash
# Determinism across machines: the reference flight log (tests/data/reference.mcap,
# recorded on x86-64) replayed bit for bit
#  1. by an aarch64 build of `crossvs-servo replay` (the companion computers: Raspberry Pi,
#     Jetson) under qemu-user;
#  2. by a Cortex-M7 build of firmware_core (targets/embedded/m7_replay, thumbv7em-none-eabihf,
#     target-cpu=cortex-m7) under qemu-system-arm (mps2-an500), reporting over
#     semihosting: the no_std core on real bare metal.
# (x86-64 is the workspace test `reference_log`.) Installs what it needs on Debian 12:
# Debian's rustc-web with its library sources (rustup cannot fetch other targets here, so
# std and core are built from source with -Z build-std), lld, the aarch64 cross gcc and
# qemu; qemu-system-arm is unpacked into .cache/ (installing it conflicts with newer
# qemu-utils). rustup's toolchain stays the default for everything else.
#
#   scripts/check-cross.sh            both
#   scripts/check-cross.sh m7         the Cortex-M7 replay and its negative control only
#   scripts/check-cross.sh aarch64    the aarch64 replay only
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD
checks=${*:-aarch64 m7}
wants() { [[ " $checks " == *" $1 "* ]]; }

APT_PACKAGES=(rustc-web cargo-web rust-web-src lld-22 gcc-aarch64-linux-gnu libc6-dev-arm64-cross qemu-user-static)
missing=()
for p in "${APT_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
updated=0
if ((${#missing[@]})); then
    echo "check-cross: installing ${missing[*]}"
    $SUDO apt-get update -qq && updated=1
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

# qemu-system-arm and the libraries it needs that the machine lacks, unpacked (not
# installed) into a cache folder.
qroot=$root/.cache/qemu-system-arm
qemu=$qroot/usr/bin/qemu-system-arm
if [ ! -x "$qemu" ]; then
    echo "check-cross: unpacking qemu-system-arm into $qroot"
    ((updated)) || $SUDO apt-get update -qq
    debs=$(mktemp -d)
    queue=(qemu-system-arm)
    seen=" "
    while ((${#queue[@]})); do
        p=${queue[0]}; queue=("${queue[@]:1}")
        [[ $seen == *" $p "* ]] && continue
        seen+="$p "
        if [ "$p" != qemu-system-arm ] && dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
            continue
        fi
        (cd "$debs" && apt-get download -qq "$p" >/dev/null 2>&1) || continue
        mapfile -t deps < <(apt-cache depends "$p" | awk '$1 == "Depends:" && $2 !~ /^</ {print $2}')
        [ "$p" = qemu-system-arm ] && deps=("${deps[@]/qemu-system-common/}")
        for d in "${deps[@]}"; do [ -n "$d" ] && queue+=("$d"); done
    done
    mkdir -p "$qroot"
    for f in "$debs"/*.deb; do dpkg-deb -x "$f" "$qroot"; done
    rm -rf "$debs"
fi
export LD_LIBRARY_PATH=$qroot/usr/lib/x86_64-linux-gnu${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}
"$qemu" -machine help | grep -q mps2-an500 || { echo "FAIL: $qemu has no mps2-an500" >&2; exit 1; }
unset LD_LIBRARY_PATH

# Debian's toolchain, library sources and all, by full path: rustup's proxies would pick
# its own rustc, which has no sources for build-std.
export RUSTC_BOOTSTRAP=1 RUSTC=/usr/bin/rustc RUSTDOC=/usr/bin/rustdoc
cargo=/usr/bin/cargo
log=tests/data/reference.mcap

a64=""
if wants aarch64; then
echo "== cross check 1: aarch64 crossvs-servo replay under qemu-user"
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc
export CC_aarch64_unknown_linux_gnu=aarch64-linux-gnu-gcc
export AR_aarch64_unknown_linux_gnu=aarch64-linux-gnu-ar
export BINDGEN_EXTRA_CLANG_ARGS_aarch64_unknown_linux_gnu="--sysroot=/usr/aarch64-linux-gnu"
$cargo build --quiet -p crossvs-servo --bin crossvs-servo --target aarch64-unknown-linux-gnu \
    -Z build-std=std,panic_abort --target-dir target/cross
bin=target/cross/aarch64-unknown-linux-gnu/debug/crossvs-servo
readelf -h "$bin" | grep -q AArch64 || { echo "FAIL: $bin is not an aarch64 binary" >&2; exit 1; }
set +e
out=$(qemu-aarch64-static -L /usr/aarch64-linux-gnu "$bin" replay "$log" 2>&1)
rc=$?
set -e
echo "$out"
[ $rc -eq 0 ] || { echo "FAIL: the aarch64 replay exited with $rc" >&2; exit 1; }
a64=$(sed -n 's/.*: \([0-9]*\) ticks replayed, outputs bit-identical$/\1/p' <<<"$out")
[ -n "$a64" ] && [ "$a64" -gt 0 ] || { echo "FAIL: the aarch64 replay did not report bit-identical ticks" >&2; exit 1; }
echo "ok: aarch64: $a64 ticks bit-identical"
fi
wants m7 || exit 0

echo "== cross check 2: Cortex-M7 firmware_core under qemu-system-arm (mps2-an500)"
# Builds the image (FEATURES: its cargo features) and runs it; sets `out` and `rc`.
m7_run() {
    (cd targets/embedded/m7_replay && $cargo build --quiet --release $1 \
        -Z build-std=core -Z build-std-features=compiler-builtins-mem)
    local elf=targets/embedded/m7_replay/target/thumbv7em-none-eabihf/release/crossvs-m7-replay
    set +e
    out=$(LD_LIBRARY_PATH=$qroot/usr/lib/x86_64-linux-gnu timeout 600 "$qemu" -machine mps2-an500 \
        -cpu cortex-m7 -nographic -monitor none -serial none \
        -semihosting-config enable=on,target=native -kernel "$elf" 2>&1)
    rc=$?
    set -e
    echo "$out"
}
m7_run ""
[ $rc -eq 0 ] || { echo "FAIL: the Cortex-M7 replay exited with $rc" >&2; exit 1; }
m7=$(sed -n 's/^m7-replay: \([0-9]*\) of \1 ticks replayed, outputs bit-identical$/\1/p' <<<"$out")
[ -n "$m7" ] && [ "$m7" -gt 0 ] || { echo "FAIL: the Cortex-M7 replay did not report every tick bit-identical" >&2; exit 1; }
[ -z "$a64" ] || [ "$m7" = "$a64" ] || { echo "FAIL: the Cortex-M7 replayed $m7 ticks, aarch64 $a64" >&2; exit 1; }
echo "ok: Cortex-M7: $m7 ticks bit-identical"

echo "== cross check 3 (negative control): a flipped bit in the last tick's logged command must be found"
m7_run "--features negative-control"
[ $rc -ne 0 ] && grep -q "DIVERGED at tick $((m7 - 1)): command.linear_m_s\[0\]" <<<"$out" \
    || { echo "FAIL: the Cortex-M7 replay did not report the flipped bit (exit $rc)" >&2; exit 1; }
echo "ok: the flipped bit is reported at tick $((m7 - 1)), exit $rc"
