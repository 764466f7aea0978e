"""A minimal test autopilot, run as its own process: PX4's side of the HIL lockstep contract.

Connects to the emulator over TCP (as PX4 SITL does) or listens on UDP, sends a HEARTBEAT and a
SET_MESSAGE_INTERVAL for HIL_STATE_QUATERNION, stays silent for the first `--silent` HIL_SENSOR
(PX4's start-up), then answers every id-0 HIL_SENSOR with one HIL_ACTUATOR_CONTROLS (flags = 1),
armed from sim time `--arm-at` with the given controls. Prints one JSON line with what it saw.

    python autopilot.py --tcp 127.0.0.1:4560 [--silent 14] [--arm-at 0.5] [--controls 0,0.8,0]
    python autopilot.py --udp-port-file F          (binds a free UDP port, writes it to F)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tcp", default=None)
    ap.add_argument("--udp-port-file", default=None)
    ap.add_argument("--silent", type=int, default=14)
    ap.add_argument("--arm-at", type=float, default=None, help="sim time (s) from which to command armed")
    ap.add_argument("--controls", default="0,0,0")
    ap.add_argument("--stop-after", type=int, default=None, help="stop replying after N replies (then wait)")
    ap.add_argument("--linger", type=float, default=1.0, help="seconds to keep listening after stopping")
    ap.add_argument("--key", default=None, help="signing key (32 raw bytes file)")
    ap.add_argument("--sysid", type=int, default=1)
    ap.add_argument("--timeout", type=float, default=60.0)
    ap.add_argument("--stamp", choices=("sensor", "own"), default="sensor",
                    help="time_usec of the replies: the HIL_SENSOR's (as PX4 in lockstep), or this process's clock")
    ap.add_argument("--idle", type=float, default=1.5, help="exit when the stream has been quiet this long")
    ap.add_argument("--inject", choices=("none", "signing", "malformed"), default="none",
                    help="every 10th reply, also send forged/unsigned/replayed or malformed packets")
    a = ap.parse_args()

    mav = mavlink.MAVLink(None, a.sysid, 1)
    mav.robust_parsing = True
    if a.key:
        key = open(a.key, "rb").read()
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.allow_unsigned_callback = lambda m, i: False
        mav.signing.timestamp = int((time.time() - 1420070400) * 100_000)

    ctl = [float(x) for x in a.controls.split(",")] + [0.0] * 16
    ctl = ctl[:16]
    peer = None
    if a.tcp:
        host, port = a.tcp.rsplit(":", 1)
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        t_end = time.monotonic() + a.timeout
        while True:  # PX4 retries connect() until the simulator listens
            try:
                sock.connect((host, int(port)))
                break
            except ConnectionRefusedError:
                if time.monotonic() > t_end:
                    raise
                time.sleep(0.05)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

        def send_raw(data):
            sock.sendall(data)

        def recv(timeout):
            sock.settimeout(timeout)
            try:
                data = sock.recv(65536)
            except socket.timeout:
                return []
            except ConnectionResetError:
                raise EOFError from None
            if not data:
                raise EOFError
            return mav.parse_buffer(data) or []
    else:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        with open(a.udp_port_file + ".tmp", "w") as fh:
            fh.write(str(sock.getsockname()[1]))
        os.replace(a.udp_port_file + ".tmp", a.udp_port_file)

        def send_raw(data):
            sock.sendto(data, peer)

        def recv(timeout):
            nonlocal peer
            sock.settimeout(timeout)
            try:
                data, addr = sock.recvfrom(65536)
            except socket.timeout:
                return []
            peer = addr
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = mavlink.HEADER_LEN_V1 + 2
            return mav.parse_buffer(data) or []

    last_good = [None]

    def send(msg):
        data = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        send_raw(data)
        last_good[0] = data

    unsigned = mavlink.MAVLink(None, a.sysid, 1)
    forger = mavlink.MAVLink(None, a.sysid, 1)
    forger.signing.secret_key = bytes(32)
    forger.signing.sign_outgoing = True
    forger.signing.timestamp = int((time.time() - 1420070400) * 100_000) + 10**8  # far future

    def inject(t_usec):
        wild = mavlink.MAVLink_hil_actuator_controls_message(t_usec, [1.0] * 16, 129, 1)
        if a.inject == "signing":
            previous = last_good[0]
            send_raw(wild.pack(unsigned))
            send_raw(wild.pack(forger))
            if previous is not None:
                send_raw(previous)  # replay
        elif a.inject == "malformed":
            good = wild.pack(unsigned)
            send_raw(b"\x00garbage\x01\x02" * 7)  # no start marker in it
            send_raw(good[:-9])  # truncated: must not swallow the next good packet
            bad = bytearray(good)
            bad[-3] ^= 0x5A
            send_raw(bytes(bad))  # bad CRC
            unk = bytearray(good)
            unk[7:10] = bytes([0xDE, 0xBC, 0x0A])
            send_raw(bytes(unk))  # unknown message id
        out["injected"] += 1

    out = {"injected": 0, "sensors": 0, "replies": 0, "after_stop": 0, "dt_us": {}, "sim_state": [], "hsq": 0, "hsq_state": [], "types": {}, "acks": [],
           "signed_in": 0, "bad": 0, "first_reply_at_sensor": None, "eof": False}
    last_t = None
    said_hello = False
    stopped_at = None
    last_rx = None
    t_deadline = time.monotonic() + a.timeout
    try:
        while time.monotonic() < t_deadline:
            if stopped_at is not None and time.monotonic() - stopped_at > a.linger:
                break
            got = recv(0.2)
            if got:
                last_rx = time.monotonic()
            elif last_rx is not None and time.monotonic() - last_rx > a.idle:
                break
            for m in got:
                typ = m.get_type()
                if typ == "BAD_DATA":
                    out["bad"] += 1
                    continue
                if m.get_signed():
                    out["signed_in"] += 1
                if not said_hello and (peer is not None or a.tcp):
                    said_hello = True
                    send(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3))
                    send(mavlink.MAVLink_command_long_message(0, 0, 511, 0, 115, 5000, 0, 0, 0, 0, 0))
                out["types"][typ] = out["types"].get(typ, 0) + 1
                if typ == "HIL_STATE_QUATERNION":  # the truth PX4 may ask for, in the same columns as SIM_STATE
                    out["hsq"] += 1
                    w, x, y, z = m.attitude_quaternion
                    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
                    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
                    out["hsq_state"].append([m.time_usec, m.lat, m.lon, m.alt * 1e-3, m.vx * 0.01, m.vy * 0.01,
                                             m.vz * 0.01, pitch, yaw])
                elif typ == "COMMAND_ACK":
                    out["acks"].append([m.command, m.result])
                elif typ == "SIM_STATE":
                    out["sim_state"].append([last_t, m.lat_int, m.lon_int, m.alt, m.vn, m.ve, m.vd, m.pitch, m.yaw])
                elif typ == "HIL_SENSOR" and m.id == 0:
                    out["sensors"] += 1
                    if last_t is not None:
                        d = str(m.time_usec - last_t)
                        out["dt_us"][d] = out["dt_us"].get(d, 0) + 1
                    last_t = m.time_usec
                    if stopped_at is not None:
                        out["after_stop"] += 1
                        continue
                    if out["sensors"] <= a.silent:
                        continue
                    armed = a.arm_at is not None and m.time_usec * 1e-6 >= a.arm_at
                    stamp = m.time_usec if a.stamp == "sensor" else time.monotonic_ns() // 1000
                    send(mavlink.MAVLink_hil_actuator_controls_message(
                        stamp, ctl if armed else [0.0] * 16, 129 if armed else 1, 1))
                    out["replies"] += 1
                    if a.inject != "none" and out["replies"] % 10 == 5:
                        inject(m.time_usec)
                    if out["first_reply_at_sensor"] is None:
                        out["first_reply_at_sensor"] = out["sensors"]
                    if a.stop_after is not None and out["replies"] >= a.stop_after:
                        stopped_at = time.monotonic()
    except EOFError:
        out["eof"] = True
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
