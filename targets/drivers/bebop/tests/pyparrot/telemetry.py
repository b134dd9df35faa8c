"""Flies the crossvs Bebop emulator with pyparrot through single-axis PCMD segments and
records what pyparrot received and decoded.

Usage: python telemetry.py DRONE_IP UDP_RECEIVE_PORT CAPTURE.jsonl

CAPTURE.jsonl gets one JSON object per line, times from time.monotonic_ns()
(CLOCK_MONOTONIC, the clock of the emulator's --truth-log):
- {"datagram": HEX, "t_ns": T, "sensors": [[NAME, VALUE, F64_BITS], ...]}: every UDP
  datagram pyparrot handled, as received, and the sensor updates pyparrot's own parser
  made from it (NAME as in `bebop.sensors.sensors_dict`, VALUE before pyparrot's enum
  lookup; F64_BITS the IEEE-754 bits of a float VALUE, else null);
- {"segment": NAME, "roll": R, "pitch": P, "yaw": Y, "gaz": G, "t0_ns": T0, "t1_ns": T1}:
  one PCMD segment flown with fly_direct (pyparrot sends PCMD at 10 Hz).
Prints `RESULT key=value` lines; exits non-zero on failure.
"""
import json
import struct
import sys
import threading
import time

from pyparrot.Bebop import Bebop

# name, roll, pitch, yaw, gaz (percent); each for MOVE_S, then centred sticks for HOVER_S.
SEGMENTS = [
    ("pitch+", 0, 50, 0, 0),
    ("pitch-", 0, -50, 0, 0),
    ("roll+", 50, 0, 0, 0),
    ("roll-", -50, 0, 0, 0),
    ("yaw+", 0, 0, 50, 0),
    ("yaw-", 0, 0, -50, 0),
    ("gaz+", 0, 0, 0, 50),
    ("gaz-", 0, 0, 0, -50),
]
MOVE_S = 1.0
HOVER_S = 0.5


def main():
    ip, udp_port, capture_path = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    out = open(capture_path, "w")
    lock = threading.Lock()

    def write(obj):
        with lock:
            out.write(json.dumps(obj) + "\n")
            out.flush()

    bebop = Bebop(drone_type="Bebop2", ip_address=ip)
    conn = bebop.drone_connection
    conn.udp_receive_port = udp_port

    # pyparrot's listener thread calls conn.handle_data(datagram), which calls
    # bebop.sensors.update(name, raw_value, enums) once per decoded argument.
    current = {"sensors": None}
    handle_data = conn.handle_data
    update = bebop.sensors.update

    def traced_handle_data(data):
        if not data:  # pyparrot's listener hands over None before the first datagram
            return handle_data(data)
        t_ns = time.monotonic_ns()
        current["sensors"] = []
        try:
            handle_data(data)
        finally:
            sensors, current["sensors"] = current["sensors"], None
            write({"datagram": bytes(data).hex(), "t_ns": t_ns, "sensors": sensors})

    def traced_update(name, value, enums):
        if current["sensors"] is not None:
            bits = struct.unpack("<Q", struct.pack("<d", value))[0] if isinstance(value, float) else None
            current["sensors"].append([name, value, bits])
        update(name, value, enums)

    conn.handle_data = traced_handle_data
    bebop.sensors.update = traced_update

    if not bebop.connect(5):
        print("RESULT connect=failed", flush=True)
        return 2
    print("RESULT connect=ok", flush=True)
    # Every state once (AllStates), and the limits the flight is checked against (the
    # emulator's defaults): both block until the drone's *Changed event arrives.
    bebop.ask_for_state_update()
    bebop.set_max_tilt(15)
    bebop.set_max_vertical_speed(1)
    print("RESULT max_tilt=%s" % bebop.sensors.sensors_dict.get("MaxTiltChanged_current"), flush=True)
    print("RESULT max_vertical_speed=%s"
          % bebop.sensors.sensors_dict.get("MaxVerticalSpeedChanged_current"), flush=True)
    bebop.smart_sleep(0.5)

    bebop.safe_takeoff(10)
    print("RESULT after_takeoff=%s" % bebop.sensors.flying_state, flush=True)
    if bebop.sensors.flying_state not in ("hovering", "flying"):
        return 3

    for name, roll, pitch, yaw, gaz in SEGMENTS:
        t0 = time.monotonic_ns()
        bebop.fly_direct(roll=roll, pitch=pitch, yaw=yaw, vertical_movement=gaz, duration=MOVE_S)
        t1 = time.monotonic_ns()
        write({"segment": name, "roll": roll, "pitch": pitch, "yaw": yaw, "gaz": gaz,
               "t0_ns": t0, "t1_ns": t1})
        bebop.fly_direct(roll=0, pitch=0, yaw=0, vertical_movement=0, duration=HOVER_S)

    bebop.safe_land(10)
    print("RESULT after_land=%s" % bebop.sensors.flying_state, flush=True)
    bebop.disconnect()
    out.close()
    return 0 if bebop.sensors.flying_state == "landed" else 4


if __name__ == "__main__":
    sys.exit(main())
