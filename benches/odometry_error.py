#!/usr/bin/env python3
"""How far each odometry factor (dead reckoning between consecutive keyframes, the first
EDGE_SE2 of each pair in graph.g2o) is from the true relative motion at the keyframes' times.

    python3 benches/odometry_error.py GROUND_TRUTH.tum RUN_DIR [RUN_DIR ...]

Prints, per run: steps, RMS and median position error (m), RMS heading error (rad).
"""

import bisect
import math
import sys

from relative_bound import read_tum, wrap


def odometry(path):
    out = {}
    for line in open(path):
        if line.startswith("EDGE_SE2"):
            v = line.split()
            a, b = int(v[1]), int(v[2])
            if b == a + 1 and (a, b) not in out:
                out[(a, b)] = tuple(map(float, v[3:6]))
    return out


def pose_at(truth, stamps, t):
    i = min(max(bisect.bisect_left(stamps, t), 1), len(stamps) - 1)
    a, b = truth[i - 1], truth[i]
    u = (t - a[0]) / (b[0] - a[0])
    return (a[1] + u * (b[1] - a[1]), a[2] + u * (b[2] - a[2]), a[3] + u * wrap(b[3] - a[3]))


def main():
    truth = read_tum(sys.argv[1])
    stamps = [r[0] for r in truth]
    for run in sys.argv[2:]:
        times = [r[0] for r in read_tum(run + "/keyframes.tum")]
        position, heading = [], []
        for (a, b), (dx, dy, dyaw) in sorted(odometry(run + "/graph.g2o").items()):
            pa, pb = pose_at(truth, stamps, times[a]), pose_at(truth, stamps, times[b])
            c, s = math.cos(pa[2]), math.sin(pa[2])
            ex, ey = pb[0] - pa[0], pb[1] - pa[1]
            tx, ty = c * ex + s * ey, -s * ex + c * ey
            position.append(math.hypot(tx - dx, ty - dy))
            heading.append(abs(wrap(wrap(pb[2] - pa[2]) - dyaw)))
        rms = lambda v: math.sqrt(sum(x * x for x in v) / len(v))
        print(f"{run}: {len(position)} steps, position RMS {rms(position):.4f} m, median "
              f"{sorted(position)[len(position) // 2]:.4f} m, heading RMS {rms(heading):.5f} rad")


if __name__ == "__main__":
    main()
