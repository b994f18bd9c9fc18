#!/usr/bin/env python3
"""How far SITL's headings are from its truth: ATTITUDE's (EKF3's) and the tilt-compensated
heading of RAW_IMU's magnetometer plus the declination, each against SIM_STATE's yaw, as the
mean per interval. Reads a spare SITL port (SERIAL2 is TCP 5763 + 10 x the instance).

    python3 hil/sitl/heading_check.py --connect tcp:127.0.0.1:5833 --declination-deg -12.3 --seconds 95

docs/results.md has what it gave at val-marina's home, at rest and in a 90 s run.
"""

import argparse
import math
import time

from pymavlink import mavutil


def wrap_deg(a):
    return (a + 180.0) % 360.0 - 180.0


def magnetic_heading_deg(raw, roll, pitch):
    """Heading of the field's horizontal part, body FRD readings levelled by roll and pitch."""
    mx, my, mz = raw.xmag, raw.ymag, raw.zmag
    hx = mx * math.cos(pitch) + my * math.sin(roll) * math.sin(pitch) + mz * math.cos(roll) * math.sin(pitch)
    hy = my * math.cos(roll) - mz * math.sin(roll)
    return math.degrees(math.atan2(-hy, hx))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", default="tcp:127.0.0.1:5763")
    ap.add_argument("--declination-deg", type=float, required=True)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--interval", type=float, default=10.0)
    a = ap.parse_args()
    link = mavutil.mavlink_connection(a.connect, source_system=251)
    link.wait_heartbeat(timeout=30)
    link.mav.request_data_stream_send(link.target_system, link.target_component, mavutil.mavlink.MAV_DATA_STREAM_ALL, 10, 1)
    attitude = truth = None
    rows = []
    start = time.time()
    while time.time() - start < a.seconds:
        msg = link.recv_match(blocking=True, timeout=2)
        if msg is None:
            continue
        kind = msg.get_type()
        if kind == "ATTITUDE":
            attitude = msg
        elif kind == "SIMSTATE":
            truth = msg
        elif kind == "RAW_IMU" and attitude and truth:
            true_deg = math.degrees(truth.yaw)
            mag = magnetic_heading_deg(msg, attitude.roll, attitude.pitch) + a.declination_deg
            rows.append((time.time() - start, wrap_deg(math.degrees(attitude.yaw) - true_deg), wrap_deg(mag - true_deg)))
    print("from s | ATTITUDE - SIM_STATE deg | magnetometer - SIM_STATE deg | samples")
    t = 0.0
    while t < a.seconds:
        sel = [r for r in rows if t <= r[0] < t + a.interval]
        if sel:
            n = len(sel)
            print(f"{t:6.0f} | {sum(r[1] for r in sel) / n:7.2f} | {sum(r[2] for r in sel) / n:7.2f} | {n}")
        t += a.interval


if __name__ == "__main__":
    main()
