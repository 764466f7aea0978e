"""The fault-injection proxy itself: its model counts what it does, and its UDP process does it."""

from __future__ import annotations

import functools
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

import faultproxy as fp  # noqa: E402  (tools/, via conftest)

TOOLS = Path(__file__).resolve().parents[2] / "tools"


@functools.lru_cache(maxsize=8)
def tick_datagrams(n: int, period_us: int = 1000, gps_every: int = 100, signed_key: bytes | None = None) -> list[bytes]:
    """n emulator-like datagrams: two HIL_SENSOR (id 0, 1) per tick, a HIL_GPS every `gps_every` ticks."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=51)
    if signed_key is not None:
        mav.signing.secret_key = signed_key
        mav.signing.sign_outgoing = True
    out = []
    for i in range(n):
        t = (i + 1) * period_us
        parts = [
            mavlink.MAVLink_hil_sensor_message(t, 0.1, 0.0, -9.8, 0, 0, 0, 0.2, 0, 0.4, 905, 0, 930, 20, 0x1FFF, k).pack(mav)
            for k in (0, 1)
        ]
        if i % gps_every == 0:
            parts.append(mavlink.MAVLink_hil_gps_message(t, 3, 386000000, 336000000, 930000, 150, 300, 10, 1, 2, 3,
                                                         0, 12, 0, 0).pack(mav))
        out.append(b"".join(bytes(p) for p in parts))
    return out


def decoded_sensor_times(datagrams: list[bytes]) -> list[tuple[int, int]]:
    """(id, time_usec) of every HIL_SENSOR pymavlink accepts, parsing each datagram alone."""
    out = []
    for d in datagrams:
        m = mavlink.MAVLink(None)
        m.robust_parsing = True
        for msg in m.parse_buffer(d) or []:
            if msg.get_type() == "HIL_SENSOR":
                out.append((msg.id, msg.time_usec))
    return out


def test_frame_walker_agrees_with_pymavlink():
    key = bytes(range(32))
    for dgs in (tick_datagrams(300), tick_datagrams(300, signed_key=key)):
        walked = [(i, t) for d in dgs for i, t, _ in fp.sensor_keys(d)]
        assert walked == decoded_sensor_times(dgs)
        assert sum(len(fp.gps_keys(d)) for d in dgs) == 3


def test_identity_spec_delivers_everything_in_order():
    dgs = tick_datagrams(2000)
    out, model = fp.apply_offline(dgs, fp.FaultSpec(), seed=3)
    assert out == dgs
    c = model.counts
    assert c["received"] == c["forwarded"] == 2000
    assert c["sensor_in"] == c["sensor_delivered"] == 4000
    assert model.lost_sensor == []


def test_random_loss_duplicates_reordering_counted_exactly():
    n = 10000
    dgs = tick_datagrams(n)
    spec = fp.FaultSpec(drop=0.2, duplicate=0.02, reorder=0.1, reorder_window_s=0.02)
    out, model = fp.apply_offline(dgs, spec, seed=11)
    c = model.counts
    # rates within 4 standard errors of the configured probabilities
    for key, p, base in (("dropped_random", 0.2, n), ("duplicated", 0.02, c["forwarded"] - c["duplicated"]),
                         ("reordered", 0.1, n - c["dropped_random"])):
        se = math.sqrt(p * (1 - p) / base)
        assert abs(c[key] / base - p) < 4 * se, (key, c[key], base)
    assert c["forwarded"] == n - c["dropped_random"] + c["duplicated"] == len(out)
    # what was delivered is exactly what the model says: nothing else lost, duplicates as counted
    got = decoded_sensor_times(out)
    emitted = set(decoded_sensor_times(dgs))
    assert emitted - set(got) == set(model.lost_sensor)
    assert len(got) - len(set(got)) == c["sensor_duplicated"]
    assert all(v in (1, 2) for v in model.sensor_sent.values())
    # reordering bounded by the 20 ms window (plus one tick), and present
    ids0 = [t for i, t in got if i == 0]
    disorder = [ids0[k - 1] - ids0[k] for k in range(1, len(ids0)) if ids0[k] < ids0[k - 1]]
    assert len(disorder) > 100
    assert max(disorder) <= 21_000
    # the same seed reproduces it exactly, another one does not
    out2, model2 = fp.apply_offline(dgs, spec, seed=11)
    assert out2 == out and model2.counts == c
    out3, _ = fp.apply_offline(dgs, spec, seed=12)
    assert out3 != out


def test_gap_and_bursts():
    dgs = tick_datagrams(10000)  # 10 s at 1 kHz
    spec = fp.FaultSpec(gaps=((4.0, 2.0),), burst=0.002, burst_len=(10, 30))
    out, model = fp.apply_offline(dgs, spec, seed=5)
    c = model.counts
    got = sorted({t for _i, t in decoded_sensor_times(out)})
    assert not any(4_000_000 <= t < 6_000_000 for t in got)
    assert c["dropped_gap"] == 2000
    assert c["bursts"] > 5
    # bursts: runs of consecutive missing ticks of 10..30 outside the gap
    missing = sorted({(k + 1) * 1000 for k in range(10000)} - set(got) - set(range(4_000_000, 6_000_000, 1000)))
    runs, run = [], 1
    for a, b in zip(missing, missing[1:]):
        if b - a == 1000:
            run += 1
        else:
            runs.append(run)
            run = 1
    runs.append(run)
    assert sum(runs) == c["dropped_burst"]
    assert all(10 <= r <= 60 for r in runs)  # two bursts may touch


def test_corruption_flips_and_truncates_and_accounts_frames():
    dgs = tick_datagrams(5000)
    spec = fp.FaultSpec(flip=0.1, truncate=0.1, flip_bytes_max=2)
    out, model = fp.apply_offline(dgs, spec, seed=7)
    c = model.counts
    assert len(out) == len(dgs)
    changed = sum(1 for a, b in zip(dgs, out) if a != b)
    shorter = sum(1 for a, b in zip(dgs, out) if len(b) < len(a))
    assert shorter == c["corrupted_truncate"]
    assert changed == c["corrupted_flip"] + c["corrupted_truncate"]
    assert 400 < c["corrupted_flip"] < 600 and 400 < c["corrupted_truncate"] < 600
    # every frame the model counts as delivered intact is accepted by pymavlink
    got = set(decoded_sensor_times(out))
    intact = set(decoded_sensor_times(dgs)) - set(model.lost_sensor)
    assert intact <= got


def test_spec_validation():
    with pytest.raises(ValueError, match="drop"):
        fp.FaultSpec(drop=1.5)
    with pytest.raises(ValueError, match="burst_len"):
        fp.FaultSpec(burst_len=(3, 1))
    with pytest.raises(ValueError, match="time_scale"):
        fp.FaultSpec(time_scale=0)


def _udp(bind=("127.0.0.1", 0)):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)  # no kernel drops in what we count
    s.bind(bind)
    s.settimeout(2.0)
    return s


def test_proxy_thread_forwards_faults_and_replies():
    server = _udp()
    client = _udp()
    spec = fp.FaultSpec(drop=0.3, duplicate=0.1)
    with fp.FaultProxy(server.getsockname(), forward=spec, seed=2).start(max_s=30) as proxy:
        dgs = tick_datagrams(400)
        for k, d in enumerate(dgs):
            client.sendto(d, ("127.0.0.1", proxy.port))
            if k % 20 == 0:
                time.sleep(0.002)
        got = []
        server.settimeout(0.5)
        try:
            while True:
                data, addr = server.recvfrom(65535)
                got.append(data)
                if len(got) == 1:
                    server.sendto(b"reply-1", addr)  # goes back to the last client
        except socket.timeout:
            pass
        reply, _ = client.recvfrom(100)
        assert reply == b"reply-1"
    c = proxy.counts()["forward"]
    assert c["received"] == 400
    assert len(got) == c["forwarded"] == 400 - c["dropped_random"] + c["duplicated"]
    assert 60 < c["dropped_random"] < 180 and c["duplicated"] > 5
    assert proxy.counts()["reverse"]["received"] == 1
    server.close()
    client.close()


def test_proxy_process_writes_counts_on_sigterm(tmp_path):
    server = _udp()
    client = _udp()
    port_file, counts = tmp_path / "port", tmp_path / "counts.json"
    proc = subprocess.Popen(
        [sys.executable, str(TOOLS / "faultproxy.py"), "--target", f"udp:127.0.0.1:{server.getsockname()[1]}",
         "--port-file", str(port_file), "--counts", str(counts), "--drop", "0.5", "--reorder", "0.5",
         "--reorder-window", "0.05", "--seed", "4", "--max-s", "60"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        t_end = time.monotonic() + 20
        while not port_file.exists():
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < t_end
            time.sleep(0.02)
        port = int(port_file.read_text())
        for d in tick_datagrams(200):
            client.sendto(d, ("127.0.0.1", port))
        time.sleep(0.3)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    c = json.loads(counts.read_text())["forward"]
    assert c["received"] == 200 and c["forwarded"] == 200 - c["dropped_random"]
    assert c["reordered"] > 30
    n = 0
    server.settimeout(0.2)
    try:
        while True:
            server.recvfrom(65535)
            n += 1
    except socket.timeout:
        pass
    assert n == c["forwarded"]  # held datagrams were flushed before exit, none lost in the proxy
    server.close()
    client.close()


def test_proxy_process_stops_by_itself_when_idle(tmp_path):
    counts = tmp_path / "c.json"
    t0 = time.monotonic()
    proc = subprocess.run(
        [sys.executable, str(TOOLS / "faultproxy.py"), "--target", "udp:127.0.0.1:9", "--counts", str(counts),
         "--max-s", "1.5"], capture_output=True, timeout=30)
    assert proc.returncode == 0 and time.monotonic() - t0 < 20
    assert json.loads(counts.read_text())["forward"]["received"] == 0
    bad = subprocess.run([sys.executable, str(TOOLS / "faultproxy.py"), "--target", "udp:127.0.0.1:9", "--drop", "2"],
                         capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and "drop" in bad.stderr and "Traceback" not in bad.stderr
