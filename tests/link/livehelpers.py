"""Running `rockethil emulate` as a real process and receiving/decoding its stream in this one."""

from __future__ import annotations

import json
import os
import re
import select
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from linkhelpers import mavlink

HERE = Path(__file__).resolve().parent
CONFIG = HERE / "data" / "rocket.toml"
AUTOPILOT = HERE / "autopilot.py"


def emulate_cmd(*args) -> list[str]:
    return [sys.executable, "-m", "rockethil.cli", "emulate", "--config", str(CONFIG), *map(str, args)]


class StderrReader:
    """Collects a child's stderr lines in a thread (so pipes never fill up)."""

    def __init__(self, proc):
        self.lines: list[str] = []
        self._t = threading.Thread(target=self._run, args=(proc,), daemon=True)
        self._t.start()

    def _run(self, proc):
        for line in proc.stderr:
            self.lines.append(line.rstrip("\n"))

    def wait_for(self, pattern: str, timeout: float) -> re.Match:
        rx = re.compile(pattern)
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            for line in list(self.lines):
                m = rx.search(line)
                if m:
                    return m
            time.sleep(0.02)
        raise AssertionError(f"no line matching {pattern!r} in: {self.lines}")

    def text(self) -> str:
        self._t.join(timeout=5)
        return "\n".join(self.lines)


def spawn(cmd, **kw):
    env = dict(os.environ)
    env.setdefault("PYTHONUNBUFFERED", "1")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, **kw)
    return proc, StderrReader(proc)


def receive_stream(emulate_args, timeout=90.0):
    """Bind a UDP port, run `rockethil emulate --target` to it, collect every datagram until the
    emulator exits. Returns (datagrams, returncode, stderr text)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    proc, err = spawn(emulate_cmd("--target", f"udp:127.0.0.1:{port}", *emulate_args))
    datagrams: list[bytes] = []
    t_end = time.monotonic() + timeout
    try:
        while time.monotonic() < t_end:
            r, _, _ = select.select([sock], [], [], 0.05)
            if r:
                datagrams.append(sock.recv(65535))
                continue
            if proc.poll() is not None:
                # drain what is still queued
                while select.select([sock], [], [], 0.2)[0]:
                    datagrams.append(sock.recv(65535))
                break
        else:
            proc.kill()
            raise AssertionError("emulator did not finish in time")
    finally:
        sock.close()
    proc.wait(timeout=10)
    return datagrams, proc.returncode, err.text()


def decode_datagram(data: bytes, key: bytes | None = None):
    """All messages of one datagram, decoded by a fresh pymavlink parser (BAD_DATA included)."""
    m = mavlink.MAVLink(None, 255, 190)
    m.robust_parsing = True
    if key is not None:
        m.signing.secret_key = key
        m.signing.allow_unsigned_callback = lambda *_: False
    return m.parse_buffer(data) or []


def run_autopilot(args, timeout=60.0):
    proc = subprocess.Popen([sys.executable, str(AUTOPILOT), *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    return proc


def autopilot_result(proc, timeout=60.0) -> dict:
    out, err = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, err
    return json.loads(out.strip().splitlines()[-1])
