#!/usr/bin/env python3
"""Decodes a file of MAVLink 2 frames with pymavlink (an implementation nobody here wrote) and
prints one JSON object per message: what a ground station or ArduSub's own tools would see."""
import json
import sys

from pymavlink.dialects.v20 import ardupilotmega as mavlink


def main():
    data = open(sys.argv[1], "rb").read()
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    for m in mav.parse_buffer(data) or []:
        d = m.to_dict()
        d["_sysid"], d["_compid"] = m.get_srcSystem(), m.get_srcComponent()
        if isinstance(d.get("text"), bytes):
            d["text"] = d["text"].decode("utf-8", "replace")
        print(json.dumps(d, default=float))


if __name__ == "__main__":
    main()
