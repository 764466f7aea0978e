#!/usr/bin/env python3
"""A UDP fault-injection proxy for the HIL link: drop, burst/gap, duplicate, reorder, delay, corrupt.

Placed between the emulator and the estimator::

    rockethil emulate --target udp:127.0.0.1:P_PROXY  ->  faultproxy  ->  rockethil estimate --listen udp:127.0.0.1:P_EST
                      (replies, e.g. HIL_ACTUATOR_CONTROLS, go back the same way to the last sender)

Two layers, so the same fault model runs in a process, in a thread, or offline on a list of datagrams:

- `FaultModel` (pure): given one datagram and its stream time, decides what happens to it (dropped,
  corrupted, duplicated, held back for reordering, delayed) with a seeded `numpy.random.Generator`, and
  counts every decision. `apply_offline` runs it over a recorded stream and returns the delivered order.
- `FaultProxy` (I/O): two UDP sockets on 127.0.0.1, a select loop, a release heap for delayed/held
  datagrams, a bounded run (`max_s`, `idle_exit_s`, `stop()`), and the counts as JSON on exit/SIGTERM.

Faults apply per datagram (one emulator tick is one datagram). The decision order for each datagram:
scheduled gap (by stream time) -> loss burst -> random drop -> corruption (truncate or flip bytes) ->
duplicate -> reorder hold / delay. Only datagrams that were forwarded can be duplicated, so
"actually lost" is exactly the gap + burst + random drops (plus, for sensor samples, corrupted ones).

Stream time: the `time_usec` of the first HIL_SENSOR in the datagram (simulation time; cheap to read,
no pymavlink), else the last one seen. Gaps are given in stream (simulation) seconds; delays and the
reorder window in stream seconds too, converted to wall time with `time_scale` (the emulator's
``--speed``): wall = stream / time_scale.

Run as a process (all rates are probabilities per datagram)::

    python tools/faultproxy.py --listen 127.0.0.1:0 --target 127.0.0.1:14560 --port-file P \
        --drop 0.2 --duplicate 0.02 --reorder 0.1 --reorder-window 0.02 --gap 30:2 --seed 1 \
        --time-scale 10 --counts counts.json --idle-exit 5 --max-s 600

It writes its bound port to ``--port-file`` when ready, and its counts to ``--counts`` on exit
(idle timeout, max time, SIGTERM or SIGINT).
"""

from __future__ import annotations

import argparse
import heapq
import json
import os
import random
import select
import signal
import socket
import sys
import threading
import time
from dataclasses import asdict, dataclass, field, fields

import numpy as np

MAVLINK2_STX = 0xFD
MSG_HIL_SENSOR = 107
MSG_HIL_GPS = 113
MSG_GPS_INPUT = 232


# ---------------------------------------------------------------------------------------------- frames
def walk_frames(data: bytes):
    """Yield (msg_id, sysid, compid, payload, start, end) of the complete MAVLink 2 frames of a datagram.

    Stops at the first byte that is not a frame start or at a frame running past the end (no CRC check:
    this is bookkeeping on the proxy's own input, which comes from the emulator intact).
    """
    i, n = 0, len(data)
    while i + 12 <= n and data[i] == MAVLINK2_STX:
        plen = data[i + 1]
        total = 12 + plen + (13 if data[i + 2] & 1 else 0)
        if i + total > n:
            return
        msg_id = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        yield msg_id, data[i + 5], data[i + 6], data[i + 10:i + 10 + plen], i, i + total
        i += total


def sensor_keys(data: bytes) -> list[tuple[int, int, int]]:
    """(instance, time_usec, frame_end) of every HIL_SENSOR frame in a datagram, in order.

    time_usec is the first 8 payload bytes, `id` the byte at offset 64 (MAVLink 2 trims trailing zeros,
    so a short payload is zero-padded).
    """
    out = []
    for msg_id, _s, _c, payload, _a, end in walk_frames(data):
        if msg_id == MSG_HIL_SENSOR:
            p = bytes(payload) + bytes(max(0, 65 - len(payload)))
            out.append((p[64], int.from_bytes(p[0:8], "little"), end))
    return out


def gps_keys(data: bytes) -> list[tuple[int, int, int]]:
    """(msg_id, time_usec, frame_end) of every HIL_GPS / GPS_INPUT frame in a datagram."""
    out = []
    for msg_id, _s, _c, payload, _a, end in walk_frames(data):
        if msg_id in (MSG_HIL_GPS, MSG_GPS_INPUT):
            p = bytes(payload) + bytes(max(0, 8 - len(payload)))
            out.append((msg_id, int.from_bytes(p[0:8], "little"), end))
    return out


# ---------------------------------------------------------------------------------------------- model
@dataclass
class FaultSpec:
    """What to do to datagrams, as probabilities per datagram and times in stream seconds.

    drop: random loss; burst: probability per datagram that a loss burst starts, burst_len its length
    range in datagrams (inclusive); gaps: ((start_s, duration_s), ...) in stream time with nothing at all
    delivered; duplicate: send a second copy; reorder: hold the datagram back by U(0, reorder_window_s]
    so later ones overtake it; delay_s + U(0, jitter_s): added to every datagram; flip: corrupt by
    XOR-ing 1..flip_bytes_max random bytes; truncate: cut to a random length 1..len-1;
    time_scale: stream seconds per wall second (the emulator's --speed).
    """

    drop: float = 0.0
    burst: float = 0.0
    burst_len: tuple[int, int] = (5, 20)
    gaps: tuple[tuple[float, float], ...] = ()
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_window_s: float = 0.02
    delay_s: float = 0.0
    jitter_s: float = 0.0
    flip: float = 0.0
    flip_bytes_max: int = 3
    truncate: float = 0.0
    time_scale: float = 1.0

    def __post_init__(self) -> None:
        for name in ("drop", "burst", "duplicate", "reorder", "flip", "truncate"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} = {v!r}: expected a probability in 0..1")
        if self.flip + self.truncate > 1.0:
            raise ValueError("flip + truncate: expected a sum <= 1")
        if not self.time_scale > 0:
            raise ValueError(f"time_scale = {self.time_scale!r}: expected > 0")
        for name in ("reorder_window_s", "delay_s", "jitter_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} = {getattr(self, name)!r}: expected >= 0")
        lo, hi = self.burst_len
        if not 1 <= lo <= hi:
            raise ValueError(f"burst_len = {self.burst_len!r}: expected 1 <= min <= max")
        self.gaps = tuple((float(a), float(b)) for a, b in self.gaps)

    @property
    def is_identity(self) -> bool:
        return not (self.drop or self.burst or self.gaps or self.duplicate or self.reorder or self.delay_s
                    or self.jitter_s or self.flip or self.truncate)


COUNT_KEYS = (
    "received", "forwarded", "dropped_random", "dropped_burst", "dropped_gap", "bursts", "duplicated",
    "reordered", "delayed", "corrupted_flip", "corrupted_truncate",
    # HIL_SENSOR frames (one per IMU instance and tick): seen, delivered intact at least once, lost
    "sensor_in", "sensor_delivered", "sensor_dropped", "sensor_corrupted", "sensor_duplicated",
    "gps_in", "gps_dropped", "gps_corrupted",
)


@dataclass
class Decision:
    """What happens to one datagram: the copies to send (wall delay s, bytes, intact?) and why."""

    copies: list[tuple[float, bytes, bool]] = field(default_factory=list)
    reason: str = "forwarded"  # forwarded | dropped_random | dropped_burst | dropped_gap


class FaultModel:
    """The pure part of the proxy: per-datagram decisions and counts (see `FaultSpec`)."""

    def __init__(self, spec: FaultSpec | None = None, seed: int = 0, record: bool = False):
        self.spec = spec or FaultSpec()
        self.rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xFA017]))
        self.counts = dict.fromkeys(COUNT_KEYS, 0)
        self.burst_left = 0
        self.last_stream_us: int | None = None
        self.record = record
        #: (instance, time_usec) of HIL_SENSOR frames never delivered intact, if `record`
        self.lost_sensor: list[tuple[int, int]] = []
        #: GPS (msg_id, time_usec) never delivered intact, if `record`
        self.lost_gps: list[tuple[int, int]] = []
        #: (instance, time_usec) -> intact copies sent, if `record`
        self.sensor_sent: dict[tuple[int, int], int] = {}

    def stream_time_us(self, data: bytes, sensors=None) -> int | None:
        keys = sensors if sensors is not None else sensor_keys(data)
        if keys:
            self.last_stream_us = keys[0][1]
        return self.last_stream_us

    def _in_gap(self, t_us: int | None) -> bool:
        if t_us is None or not self.spec.gaps:
            return False
        t = t_us * 1e-6
        return any(a <= t < a + d for a, d in self.spec.gaps)

    def _corrupt(self, data: bytes) -> tuple[bytes, str | None, int]:
        """(bytes, kind or None, index of the first byte changed (len if none))."""
        s, rng = self.spec, self.rng
        if (s.flip or s.truncate) and len(data) >= 2:
            u = rng.random()
            if u < s.truncate:
                cut = int(rng.integers(1, len(data)))
                return data[:cut], "corrupted_truncate", cut
            if u < s.truncate + s.flip:
                b = bytearray(data)
                k = int(rng.integers(1, s.flip_bytes_max + 1))
                pos = rng.integers(0, len(b), size=k)
                for p in pos:
                    b[int(p)] ^= int(rng.integers(1, 256))
                return bytes(b), "corrupted_flip", int(min(pos))
        return data, None, len(data)

    def decide(self, data: bytes) -> Decision:
        """Decide the fate of one datagram (and count it)."""
        s, rng, c = self.spec, self.rng, self.counts
        c["received"] += 1
        sensors = sensor_keys(data)
        gpss = gps_keys(data)
        c["sensor_in"] += len(sensors)
        c["gps_in"] += len(gpss)
        t_us = self.stream_time_us(data, sensors)
        d = Decision()
        if self._in_gap(t_us):
            d.reason = "dropped_gap"
        elif self.burst_left > 0:
            self.burst_left -= 1
            d.reason = "dropped_burst"
        elif s.burst and rng.random() < s.burst:
            lo, hi = s.burst_len
            self.burst_left = int(rng.integers(lo, hi + 1)) - 1
            c["bursts"] += 1
            d.reason = "dropped_burst"
        elif s.drop and rng.random() < s.drop:
            d.reason = "dropped_random"
        if d.reason != "forwarded":
            c[d.reason] += 1
            c["sensor_dropped"] += len(sensors)
            c["gps_dropped"] += len(gpss)
            if self.record:
                self.lost_sensor.extend((i, t) for i, t, _ in sensors)
                self.lost_gps.extend((m, t) for m, t, _ in gpss)
            return d
        out, kind, first_bad = self._corrupt(data)
        if kind is not None:
            c[kind] += 1
        # frames wholly before the first changed byte survive a corruption; the rest count as lost
        bad_s = [(i, t) for i, t, end in sensors if end > first_bad]
        bad_g = [(m, t) for m, t, end in gpss if end > first_bad]
        c["sensor_corrupted"] += len(bad_s)
        c["gps_corrupted"] += len(bad_g)
        if self.record:
            self.lost_sensor.extend(bad_s)
            self.lost_gps.extend(bad_g)
        good_s = [(i, t) for i, t, end in sensors if end <= first_bad]
        c["sensor_delivered"] += len(good_s)
        ncopies = 1
        if s.duplicate and rng.random() < s.duplicate:
            ncopies = 2
            c["duplicated"] += 1
            c["sensor_duplicated"] += len(good_s)
        if self.record:
            for k in good_s:
                self.sensor_sent[k] = self.sensor_sent.get(k, 0) + ncopies
        delay = s.delay_s + (rng.random() * s.jitter_s if s.jitter_s else 0.0)
        if s.delay_s or s.jitter_s:
            c["delayed"] += 1
        hold = 0.0
        if s.reorder and rng.random() < s.reorder:
            hold = float(rng.uniform(0.0, s.reorder_window_s)) if s.reorder_window_s else 0.0
            c["reordered"] += 1
        wall = (delay + hold) / s.time_scale
        for _ in range(ncopies):
            d.copies.append((wall, out, kind is None))
        c["forwarded"] += ncopies
        return d

    def summary(self) -> dict:
        out = dict(self.counts)
        out["spec"] = spec_to_dict(self.spec)
        out["sensor_actually_lost"] = out["sensor_dropped"] + out["sensor_corrupted"]
        return out


def spec_to_dict(spec: FaultSpec) -> dict:
    d = asdict(spec)
    d["gaps"] = [list(g) for g in spec.gaps]
    d["burst_len"] = list(spec.burst_len)
    return d


def apply_offline(datagrams, spec: FaultSpec, seed: int = 0, period_s: float | None = None,
                  record: bool = True) -> tuple[list[bytes], FaultModel]:
    """Run the fault model over a recorded stream; return (delivered datagrams in arrival order, model).

    The i-th datagram "arrives" at its stream time (its HIL_SENSOR time, or i * period_s when given or
    when it carries none); each copy is delivered at arrival + its delay (in stream seconds, i.e. the
    decision's wall delay times time_scale). Ties keep the input order (as loopback UDP does).
    """
    model = FaultModel(spec, seed=seed, record=record)
    heap: list[tuple[float, int, bytes]] = []
    seq = 0
    last_t = 0.0
    for i, data in enumerate(datagrams):
        dec = model.decide(data)
        if period_s is not None:
            t = i * period_s
        else:
            t = model.last_stream_us * 1e-6 if model.last_stream_us is not None else last_t
        last_t = t
        for wall, out, _intact in dec.copies:
            heapq.heappush(heap, (t + wall * spec.time_scale, seq, out))
            seq += 1
    delivered = [heapq.heappop(heap)[2] for _ in range(len(heap))]
    return delivered, model


# ---------------------------------------------------------------------------------------------- proxy
def parse_addr(text: str, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """'udp:HOST:PORT', 'HOST:PORT' or 'PORT' -> (host, port)."""
    body = text[4:] if text.startswith("udp:") else text
    host, _, port = body.rpartition(":")
    return (host or default_host), int(port)


class FaultProxy:
    """UDP proxy applying `forward` faults from clients to `target` and `reverse` faults to replies.

    The front socket is bound to `listen` (port 0 = any free port; see `.port`); replies from the target
    (received on the back socket) go to the last client address seen. `run()` returns when `stop()` is
    called, after `max_s` seconds, or after `idle_exit_s` seconds without traffic (once traffic began).
    Datagrams still held when it stops are sent then (counted as forwarded).
    """

    def __init__(self, target: tuple[str, int], listen: tuple[str, int] = ("127.0.0.1", 0),
                 forward: FaultSpec | None = None, reverse: FaultSpec | None = None, seed: int = 0,
                 record: bool = False):
        self.target = target
        self.fwd = FaultModel(forward, seed=seed, record=record)
        self.rev = FaultModel(reverse, seed=seed + 1_000_003, record=False)
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for s in (self.front, self.back):
            try:
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 22)
            except OSError:
                pass
        self.front.bind(listen)
        self.back.bind((listen[0], 0))
        self.port = self.front.getsockname()[1]
        self.client: tuple[str, int] | None = None
        self.heap: list[tuple[float, int, bytes, int]] = []  # (release monotonic, seq, data, direction)
        self.seq = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.send_errors = 0
        self.clients_seen: set[tuple[str, int]] = set()
        self.started_wall: float | None = None
        self.first_traffic: float | None = None
        self.last_traffic: float | None = None

    # ---------------------------------------------------------------- control
    def stop(self) -> None:
        self._stop.set()

    def start(self, **run_kw) -> "FaultProxy":
        """Run in a daemon thread (for tests); `stop()` then `join()`."""
        self._thread = threading.Thread(target=self.run, kwargs=run_kw, name="faultproxy", daemon=True)
        self._thread.start()
        return self

    def join(self, timeout: float | None = 10.0) -> None:
        if self._thread is not None:
            self._thread.join(timeout)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
        self.join()
        self.close()

    def close(self) -> None:
        self.front.close()
        self.back.close()

    # ---------------------------------------------------------------- loop
    def _send(self, data: bytes, direction: int) -> None:
        try:
            if direction == 0:
                self.back.sendto(data, self.target)
            elif self.client is not None:
                self.front.sendto(data, self.client)
        except OSError:  # ECONNREFUSED from an earlier ICMP, ENOBUFS: count, carry on
            self.send_errors += 1

    def _schedule(self, decision: Decision, direction: int, now: float) -> None:
        for wall, data, _intact in decision.copies:
            if wall <= 0.0 and not self.heap:
                self._send(data, direction)
            else:
                heapq.heappush(self.heap, (now + wall, self.seq, data, direction))
                self.seq += 1

    def _release_due(self, now: float) -> None:
        while self.heap and self.heap[0][0] <= now:
            _t, _s, data, direction = heapq.heappop(self.heap)
            self._send(data, direction)

    def _drain(self, sock: socket.socket) -> list[tuple[bytes, tuple]]:
        out = []
        while True:
            try:
                data, addr = sock.recvfrom(65535, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                return out
            except ConnectionRefusedError:  # ICMP for an earlier send; not data
                continue
            out.append((data, addr))

    def run(self, max_s: float = 600.0, idle_exit_s: float | None = None) -> dict:
        """Forward until stopped / `max_s` / idle for `idle_exit_s` (after the first datagram)."""
        self.started_wall = time.monotonic()
        t_end = self.started_wall + max_s
        socks = [self.front, self.back]
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if now >= t_end:
                    break
                if idle_exit_s is not None and self.last_traffic is not None and now - self.last_traffic > idle_exit_s:
                    break
                timeout = 0.05
                if self.heap:
                    timeout = max(0.0, min(timeout, self.heap[0][0] - now))
                try:
                    ready, _, _ = select.select(socks, [], [], timeout)
                except InterruptedError:
                    continue
                except (OSError, ValueError):  # sockets closed under us
                    break
                now = time.monotonic()
                self._release_due(now)
                if self.front in ready:
                    for data, addr in self._drain(self.front):
                        if addr != self.target:
                            self.client = addr
                            self.clients_seen.add(addr)
                        self._traffic(now)
                        self._schedule(self.fwd.decide(data), 0, now)
                if self.back in ready:
                    for data, _addr in self._drain(self.back):
                        self._traffic(now)
                        self._schedule(self.rev.decide(data), 1, now)
                self._release_due(time.monotonic())
        finally:
            while self.heap:  # flush what is still held
                _t, _s, data, direction = heapq.heappop(self.heap)
                self._send(data, direction)
        return self.counts()

    def _traffic(self, now: float) -> None:
        if self.first_traffic is None:
            self.first_traffic = now
        self.last_traffic = now

    def counts(self) -> dict:
        return {
            "port": self.port,
            "target": list(self.target),
            "forward": self.fwd.summary(),
            "reverse": self.rev.summary(),
            "send_errors": self.send_errors,
            "clients": len(self.clients_seen),
            "traffic_s": (self.last_traffic - self.first_traffic) if self.first_traffic is not None else 0.0,
        }


# ---------------------------------------------------------------------------------------------- fuzz
ABSURD_FLOATS = (float("nan"), float("inf"), float("-inf"), 3.4e38, -3.4e38, 1e30, -1e20)
FUZZ_KINDS = ("random_bytes", "bit_flip", "truncated", "wrong_length", "unknown_id",
              "absurd_sensor", "absurd_gps", "absurd_time", "absurd_command")


class Fuzzer:
    """Seeded generator of hostile datagrams (MAVLink 2), for a receiver that also gets a good stream.

    Kinds (`FUZZ_KINDS`): random bytes (half of them starting with the MAVLink 2 marker); valid frames
    with 1..8 flipped bits; valid frames cut short; frames whose length byte lies (CRC recomputed, so the
    parser has to cope with a well-formed frame of the wrong size, or CRC kept); well-formed frames of a
    message id outside the dialect; well-formed HIL_SENSOR / HIL_GPS / GPS_INPUT with NaN, inf and
    huge values at a plausible time; the same messages with plausible values at an absurd time
    (0, far future, 2^64-1); HIL_ACTUATOR_CONTROLS with absurd controls (armed). Frames to mutate are
    built at a plausible time; `templates` (optional) are extra datagrams to mutate a quarter of the
    time -- recorded ones are stale, so a mutation that leaves a frame intact replays it.

    `next(t_us)` returns (kind, datagram); `t_us` is the good stream's current time, used for the
    "plausible time" kinds (offset by an odd number of microseconds so it never equals a good tick).
    """

    def __init__(self, seed: int = 0, templates: list[bytes] | None = None, system_id: int = 250,
                 component_id: int = 51, kinds: tuple[str, ...] = FUZZ_KINDS):
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink.dialects.v20 import common as mavlink
        from pymavlink.generator.mavcrc import x25crc

        self.m = mavlink
        self.x25crc = x25crc
        # scalar draws dominate here: a seeded stdlib `random.Random` (its own stream, never the global one)
        # is ~10x cheaper per draw than numpy's Generator
        self.rng = random.Random(int(np.random.SeedSequence([int(seed), 0xF022]).generate_state(1)[0]))
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.kinds = tuple(kinds)
        self.templates = [bytes(t) for t in (templates or []) if t]
        self.counts = dict.fromkeys(self.kinds, 0)

    # ------------------------------------------------------------------ helpers
    def _pack(self, msg) -> bytes:
        return bytes(msg.pack(self.mav))

    def _valid_frame(self, k: int, t_us: int) -> bytes:
        """The k-th kind of valid frame (0..6) at time t_us."""
        m = self.m
        if k == 0:
            return self._pack(m.MAVLink_hil_sensor_message(t_us, 0.1, -0.2, -9.8, 0.01, 0.0, -0.01, 0.2, 0.01, 0.4,
                                                            905.0, 0.0, 930.0, 21.0, 0x1FFF, 0))
        if k == 1:
            return self._pack(m.MAVLink_hil_gps_message(t_us, 3, 386000000, 336000000, 930000, 150, 300, 10, 1, 2,
                                                         -3, 4500, 12, 0, 0))
        if k == 2:
            return self._pack(m.MAVLink_gps_input_message(t_us, 0, 0, 1000, 2300, 3, 386000000, 336000000, 930.0,
                                                           0.8, 1.2, 0.1, 0.2, -0.3, 0.1, 1.5, 3.0, 12, 0))
        if k == 3:
            return self._pack(m.MAVLink_sim_state_message(1, 0, 0, 0, 0, 0, 0, 0, -9.8, 0, 0, 0, 38.6, 33.6, 930.0,
                                                           1.0, 1.0, 0, 0, 0, 386000000, 336000000))
        if k == 4:
            return self._pack(m.MAVLink_heartbeat_message(9, 8, 0, 0, 4, 3))
        if k == 5:
            return self._pack(m.MAVLink_hil_actuator_controls_message(t_us, [0.1] * 16, 129, 1))
        return self._pack(m.MAVLink_command_long_message(250, 51, 511, 0, 115, 5000, 0, 0, 0, 0, 0))  # to the emulator

    N_VALID = 7

    def _template(self, t_us: int) -> bytes:
        """A valid frame (or a given template) to mutate, at a plausible time."""
        if self.templates and self.rng.random() < 0.25:
            return self.templates[self.rng.randrange(0, len(self.templates))]
        return self._valid_frame(self.rng.randrange(0, self.N_VALID), self._plausible_t(t_us))

    def _crc(self, frame_wo_crc: bytes, msg_id: int) -> bytes:
        crc = self.x25crc(frame_wo_crc[1:])
        entry = self.m.mavlink_map.get(msg_id)
        crc.accumulate(bytes([entry.crc_extra if entry is not None else self.rng.randrange(0, 256)]))
        return crc.crc.to_bytes(2, "little")

    def _absurd(self, k: int) -> list[float]:
        vals = [self.rng.choice(ABSURD_FLOATS) for _ in range(k)]
        return vals

    def _plausible_t(self, t_us: int, back_us: int = 0) -> int:
        off = self.rng.randrange(-back_us // 2, 500) * 2 + 1
        return min(max(1, t_us + off), 2**64 - 1)

    # ------------------------------------------------------------------ kinds
    def random_bytes(self, t_us: int) -> bytes:
        n = self.rng.randrange(1, 300)
        b = bytearray(self.rng.randbytes(n))
        if self.rng.random() < 0.5:
            b[0] = MAVLINK2_STX
        return bytes(b)

    def bit_flip(self, t_us: int) -> bytes:
        b = bytearray(self._template(t_us))
        for _ in range(self.rng.randrange(1, 9)):
            i = self.rng.randrange(0, len(b) * 8)
            b[i // 8] ^= 1 << (i % 8)
        return bytes(b)

    def truncated(self, t_us: int) -> bytes:
        b = self._template(t_us)
        return b[: self.rng.randrange(1, len(b))]

    def wrong_length(self, t_us: int) -> bytes:
        frames = list(walk_frames(self._valid_frame(self.rng.randrange(0, self.N_VALID), self._plausible_t(t_us))))
        msg_id, _s, _c, payload, _a, _e = frames[0]
        new_len = self.rng.randrange(0, 256)
        while new_len == len(payload):
            new_len = self.rng.randrange(0, 256)
        body = bytes(payload[:new_len]) + bytes(self.rng.randbytes(max(0, new_len - len(payload))))
        hdr = bytearray(self._base_header(msg_id))
        hdr[1] = new_len
        frame = bytes(hdr) + body
        if self.rng.random() < 0.5:
            return frame + self._crc(frame, msg_id)  # well-formed frame of the wrong length
        return frame + bytes(self.rng.randbytes(2))

    def _base_header(self, msg_id: int) -> bytes:
        return bytes([MAVLINK2_STX, 0, 0, 0, self.rng.randrange(0, 256), self.mav.srcSystem,
                      self.mav.srcComponent, msg_id & 0xFF, (msg_id >> 8) & 0xFF, msg_id >> 16])

    def unknown_id(self, t_us: int) -> bytes:
        while True:
            msg_id = self.rng.randrange(0, 1 << 24)
            if msg_id not in self.m.mavlink_map:
                break
        n = self.rng.randrange(0, 256)
        hdr = bytearray(self._base_header(msg_id))
        hdr[1] = n
        frame = bytes(hdr) + self.rng.randbytes(n)
        return frame + self._crc(frame, msg_id)

    def absurd_sensor_msg(self, t: int):
        m = self.m
        vals = [0.1, -0.2, -9.8, 0.01, 0.0, -0.01, 0.2, 0.01, 0.4, 905.0, 0.0, 930.0, 21.0]
        k = self.rng.randrange(1, 4)  # in accel, gyro, mag or pressure (what a receiver must check)
        for i, v in zip(self.rng.sample(range(10), k), self._absurd(k)):
            vals[int(i)] = v
        return m.MAVLink_hil_sensor_message(t, *vals, 0x1FFF, self.rng.randrange(0, 2))

    def absurd_gps_msgs(self, t: int):
        m, r = self.m, self.rng
        i32 = (2**31 - 1, -(2**31), 0, 900_000_001, -1_800_000_001)
        lat, lon, alt = 386000000, 336000000, 930000
        which = r.randrange(0, 3)
        if which == 0:
            lat = i32[r.randrange(0, len(i32))]
        elif which == 1:
            lon = i32[r.randrange(0, len(i32))]
        else:
            alt = i32[r.randrange(0, len(i32))]
        fix = m.MAVLink_hil_gps_message(t, 3, lat, lon, alt, r.choice((0, 1, 150, 65534)), 300,
                                        65534, 32766, -32766, 32766, 4500, 12, 0, 0)
        f = [930.0, 0.8, 1.2, 0.1, 0.2, -0.3, 0.1, 1.5, 3.0]
        k = r.randrange(1, 4)
        for i, v in zip(r.sample(range(len(f)), k), self._absurd(k)):
            f[int(i)] = v
        alt_f, hdop, vdop, vn, ve, vd, sacc, hacc, vacc = f
        inp = m.MAVLink_gps_input_message(t, 0, 0, 1000, 2300, 3, 386000000, 336000000, alt_f, hdop, vdop, vn, ve,
                                          vd, sacc, hacc, vacc, 12, 0)
        return fix if r.random() < 0.5 else inp

    def absurd_sensor(self, t_us: int) -> bytes:
        return self._pack(self.absurd_sensor_msg(self._plausible_t(t_us)))

    def absurd_gps(self, t_us: int) -> bytes:
        return self._pack(self.absurd_gps_msgs(self._plausible_t(t_us, back_us=800_000)))

    def absurd_time(self, t_us: int) -> bytes:
        r, m = self.rng, self.m
        times = (0, 1, 2**64 - 1, 2**63, t_us + 3_600_000_000, t_us + 10**12, max(1, t_us - 10**9))
        t = min(times[r.randrange(0, len(times))], 2**64 - 1)
        if r.random() < 0.5:
            return self._pack(m.MAVLink_hil_sensor_message(t, 0.1, -0.2, -9.8, 0.01, 0.0, -0.01, 0.2, 0.01, 0.4,
                                                           905.0, 0.0, 930.0, 21.0, 0x1FFF, 0))
        if r.random() < 0.5:
            return self._pack(m.MAVLink_hil_gps_message(t, 3, 386000000, 336000000, 930000, 150, 300, 10, 1, 2, -3,
                                                        4500, 12, 0, 0))
        return self._pack(m.MAVLink_gps_input_message(t, 0, 0, 1000, 2300, 3, 386000000, 336000000, 930.0, 0.8,
                                                      1.2, 0.1, 0.2, -0.3, 0.1, 1.5, 3.0, 12, 0))

    def absurd_command(self, t_us: int) -> bytes:
        r, m = self.rng, self.m
        ctl = [r.uniform(-1.0, 1.0) for _ in range(16)]
        k = r.randrange(1, 5)
        for i, v in zip(r.sample(range(16), k), self._absurd(k)):
            ctl[int(i)] = v
        msg = m.MAVLink_hil_actuator_controls_message(self._plausible_t(t_us), ctl, r.choice((129, 128, 255)),
                                                      r.randrange(0, 2**63))
        return self._pack(msg)

    def next(self, t_us: int = 1_000_000) -> tuple[str, bytes]:
        kind = self.kinds[self.rng.randrange(0, len(self.kinds))]
        self.counts[kind] += 1
        return kind, getattr(self, kind)(int(t_us))


# ---------------------------------------------------------------------------------------------- CLI
def _gap(text: str) -> tuple[float, float]:
    try:
        a, b = text.split(":")
        return float(a), float(b)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected START_S:DURATION_S") from None


def _burst_len(text: str) -> tuple[int, int]:
    try:
        if ":" in text:
            a, b = text.split(":")
            return int(a), int(b)
        return int(text), int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected N or MIN:MAX") from None


def add_spec_arguments(p: argparse.ArgumentParser, prefix: str = "") -> None:
    d = FaultSpec()
    p.add_argument(f"--{prefix}drop", type=float, default=d.drop, help="random loss probability per datagram")
    p.add_argument(f"--{prefix}burst", type=float, default=d.burst, help="probability per datagram that a loss burst starts")
    p.add_argument(f"--{prefix}burst-len", type=_burst_len, default=d.burst_len, help="burst length in datagrams, N or MIN:MAX")
    p.add_argument(f"--{prefix}gap", type=_gap, action="append", default=[], help="START_S:DURATION_S of stream time with nothing delivered (repeatable)")
    p.add_argument(f"--{prefix}duplicate", type=float, default=d.duplicate, help="duplicate probability")
    p.add_argument(f"--{prefix}reorder", type=float, default=d.reorder, help="probability a datagram is held back (reordered)")
    p.add_argument(f"--{prefix}reorder-window", type=float, default=d.reorder_window_s, help="max hold, stream seconds")
    p.add_argument(f"--{prefix}delay", type=float, default=d.delay_s, help="fixed delay, stream seconds")
    p.add_argument(f"--{prefix}jitter", type=float, default=d.jitter_s, help="extra U(0, J) delay, stream seconds")
    p.add_argument(f"--{prefix}flip", type=float, default=d.flip, help="probability of flipping 1..N bytes")
    p.add_argument(f"--{prefix}flip-bytes", type=int, default=d.flip_bytes_max, help="N for --flip")
    p.add_argument(f"--{prefix}truncate", type=float, default=d.truncate, help="probability of truncation")


def spec_from_args(a, prefix: str = "", time_scale: float = 1.0) -> FaultSpec:
    g = lambda name: getattr(a, prefix.replace("-", "_") + name)  # noqa: E731
    return FaultSpec(drop=g("drop"), burst=g("burst"), burst_len=g("burst_len"), gaps=tuple(g("gap")),
                     duplicate=g("duplicate"), reorder=g("reorder"), reorder_window_s=g("reorder_window"),
                     delay_s=g("delay"), jitter_s=g("jitter"), flip=g("flip"), flip_bytes_max=g("flip_bytes"),
                     truncate=g("truncate"), time_scale=time_scale)


def _write_json_atomic(path: str, obj: dict) -> None:
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w") as fh:
        json.dump(obj, fh, indent=2)
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="faultproxy", description=__doc__.split("\n\n")[0])
    p.add_argument("--listen", default="127.0.0.1:0", help="HOST:PORT to receive on (port 0 = any free)")
    p.add_argument("--target", required=True, help="udp:HOST:PORT to forward to")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--time-scale", type=float, default=1.0, help="stream seconds per wall second (emulator --speed)")
    p.add_argument("--port-file", default=None, help="write the bound port here when ready")
    p.add_argument("--counts", default=None, help="write the counts as JSON here on exit")
    p.add_argument("--max-s", type=float, default=600.0, help="stop after this many wall seconds")
    p.add_argument("--idle-exit", type=float, default=None, help="stop after this long without traffic")
    add_spec_arguments(p)
    add_spec_arguments(p, "reply-")
    a = p.parse_args(argv)
    try:
        fwd = spec_from_args(a, "", a.time_scale)
        rev = spec_from_args(a, "reply-", a.time_scale)
        proxy = FaultProxy(parse_addr(a.target), parse_addr(a.listen), fwd, rev, seed=a.seed)
    except (ValueError, OSError) as exc:
        print(f"faultproxy: error: {exc}", file=sys.stderr)
        return 2

    def on_signal(_sig, _frm):
        proxy.stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    if a.port_file:
        _write_port(a.port_file, proxy.port)
    try:
        counts = proxy.run(max_s=a.max_s, idle_exit_s=a.idle_exit)
    finally:
        proxy.close()
    if a.counts:
        _write_json_atomic(a.counts, counts)
    return 0


def _write_port(path: str, port: int) -> None:
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w") as fh:
        fh.write(str(port))
    os.replace(tmp, path)


if __name__ == "__main__":
    sys.exit(main())
