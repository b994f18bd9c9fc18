#!/usr/bin/env python3
"""The overhead-image table of docs/results.md: the eight fly-throughs (seeds 0-3 of
fly-through-lr and fly-through-rl in val-marina), proposed (OI factors) against the baseline
anchored at the same perturbed initial fix, on the same recordings.

    python3 benches/fly_through_table.py [--work DIR] [--config SLAM.toml] [--seeds 0,1,2,3] [--outlines]

Recordings are simulated once into DIR (default out/fly-through-table) and reused. Prints one
row per run and the means, from each run's report.json (`slam_metrics`: relative to the first
keyframe, as the paper's Table I; `slam_absolute_metrics`: in the map frame).

With --outlines the proposed method uses the mask rasterised from the simulator's
`outlines.geojson` (the structures' footprints, as an OpenStreetMap export gives them) instead of
the segmented overhead image's mask (`map-outlines.toml` is written beside `map.toml`).

"fix floor" is what the paper's metric gives a perfect map-frame estimate whose first keyframe
keeps the initial fix's error (the fix's offset and heading error turn the whole track about
the first keyframe): the part of the relative error that only a better first keyframe removes.
"""

import argparse
import bisect
import concurrent.futures
import json
import math
import os
import subprocess
import sys
import tomllib

from relative_bound import read_tum

OISLAM = os.environ.get("OISLAM", "target/release/oislam")


def run(cmd):
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def relative(a, b):
    """b in the frame of a (x, y, yaw)."""
    dx, dy = b[1] - a[1], b[2] - a[2]
    c, s = math.cos(a[3]), math.sin(a[3])
    return (c * dx + s * dy, -s * dx + c * dy)


def fix_floor(d):
    truth = read_tum(os.path.join(d, "ground_truth.tum"))
    times = [r[0] for r in truth]
    keys = [truth[min(bisect.bisect_left(times, k[0]), len(truth) - 1)] for k in read_tum(os.path.join(d, "proposed", "keyframes.tum"))]
    fix = tomllib.load(open(os.path.join(d, "map.toml"), "rb"))
    start = truth[0]
    # The first keyframe as the graph holds it before any factor: the fix moved by the true motion.
    err = (fix["initial_north_m"] - start[1], fix["initial_east_m"] - start[2], math.radians(fix["initial_heading_deg"]) - start[3])
    k0 = keys[0]
    held = (k0[0], k0[1] + err[0], k0[2] + err[1], k0[3] + err[2])
    errs = []
    for k in keys:
        a, b = relative(held, k), relative(k0, k)
        errs.append(math.hypot(a[0] - b[0], a[1] - b[1]))
    return sum(errs) / len(errs)


def outlines_map(d):
    """map.toml with the mask replaced by the rasterised outlines."""
    lines = [l for l in open(os.path.join(d, "map.toml")) if not l.startswith(("overhead_mask", "overhead_image"))]
    body = "".join(lines)
    # Top-level keys must precede the tables: put [outlines] last.
    body += '\n[outlines]\nfile = "outlines.geojson"\nresolution_m = 0.1\nwidth_m = 1.0\n'
    path = os.path.join(d, "map-outlines.toml")
    open(path, "w").write(body)
    return path


def one(work, trajectory, seed, config, outlines=False):
    d = os.path.join(work, f"{trajectory}-{seed}")
    if not all(os.path.exists(os.path.join(d, f)) for f in ("mission.oisrec", "outlines.geojson")):
        run([OISLAM, "sim", "--world", "val-marina", "--trajectory", trajectory, "--seed", str(seed), "--out", d])
    extra = ["--config", config] if config else []
    out = {}
    for method, flags in (("proposed", []), ("baseline", ["--no-oi"])):
        o = os.path.join(d, method)
        m = outlines_map(d) if outlines and method == "proposed" else os.path.join(d, "map.toml")
        run([OISLAM, "slam", os.path.join(d, "mission.oisrec"), "--map", m, *flags, *extra, "--out", o])
        out[method] = json.load(open(os.path.join(o, "report.json")))
    out["floor"] = fix_floor(d)
    return trajectory, seed, out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--work", default="out/fly-through-table")
    ap.add_argument("--config")
    ap.add_argument("--seeds", default="0,1,2,3")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--outlines", action="store_true")
    a = ap.parse_args()
    seeds = [int(s) for s in a.seeds.split(",")]
    jobs = [(t, s) for t in ("fly-through-lr", "fly-through-rl") for s in seeds]
    with concurrent.futures.ThreadPoolExecutor(a.jobs) as pool:
        rows = list(pool.map(lambda j: one(a.work, j[0], j[1], a.config, a.outlines), jobs))
    cols = ["rel MAE m", "rel RMSE m", "yaw MAE deg", "map MAE m", "OI accepted", "fix floor m"]
    print("| mission | seed | " + " | ".join(c if c in ("OI accepted", "fix floor m") else f"{c} (P / B)" for c in cols) + " |")
    print("|---|---:|" + "---:|" * len(cols))
    sums = [[0.0, 0.0] for _ in cols]
    for t, s, out in rows:
        cells = []
        for i, c in enumerate(cols):
            pair = []
            for m in ("proposed", "baseline"):
                r = out[m]
                v = {
                    "rel MAE m": lambda: r["slam_metrics"]["position_mae_m"],
                    "rel RMSE m": lambda: r["slam_metrics"]["position_rmse_m"],
                    "yaw MAE deg": lambda: r["slam_metrics"]["yaw_mae_deg"],
                    "map MAE m": lambda: r["slam_absolute_metrics"]["position_mae_m"],
                    "OI accepted": lambda: (r.get("global_factors") or {}).get("accepted", 0),
                    "fix floor m": lambda: out["floor"],
                }[c]()
                pair.append(v)
            for k in range(2):
                sums[i][k] += pair[k]
            single = c in ("OI accepted", "fix floor m")
            cells.append(f"{pair[0]:.3f} / {pair[1]:.3f}" if not single else f"{pair[0]:.3g}")
        print(f"| {t} | {s} | " + " | ".join(cells) + " |")
    n = len(rows)
    means = [f"{p / n:.3f} / {b / n:.3f}" if c not in ("OI accepted", "fix floor m") else f"{p / n:.3g}" for c, (p, b) in zip(cols, sums)]
    print("| **mean** | | " + " | ".join(means) + " |")


if __name__ == "__main__":
    sys.exit(main())
