"""The MAVLink 2 signing timestamp rules, shared by the emulator (`emulator.link.signing`) and the
estimator (`estimator.decode`); standard library only, so that neither imports the other.

From the signing specification (https://mavlink.io/en/guide/message_signing.html, "Timestamp handling"
and "Accepting incoming packets"): a timestamp counts 10 us units since 2015-01-01 00:00 UTC; a stream is
a (link id, system id, component id); a packet must carry a timestamp newer than the last one accepted on
its stream; a *new* stream is accepted only if its timestamp is at most one minute behind the local
timestamp; the local timestamp is the larger of the system clock and the newest timestamp accepted.
"""

from __future__ import annotations

import time

SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z; timestamps count 10 us units from it
#: a new stream's first timestamp may be this far behind the local timestamp (10 us units: one minute)
NEW_STREAM_WINDOW = 6_000_000


def now_timestamp(unix_s: float | None = None) -> int:
    """Signing timestamp of now (or of UNIX time `unix_s`): 10 us units since 2015-01-01 UTC."""
    return int(((time.time() if unix_s is None else unix_s) - SIGNING_EPOCH_UNIX_S) * 100_000)


REPLAYED, STALE_STREAM = "replayed", "stale_stream"


def check_timestamp(streams: dict, stream: tuple[int, int, int], timestamp: int, local_timestamp: int) -> str | None:
    """The specification's timestamp rule for one correctly signed packet (see the module docstring).

    streams: {(link id, system, component): last accepted timestamp}, updated when the packet is accepted;
    local_timestamp: max(system clock, newest accepted timestamp), in 10 us units since 2015-01-01.
    Returns None (accepted), REPLAYED (not newer than the stream's last) or STALE_STREAM (a new stream
    more than NEW_STREAM_WINDOW behind the local timestamp).
    """
    last = streams.get(stream)
    if last is not None:
        if timestamp <= last:
            return REPLAYED
    elif timestamp + NEW_STREAM_WINDOW < local_timestamp:
        return STALE_STREAM
    streams[stream] = timestamp
    return None


