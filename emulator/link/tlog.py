"""The standard MAVLink telemetry log (.tlog): for every packet, an 8-byte big-endian UNIX time in
microseconds, then the raw packet bytes. `pymavlink.mavutil.mavlink_connection(path)` reads it back
(as do MAVProxy, QGroundControl and Mission Planner).

Records collect in memory and go to the file in chunks of about `TlogWriter.CHUNK` bytes (a fraction of
a second of the stream), written by a process of their own (`filewriter.BackgroundWriter`): the real-time
loop never waits on the disk, nor on another thread for the GIL."""

from __future__ import annotations

import os
import struct
import time

from emulator.link.filewriter import BackgroundWriter
from rockethil.errors import UserError

_TS = struct.Struct(">Q")


class TlogWriter:
    CHUNK = 16384

    def __init__(self, path):
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        except OSError as exc:
            raise UserError(f"--tlog {str(path)!r}: cannot write ({exc.strerror})") from None
        self.path = path
        self.packets = 0
        self._buf = bytearray()
        self._out = BackgroundWriter(fd, "tlog")

    def write(self, packet: bytes, t_unix_us: int | None = None) -> None:
        if t_unix_us is None:
            t_unix_us = time.time_ns() // 1000
        # one append per record: a signal (Ctrl-C, SIGTERM -> exception) is handled between bytecodes, so
        # the record is either wholly in the log or not at all -- never a timestamp without its packet
        self._buf += _TS.pack(t_unix_us) + packet
        self.packets += 1
        if len(self._buf) >= self.CHUNK:
            self._out.write(bytes(self._buf))
            self._buf.clear()

    @property
    def writer(self) -> BackgroundWriter:
        return self._out

    def close(self) -> None:
        """Write what is left, wait for the writer thread; a write error of the run as a UserError."""
        if self._buf:
            self._out.write(bytes(self._buf))
            self._buf.clear()
        self._out.close()
        err = self._out.error
        if err is not None:
            why = "no space left on the device" if err.errno == 28 else (err.strerror or str(err))
            raise UserError(f"--tlog {str(self.path)!r}: cannot write ({why}); the file holds the records before that")
