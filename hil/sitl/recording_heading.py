#!/usr/bin/env python3
"""The heading inputs of a SITL run, from the companion's recording, against SITL's truth.

    python3 hil/sitl/recording_heading.py RECORDING.oisrec FOLLOW.track.csv

From the recording's MAVLink (pymavlink): RAW_IMU's magnetometer heading, tilt-compensated once
with ATTITUDE's roll and pitch and once with RAW_IMU's accelerometer (2 s mean), plus the
autopilot's COMPASS_DEC; and ATTITUDE's yaw. Each against the true yaw of the follower's track
(`oislam-hil sonar --follow ... --report FOLLOW.json` writes FOLLOW.track.csv), per 10 s, mean,
degrees. The follower's clock is fitted to the autopilot's boot clock on ATTITUDE's yaw, which
both hold. The recording format is `src/record/mod.rs`'s.
"""

import bisect
import csv
import math
import struct
import sys

from pymavlink.dialects.v20 import ardupilotmega as mavlink


def wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def mavlink_messages(path):
    data = open(path, "rb").read()
    (meta,) = struct.unpack_from("<I", data, 12)
    offset = 16 + meta + 4
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    while offset + 20 <= len(data):
        sync, stream, _, _, length, _ = struct.unpack_from("<HBBQII", data, offset)
        if sync != 0xC5A5:
            offset += 1
            continue
        payload = data[offset + 20 : offset + 20 + length]
        offset += 20 + length
        if stream == 1:
            yield from parser.parse_buffer(payload) or []


def heading(mag, roll, pitch, declination):
    mx, my, mz = mag
    hx = mx * math.cos(pitch) + my * math.sin(roll) * math.sin(pitch) + mz * math.cos(roll) * math.sin(pitch)
    hy = my * math.cos(roll) - mz * math.sin(roll)
    return math.atan2(-hy, hx) + declination


def main(recording, track):
    attitude, raw, declination = [], [], None
    for m in mavlink_messages(recording):
        kind = m.get_type()
        if kind == "ATTITUDE":
            attitude.append((m.time_boot_ms * 1e-3, m.roll, m.pitch, m.yaw))
        elif kind == "RAW_IMU":
            raw.append((m.time_usec * 1e-6, (m.xacc, m.yacc, m.zacc), (m.xmag, m.ymag, m.zmag)))
        elif kind == "PARAM_VALUE" and m.param_id == "COMPASS_DEC":
            declination = m.param_value
    if declination is None or not attitude or not raw:
        sys.exit("the recording holds no COMPASS_DEC, ATTITUDE or RAW_IMU")
    truth = [
        (float(r["t"]), float(r["true_yaw"]), float(r["attitude_yaw"]))
        for r in csv.DictReader(open(track))
        if not math.isnan(float(r["attitude_yaw"]))
    ]
    boot = [a[0] for a in attitude]
    raw_boot = [r[0] for r in raw]

    def attitude_at(t):
        return attitude[min(bisect.bisect_left(boot, t), len(attitude) - 1)]

    def accelerometer_tilt(t):
        window = raw[bisect.bisect_left(raw_boot, t - 1.0) : bisect.bisect_left(raw_boot, t + 1.0)]
        x, y, z = (sum(r[1][i] for r in window) / len(window) for i in range(3))
        return math.atan2(-y, -z), math.atan2(x, math.hypot(y, z))

    cost = lambda c: sum(abs(wrap(attitude_at(t + c)[3] - yaw)) for t, _, yaw in truth[::5])
    offset = min((cost(c / 10), c / 10) for c in range(-200, 1200))[1]
    times = [t for t, _, _ in truth]
    bins = {}
    for t, _, mag in raw:
        i = bisect.bisect_left(times, t - offset)
        if i >= len(truth) or abs(times[i] - (t - offset)) > 0.6:
            continue
        true_yaw = truth[i][1]
        a = attitude_at(t)
        roll, pitch = accelerometer_tilt(t)
        bins.setdefault(int((t - offset) // 10), []).append(
            (
                wrap(heading(mag, a[1], a[2], declination) - true_yaw),
                wrap(heading(mag, roll, pitch, declination) - true_yaw),
                wrap(a[3] - true_yaw),
                a[2],
                pitch,
            )
        )
    print(f"COMPASS_DEC {math.degrees(declination):.2f} deg; boot clock - follower clock {offset:.1f} s")
    print("   s  mag (AHRS tilt)  mag (accel tilt)  ATTITUDE yaw  ATTITUDE pitch  accel pitch")
    for k, v in sorted(bins.items()):
        m = [math.degrees(sum(x[j] for x in v) / len(v)) for j in range(5)]
        print(f"{k * 10:4d} {m[0]:+16.2f} {m[1]:+17.2f} {m[2]:+13.2f} {m[3]:+15.2f} {m[4]:+12.2f}")


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2])
