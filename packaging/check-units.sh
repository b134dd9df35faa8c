#!/usr/bin/env bash
# The package's systemd units checked in a second, without building or installing
# anything (scripts/test.sh and scripts/package.sh run it):
#  - `systemd-analyze verify` on copies whose binaries and EnvironmentFile point into a
#    temporary folder (stubs): no unknown key, no bad value, no missing dependency, the
#    man pages of Documentation= among packaging/man/;
#  - packaging/run-unit.py --print on them: the command lines the units' settings make
#    (the user, the limits, the CPUs, nice, the environment file's words);
#  - the servo unit's LimitRTPRIO covers the shipped config's fifo_priority.
set -euo pipefail
cd "$(dirname "$0")/.."
fail() { echo "check-units: FAIL: $*" >&2; exit 1; }
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
mkdir -p "$tmp/bin" "$tmp/units"
for b in crossvs-servo crossvs-perception; do printf '#!/bin/sh\n' > "$tmp/bin/$b"; chmod 755 "$tmp/bin/$b"; done
cp packaging/etc/perception.env "$tmp/perception.env"
for u in crossvs-perception crossvs-servo; do
    sed -e "s|/usr/bin/crossvs-|$tmp/bin/crossvs-|g" -e "s|/etc/crossvs/perception.env|$tmp/perception.env|" \
        "packaging/systemd/$u.service" > "$tmp/units/$u.service"
done

# Documentation=man:... must name the package's pages (packaging/man/).
mkdir -p "$tmp/man/man1"
cp packaging/man/*.1 "$tmp/man/man1/"
if command -v systemd-analyze >/dev/null; then
    man=(); command -v man >/dev/null || man=(--man=no)  # no man-db: the pages go unchecked
    out=$(MANPATH=$tmp/man systemd-analyze verify "${man[@]}" "$tmp/units/crossvs-perception.service" "$tmp/units/crossvs-servo.service" 2>&1) ||
        fail "systemd-analyze verify: $out"
    [ -z "$out" ] || fail "systemd-analyze verify: $out"
    echo "check-units: systemd-analyze verify: both units clean"
else
    echo "check-units: no systemd-analyze here: the units' syntax is not verified"
fi

expect() { # WHAT TEXT PATTERN...: each fixed-string pattern must occur in TEXT
    local what=$1 text=$2; shift 2
    for p in "$@"; do grep -qF -- "$p" <<<"$text" || fail "$what lacks '$p':"$'\n'"$text"; done
}
p=$(python3 packaging/run-unit.py "$tmp/units/crossvs-perception.service" --print)
expect "crossvs-perception.service" "$p" "taskset -c 1-3 nice -n 5 setpriv --reuid=crossvs --regid=crossvs --groups=crossvs,video --no-new-privs --" \
    "ORT_DYLIB_PATH=/usr/lib/crossvs/libonnxruntime.so." \
    "run --model /usr/share/crossvs/car_keypoints.onnx --source /etc/crossvs/bebop2.sdp --threads 1"
[[ $p == *"--threads 1" ]] || fail "an empty CROSSVS_PERCEPTION_ARGS must add no word: $p"
sed -i 's|^CROSSVS_PERCEPTION_ARGS=.*|CROSSVS_PERCEPTION_ARGS=--no-spin  --no-flip-test|' "$tmp/perception.env"
p=$(python3 packaging/run-unit.py "$tmp/units/crossvs-perception.service" --print)
[[ $p == *"--threads 1 --no-spin --no-flip-test" ]] || fail "CROSSVS_PERCEPTION_ARGS must split on spaces: $p"
s=$(python3 packaging/run-unit.py "$tmp/units/crossvs-servo.service" --print --as-systemd)
expect "crossvs-servo.service" "$s" \
    "prlimit --rtprio=50:50 --memlock=unlimited:unlimited setpriv --reuid=crossvs --regid=crossvs --groups=crossvs --no-new-privs --" \
    "crossvs-servo check --config /etc/crossvs/servo.toml" "crossvs-servo run --config /etc/crossvs/servo.toml"
[ "$(wc -l <<<"$s")" -eq 2 ] || fail "crossvs-servo.service: ExecStartPre then ExecStart, got: $s"
echo "check-units: run-unit.py: the units' command lines as expected"

rtprio=$(sed -n 's/^LimitRTPRIO=//p' packaging/systemd/crossvs-servo.service)
fifo=$(sed -n 's/^fifo_priority = \([0-9]*\).*/\1/p' targets/processes/servo/config/bebop.toml)
[ -n "$rtprio" ] && [ -n "$fifo" ] && [ "$rtprio" -ge "$fifo" ] ||
    fail "LimitRTPRIO=$rtprio in crossvs-servo.service must be >= the shipped fifo_priority ($fifo)"
echo "check-units: ok (LimitRTPRIO=$rtprio >= fifo_priority $fifo)"
