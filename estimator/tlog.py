"""Reading a .tlog (8-byte big-endian UNIX time in us, then one raw MAVLink packet, repeated) back into
datagram-like groups for `Estimator.feed`.

A group starts at each HIL_SENSOR of the primary IMU instance and holds every packet up to the next one:
that is how the emulator builds its datagrams (HIL_SENSOR id 0, other instances, SIM_STATE, GPS, ...),
and it keeps SIM_STATE with the HIL_SENSOR whose time it takes. Packets before the first HIL_SENSOR form
their own group. Corrupt bytes end the file (counted by the caller as malformed).
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Iterator

from rockethil.errors import UserError

_TS = struct.Struct(">Q")
HIL_SENSOR_ID = 107
HIL_SENSOR_ID_OFFSET = 64  # byte offset of the `id` extension field in the HIL_SENSOR payload


def packets(path: str | Path) -> Iterator[tuple[int, bytes]]:
    """(t_unix_us, packet bytes) for each record of a .tlog (gzip-compressed if the name ends in .gz)."""
    try:
        if str(path).endswith(".gz"):
            import gzip

            with gzip.open(path, "rb") as fh:
                data = fh.read()
        else:
            data = Path(path).read_bytes()
    except OSError as exc:
        raise UserError(f"--replay {str(path)!r}: cannot read ({exc.strerror})") from None
    i, n = 0, len(data)
    while i + 8 + 8 <= n:
        (ts,) = _TS.unpack_from(data, i)
        j = i + 8
        magic = data[j]
        if magic == 0xFD:
            plen = data[j + 1]
            signed = data[j + 2] & 1
            ln = 10 + plen + 2 + (13 if signed else 0)
        elif magic == 0xFE:
            ln = 6 + data[j + 1] + 2
        else:
            return
        if j + ln > n:
            return
        yield ts, data[j:j + ln]
        i = j + ln


def _sensor_instance(pkt: bytes) -> int | None:
    """The HIL_SENSOR instance id of a packet, or None if it is not a HIL_SENSOR."""
    if pkt[0] == 0xFD:
        msgid = pkt[7] | (pkt[8] << 8) | (pkt[9] << 16)
        if msgid != HIL_SENSOR_ID:
            return None
        plen = pkt[1]
        return pkt[10 + HIL_SENSOR_ID_OFFSET] if plen > HIL_SENSOR_ID_OFFSET else 0
    if pkt[0] == 0xFE and pkt[5] == HIL_SENSOR_ID:
        return 0
    return None


def datagrams(path: str | Path, primary_instance: int = 0) -> Iterator[bytes]:
    """Datagram-like groups of packets (see the module docstring)."""
    for _, d in timed_datagrams(path, primary_instance):
        yield d


def timed_datagrams(path: str | Path, primary_instance: int = 0) -> Iterator[tuple[int, bytes]]:
    """(UNIX time in us of the group's first record, datagram-like group): the recording's clock, which a
    signed replay checks the signing timestamps against."""
    group: list[bytes] = []
    t0 = 0
    for ts, pkt in packets(path):
        if _sensor_instance(pkt) == primary_instance and group:
            yield t0, b"".join(group)
            group = []
        if not group:
            t0 = ts
        group.append(pkt)
    if group:
        yield t0, b"".join(group)
