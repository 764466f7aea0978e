"""The standard MAVLink telemetry log (.tlog): for every packet, an 8-byte big-endian UNIX time in
microseconds, then the raw packet bytes. `pymavlink.mavutil.mavlink_connection(path)` reads it back
(as do MAVProxy, QGroundControl and Mission Planner)."""

from __future__ import annotations

import struct
import time

from rockethil.errors import UserError

_TS = struct.Struct(">Q")


class TlogWriter:
    def __init__(self, path):
        try:
            self.fh = open(path, "wb")
        except OSError as exc:
            raise UserError(f"--tlog {str(path)!r}: cannot write ({exc.strerror})") from None
        self.path = path
        self.packets = 0

    def write(self, packet: bytes, t_unix_us: int | None = None) -> None:
        if t_unix_us is None:
            t_unix_us = time.time_ns() // 1000
        # one write per record: a signal (Ctrl-C, SIGTERM -> exception) is handled between bytecodes, so
        # the record is either wholly in the file or not at all -- never a timestamp without its packet
        self.fh.write(_TS.pack(t_unix_us) + packet)
        self.packets += 1

    def close(self) -> None:
        self.fh.close()
