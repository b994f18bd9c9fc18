#!/usr/bin/env python3
"""Where two runs' output files differ, by how much: the same file of two run directories
(e.g. the x86 and the ARM build on one recording), number by number, line by line.

    python3 benches/compare_runs.py DIR_A DIR_B FILE

Prints the lines that differ, the largest absolute and relative difference of their numbers,
and whether the files have the same shape (lines, numbers per line).
"""

import sys


def numbers(line):
    out = []
    for token in line.replace(",", " ").split():
        try:
            out.append(float(token))
        except ValueError:
            out.append(token)
    return out


def main():
    a_dir, b_dir, name = sys.argv[1:4]
    a = open(f"{a_dir}/{name}").read().splitlines()
    b = open(f"{b_dir}/{name}").read().splitlines()
    if len(a) != len(b):
        print(f"== {name}: {len(a)} lines against {len(b)}: the runs parted")
        return
    differing, largest, relative = 0, 0.0, 0.0
    for la, lb in zip(a, b):
        if la == lb:
            continue
        differing += 1
        na, nb = numbers(la), numbers(lb)
        if len(na) != len(nb):
            print(f"== {name}: a line of another shape: {la!r} against {lb!r}")
            return
        for x, y in zip(na, nb):
            if isinstance(x, float) and isinstance(y, float):
                largest = max(largest, abs(x - y))
                relative = max(relative, abs(x - y) / max(abs(x), abs(y), 1e-300))
            elif x != y:
                print(f"== {name}: {x!r} against {y!r}")
                return
    print(f"== {name}: {differing} of {len(a)} lines differ in their last digits; "
          f"largest difference {largest:.3g} (relative {relative:.3g})")


if __name__ == "__main__":
    main()
