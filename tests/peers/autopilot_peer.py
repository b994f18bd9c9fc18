"""A minimal ArduSub stand-in written with pymavlink (an implementation nobody here wrote).

It listens on TCP and prints its port (or, with `serial`, opens a pseudo-terminal and prints
its device), and when `oislam run` connects it plays the autopilot:
heartbeat as a submarine, ATTITUDE and the DVL's VISION_POSITION_DELTA, answers
GPS_GLOBAL_ORIGIN requests after accepting SET_GPS_GLOBAL_ORIGIN, acknowledges commands.
It decodes everything the companion sends and prints a JSON summary when done.
"""
import hashlib
import json
import os
import pty
import socket
import sys
import time
import tty

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 8.0
over_serial = len(sys.argv) > 2 and sys.argv[2] == "serial"
# With a passphrase, everything from the companion must carry a valid MAVLink 2 signature
# (key = SHA-256 of the passphrase, as MAVProxy's `signing setup` derives it).
passphrase = sys.argv[3] if len(sys.argv) > 3 else None

if over_serial:
    # A pseudo-terminal stands in for the Pixhawk's USB/telemetry serial port.
    master, slave = pty.openpty()
    tty.setraw(slave)
    print(os.ttyname(slave), flush=True)
    os.set_blocking(master, False)

    def send(b):
        while b:
            try:
                b = b[os.write(master, b):]
            except BlockingIOError:
                time.sleep(0.001)

    def receive():
        try:
            return os.read(master, 4096)
        except (BlockingIOError, OSError):
            raise BlockingIOError
else:
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    print(server.getsockname()[1], flush=True)
    server.settimeout(20)
    conn, _ = server.accept()
    conn.setblocking(False)

    def send(b):
        conn.sendall(b)

    def receive():
        return conn.recv(4096)


class Sink:
    def write(self, b):
        send(b)


ap = mavlink2.MAVLink(Sink(), srcSystem=1, srcComponent=1)
ap.robust_parsing = True
dvl = mavlink2.MAVLink(Sink(), srcSystem=255, srcComponent=0)
parser = mavlink2.MAVLink(None)
parser.robust_parsing = True
if passphrase is not None:
    parser.signing.secret_key = hashlib.sha256(passphrase.encode("utf-8")).digest()

summary = {
    "heartbeats": [],
    "estimates": [],
    "statustexts": [],
    "interval_requests": [],
    "origin_sets": 0,
    "timesync_requests": 0,
    "bad": 0,
}
origin = None
start = time.time()
next_hb = 0.0
next_att = 0.0
yaw = 0.3
while time.time() - start < seconds:
    t = time.time() - start
    if t >= next_hb:
        next_hb = t + 1.0
        ap.heartbeat_send(mavlink2.MAV_TYPE_SUBMARINE, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
                          mavlink2.MAV_MODE_FLAG_SAFETY_ARMED, 19, mavlink2.MAV_STATE_ACTIVE)
    if t >= next_att:
        next_att = t + 0.1
        ap.attitude_send(int(t * 1000) + 100000, 0.0, 0.0, yaw, 0.0, 0.0, 0.0)
        # 0.5 m/s forward over 0.1 s, as the DVL extension posts it.
        dvl.vision_position_delta_send(0, 100000, [0.0, 0.0, 0.0], [0.05, 0.0, 0.0], 90.0)
        ap.scaled_pressure2_send(int(t * 1000) + 100000, 1013.25 + 0.01 * 1025 * 9.80665 * 2.0, 0.0, 1500)
    try:
        data = receive()
    except BlockingIOError:
        time.sleep(0.005)
        continue
    if not data:
        if over_serial:
            continue
        break
    for m in parser.parse_buffer(data) or []:
        kind = m.get_type()
        if kind == "BAD_DATA":
            summary["bad"] += 1
        elif kind == "HEARTBEAT":
            summary["heartbeats"].append([m.get_srcSystem(), m.get_srcComponent(), m.type, m.autopilot])
        elif kind == "VISION_POSITION_ESTIMATE":
            summary["estimates"].append({
                "usec": m.usec, "x": m.x, "y": m.y, "z": m.z, "yaw": m.yaw,
                "covariance": list(m.covariance), "reset_counter": m.reset_counter,
                "sender": [m.get_srcSystem(), m.get_srcComponent()],
            })
        elif kind == "STATUSTEXT":
            summary["statustexts"].append(m.text)
        elif kind == "COMMAND_LONG":
            if m.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
                summary["interval_requests"].append([int(m.param1), m.param2])
            if m.command == mavlink2.MAV_CMD_REQUEST_MESSAGE and origin is not None:
                ap.gps_global_origin_send(*origin)
            ap.command_ack_send(m.command, mavlink2.MAV_RESULT_ACCEPTED)
        elif kind == "SET_GPS_GLOBAL_ORIGIN":
            summary["origin_sets"] += 1
            if origin is None:
                origin = (m.latitude, m.longitude, m.altitude)
                ap.gps_global_origin_send(*origin)
        elif kind == "TIMESYNC" and m.tc1 == 0:
            summary["timesync_requests"] += 1
            ap.timesync_send(int(time.time() * 1e9), m.ts1)
summary["good_signatures"] = parser.signing.goodsig_count
summary["bad_signatures"] = parser.signing.badsig_count
print(json.dumps(summary), flush=True)
