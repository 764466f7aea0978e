"""`rockethil run`'s stop of the estimator after the emulator has finished: it waits for the estimator's
actual progress through the stream (its socket's queue, its CPU time, its lines), not for a quiet spell
in its output, and gives up with one line when the estimator makes no progress.

Real processes and real UDP sockets on 127.0.0.1: a reader child that prints nothing while it reads
slowly, a reader stopped with SIGSTOP, and a whole `rockethil run` whose estimator is stopped while the
flight streams into its socket.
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

import pytest

from rockethil import run

pytestmark = pytest.mark.skipif(not Path("/proc/net/udp").exists(), reason="reads /proc (Linux)")

#: what both readers start with: SIGINT ends the loop; a UDP socket on 127.0.0.1 (with the receive-buffer
#: line `rcvbuf`, or the system's default) whose port is printed, polled every 50 ms
_LISTEN = r"""
import signal, socket, sys, time
stop = []
signal.signal(signal.SIGINT, lambda *a: stop.append(1))
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
{rcvbuf}
s.bind(("127.0.0.1", 0))
print("listening", s.getsockname()[1], flush=True)
s.settimeout(0.05)
"""

#: a UDP reader that says it listens, then reads one datagram every DELAY s without a word, and on SIGINT
#: prints how many it read
READER = _LISTEN.format(rcvbuf="s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)") + r"""
n = 0
while not stop:
    try:
        s.recv(65535)
        n += 1
        time.sleep(float(sys.argv[1]))
    except socket.timeout:
        pass
print("read", n, flush=True)
"""


def start_reader(tmp_path: Path, delay_s: float) -> tuple[run.Child, int, list[str]]:
    lines: list[str] = []
    child = run.Child("reader", [sys.executable, "-c", READER, str(delay_s)], tmp_path / "reader.log",
                      lambda _name, line: lines.append(line))
    t_end = time.monotonic() + 30
    while not lines:
        assert time.monotonic() < t_end and child.poll() is None, "reader did not start"
        time.sleep(0.01)
    return child, int(lines[0].split()[1]), lines


def send(port: int, n: int) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for _ in range(n):
            s.sendto(b"\xfd" + bytes(150), ("127.0.0.1", port))


def reads(lines: list[str]) -> int:
    return int(next(line for line in lines if line.startswith("read")).split()[1])


def test_udp_queue_sees_unread_datagrams(tmp_path):
    child, port, _ = start_reader(tmp_path, 0.0)
    try:
        os.kill(child.proc.pid, signal.SIGSTOP)
        send(port, 20)
        queued, drops = run.udp_queue(port)
        assert queued >= 20 * 150 and drops == 0
        os.kill(child.proc.pid, signal.SIGCONT)
        t_end = time.monotonic() + 10
        while run.udp_queue(port)[0] and time.monotonic() < t_end:
            time.sleep(0.02)
        assert run.udp_queue(port)[0] == 0
    finally:
        child.stop(signal.SIGINT, grace_s=5)
    assert run.udp_queue(port) is None  # the socket is gone
    assert run.cpu_ticks(os.getpid()) > 0


def test_a_silent_slow_reader_is_waited_for_until_it_has_read_everything(tmp_path):
    """The reader prints nothing while it works through 40 datagrams in ~2 s: waiting for a quiet spell
    of 0.5 s in its output alone would stop it after a quarter of them."""
    child, port, lines = start_reader(tmp_path, 0.05)
    try:
        send(port, 40)
        p = run.EstimatorProgress(child, port)
        t0 = time.monotonic()
        why = run.wait_estimator_drain(p, quiet_s=0.5, stall_s=1.5, max_s=60)
        waited = time.monotonic() - t0
        assert why is None
    finally:
        child.stop(signal.SIGINT, grace_s=5)
    assert reads(lines) == 40
    assert waited > 40 * 0.05


def test_a_stopped_reader_is_given_up_on_with_one_line(tmp_path):
    child, port, lines = start_reader(tmp_path, 0.0)
    try:
        os.kill(child.proc.pid, signal.SIGSTOP)
        send(port, 10)
        p = run.EstimatorProgress(child, port)
        t0 = time.monotonic()
        why = run.wait_estimator_drain(p, quiet_s=0.5, stall_s=1.0, max_s=60)
        assert 1.0 <= time.monotonic() - t0 < 10
        assert why is not None and "\n" not in why
        assert "no progress for 1 s" in why and f"bytes still unread on UDP 127.0.0.1:{port}" in why
        t0 = time.monotonic()
        rc = child.stop(signal.SIGINT, grace_s=5)  # the stop continues a stopped child: no SIGKILL needed
        assert rc == 0 and time.monotonic() - t0 < 5
    finally:
        if child.poll() is None:
            child.stop(signal.SIGKILL)
    assert reads(lines) <= 10


def test_a_reader_that_never_catches_up_is_stopped_at_the_overall_limit(tmp_path):
    child, port, lines = start_reader(tmp_path, 0.2)
    try:
        send(port, 100)  # 20 s of reading
        p = run.EstimatorProgress(child, port)
        t0 = time.monotonic()
        why = run.wait_estimator_drain(p, quiet_s=0.5, stall_s=5.0, max_s=1.5)
        assert 1.5 <= time.monotonic() - t0 < 10
        assert why is not None and "still reading the stream 1.5 s after" in why
    finally:
        child.stop(signal.SIGINT, grace_s=5)
    assert reads(lines) < 100


#: a reader that reads everything at once and prints the estimator's status line every 0.2 s with a count
#: that no longer moves (the emulator's stream is over; another sender's datagrams keep arriving)
STATUS_READER = _LISTEN.format(rcvbuf="") + r"""
t_line = 0.0
while not stop:
    try:
        s.recv(65535)
    except socket.timeout:
        pass
    if time.monotonic() - t_line > 0.2:
        t_line = time.monotonic()
        print("estimate: t=14.0 s received=14000 lost=0 rejected=0 foreign=123", flush=True)
print("read", 0, flush=True)
"""


def test_a_foreign_flood_after_the_stream_does_not_keep_the_run_waiting(tmp_path):
    """Another sender keeps the estimator's socket busy after the emulator has finished: its status lines
    show that the emulator's samples stopped coming, and the wait ends after the quiet time."""
    lines: list[str] = []
    child = run.Child("estimate", [sys.executable, "-c", STATUS_READER], tmp_path / "est.log",
                      lambda _name, line: lines.append(line))
    t_end = time.monotonic() + 30
    while not lines:
        assert time.monotonic() < t_end and child.poll() is None
        time.sleep(0.01)
    port = int(lines[0].split()[1])
    p = run.EstimatorProgress(child, port)
    child_lines = lines

    def on_line():  # the run feeds the estimator's lines to the progress probe
        seen = 0
        while child.poll() is None:
            while seen < len(child_lines):
                p.on_line(child_lines[seen])
                seen += 1
            time.sleep(0.01)

    stop = threading.Event()

    def flood():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            while not stop.is_set():
                s.sendto(b"\xfd" + bytes(60), ("127.0.0.1", port))
                time.sleep(0.002)

    threads = [threading.Thread(target=on_line, daemon=True), threading.Thread(target=flood, daemon=True)]
    for th in threads:
        th.start()
    try:
        t0 = time.monotonic()
        why = run.wait_estimator_drain(p, quiet_s=1.0, stall_s=5.0, max_s=20.0)
        waited = time.monotonic() - t0
    finally:
        stop.set()
        child.stop(signal.SIGINT, grace_s=5)
    assert why is None
    assert 1.0 <= waited < 5.0
    assert p.received == 14000


#: the short flight with one IMU at 100 Hz, so that the whole stream of its 2.6 s fits any socket buffer
#: (~260 datagrams; the default Linux maximum (rmem_max 212992, doubled) holds ~330 of ~1.3 kB each)
LOW_RATE_TOML = """\
base = "thesis"

[launch]
wait_s = 3.0

[simulation]
t_end_s = 14.0

[[sensors.imu]]
preset = "bmi088"
rate_hz = 100.0
"""


def _pids_of(out: Path, word: str) -> list[int]:
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            argv = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if word.encode() in argv and any(str(out).encode() in a for a in argv):
            found.append(int(d.name))
    return found


def test_run_waits_for_an_estimator_stopped_while_the_flight_streams(tmp_path):
    """The estimator is stopped (SIGSTOP) from the emulator's start until 5 s after the emulator has
    finished: the whole flight waits in its socket, and it prints nothing for longer than a stop on a quiet
    spell in its output would wait (1.5 s + its 2 s idle timeout). `rockethil run` waits, the estimator reads every datagram."""
    cfg = tmp_path / "low.toml"
    cfg.write_text(LOW_RATE_TOML)
    out = tmp_path / "flight"
    proc = subprocess.Popen([sys.executable, "-m", "rockethil.cli", "run", "--config", str(cfg), "--out", str(out),
                             "--duration", "2.6", "--seed", "2", "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    held: dict = {}

    def hold_estimator():
        t_end = time.monotonic() + 300
        while time.monotonic() < t_end and proc.poll() is None:
            emu = _pids_of(out, "emulate")
            if emu:  # the estimator listens (the emulator is started after that)
                est = _pids_of(out, "estimate")
                os.kill(est[0], signal.SIGSTOP)
                held["stopped"] = time.monotonic()
                while os.path.exists(f"/proc/{emu[0]}") and not (out / "emulate.json").exists():
                    time.sleep(0.02)
                held["emulator_done"] = time.monotonic()
                held["queued"] = run.udp_queue(int((out / "commands.txt").read_text().split("udp:127.0.0.1:")[1].split()[0]))
                time.sleep(5.0)
                try:
                    os.kill(est[0], signal.SIGCONT)
                except ProcessLookupError:  # stopped and ended by the run meanwhile (the failure asserted below)
                    pass
                return
            time.sleep(0.01)

    th = threading.Thread(target=hold_estimator, daemon=True)
    th.start()
    stdout, stderr = proc.communicate(timeout=400)
    th.join(timeout=10)
    assert proc.returncode == 0, stderr[-3000:]
    assert "emulator_done" in held, held
    queued, drops = held["queued"]
    assert queued > 100_000 and drops == 0, held  # the flight waited in the socket
    summary = json.loads((out / "summary.json").read_text())
    emu = json.loads((out / "emulate.json").read_text())
    by_type = summary["link"]["by_type"]
    for kind in ("HIL_SENSOR", "HIL_GPS", "SIM_STATE"):
        assert by_type[kind] == emu["sent"][kind], (kind, by_type[kind], emu["sent"][kind])
    assert summary["link"]["datagrams"] == emu["datagrams_sent"]
    assert "stopping it" not in stderr
