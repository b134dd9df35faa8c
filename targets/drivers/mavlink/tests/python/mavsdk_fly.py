"""MAVSDK (PyPI `mavsdk`: the native MAVSDK library through its Python binding) flies
crossvs-mavlink-emu as a companion computer would fly a PX4 vehicle: connect, set the
take-off altitude (the parameter MIS_TAKEOFF_ALT), arm, take off, start offboard control,
fly four velocity legs in the body frame, stop offboard control, land, wait until disarmed.

Usage: mavsdk_fly.py EMULATOR_UDP_PORT

Prints `RESULT key=value ...` lines for the Rust test, which checks them against the
emulator's truth log: times are CLOCK_MONOTONIC nanoseconds (time.monotonic_ns, the
emulator's clock), each leg with its set-point (forward, right, down m/s, yaw speed deg/s,
clockwise), the window it was measured in and MAVSDK's own mean NED velocity in that window.
Exits non-zero on the first step MAVSDK reports failed.
"""

import sys
import threading
import time

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.offboard import Offboard, VelocityBodyYawspeed
from mavsdk.plugins.param import Param
from mavsdk.plugins.telemetry import FlightMode, Telemetry

TAKEOFF_ALTITUDE_M = 3.0
# (forward, right, down m/s, yaw speed deg/s): forward, right while turning clockwise,
# up, back left while turning counter-clockwise.
LEGS = [
    (1.0, 0.0, 0.0, 0.0),
    (0.0, 0.8, 0.0, 20.0),
    (0.0, 0.0, -0.5, 0.0),
    (-0.6, -0.6, 0.0, -15.0),
]
LEG_S = 6.0
MEASURE_S = 1.5


def now_ns():
    return time.monotonic_ns()


def wait(what, timeout_s, pred):
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout_s:
            print("FAILED waiting for %s (%.0f s)" % (what, timeout_s), flush=True)
            sys.exit(2)
        time.sleep(0.05)
    print("%s after %.2f s" % (what, time.monotonic() - t0), flush=True)


def main():
    port = int(sys.argv[1])
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
    print("MAVSDK %s" % mavsdk.version(), flush=True)
    mavsdk.add_any_connection("udpout://127.0.0.1:%d" % port)
    system = mavsdk.first_autopilot(15.0)
    if system is None:
        print("FAILED: no autopilot within 15 s", flush=True)
        sys.exit(2)
    print(
        "RESULT connected system=%d autopilot=%s vehicle=%s"
        % (system.get_system_id(), system.autopilot_type().name, system.vehicle_type().name),
        flush=True,
    )
    telemetry = Telemetry(system)
    action = Action(system)
    offboard = Offboard(system)
    param = Param(system)

    # MAVSDK's velocity (NED, from GLOBAL_POSITION_INT), stamped on arrival.
    lock = threading.Lock()
    samples = []

    def on_velocity(v, _user):
        with lock:
            samples.append((now_ns(), v.north_m_s, v.east_m_s, v.down_m_s))

    telemetry.subscribe_velocity_ned(on_velocity)

    loss = param.get_param_float("COM_OF_LOSS_T")
    print("RESULT param COM_OF_LOSS_T=%.2f" % loss, flush=True)
    action.set_takeoff_altitude(TAKEOFF_ALTITUDE_M)
    print("RESULT param MIS_TAKEOFF_ALT=%.2f" % action.get_takeoff_altitude(), flush=True)

    wait("health: armable", 10, lambda: telemetry.health().is_armable)
    action.arm()
    print("RESULT armed t_ns=%d" % now_ns(), flush=True)
    action.takeoff()
    wait("in air", 10, lambda: telemetry.in_air())
    wait(
        "take-off done (HOLD at %.1f m)" % TAKEOFF_ALTITUDE_M,
        20,
        lambda: telemetry.flight_mode() == FlightMode.HOLD
        and telemetry.position().relative_altitude_m > 0.95 * TAKEOFF_ALTITUDE_M,
    )
    print(
        "RESULT took_off t_ns=%d relative_altitude_m=%.3f"
        % (now_ns(), telemetry.position().relative_altitude_m),
        flush=True,
    )

    # PX4 wants set-points before the switch: MAVSDK streams the latest at 20 Hz.
    offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
    offboard.start()
    wait("OFFBOARD", 5, lambda: telemetry.flight_mode() == FlightMode.OFFBOARD)
    for i, (f, r, d, y) in enumerate(LEGS):
        offboard.set_velocity_body(VelocityBodyYawspeed(f, r, d, y))
        t_start = now_ns()
        time.sleep(LEG_S)
        t_end = now_ns()
        t_from = t_end - int(MEASURE_S * 1e9)
        with lock:
            window = [s for s in samples if t_from <= s[0] <= t_end]
        n = max(len(window), 1)
        mean = [sum(s[k] for s in window) / n for k in (1, 2, 3)]
        print(
            "RESULT leg=%d forward=%g right=%g down=%g yawspeed_deg_s=%g start_ns=%d from_ns=%d to_ns=%d "
            "mavsdk_samples=%d mavsdk_vn=%.4f mavsdk_ve=%.4f mavsdk_vd=%.4f mode=%s"
            % (i, f, r, d, y, t_start, t_from, t_end, len(window), mean[0], mean[1], mean[2], telemetry.flight_mode().name),
            flush=True,
        )
    offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
    time.sleep(1.0)
    offboard.stop()
    wait("HOLD after offboard", 5, lambda: telemetry.flight_mode() == FlightMode.HOLD)
    action.land()
    print("RESULT land t_ns=%d" % now_ns(), flush=True)
    wait("landed and disarmed", 30, lambda: not telemetry.armed())
    print("RESULT disarmed t_ns=%d in_air=%s" % (now_ns(), telemetry.in_air()), flush=True)
    mavsdk.destroy()
    print("RESULT done", flush=True)


if __name__ == "__main__":
    main()
