#!/usr/bin/env python3
"""The back end beside GTSAM (a real peer): same files, same prior on the first pose, same
objective. Runs `cargo bench --bench backend` and GTSAM's batch Levenberg-Marquardt and iSAM2
(batch update) on each file, and prints final errors and time ratios.

    pip install gtsam==4.3.0 && python3 benches/compare_gtsam.py [FILES...]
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


def ours(files):
    out = subprocess.run(["cargo", "bench", "--quiet", "--bench", "backend", "--"] + files, cwd=ROOT, capture_output=True, text=True, check=True).stdout
    rows = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 7 and parts[0] != "file":
            rows[parts[0]] = (float(parts[4]), float(parts[6]))
    return rows


def main():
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
