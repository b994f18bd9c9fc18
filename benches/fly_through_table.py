#!/usr/bin/env python3
"""The overhead-image table of docs/results.md: the eight fly-throughs (seeds 0-3 of
fly-through-lr and fly-through-rl in val-marina), each registration (network: the paper's;
direct: the sonar points to the mask) against the baseline anchored at the same perturbed
initial fix, on the same recordings.

    python3 benches/fly_through_table.py [--work DIR] [--world W] [--config SLAM.toml] [--seeds 0,1,2,3]
        [--methods network,direct,baseline] [--outlines]

"OI wrong" counts accepted overhead-image factors more than 1 m or 2 deg from the truth.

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


def fix_floor(d, method):
    truth = read_tum(os.path.join(d, "ground_truth.tum"))
    times = [r[0] for r in truth]
    keys = [truth[min(bisect.bisect_left(times, k[0]), len(truth) - 1)] for k in read_tum(os.path.join(d, method, "keyframes.tum"))]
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


def registrations(d, method_dir):
    """Each registration of a run's overhead_factors.csv with the truth at its keyframe:
    (fields, truth row), whether it went into the graph, which registration found it,
    (sonar points, position sigma m, heading sigma deg) of its measurement, and the (north, east,
    yaw) of the factor that entered the graph at its keyframe (a pooled mean's where the
    measurement was pooled; None when none entered)."""
    csv = os.path.join(method_dir, "overhead_factors.csv")
    if not os.path.exists(csv):
        return
    truth = read_tum(os.path.join(d, "ground_truth.tum"))
    times = [r[0] for r in truth]
    for line in open(csv).read().splitlines()[1:]:
        f = line.split(",")
        if f[2] == "registered":
            g = truth[min(bisect.bisect_left(times, float(f[1])), len(truth) - 1)]
            # time, north, east, yaw, carved north, east, yaw, overlap
            fields = [float(f[1])] + [float(v) for v in f[3:10]]
            in_graph = f[-1] == "true"
            factor = None
            if in_graph:
                factor = [float(v) for v in f[14:17]] if len(f) > 15 and f[14] else fields[1:4]
            yield fields, g, in_graph, f[10], (int(f[11]), float(f[12]), float(f[13])), factor


def wrong(position_m, heading_deg):
    """A wrong factor: more than 1 m or 2 deg from the truth."""
    return position_m > 1.0 or heading_deg > 2.0


def turn_deg(a, b):
    """The absolute angle between two headings (rad), degrees."""
    return abs(math.degrees(math.atan2(math.sin(a - b), math.cos(a - b))))


def error(pose, g):
    """Position (m) and absolute heading (deg) error of (north, east, yaw) against the truth row `g`."""
    n, e, yaw = pose
    return math.hypot(n - g[1], e - g[2]), turn_deg(yaw, g[3])


def factor_errors(d, method_dir):
    """Position (m) and heading (deg) errors of the accepted overhead-image factors against the truth
    at their keyframes, with the registration that found each and what it saw."""
    errors = []
    for _, g, in_graph, by, seen, factor in registrations(d, method_dir):
        if in_graph:
            errors.append((*error(factor, g), by, seen))
    return errors


def precise_direct_offsets(d, method_dir):
    """Accepted factors found by the direct registration with a stated position sigma of at most
    0.3 m: (north, east) offset from the truth, metres, and the true yaw."""
    out = []
    for (_, n, e, *_), g, in_graph, by, (_, sigma_m, _), _ in registrations(d, method_dir):
        if in_graph and by == "direct" and sigma_m <= 0.3:
            out.append((n - g[1], e - g[2], g[3]))
    return out


def constant_offset(offsets):
    """Least-squares fit of offset = b_map + R(yaw) b_body: (north, east, forward, starboard) and
    their standard errors, metres. A map that is off by a constant shows in b_map (a relief
    strip, a georeference shift); a sonar mounting or timing error in b_body."""
    rows, rhs = [], []
    for dn, de, yaw in offsets:
        c, s = math.cos(yaw), math.sin(yaw)
        rows += [[1.0, 0.0, c, -s], [0.0, 1.0, s, c]]
        rhs += [dn, de]
    if len(rows) < 8:
        return None
    ata = [[sum(r[i] * r[j] for r in rows) for j in range(4)] for i in range(4)]
    inv = [row[:] + [float(i == j) for j in range(4)] for i, row in enumerate(ata)]
    for i in range(4):
        piv = max(range(i, 4), key=lambda k: abs(inv[k][i]))
        inv[i], inv[piv] = inv[piv], inv[i]
        inv[i] = [v / inv[i][i] for v in inv[i]]
        for k in range(4):
            if k != i:
                inv[k] = [a - inv[k][i] * b for a, b in zip(inv[k], inv[i])]
    inv = [row[4:] for row in inv]
    atb = [sum(r[i] * y for r, y in zip(rows, rhs)) for i in range(4)]
    x = [sum(inv[i][j] * atb[j] for j in range(4)) for i in range(4)]
    resid = [y - sum(r[i] * x[i] for i in range(4)) for r, y in zip(rows, rhs)]
    var = sum(v * v for v in resid) / (len(rows) - 4)
    return x, [math.sqrt(var * inv[i][i]) for i in range(4)]


def carving_error_removed(d, method_dir):
    """Every registration (accepted into the graph or not), its measurement as registered:
    (carving error, registration error) against the truth, metres, the share of the carving
    error left along its own direction (0: the registration found the whole offset; 1: it said
    the estimate was right), whether it is wrong, which registration found it, its stated
    position sigma, and how far it turned the carving heading (deg)."""
    out = []
    for (_, n, e, yaw, cn, ce, cyaw, _), g, _, by, (_, sigma_m, _), _ in registrations(d, method_dir):
        carved, got = (cn - g[1], ce - g[2]), (n - g[1], e - g[2])
        c2 = carved[0] ** 2 + carved[1] ** 2
        left = (got[0] * carved[0] + got[1] * carved[1]) / c2 if c2 > 0.09 else None
        out.append((math.sqrt(c2), math.hypot(*got), left, wrong(*error((n, e, yaw), g)), by, sigma_m, turn_deg(yaw, cyaw)))
    return out


def one(work, world, trajectory, seed, config, methods, outlines=False, reuse=False):
    d = os.path.join(work, f"{trajectory}-{seed}")
    if not all(os.path.exists(os.path.join(d, f)) for f in ("mission.oisrec", "outlines.geojson")):
        run([OISLAM, "sim", "--world", world, "--trajectory", trajectory, "--seed", str(seed), "--out", d])
    extra = ["--config", config] if config else []
    out = {}
    for method in methods:
        flags = ["--no-oi"] if method == "baseline" else ["--registration", method]
        o = os.path.join(d, method)
        m = outlines_map(d) if outlines and method != "baseline" else os.path.join(d, "map.toml")
        if not (reuse and os.path.exists(os.path.join(o, "report.json"))):
            run([OISLAM, "slam", os.path.join(d, "mission.oisrec"), "--map", m, *flags, *extra, "--out", o])
        out[method] = json.load(open(os.path.join(o, "report.json")))
        errors = factor_errors(d, o)
        out[method]["factor_errors"] = errors
        out[method]["wrong_accepted"] = sum(wrong(p, y) for p, y, _, _ in errors)
        out[method]["registrations"] = carving_error_removed(d, o)
        out[method]["precise_direct"] = precise_direct_offsets(d, o)
    out["floor"] = fix_floor(d, methods[0])
    return trajectory, seed, out


COLUMNS = {
    "rel MAE m": lambda r: r["slam_metrics"]["position_mae_m"],
    "rel RMSE m": lambda r: r["slam_metrics"]["position_rmse_m"],
    "yaw MAE deg": lambda r: r["slam_metrics"]["yaw_mae_deg"],
    "map MAE m": lambda r: r["slam_absolute_metrics"]["position_mae_m"],
    "map yaw MAE deg": lambda r: r["slam_absolute_metrics"]["yaw_mae_deg"],
    "OI accepted": lambda r: (r.get("global_factors") or {}).get("accepted", 0),
    "OI wrong": lambda r: r["wrong_accepted"],
}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--work", default="out/fly-through-table")
    ap.add_argument("--world", default="val-marina", help="built-in world or world file (fly-throughs need val-marina's layout)")
    ap.add_argument("--config")
    ap.add_argument("--seeds", default="0,1,2,3")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--outlines", action="store_true")
    ap.add_argument("--methods", default="network,baseline", help="comma-separated: hybrid, network, direct, baseline")
    ap.add_argument("--reuse", action="store_true", help="keep the reports of runs already in --work")
    a = ap.parse_args()
    seeds = [int(s) for s in a.seeds.split(",")]
    methods = a.methods.split(",")
    jobs = [(t, s) for t in ("fly-through-lr", "fly-through-rl") for s in seeds]
    with concurrent.futures.ThreadPoolExecutor(a.jobs) as pool:
        rows = list(pool.map(lambda j: one(a.work, a.world, j[0], j[1], a.config, methods, a.outlines, a.reuse), jobs))
    cols = list(COLUMNS)
    print("| mission | seed | method | " + " | ".join(cols) + " | fix floor m |")
    print("|---|---:|---|" + "---:|" * (len(cols) + 1))
    sums = {m: [0.0] * len(cols) for m in methods}
    for t, s, out in rows:
        for m in methods:
            vals = [COLUMNS[c](out[m]) for c in cols]
            sums[m] = [a + b for a, b in zip(sums[m], vals)]
            print(f"| {t} | {s} | {m} | " + " | ".join(f"{v:.3f}" if isinstance(v, float) else str(v) for v in vals) + f" | {out['floor']:.3f} |")
    n = len(rows)
    print()
    print(f"mean of {n} runs ({a.world}):")
    print("| method | " + " | ".join(cols) + " |")
    print("|---|" + "---:|" * len(cols))
    for m in methods:
        print(f"| {m} | " + " | ".join(f"{v / n:.3f}" if c not in ("OI accepted", "OI wrong") else f"{v / n:.3g}" for c, v in zip(cols, sums[m])) + " |")
    print(f"fix floor (mean): {sum(out['floor'] for _, _, out in rows) / n:.3f} m")
    print()
    print("accepted OI factors against the truth (all runs; a hybrid's also by the registration that found them):")
    for m in methods:
        errors = [e for _, _, out in rows for e in out[m]["factor_errors"]]
        found_by = sorted({e[2] for e in errors})
        for by in [None] + (found_by if len(found_by) > 1 else []):
            some = [e for e in errors if by is None or e[2] == by]
            if not some:
                continue
            q = lambda v, p: sorted(v)[int(p * (len(v) - 1))]
            pos, yaw = [e[0] for e in some], [e[1] for e in some]
            n_wrong = sum(wrong(p, y) for p, y, _, _ in some)
            print(
                f"  {m if by is None else '  by ' + by}: {len(some)} factors ({n_wrong} wrong); position median {q(pos, 0.5):.2f} m, "
                f"p90 {q(pos, 0.9):.2f} m, max {max(pos):.2f} m; heading median {q(yaw, 0.5):.2f} deg, p90 {q(yaw, 0.9):.2f} deg, "
                f"max {max(yaw):.2f} deg"
            )
            # By the registration's stated position sigma against the graph's pooling threshold
            # (`pool_above_sigma_m`, 0.3 m), and how far off against what it stated.
            weak = [e for e in some if e[3][1] > 0.3]
            print(
                f"      stated <= 0.3 m: {len(some) - len(weak)} ({n_wrong - sum(wrong(p, y) for p, y, _, _ in weak)} wrong), "
                f"over: {len(weak)} ({sum(wrong(p, y) for p, y, _, _ in weak)} wrong); "
                f"median error / stated sigma {q([e[0] / e[3][1] for e in some if e[3][1] > 0], 0.5):.2f}"
            )
            # What the right and the wrong ones saw: median sonar points and stated sigmas.
            for verdict, group in (("right", [e for e in some if not wrong(e[0], e[1])]), ("wrong", [e for e in some if wrong(e[0], e[1])])):
                if group:
                    print(
                        f"      {verdict}: sonar points median {q([e[3][0] for e in group], 0.5)}, "
                        f"stated sigma median {q([e[3][1] for e in group], 0.5):.2f} m, {q([e[3][2] for e in group], 0.5):.2f} deg"
                    )
    print()
    print("every registration against the truth (all runs): the carving error, what the registration")
    print("left of it, and the share left along its direction (median over carving errors > 0.3 m)")
    for m in methods:
        regs = [r for _, _, out in rows for r in out[m].get("registrations", [])]
        if not regs:
            continue
        q = lambda v, p: sorted(v)[int(p * (len(v) - 1))]
        left = [r[2] for r in regs if r[2] is not None]
        print(
            f"  {m}: {len(regs)} registrations; carving error median {q([r[0] for r in regs], 0.5):.2f} m, "
            f"after registration {q([r[1] for r in regs], 0.5):.2f} m; share left {q(left, 0.5) if left else float('nan'):.2f}"
        )
        # Wrong ones as registered (before pooling), by registration and against the pooling threshold.
        groups = {}
        for r in regs:
            groups.setdefault((r[4], r[5] > 0.3), []).append(r[3])
        print("    wrong as registered: " + ", ".join(
            f"{by} stated {'over' if weak else '<='} 0.3 m {sum(w)} of {len(w)}" for (by, weak), w in sorted(groups.items())))
        # How far each turned the estimate's heading, right against wrong: the graph's heading
        # gate (`max_heading_marginal_sigmas`) rests on this telling them apart.
        for by in sorted({r[4] for r in regs}):
            turned = {v: [r[6] for r in regs if r[4] == by and r[3] == v] for v in (False, True)}
            if turned[False] and turned[True]:
                pairs = [(t > u) + 0.5 * (t == u) for t in turned[True] for u in turned[False]]
                print(
                    f"    heading turned by {by}: right median {q(turned[False], 0.5):.2f} deg, wrong {q(turned[True], 0.5):.2f} deg; "
                    f"a wrong one further than a right one {sum(pairs) / len(pairs):.2f} of the time"
                )
    print()
    print("the direct registration's accepted factors with stated sigma <= 0.3 m (all runs): their offset")
    print("from the truth fitted as a constant in the map frame plus one in the vehicle frame, m (standard error)")
    for m in methods:
        offsets = [o for _, _, out in rows for o in out[m].get("precise_direct", [])]
        fit = constant_offset(offsets)
        if fit:
            (n, e, f, r), se = fit
            print(f"  {m}: {len(offsets)} factors; map north {n:+.3f} east {e:+.3f} ({se[0]:.3f}); vehicle forward {f:+.3f} starboard {r:+.3f} ({se[2]:.3f})")


if __name__ == "__main__":
    sys.exit(main())
