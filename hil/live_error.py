#!/usr/bin/env python3
"""The live estimates of `oislam run` or `oislam replay` against an `oislam-hil serve` run's truth.

    python3 hil/live_error.py RUN/estimates.csv REPORT.estimates.csv [REPLAY/estimates.csv ...]

RUN/estimates.csv is what the companion sent in the HIL run (time_usec on its clock) and
REPORT.estimates.csv what the emulated EKF3 took, with the truth at that moment (sim_s). The
clock offset between the two is fitted on the positions both hold. Then each estimates file
given after them (a replay of the run's recording with another configuration; without one,
the run's own) is scored against the truth interpolated at its times: MAE and MAE per 60 s.
"""

import bisect
import csv
import math
import sys


def main(live_path, served_path, scored):
    live = [(int(r["time_usec"]) * 1e-6, float(r["north"]), float(r["east"])) for r in csv.DictReader(open(live_path))]
    served = sorted(
        (float(r["sim_s"]), float(r["north"]), float(r["east"]), float(r["true_north"]), float(r["true_east"]))
        for r in csv.DictReader(open(served_path))
    )
    times = [s[0] for s in served]

    def at(t):
        """What EKF3 took and the truth at sim time t, interpolated (None across gaps)."""
        i = bisect.bisect_left(times, t)
        if i <= 0 or i >= len(times):
            return None
        a, b = served[i - 1], served[i]
        if b[0] - a[0] > 0.5:
            return None
        u = (t - a[0]) / (b[0] - a[0])
        return [a[k] + u * (b[k] - a[k]) for k in range(1, 5)]

    def misfit(offset):
        e = [math.hypot(n - s[0], east - s[1]) for t, n, east in live[::10] if (s := at(t + offset))]
        return sum(e) / max(len(e), 1)

    fit, offset = min((misfit(c / 1000), c / 1000) for c in range(-500, 500, 2))
    print(f"clock offset {offset:+.3f} s; the run's estimates against what EKF3 took: {fit:.3f} m")
    for path in scored or [live_path]:
        errors, bins = [], {}
        for r in csv.DictReader(open(path)):
            t = int(r["time_usec"]) * 1e-6 + offset
            if s := at(t):
                e = math.hypot(float(r["north"]) - s[2], float(r["east"]) - s[3])
                errors.append(e)
                bins.setdefault(int(t // 60), []).append(e)
        per_minute = " ".join(f"{sum(v) / len(v):.2f}" for _, v in sorted(bins.items()))
        print(f"{path}: MAE {sum(errors) / len(errors):.3f} m over {len(errors)} estimates; per 60 s: {per_minute}")


if __name__ == "__main__":
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2], sys.argv[3:])
