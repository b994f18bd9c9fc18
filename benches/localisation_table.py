#!/usr/bin/env python3
"""The localisation table of docs/results.md: seeds 0-3 of fly-through-lr and fly-through-rl in
val-marina and val-marina-changed (16 runs a row), each run through `oislam slam --map` with its
map file's fix changed the way a pilot without GPS would have it:

- no position: `initial_north_m`, `initial_east_m` and `initial_heading_deg` left out (the heading
  from the compass, the position searched for in the whole map);
- a loose fix: 10 m and 30 deg off the simulator's start, stated with sigma 10 m / 30 deg;
- a lying fix: 8 m and 15 deg off, stated with sigma 1 m / 1 deg (the paper's).

And the wrong maps, over the eight val-marina runs each, with the demo's own fix (1 m / 1 deg):
the mask of another world (train-marina's, placed over val-marina), and the right mask shifted
30 m north. Each against the baseline from the same fix (`--no-oi`): no localisation may be
accepted, and the map-frame error may be no worse than the baseline's.

    python3 benches/localisation_table.py [--work DIR] [--seeds 0,1,2,3] [--rows ...]

Recordings are simulated once into DIR (default out/localisation-table) and reused. A
localisation is "wrong" when the accepted pose is more than 2 m or 3 deg from the truth at its
keyframe; the time to localise runs from the first keyframe that saw structure.
"""

import argparse
import bisect
import concurrent.futures
import json
import math
import os
import struct
import subprocess
import sys

from relative_bound import read_tum

OISLAM = os.environ.get("OISLAM", "target/release/oislam")
MISSIONS = [(w, t) for w in ("val-marina", "val-marina-changed") for t in ("fly-through-lr", "fly-through-rl")]


def run(cmd):
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def map_lines(d):
    return open(os.path.join(d, "map.toml")).read().splitlines()


def top_value(lines, key):
    for l in lines:
        if l.startswith(key + " ="):
            return float(l.split("=", 1)[1])
    raise KeyError(key)


def with_fix(d, name, fix):
    """map.toml with its top-level fix keys replaced by `fix` (a dict; missing keys left out)."""
    keys = ("initial_north_m", "initial_east_m", "initial_heading_deg", "initial_sigma_m", "initial_sigma_deg")
    lines = [l for l in map_lines(d) if not l.startswith(keys)]
    head = [f"{k} = {v!r}" for k, v in fix.items()]
    path = os.path.join(d, f"map-{name}.toml")
    open(path, "w").write("\n".join(head + lines) + "\n")
    return path


def demo_fix(d):
    lines = map_lines(d)
    return {k: top_value(lines, k) for k in ("initial_north_m", "initial_east_m", "initial_heading_deg")}


def truth_start(d):
    t = read_tum(os.path.join(d, "ground_truth.tum"))[0]
    return t[1], t[2], math.degrees(t[3])


def row_map(d, row, seed):
    n, e, h = truth_start(d)
    if row == "no position":
        return with_fix(d, "nofix", {"initial_sigma_m": 1.0, "initial_sigma_deg": 1.0})
    # Off in a direction that turns with the seed, the heading's sign alternating.
    a = math.radians(45 + 90 * seed)
    sign = 1 if seed % 2 == 0 else -1
    if row == "fix 10 m / 30 deg off, stated so":
        off, turn, sm, sd = 10.0, 30.0, 10.0, 30.0
    else:
        off, turn, sm, sd = 8.0, 15.0, 1.0, 1.0
    fix = {
        "initial_north_m": n + off * math.cos(a),
        "initial_east_m": e + off * math.sin(a),
        "initial_heading_deg": h + sign * turn,
        "initial_sigma_m": sm,
        "initial_sigma_deg": sd,
    }
    return with_fix(d, "loose" if sm > 1 else "lying", fix)


def png_size(path):
    with open(path, "rb") as f:
        head = f.read(24)
    return struct.unpack(">II", head[16:24])


def other_world_map(d, other):
    """d's map file with the mask (and no image) of the world simulated in `other`, its world file
    moved so that its centre lies on d's mask's centre."""
    def centre(folder):
        a, b, c, dd, x, y = [float(v) for v in open(os.path.join(folder, "overhead_mask.pgw")).read().split()]
        w, h = png_size(os.path.join(folder, "overhead_mask.png"))
        return a, b, c, dd, x + a * w / 2 + c * h / 2, y + b * w / 2 + dd * h / 2, w, h
    a, b, c, dd, cx, cy, w, h = centre(other)
    *_, tx, ty, _, _ = centre(d)
    x, y = tx - a * w / 2 - c * h / 2, ty - b * w / 2 - dd * h / 2
    open(os.path.join(d, "other_mask.pgw"), "w").write("\n".join(str(v) for v in (a, b, c, dd, x, y)) + "\n")
    png = os.path.join(d, "other_mask.png")
    if not os.path.exists(png):
        os.symlink(os.path.abspath(os.path.join(other, "overhead_mask.png")), png)
    lines = [l for l in map_lines(d) if not l.startswith(("overhead_mask", "overhead_image"))]
    # No relief to remove from a mask that is not of this image.
    lines = cut_table(lines, "[relief]")
    path = os.path.join(d, "map-other-world.toml")
    open(path, "w").write('overhead_mask = "other_mask.png"\n' + "\n".join(lines) + "\n")
    return path


def cut_table(lines, name):
    out, skip = [], False
    for l in lines:
        if l.startswith("["):
            skip = l.strip() == name
        if not skip:
            out.append(l)
    return out


def shifted_map(d, north_m):
    """d's map file with its georeference moved `north_m` north: the map's structure then lies
    that far south of where the vehicle meets it."""
    out, in_georef = [], False
    for l in map_lines(d):
        if l.startswith("["):
            in_georef = l.strip() == "[georef]"
        if in_georef and l.startswith("latitude_deg"):
            lat = float(l.split("=")[1]) + north_m / 111_132.0
            l = f"latitude_deg = {lat!r}"
        out.append(l)
    path = os.path.join(d, "map-shifted.toml")
    open(path, "w").write("\n".join(out) + "\n")
    return path


def absolute_errors(d, out):
    """(time, position error m) of every keyframe of a run against the truth."""
    truth = read_tum(os.path.join(d, "ground_truth.tum"))
    times = [r[0] for r in truth]
    errs = []
    for k in read_tum(os.path.join(out, "keyframes.tum")):
        g = truth[min(bisect.bisect_left(times, k[0]), len(truth) - 1)]
        errs.append((k[0], math.hypot(k[1] - g[1], k[2] - g[2])))
    return errs


def judge(d, out, row):
    report = json.load(open(os.path.join(out, "report.json")))
    loc = report.get("localisation") or {}
    truth = read_tum(os.path.join(d, "ground_truth.tum"))
    times = [r[0] for r in truth]
    wanted = ("relocalised",) if row == "lying fix 8 m / 15 deg off, stated 1 m / 1 deg" else ("localised", "relocalised")
    events = [e for e in loc.get("events", []) if e["decision"] in ("localised", "relocalised")]
    wrong = 0
    for e in events:
        g = truth[min(bisect.bisect_left(times, e["time"]), len(truth) - 1)]
        dp = math.hypot(e["north_m"] - g[1], e["east_m"] - g[2])
        dh = abs(math.degrees(math.atan2(math.sin(math.radians(e["heading_deg"]) - g[3]), math.cos(math.radians(e["heading_deg"]) - g[3]))))
        wrong += dp > 2.0 or dh > 3.0
    hit = next((e for e in events if e["decision"] in wanted), None)
    first = loc.get("first_structure_time")
    errs = absolute_errors(d, out) if report.get("slam_absolute_metrics") else []
    after = [e for t, e in errs if hit and t >= hit["time"]]
    return {
        "localised": hit is not None,
        "accepted": len(events),
        "wrong": wrong,
        "time_s": (hit["time"] - first) if hit and first is not None else None,
        "mae_after": sum(after) / len(after) if after else None,
        "mae_all": report["slam_absolute_metrics"]["position_mae_m"] if report.get("slam_absolute_metrics") else None,
        "state": loc.get("state"),
    }


def median(xs):
    xs = sorted(xs)
    return xs[len(xs) // 2] if len(xs) % 2 else 0.5 * (xs[len(xs) // 2 - 1] + xs[len(xs) // 2]) if xs else None


def fmt(v, spec=".2f"):
    return "-" if v is None else format(v, spec)


ROWS = ["no position", "fix 10 m / 30 deg off, stated so", "lying fix 8 m / 15 deg off, stated 1 m / 1 deg"]
WRONG = ["another world's mask", "the right mask 30 m off"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--work", default="out/localisation-table")
    ap.add_argument("--seeds", default="0,1,2,3")
    ap.add_argument("--rows", default="all", help="all, localisation or wrong-maps")
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    seeds = [int(s) for s in a.seeds.split(",")]
    runs = [(w, t, s, os.path.join(a.work, f"{w}-{t}-{s}")) for w, t in MISSIONS for s in seeds]
    other = os.path.join(a.work, "other-world")
    jobs = []
    for w, t, s, d in runs:
        if not os.path.exists(os.path.join(d, "mission.oisrec")):
            jobs.append([OISLAM, "sim", "--world", w, "--trajectory", t, "--seed", str(s), "--out", d])
    if not os.path.exists(os.path.join(other, "overhead_mask.png")):
        jobs.append([OISLAM, "sim", "--world", "train-marina", "--trajectory", "random", "--out", other])
    with concurrent.futures.ThreadPoolExecutor(a.jobs) as ex:
        list(ex.map(run, jobs))

    work = []
    if a.rows in ("all", "localisation"):
        for row in ROWS:
            for w, t, s, d in runs:
                work.append((row, d, row_map(d, row, s), []))
    if a.rows in ("all", "wrong-maps"):
        for w, t, s, d in runs:
            if w != "val-marina":
                continue
            work.append((WRONG[0], d, other_world_map(d, other), []))
            work.append((WRONG[1], d, shifted_map(d, 30.0), []))
            work.append(("baseline", d, os.path.join(d, "map.toml"), ["--no-oi"]))

    def one(item):
        row, d, m, extra = item
        out = os.path.join(d, "out-" + row.split(",")[0].replace(" ", "-").replace("/", ""))
        run([OISLAM, "slam", os.path.join(d, "mission.oisrec"), "--map", m, *extra, "--out", out])
        return row, d, judge(d, out, row)

    with concurrent.futures.ThreadPoolExecutor(a.jobs) as ex:
        results = list(ex.map(one, work))

    for row, d, r in results:
        print(f"  {row:48s} {os.path.basename(d):34s} {r['state'] or '-':10s} localised={r['localised']!s:5s} wrong={r['wrong']} "
              f"t={fmt(r['time_s'], '.0f')} s  mae after {fmt(r['mae_after'])} m, all {fmt(r['mae_all'])} m")
    print()
    print("| row | localised (runs) | wrong accepted | time to localise, median / max | map-frame MAE after | map-frame MAE, whole run |")
    print("|---|---|---|---|---|---|")
    for row in ROWS:
        rs = [r for rr, _, r in results if rr == row]
        if not rs:
            continue
        ts = [r["time_s"] for r in rs if r["time_s"] is not None]
        after = [r["mae_after"] for r in rs if r["mae_after"] is not None]
        whole = [r["mae_all"] for r in rs if r["mae_all"] is not None]
        print(f"| {row} | {sum(r['localised'] for r in rs)} of {len(rs)} | {sum(r['wrong'] for r in rs)} | "
              f"{fmt(median(ts), '.0f')} / {fmt(max(ts) if ts else None, '.0f')} s | "
              f"{fmt(sum(after) / len(after) if after else None)} m | {fmt(sum(whole) / len(whole) if whole else None)} m |")
    base = {d: r["mae_all"] for rr, d, r in results if rr == "baseline"}
    if base:
        print()
        print("| wrong map | localisations accepted | map-frame MAE, mean / worst against the baseline's | runs worse than the baseline |")
        print("|---|---|---|---|")
        for row in WRONG:
            rs = [(d, r) for rr, d, r in results if rr == row]
            worse = sum(1 for d, r in rs if r["mae_all"] is not None and base.get(d) is not None and r["mae_all"] > base[d] + 0.05)
            maes = [r["mae_all"] for _, r in rs if r["mae_all"] is not None]
            bs = [base[d] for d, _ in rs if base.get(d) is not None]
            print(f"| {row} | {sum(r['accepted'] for _, r in rs)} in {len(rs)} runs | "
                  f"{fmt(sum(maes) / len(maes) if maes else None)} / {fmt(max(maes) if maes else None)} m against "
                  f"{fmt(sum(bs) / len(bs) if bs else None)} / {fmt(max(bs) if bs else None)} m | {worse} of {len(rs)} |")


if __name__ == "__main__":
    sys.exit(main())
