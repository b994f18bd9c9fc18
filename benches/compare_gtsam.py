#!/usr/bin/env python3
"""The back end beside GTSAM (a real peer): same files, same prior on the first pose, same
objective. Runs `cargo bench --bench backend` and GTSAM's batch Levenberg-Marquardt and iSAM2
(batch update) on each file, and prints final errors and time ratios.

    pip install gtsam==4.3.0 && python3 benches/compare_gtsam.py [FILES...]

With `--incremental` (default files city10000.g2o and w10000.graph): `cargo bench --bench
incremental` and GTSAM's iSAM2 in the same run, both one update per pose in key order with each
edge added with its later pose, and the step's mean, p99 and worst beside each other.
"""
import os
import subprocess
import sys
import time

import gtsam

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DATA = os.path.join(ROOT, "..", "shared", "data", "posegraph")
DEFAULT = ["input_M3500_g2o.g2o", "M3500_P_toro.graph", "INTEL_P_toro.graph", "intel.g2o", "input_INTEL_g2o.g2o", "input_MITb_g2o.g2o", "CSAIL_P_toro.graph", "FR079_P_toro.graph"]


def load(path):
    if path.endswith(".graph"):
        graph, initial = gtsam.load2D(path, None, 0, False, True, gtsam.NoiseFormat.NoiseFormatTORO)
    else:
        graph, initial = gtsam.readG2o(path, False)
    prior = gtsam.noiseModel.Diagonal.Sigmas([1e-3, 1e-3, 1e-3])
    graph.add(gtsam.PriorFactorPose2(0, initial.atPose2(0), prior))
    return graph, initial


def gtsam_lm(path):
    graph, initial = load(path)
    params = gtsam.LevenbergMarquardtParams()
    t = time.perf_counter()
    result = gtsam.LevenbergMarquardtOptimizer(graph, initial, params).optimize()
    return graph.error(result), (time.perf_counter() - t) * 1e3


def gtsam_isam2(path):
    graph, initial = load(path)
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(0.001)
    params.relinearizeSkip = 1
    t = time.perf_counter()
    isam = gtsam.ISAM2(params)
    isam.update(graph, initial)
    last = float("inf")
    # Relinearise until converged, as a batch solve by iSAM2 would.
    for _ in range(50):
        isam.update()
        err = graph.error(isam.calculateEstimate())
        if last - err < 1e-5 * last:
            break
        last = err
    result = isam.calculateEstimate()
    return graph.error(result), (time.perf_counter() - t) * 1e3


def gtsam_isam2_incremental(graph, initial):
    """iSAM2 as a robot runs it: one update per pose, each edge with its later pose, the new
    pose's guess its predecessor's estimate composed with the edge between them (GTSAM's
    default parameters: relinearise threshold 0.1, every 10th update)."""
    by_step = [[] for _ in range(initial.size())]
    for i in range(graph.size()):
        f = graph.at(i)
        by_step[max(f.keys())].append(f)
    isam = gtsam.ISAM2(gtsam.ISAM2Params())
    steps = []
    start = time.perf_counter()
    for k, factors in enumerate(by_step):
        new = gtsam.NonlinearFactorGraph()
        guess, best = initial.atPose2(k), -1
        for f in factors:
            new.add(f)
            keys = f.keys()
            if len(keys) == 2 and max(keys) == k and min(keys) > best:
                j = min(keys)
                z = f.measured()
                before = isam.calculateEstimatePose2(j)
                guess = before.compose(z) if keys[1] == k else before.compose(z.inverse())
                best = j
        values = gtsam.Values()
        values.insert(k, guess)
        t = time.perf_counter()
        isam.update(new, values)
        steps.append((time.perf_counter() - t) * 1e3)
    total = time.perf_counter() - start
    final = graph.error(isam.calculateEstimate())
    steps.sort()
    p99 = steps[round((len(steps) - 1) * 0.99)]
    return sum(steps) / len(steps), p99, steps[-1], total, final


def incremental(names):
    files = [n if os.path.exists(n) else os.path.join(DATA, n) for n in names or ["city10000.g2o", "w10000.graph"]]
    out = subprocess.run(["cargo", "bench", "--quiet", "--bench", "incremental", "--"] + files, cwd=ROOT, capture_output=True, text=True, check=True).stdout
    print(out.splitlines()[0])
    mine = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 11 and parts[0] != "file":
            mine[parts[0]] = [float(x) for x in parts[3:]]
    print(f"{'file':<16} {'who':<8} {'mean ms':>8} {'p99 ms':>8} {'max ms':>8} {'total s':>8} {'final':>12} {'finished':>12} {'optimum':>12}")
    for f in files:
        name = os.path.basename(f)
        graph, initial = load(f)
        optimum = graph.error(gtsam.LevenbergMarquardtOptimizer(graph, initial, gtsam.LevenbergMarquardtParams()).optimize())
        mean, p99, worst, total, final = gtsam_isam2_incremental(graph, initial)
        m = mine[name]
        print(f"{name:<16} {'oislam':<8} {m[0]:>8.3f} {m[1]:>8.2f} {m[2]:>8.1f} {m[3]:>8.2f} {m[5]:>12.4f} {m[6]:>12.4f} {m[7]:>12.4f}")
        print(f"{name:<16} {'iSAM2':<8} {mean:>8.3f} {p99:>8.2f} {worst:>8.1f} {total:>8.2f} {final:>12.4f} {'-':>12} {optimum:>12.4f}")
        print(f"{name:<16} mean step iSAM2 / oislam {mean / m[0]:.2f}; oislam's CPU over both threads {m[4]:.2f} s")


def ours(files):
    out = subprocess.run(["cargo", "bench", "--quiet", "--bench", "backend", "--"] + files, cwd=ROOT, capture_output=True, text=True, check=True).stdout
    rows = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 7 and parts[0] != "file":
            rows[parts[0]] = (float(parts[4]), float(parts[6]))
    return rows


def main():
    if "--incremental" in sys.argv:
        return incremental([a for a in sys.argv[1:] if a != "--incremental"])
    names = sys.argv[1:] or DEFAULT
    files = [n if os.path.exists(n) else os.path.join(DATA, n) for n in names]
    mine = ours(files)
    print(f"{'file':<24} {'oislam final':>14} {'GTSAM LM final':>14} {'iSAM2 final':>14} {'oislam ms':>10} {'LM ms':>9} {'iSAM2 ms':>9} {'LM/oislam':>10} {'iSAM2/oislam':>12}")
    for f in files:
        name = os.path.basename(f)
        e_me, t_me = mine[name]
        try:
            e_lm, t_lm = gtsam_lm(f)
        except RuntimeError:
            e_lm, t_lm = float("nan"), float("nan")
        try:
            e_is, t_is = gtsam_isam2(f)
        except RuntimeError:
            e_is, t_is = float("nan"), float("nan")
        print(f"{name:<24} {e_me:>14.6f} {e_lm:>14.6f} {e_is:>14.6f} {t_me:>10.1f} {t_lm:>9.1f} {t_is:>9.1f} {t_lm / t_me:>10.2f} {t_is / t_me:>12.2f}")


if __name__ == "__main__":
    main()
