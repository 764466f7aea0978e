"""Shared helpers of the fault scenarios: ports, processes, stream capture, in-process estimation.

Everything binds 127.0.0.1 with ports the OS picked (probed free just before use); every wait is
bounded; every process started here is ended here (by its own pid).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
TOOLS = ROOT / "tools"
ROCKETHIL = [sys.executable, "-m", "rockethil.cli"]


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 nobody holds right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def udp_socket(port: int = 0, rcvbuf: int = 1 << 22) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    s.bind(("127.0.0.1", port))
    return s


class UdpSink:
    """Collects every datagram arriving on a 127.0.0.1 socket, in a thread, with arrival times."""

    def __init__(self, sock: socket.socket | None = None):
        self.sock = sock or udp_socket()
        self.port = self.sock.getsockname()[1]
        self.datagrams: list[bytes] = []
        self.times: list[float] = []
        self.peer = None
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        self.sock.settimeout(0.05)
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65535)
            except socket.timeout:
                continue
            except OSError:
                return
            self.peer = addr
            self.datagrams.append(data)
            self.times.append(time.monotonic())

    def send_back(self, data: bytes) -> None:
        if self.peer is not None:
            self.sock.sendto(data, self.peer)

    def close(self) -> None:
        self._stop.set()
        self._t.join(2.0)
        self.sock.close()


def start(argv: list[str], cwd=None, **kw) -> subprocess.Popen:
    """Start a process (own process group, so a signal to it reaches only it and its children)."""
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=cwd,
                            start_new_session=True, **kw)


def stop(proc: subprocess.Popen, sig=signal.SIGTERM, timeout: float = 15.0) -> int:
    """Signal a process we started and wait (bounded); kill it if it does not stop."""
    if proc.poll() is None:
        try:
            proc.send_signal(sig)
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    return proc.returncode


def communicate(proc: subprocess.Popen, timeout: float) -> tuple[str, str]:
    try:
        return proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate(5)
        raise AssertionError(f"process {proc.args!r} did not finish within {timeout} s; stderr: {err[-2000:]}")


def emulate_argv(target_port: int, *, duration: float | None = None, speed: str = "max", seed: int = 0,
                 extra: list[str] | None = None, summary: Path | None = None) -> list[str]:
    argv = [*ROCKETHIL, "emulate", "--target", f"udp:127.0.0.1:{target_port}", "--listen", "127.0.0.1:0",
            "--speed", str(speed), "--seed", str(seed), "--quiet"]
    if duration is not None:
        argv += ["--duration", str(duration)]
    if summary is not None:
        argv += ["--summary-json", str(summary)]
    return argv + list(extra or [])


def capture_stream(duration: float | None, tmp: Path, *, seed: int = 0, speed: str = "max",
                   extra: list[str] | None = None, timeout: float = 300.0) -> tuple[list[bytes], dict]:
    """Run the real emulator into a UDP socket of ours; return (datagrams in arrival order, its summary)."""
    sink = UdpSink()
    summ = tmp / f"emu-{seed}-{duration}.json"
    try:
        proc = start(emulate_argv(sink.port, duration=duration, speed=speed, seed=seed, extra=extra, summary=summ))
        _out, err = communicate(proc, timeout)
        assert proc.returncode == 0, err[-3000:]
        time.sleep(0.2)
    finally:
        sink.close()
    summary = json.loads(summ.read_text())
    assert len(sink.datagrams) == summary["datagrams_sent"], "the capture itself lost datagrams"
    return sink.datagrams, summary


def estimate_inprocess(datagrams, options=None) -> dict:
    """Feed datagrams to the in-process estimator (estimator.pipeline.Estimator); return its summary."""
    from estimator.pipeline import Estimator

    est = Estimator(options or default_options())
    for d in datagrams:
        est.feed(d)
    return est.finish()


def read_json(path: Path, timeout: float = 10.0) -> dict:
    t_end = time.monotonic() + timeout
    while True:
        try:
            return json.loads(Path(path).read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            if time.monotonic() > t_end:
                raise
            time.sleep(0.05)


def site_of_default_config():
    """(pad, launcher) of the default configuration, as `rockethil run` gives them to the estimator."""
    from rockethil.config import load_config
    from rockethil.offline import launch_site

    return launch_site(load_config(None))


os.environ.setdefault("MAVLINK20", "1")


def default_options():
    """EstimatorOptions as `rockethil run` configures the estimator: the surveyed pad and launcher of the
    configuration."""
    from estimator.pipeline import EstimatorOptions

    pad, launcher = site_of_default_config()
    return EstimatorOptions(pad=pad, launcher_deg=launcher)


def feed(datagrams, options=None, sinks=None, clock_unix_s=None):
    """(Estimator, summary) after feeding `datagrams` in order to a fresh in-process estimator
    (clock_unix_s: its signing clock, None = the system's)."""
    from estimator.pipeline import Estimator

    est = Estimator(options or default_options(), sinks=sinks)
    est.decoder.clock_unix_s = clock_unix_s
    for d in datagrams:
        est.feed(d)
    return est, est.finish()


def error_series(est):
    """(t_s (n,), 3-D position error m (n,), 3-D position sigma m (n,)) of the estimator's last run."""
    import numpy as np

    tab = est.summary.table()
    return tab[:, 0], np.linalg.norm(tab[:, 2:5], axis=1), np.linalg.norm(tab[:, 12:15], axis=1)


def arrivals(datagrams, instance: int = 0) -> list[int]:
    """time_usec of the HIL_SENSOR frames of one IMU instance, in arrival order (proxy's frame walker)."""
    import faultproxy as fp

    return [t for d in datagrams for i, t, _ in fp.sensor_keys(d) if i == instance]


def reference_counts(emitted: list[int], arrived: list[int]) -> dict:
    """What a forward-only receiver must report for a stream: the truth the estimator is checked against.

    used: first arrivals newer than every sample used before (the only ones a forward-only filter can
    use); never_delivered: emitted samples that never arrived; late_unique: samples whose first arrival
    came after a newer one; copies: arrivals beyond the first of a sample (split into on-time/late).
    """
    seen: set[int] = set()
    newest = None
    used = 0
    late_unique: set[int] = set()
    copies_ontime = copies_late = 0
    for t in arrived:
        if t in seen:
            if t in late_unique:
                copies_late += 1
            else:
                copies_ontime += 1
            continue
        seen.add(t)
        if newest is not None and t < newest:
            late_unique.add(t)
            continue
        newest = t
        used += 1
    em = set(emitted)
    return {
        "emitted": len(em),
        "arrived": len(arrived),
        "used": used,
        "never_delivered": len(em - seen),
        "late_unique": len(late_unique),
        "copies_ontime": copies_ontime,
        "copies_late": copies_late,
    }


def innovation_recorder():
    """A pipeline sink (estimator.outputs.Sink) keeping every innovation record."""
    from estimator.outputs import Sink

    class Recorder(Sink):
        def __init__(self):
            self.records = []

        def innovations(self, records):
            self.records.extend(records)

    return Recorder()


M_PER_DEG_LAT = 111_013.0  # at 38.6 deg (WGS-84 meridian arc), 0.1 % is plenty here


#: the emulator's MAVLink identity ([link] system_id, component_id defaults)
EMULATOR_ID = (250, 51)


def rewrite_gps(datagrams, offset_fn, system=EMULATOR_ID):
    """Datagrams with HIL_GPS / GPS_INPUT altered: offset_fn(t_s) -> None (unchanged) or
    (dn_m, de_m, dvn_mps, dve_mps) added to the fix of time of validity t_s. Other messages, and the
    order within each datagram, are kept; frames are re-packed (seq numbers change)."""
    import math

    from pymavlink.dialects.v20 import common as mavlink

    mav = mavlink.MAVLink(None, srcSystem=system[0], srcComponent=system[1])
    out = []
    touched = 0
    for d in datagrams:
        m = mavlink.MAVLink(None)
        m.robust_parsing = True
        msgs = [x for x in (m.parse_buffer(d) or []) if x.get_type() != "BAD_DATA"]
        changed = False
        for msg in msgs:
            if msg.get_type() not in ("HIL_GPS", "GPS_INPUT"):
                continue
            off = offset_fn(msg.time_usec * 1e-6)
            if off is None:
                continue
            dn, de, dvn, dve = off
            lat = msg.lat * 1e-7
            msg.lat = int(round(msg.lat + dn / M_PER_DEG_LAT * 1e7))
            msg.lon = int(round(msg.lon + de / (M_PER_DEG_LAT * math.cos(math.radians(lat))) * 1e7))
            if msg.get_type() == "HIL_GPS":
                if abs(msg.vn) < 32767 and abs(msg.ve) < 32767:
                    msg.vn = int(max(-32766, min(32766, round(msg.vn + dvn * 100))))
                    msg.ve = int(max(-32766, min(32766, round(msg.ve + dve * 100))))
            else:
                msg.vn = float(msg.vn + dvn)
                msg.ve = float(msg.ve + dve)
            changed = True
            touched += 1
        out.append(b"".join(bytes(x.pack(mav)) for x in msgs) if changed else d)
    return out, touched


QUICK_CONFIG = ROOT / "tests" / "faults" / "data" / "quick.toml"


class Estimate:
    """A running `rockethil estimate` on 127.0.0.1:port (stderr collected in a thread)."""

    def __init__(self, tmp: Path, port: int, name: str = "est", extra: list[str] | None = None,
                 rrd: bool = True, idle_timeout: float | None = 3.0):
        self.rrd = tmp / f"{name}.rrd"
        self.summary = tmp / f"{name}.json"
        self.csv = tmp / f"{name}.csv"
        from rockethil.run import site_args

        argv = [*ROCKETHIL, "estimate", "--listen", f"udp:127.0.0.1:{port}", "--summary", str(self.summary),
                "--estimates", str(self.csv), *site_args(*site_of_default_config())]  # as `rockethil run` does
        argv += ["--rrd", str(self.rrd)] if rrd else ["--no-rrd"]
        if idle_timeout is not None:
            argv += ["--idle-timeout", str(idle_timeout)]
        self.proc = subprocess.Popen(argv + list(extra or []), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, start_new_session=True)
        self.lines: list[str] = []
        self.out: list[str] = []
        self._ready = threading.Event()
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()
        self._to = threading.Thread(target=lambda: self.out.extend(self.proc.stdout), daemon=True)
        self._to.start()

    def _read(self) -> None:
        for line in self.proc.stderr:
            self.lines.append(line)
            if "listening on" in line:
                self._ready.set()
        self._ready.set()

    def wait_ready(self, timeout: float = 90.0) -> None:
        assert self._ready.wait(timeout), "estimator did not start listening"
        assert self.proc.poll() is None, "".join(self.lines)[-2000:]

    def wait(self, timeout: float = 120.0) -> int:
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
            raise AssertionError(f"estimator did not stop within {timeout} s")
        self._t.join(5)
        self._to.join(5)
        return self.proc.returncode

    @property
    def stderr(self) -> str:
        return "".join(self.lines)

    def kill(self, sig=signal.SIGKILL) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)


def rrd_times(path: Path) -> tuple[int, float]:
    """(number of temporal chunks, latest sim_time in s) of a Rerun recording, read with RrdReader."""
    from rerun.chunk import RrdReader

    n, t_max = 0, float("-inf")
    for ch in RrdReader(str(path)).stream().filter(is_static=False).to_chunks():
        rb = ch.to_record_batch()
        if "sim_time" not in rb.schema.names:
            continue
        n += 1
        t = rb.column("sim_time").cast("int64").to_numpy()
        if len(t):
            t_max = max(t_max, float(t.max()) * 1e-9)
    return n, t_max


def read_tlog(path: Path) -> tuple[int, int]:
    """(records, bytes left over) of a .tlog: 8-byte big-endian usec timestamp + one MAVLink frame each."""
    data = Path(path).read_bytes()
    i = n = 0
    while i + 8 + 12 <= len(data) and data[i + 8] == 0xFD:
        j = i + 8
        total = 12 + data[j + 1] + (13 if data[j + 2] & 1 else 0)
        if j + total > len(data):
            break
        n += 1
        i = j + total
    return n, len(data) - i
