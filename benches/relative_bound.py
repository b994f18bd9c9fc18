#!/usr/bin/env python3
"""How far below dead reckoning can relative scan matching take a mission at best?

For the output of `oislam slam RECORDING --no-oi --out DIR`, this composes the keyframe steps
two ways and scores both with the paper's metric (position MAE relative to the first keyframe):

- dead reckoning: every step is the odometry factor of `graph.g2o`;
- perfect scan matching: every step that SSM matched becomes the true relative pose (a scan
  match without any error), every other step stays dead reckoning.

The second is what the best possible sequential scan matcher would reach on this mission: where
the sonar sees too little to match, nothing but dead reckoning (or a loop closure, or a global
factor such as an overhead-image factor) says how the vehicle moved. Both are random walks, so a
single mission can come out either way; compare means over seeds. It also prints the share of
dead reckoning's squared step error that falls in the unmatched steps, and how well the SSM and
odometry factors agree with the truth.

    python3 benches/relative_bound.py DIR GROUND_TRUTH.tum
"""

import bisect
import json
import math
import sys


def read_tum(path):
    rows = []
    for line in open(path):
        if line.startswith("#") or not line.strip():
            continue
        v = [float(x) for x in line.split()]
        rows.append((v[0], v[1], v[2], 2.0 * math.atan2(v[6], v[7])))
    return rows


def wrap(a):
    return math.atan2(math.sin(a), math.cos(a))


def between(a, b):
    """b in the frame of a (SE(2))."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    c, s = math.cos(a[2]), math.sin(a[2])
    return (c * dx + s * dy, -s * dx + c * dy, wrap(b[2] - a[2]))


def compose(a, r):
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * r[0] - s * r[1], a[1] + s * r[0] + c * r[1], wrap(a[2] + r[2]))


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    out, truth_path = sys.argv[1], sys.argv[2]
    truth = read_tum(truth_path)
    stamps = [g[0] for g in truth]
    keyframes = [k[0] for k in read_tum(f"{out}/keyframes.tum")]

    def truth_at(t):
        i = min(max(bisect.bisect_left(stamps, t), 1), len(truth) - 1)
        a, b = truth[i - 1], truth[i]
        u = (t - a[0]) / (b[0] - a[0]) if b[0] > a[0] else 0.0
        return (a[1] + u * (b[1] - a[1]), a[2] + u * (b[2] - a[2]), a[3] + u * wrap(b[3] - a[3]))

    links = json.load(open(f"{out}/links.json"))
    edges = [line.split() for line in open(f"{out}/graph.g2o") if line.startswith("EDGE_SE2")]
    if len(links) != len(edges):
        sys.exit(f"{out}: links.json has {len(links)} links, graph.g2o {len(edges)} edges")
    odometry, matched, residuals = {}, set(), {}
    for link, e in zip(links, edges):
        kind = next(iter(link))
        i, j, measured = int(e[1]), int(e[2]), [float(x) for x in e[3:6]]
        true = between(truth_at(keyframes[i]), truth_at(keyframes[j]))
        residuals.setdefault(kind, []).append([measured[0] - true[0], measured[1] - true[1], wrap(measured[2] - true[2])])
        if kind == "Odometry":
            odometry[j] = measured
        elif kind == "Ssm" and j == i + 1:
            matched.add(j)

    step_error = {}
    for link, e in zip(links, edges):
        if next(iter(link)) == "Odometry":
            j = int(e[2])
            measured = [float(x) for x in e[3:5]]
            true = between(truth_at(keyframes[j - 1]), truth_at(keyframes[j]))
            step_error[j] = (measured[0] - true[0]) ** 2 + (measured[1] - true[1]) ** 2
    unmatched = sum(v for j, v in step_error.items() if j not in matched) / max(sum(step_error.values()), 1e-12)
    print(f"share of dead reckoning's squared step error in the steps SSM did not match: {100 * unmatched:.0f} %")
    for kind, r in residuals.items():
        rms = [math.sqrt(sum(x[c] ** 2 for x in r) / len(r)) for c in range(3)]
        print(f"{kind} factors: {len(r)}, error against truth RMS x {rms[0]:.3f} m, y {rms[1]:.3f} m, yaw {math.degrees(rms[2]):.2f} deg")

    first = truth_at(keyframes[0])
    for name, perfect in (("dead reckoning", set()), ("perfect scan matching where SSM matched", matched)):
        pose, errors = (0.0, 0.0, 0.0), []
        for k in range(1, len(keyframes)):
            step = between(truth_at(keyframes[k - 1]), truth_at(keyframes[k])) if k in perfect else odometry[k]
            pose = compose(pose, step)
            goal = between(first, truth_at(keyframes[k]))
            errors.append(math.hypot(pose[0] - goal[0], pose[1] - goal[1]))
        print(f"{name}: position MAE {sum(errors) / len(errors):.3f} m ({len(perfect)} of {len(keyframes) - 1} steps matched)")


if __name__ == "__main__":
    main()
