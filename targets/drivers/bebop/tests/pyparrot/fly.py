"""Flies the crossvs Bebop emulator with pyparrot (a real, independent ARSDK3 client).

Usage: python fly.py UDP_RECEIVE_PORT
Prints one `RESULT key=value` line per checkpoint; exits non-zero on any failure.
"""
import sys

from pyparrot.Bebop import Bebop


def main():
    udp_port = int(sys.argv[1])
    bebop = Bebop(drone_type="Bebop2", ip_address="127.0.0.1")
    bebop.drone_connection.udp_receive_port = udp_port
    if not bebop.connect(5):
        print("RESULT connect=failed", flush=True)
        return 2
    print("RESULT connect=ok", flush=True)
    bebop.smart_sleep(0.5)

    bebop.safe_takeoff(10)
    print("RESULT after_takeoff=%s" % bebop.sensors.flying_state, flush=True)

    # Both block until the drone's *Changed event arrives.
    bebop.set_max_tilt(10)
    print("RESULT max_tilt=%s" % bebop.sensors.sensors_dict.get("MaxTiltChanged_current"), flush=True)
    bebop.set_max_altitude(5)
    print("RESULT max_altitude=%s" % bebop.sensors.sensors_dict.get("MaxAltitudeChanged_current"),
          flush=True)

    # Pitch forward (nose down) at 50 % of MaxTilt for 2 s.
    bebop.fly_direct(roll=0, pitch=50, yaw=0, vertical_movement=0, duration=2)
    print("RESULT after_fly=%s" % bebop.sensors.flying_state, flush=True)
    bebop.smart_sleep(1.5)

    bebop.safe_land(10)
    print("RESULT after_land=%s" % bebop.sensors.flying_state, flush=True)
    bebop.disconnect()
    return 0 if bebop.sensors.flying_state == "landed" else 3


if __name__ == "__main__":
    sys.exit(main())
