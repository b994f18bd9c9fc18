#!/usr/bin/env python3
"""The estimates of an ArduSub SITL run, or of a replay of its recording, against SIM_STATE's truth.

    python3 hil/sitl/replay_error.py RUN [ESTIMATES.csv ...]

RUN is a run's folder (the steps of hil/sitl/README.md): `out/estimates.csv`, what the companion
sent (time_usec on its clock), and `follow.track.csv`, what the follower logged (SITL's truth and
the estimate SITL received, on the follower's clock). The offset between the two clocks is fitted
on the yaw of the estimates both hold (their positions are in different frames). Then each estimates file given (a replay of the run's recording with
another configuration, `oislam replay REC --config C --out DIR`; without one, the run's own) is
scored against the truth interpolated at its times: position and yaw error, the stated yaw sigma,
and the share of estimates whose north, east and yaw errors lie within 3 of their stated sigmas
each (the follower's `consistent_share`), with means per 20 s.
"""

import bisect
import csv
import math
import sys


def wrap(a):
    return math.atan2(math.sin(a), math.cos(a))


def main(run, scored):
    track = list(csv.DictReader(open(f"{run}/follow.track.csv")))
    times = [float(r["t"]) for r in track]
    cols = {k: [float(r[k]) for r in track] for k in ("true_north", "true_east", "true_yaw", "yaw")}

    def at(k, t):
        """Column k at follower time t, interpolated (angles along the short way); None outside."""
        i = bisect.bisect_left(times, t)
        if i <= 0 or i >= len(times):
            return None
        a, b = cols[k][i - 1], cols[k][i]
        f = (t - times[i - 1]) / (times[i] - times[i - 1])
        return a + f * (wrap(b - a) if k.endswith("yaw") else b - a)

    live = list(csv.DictReader(open(f"{run}/out/estimates.csv")))

    def misfit(offset):
        s, n = 0.0, 0
        for r in live[::20]:
            t = int(r["time_usec"]) * 1e-6 - offset
            w = at("yaw", t)
            if w is None or math.isnan(w):
                continue
            s += wrap(w - float(r["yaw"])) ** 2
            n += 1
        return s / n if n > 50 else math.inf

    offset = min((k * 0.01 for k in range(-400, 400)), key=misfit)
    print(f"clock offset {offset:.2f} s")
    for path in scored or [f"{run}/out/estimates.csv"]:
        rows = []
        for r in csv.DictReader(open(path)):
            t = int(r["time_usec"]) * 1e-6 - offset
            north, east, yaw = at("true_north", t), at("true_east", t), at("true_yaw", t)
            if north is None:
                continue
            en, ee, ey = float(r["north"]) - north, float(r["east"]) - east, wrap(float(r["yaw"]) - yaw)
            vn, ve, vy = float(r["var_north"]), float(r["var_east"]), float(r["var_yaw"])
            within = abs(en) <= 3 * math.sqrt(vn) and abs(ee) <= 3 * math.sqrt(ve) and abs(ey) <= 3 * math.sqrt(vy)
            rows.append((t, math.hypot(en, ee), math.degrees(ey), math.degrees(math.sqrt(vy)), within))
        if not rows:
            print(f"{path}: no estimate within the run's track")
            continue
        mean = lambda xs: sum(xs) / len(xs)
        print(
            f"{path}: {len(rows)} estimates; position error mean {mean([r[1] for r in rows]):.2f} m, max "
            f"{max(r[1] for r in rows):.2f} m; yaw error mean absolute {mean([abs(r[2]) for r in rows]):.2f} deg, "
            f"stated {mean([r[3] for r in rows]):.2f} deg; {100 * mean([r[4] for r in rows]):.1f} % within 3 sigma"
        )
        for t0 in range(int(rows[0][0]) // 20 * 20, int(rows[-1][0]) + 1, 20):
            part = [r for r in rows if t0 <= r[0] < t0 + 20]
            if part:
                print(
                    f"  {t0:3d}-{t0 + 20:3d} s: position {mean([r[1] for r in part]):.2f} m, yaw "
                    f"{mean([r[2] for r in part]):+.2f} deg (stated {mean([r[3] for r in part]):.2f})"
                )


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2:])
