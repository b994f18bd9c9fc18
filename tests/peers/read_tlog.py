#!/usr/bin/env python3
"""Reads a .tlog with pymavlink's own log reader and prints message type counts and the first
and last timestamps (and how many stretches it could not decode) as JSON: a real peer's view of a telemetry log."""
import collections
import json
import sys

from pymavlink import mavutil


def main():
    log = mavutil.mavlink_connection(sys.argv[1], dialect="ardupilotmega")
    counts = collections.Counter()
    first = last = None
    bad = 0
    while True:
        m = log.recv_match()
        if m is None:
            break
        if m.get_type() == "BAD_DATA":
            bad += 1
            continue
        counts[m.get_type()] += 1
        t = getattr(m, "_timestamp", None)
        first = t if first is None else first
        last = t
    print(json.dumps({"counts": counts, "bad_data": bad, "first": first, "last": last}))


if __name__ == "__main__":
    main()
