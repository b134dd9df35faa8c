#!/usr/bin/env bash
# The package on this machine (packaging/README.md, "Tested on this machine"): install,
# the units, the visual demo flown by the two units' ExecStart commands (perception on
# rendered frames, the servo flying the emulated Bebop), the preflight with the units'
# limits, upgrade, remove, purge; the flight logs in /var/lib/crossvs/flights/ are listed
# after each step and must all still be there.
#   packaging/test-install.sh OLD.deb NEW.deb     (root; modifies this machine)
# The simulated drone's side is not in the package: `crossvs-sim` (the renderer, `frames`,
# and `demo` for the flight's config and the ground truth) from $CROSSVS_SIM, else
# target/{release,debug}/crossvs-sim.
set -euo pipefail
cd "$(dirname "$0")/.."
old=$(realpath "$1") new=$(realpath "$2")
[ "$(id -u)" -eq 0 ] || { echo "test-install: needs root" >&2; exit 1; }
sim=${CROSSVS_SIM:-}
for c in target/release/crossvs-sim target/debug/crossvs-sim; do [ -n "$sim" ] || [ ! -x "$c" ] || sim=$c; done
[ -n "$sim" ] || { echo "test-install: no crossvs-sim (build it, or set CROSSVS_SIM)" >&2; exit 1; }
work=$(mktemp -d /tmp/crossvs-test-install.XXXXXX)
chmod 755 "$work"
cp "$sim" "$work/crossvs-sim"  # a copy: the build tree may be rebuilt meanwhile
scenario=$work/demo_visual.toml
cp targets/processes/sim/scenarios/demo_visual.toml "$scenario"
chmod 644 "$scenario"
ORT=/usr/lib/crossvs/libonnxruntime.so.1.32.0
runit() { python3 packaging/run-unit.py "$@"; }
as_crossvs() { setpriv --reuid=crossvs --regid=crossvs --init-groups -- env HOME=/var/lib/crossvs "$@"; }
# A process in the background as the crossvs user, its pid in pids: setpriv is the job
# itself (a function in the background would be a subshell, and its pid not the process's).
spawn_crossvs() { # LOG COMMAND...
    local log=$1; shift
    setpriv --reuid=crossvs --regid=crossvs --init-groups -- env HOME=/var/lib/crossvs "$@" > "$log" 2>&1 &
    pids+=($!)
}
flights() { echo "-- /var/lib/crossvs/flights/ ($1):"; ls -l /var/lib/crossvs/flights/ | sed 's/^/   /'; }
pids=()
stop_all() { # SIGTERM (a background job ignores SIGINT), the last started first; then wait
    local i
    for ((i = ${#pids[@]} - 1; i >= 0; i--)); do kill -TERM "${pids[i]}" 2>/dev/null || true; done
    for p in "${pids[@]}"; do wait "$p" 2>/dev/null || true; done
    pids=()
}
trap stop_all EXIT

if dpkg -s crossvs >/dev/null 2>&1; then
    echo "== 0. purging the crossvs installed before ($(dpkg-query -W -f='${Version}' crossvs)): the flight logs stay"
    dpkg --purge crossvs >/dev/null
fi
echo "== 1. install $(basename "$old")"
DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$old" >/dev/null
dpkg -s crossvs | grep -E '^(Status|Version|Depends):'
getent passwd crossvs
ls -ld /var/lib/crossvs /var/lib/crossvs/flights
dpkg -L crossvs | grep -E '^/(usr/bin|usr/lib/crossvs|usr/share/crossvs|etc/crossvs|lib/systemd)/.' | sed 's/^/   /'
for b in /usr/bin/crossvs-*; do echo "   $(file -b "$b" | cut -d, -f1-2): $b"; done

echo "== 2. the units"
if [ -d /run/systemd/system ]; then
    systemd-analyze verify /lib/systemd/system/crossvs-perception.service /lib/systemd/system/crossvs-servo.service
    echo "   verify: no complaints"
else
    echo "   systemd is not PID 1 here ($(ps -p 1 -o comm=)): they are run by packaging/run-unit.py"
    systemd-analyze verify /lib/systemd/system/crossvs-perception.service /lib/systemd/system/crossvs-servo.service 2>&1 |
        sed 's/^/   verify: /'
fi
for u in perception servo; do runit /lib/systemd/system/crossvs-$u.service --print | sed 's/^/   /'; done

echo "== 3. the visual demo through the units: crossvs-bebop-emu, crossvs-sim frames, then"
echo "   crossvs-perception.service's ExecStart and crossvs-servo.service's (ExecStartPre too)"
# The flight's config and desired keypoints are the ones `crossvs-sim demo --visual
# --bebop-emulator` writes (from the scenario, the desired view detected by the packaged
# perception on its rendered image) before it starts its processes: a one-second demo,
# with the packaged binaries, on the services' prefix `crossvs`. Its own flight is cut
# short and not judged.
chown crossvs:crossvs "$work"
as_crossvs env ORT_DYLIB_PATH=$ORT "$work/crossvs-sim" demo --visual --bebop-emulator \
    --scenario "$scenario" --out "$work/prep" --prefix crossvs --duration-s 1 --no-plots \
    --servo-bin /usr/bin/crossvs-servo --perception-bin /usr/bin/crossvs-perception \
    --emulator-bin /usr/bin/crossvs-bebop-emu --model /usr/share/crossvs/car_keypoints.onnx \
    > "$work/prep.log" 2>&1 || true
[ -f "$work/prep/servo.toml" ] && [ -f "$work/prep/desired.json" ] ||
    { cat "$work/prep.log"; echo "test-install: the demo wrote no servo.toml/desired.json" >&2; exit 1; }
# The ground truth of the scenario (its desired camera in the world): the in-process run.
"$work/crossvs-sim" run --scenario "$scenario" --out "$work/truth" --no-plots > "$work/truth.log" 2>&1 || true
[ -f "$work/truth/result.json" ] || { cat "$work/truth.log"; echo "test-install: no ground truth" >&2; exit 1; }
# Where the demo's emulator started (on the ground below the scenario's start, its heading).
read -r x0 y0 yaw0 < <(python3 - "$work/prep/emulator_pose.csv" <<'PY'
import csv, math, sys
r = next(csv.DictReader(open(sys.argv[1])))
print(r["x_m"], r["y_m"], math.degrees(float(r["yaw_rad"])))
PY
)
# /etc/crossvs/servo.toml (a conffile: these edits must survive the upgrade below): the
# demo's config with the packaged [realtime] (SCHED_FIFO 50, mlockall, the loop on CPU 0),
# the emulator on a fixed port, the desired keypoints by their path, the flight log in the
# flights folder, hovering at the end of a 75 s flight.
python3 - "$work/prep/servo.toml" "$work/desired.json" > /etc/crossvs/servo.toml <<'PY'
import re, sys
text, desired = open(sys.argv[1]).read(), sys.argv[2]
def sub(pattern, repl, count=1):
    global text
    text, n = re.subn(pattern, repl, text, count=count, flags=re.M)
    assert n == count, pattern
sub(r'^duration_s = .*$', 'duration_s = 75.0')
sub(r'^\[realtime\]\n(?:(?!\[).*\n)*', '[realtime]\nfifo_priority = 50\nlock_memory = true\ncpu = 0\n\n')
sub(r'^drone = "127\.0\.0\.1:\d+"', 'drone = "127.0.0.1:47444"')
sub(r'^keypoints = "desired\.json"', f'keypoints = "{desired}"')
sub(r'^on_exit = .*$', 'on_exit = "hover"')
sub(r'^\[log\]\n', '[log]\npath = "/var/lib/crossvs/flights/flight.mcap"\n')
print(text, end="")
PY
cp "$work/prep/desired.json" "$work/desired.json"
chmod 644 /etc/crossvs/servo.toml "$work/desired.json"
grep -nE '^(rate_hz|duration_s|fifo_priority|lock_memory|cpu|drone|keypoints|climb_to_m|on_exit|path) ' /etc/crossvs/servo.toml | sed 's/^/   /'
sed -i 's|^CROSSVS_SOURCE=.*|CROSSVS_SOURCE=iceoryx2:crossvs/frames|' /etc/crossvs/perception.env
grep -E '^CROSSVS_' /etc/crossvs/perception.env | sed 's/^/   perception.env: /'
spawn_crossvs "$work/emulator.log" /usr/bin/crossvs-bebop-emu --bind 127.0.0.1 --tcp-port 47444 --c2d-port 0 \
    --start "$x0" "$y0" 0 --start-yaw-deg "$yaw0" --iceoryx2 \
    --ground-truth-service crossvs/sim/ground_truth --pose-log "$work/emulator_pose.csv"
spawn_crossvs "$work/frames.log" "$work/crossvs-sim" frames --scenario "$scenario" --prefix crossvs
sleep 1
# run-unit.py execs the unit's command: this pid is crossvs-perception's.
python3 packaging/run-unit.py /lib/systemd/system/crossvs-perception.service > "$work/perception.log" 2>&1 &
pids+=($!)
t=$(date +%s)
runit /lib/systemd/system/crossvs-servo.service > "$work/servo.log" 2>&1 || echo "   servo: exit $?"
echo "   servo: $(( $(date +%s) - t )) s; its output ($work/servo.log):"
grep -vE '^\s*$|flying state' "$work/servo.log" | cut -c1-220 | tail -12 | sed 's/^/   | /'
stop_all
left=$(ps -u crossvs -o pid=,stat=,comm= | awk '$2 !~ /^Z/' || true)
[ -z "$left" ] || { echo "test-install: still running after the flight: $left" >&2; exit 1; }
echo "   perception ($work/perception.log): $(grep -ciE 'error|panick' "$work/perception.log" || true) error lines; the last rate: $(grep -o 'fps=[^ ]*' "$work/perception.log" | tail -1)"
log=$(ls -t /var/lib/crossvs/flights/*.mcap | head -1)
python3 - "$work/emulator_pose.csv" "$work/truth/result.json" /etc/crossvs/servo.toml <<'PY'
import csv, json, math, re, sys
rows = list(csv.DictReader(open(sys.argv[1])))
truth = json.load(open(sys.argv[2]))
cfg = open(sys.argv[3]).read()
def rot(q):
    w, x, y, z = q
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]
def mul(a, b): return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
def apply(r, v): return [sum(r[i][k] * v[k] for k in range(3)) for i in range(3)]
mount_q = json.loads(re.search(r'^\[mount\]\n(?:.*\n)*?orientation_wxyz = (\[.*\])', cfg, re.M).group(1))
offset = json.loads(re.search(r'^\[mount\]\n(?:.*\n)*?offset_m = (\[.*\])', cfg, re.M).group(1))
last = rows[-1]
body_r = rot([float(last[k]) for k in ("qw", "qx", "qy", "qz")])
body_p = [float(last[k]) for k in ("x_m", "y_m", "z_m")]
cam_p = [p + d for p, d in zip(body_p, apply(body_r, offset))]
cam_axis = apply(mul(body_r, rot(mount_q)), [0, 0, 1])
want_p = truth["ground_truth_desired_position_m"]
want_axis = apply(rot(truth["ground_truth_desired_orientation_wxyz"]), [0, 0, 1])
err = math.dist(cam_p, want_p)
rel = err / truth["camera_target_distance_m"]
heading = lambda a: math.degrees(math.atan2(a[1], a[0]))
dyaw = (heading(cam_axis) - heading(want_axis) + 180) % 360 - 180
print(f"   final camera (emulator's true pose, t = {float(last['t_s']):.1f} s): "
      f"{err:.3f} m from the desired camera = {100 * rel:.2f} % of the "
      f"{truth['camera_target_distance_m']:.2f} m distance, heading off by {dyaw:.2f} deg")
ok = rel <= 0.05 and abs(dyaw) <= 5
print("   " + ("flown to the desired view" if ok else "NOT at the desired view (5 %, 5 deg)"))
sys.exit(0 if ok else 1)
PY
ls -l "$log"
/usr/bin/crossvs-servo log-stats "$log" | head -12 | sed 's/^/   /'
/usr/bin/crossvs-servo replay "$log" | tail -2
flights "after the flight"

echo "== 4. the preflight as the crossvs user: with the servo unit's limits, then without"
# The packaged /etc/crossvs/servo.toml (a real Bebop's: SCHED_FIFO 50, mlockall, the loop
# on CPU 0) pointed at the emulator, which answers on its port.
dpkg-deb --fsys-tarfile "$old" | tar -xO ./etc/crossvs/servo.toml |
    sed 's/^drone = "192.168.42.1:44444"/drone = "127.0.0.1:47444"/' > "$work/servo-real.toml"
chmod 644 "$work/servo-real.toml"
spawn_crossvs "$work/emulator2.log" /usr/bin/crossvs-bebop-emu --bind 127.0.0.1 --tcp-port 47444 --c2d-port 0
sleep 1
check=(env ORT_DYLIB_PATH=$ORT /usr/bin/crossvs-servo check
       --deployment --config "$work/servo-real.toml" --model /usr/share/crossvs/car_keypoints.onnx)
echo "-- under crossvs-servo.service's settings (User=crossvs, LimitRTPRIO=50, LimitMEMLOCK=infinity):"
runit /lib/systemd/system/crossvs-servo.service --exec "${check[@]}" 2>&1 | grep -v '^  ' | sed 's/^/   /' || true
echo "-- as the crossvs user without the unit, with Debian's default limits of a login (rtprio 0, memlock 8 MiB):"
as_crossvs prlimit --rtprio=0:0 --memlock=8388608:8388608 "${check[@]}" 2>&1 | grep -v '^  ' | sed 's/^/   /' || true
stop_all

echo "== 5. upgrade to $(basename "$new")"
DEBIAN_FRONTEND=noninteractive apt-get install -y -qq -o Dpkg::Options::=--force-confold "$new" >/dev/null
dpkg -s crossvs | grep -E '^(Status|Version):'
grep -E '^(duration_s|drone) ' /etc/crossvs/servo.toml | sed 's/^/   kept conffile edit: /'
grep -E '^CROSSVS_SOURCE' /etc/crossvs/perception.env | sed 's/^/   kept conffile edit: /'
flights "after the upgrade"

echo "== 6. remove"
DEBIAN_FRONTEND=noninteractive apt-get remove -y -qq crossvs >/dev/null
dpkg -l crossvs | tail -1
ls /usr/bin/crossvs-servo 2>/dev/null || echo "   /usr/bin/crossvs-servo: gone"
ls /etc/crossvs/
flights "after remove"

echo "== 7. purge"
dpkg --purge crossvs >/dev/null
{ dpkg -l crossvs 2>&1 || true; } | tail -1
ls -d /etc/crossvs 2>/dev/null || echo "   /etc/crossvs: gone"
getent passwd crossvs || echo "   user crossvs: gone"
flights "after purge"
echo "test-install: ok ($work)"
