"""Real processes over real UDP on 127.0.0.1: the proxy between emulator and estimator, kill -9 and
restart of the estimator, restart of the emulator, SIGINT / SIGTERM.

`rockethil emulate` and `rockethil estimate` run as processes; `tools/faultproxy.py` runs as a process
(the loss scenario) or, where the test needs to read the stream time at an instant, as a `FaultProxy`
thread of the test (the same code). Ports are probed free just before use.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import faultproxy as fp
import harness

RMS_LIMIT_M = 5.0


def emulate(target_port: int, tmp: Path, *, duration: float, speed: str, seed: int = 0, name: str = "emu",
            extra: list[str] | None = None) -> subprocess.Popen:
    argv = harness.emulate_argv(target_port, duration=duration, speed=speed, seed=seed,
                                summary=tmp / f"{name}.json",
                                extra=["--config", str(harness.QUICK_CONFIG), *(extra or [])])
    return harness.start(argv)


def start_proxy(tmp: Path, est_port: int, *args: str) -> tuple[subprocess.Popen, Path, int]:
    """tools/faultproxy.py as a process forwarding to 127.0.0.1:est_port with the given fault options;
    returns (process, its counts file, the port it listens on) once it is listening."""
    port_file, counts = tmp / "proxy.port", tmp / "proxy.json"
    proxy = harness.start([sys.executable, str(harness.TOOLS / "faultproxy.py"), "--target",
                           f"udp:127.0.0.1:{est_port}", "--port-file", str(port_file), "--counts", str(counts), *args])
    t_end = time.monotonic() + 30
    while not port_file.exists():
        assert proxy.poll() is None and time.monotonic() < t_end
        time.sleep(0.02)
    return proxy, counts, int(port_file.read_text())


def check_proxied_run(tmp: Path, counts: Path, est) -> int:
    """emulate -> faultproxy -> estimate finished: the proxy saw the whole stream, the estimator got what
    the proxy forwarded, stayed converged and counted loss and duplicates right. Returns the ticks."""
    c = json.loads(counts.read_text())["forward"]
    s = json.loads(est.summary.read_text())
    link = s["link"]
    ticks = json.loads((tmp / "emu.json").read_text())["ticks"]
    assert c["received"] == ticks  # the proxy saw the whole stream
    assert link["datagrams"] == c["forwarded"]  # nothing lost between proxy and estimator but what it dropped
    assert s["runs"] == 1
    assert s["position_rms_m"] <= RMS_LIMIT_M, s["position_rms_m"]
    # loss: the estimator's count is the proxy's drops plus the samples that arrived too late to use
    assert abs(link["sensor_lost"] - (c["dropped_random"] + link["sensor_late"])) <= 0.002 * ticks + 3, (link, c)
    assert abs(link["sensor_duplicates"] - c["duplicated"]) <= 0.1 * c["duplicated"] + 3, (link, c)
    return ticks


#: the fault table's lossy link: 20 % loss, 2 % duplicates, 5 % reordered within 20 ms
LOSSY = ("--drop", "0.2", "--duplicate", "0.02", "--reorder", "0.05", "--reorder-window", "0.02")


def test_emulator_proxy_estimator_loss_duplicates_reordering(tmp_path):
    """emulate -> faultproxy (process: 20 % loss, 2 % duplicates, reordering within 20 ms) -> estimate."""
    speed = 2.0
    est_port = harness.free_udp_port()
    est = harness.Estimate(tmp_path, est_port, rrd=False, idle_timeout=3.0)
    proxy = None
    try:
        est.wait_ready()
        proxy, counts, proxy_port = start_proxy(
            tmp_path, est_port, *LOSSY, "--time-scale", str(speed), "--seed", "7", "--idle-exit", "2.5", "--max-s", "300")
        emu = emulate(proxy_port, tmp_path, duration=20.0, speed=str(speed))
        _o, err = harness.communicate(emu, 240)
        assert emu.returncode == 0, err[-2000:]
        assert proxy.wait(60) == 0
        assert est.wait(60) == 0, est.stderr[-2000:]
    finally:
        if proxy is not None:
            harness.stop(proxy)
        est.kill()
    check_proxied_run(tmp_path, counts, est)


# ------------------------------------------------------------------------------------- kill -9 estimator
KILL_AT_S = 9.0  # stream time of the kill (5 s after ignition)


@pytest.fixture(scope="module")
def killed_and_restarted(tmp_path_factory):
    """Estimator A is killed with SIGKILL at stream time ~9 s, B takes over the same port at once.

    The emulator runs in real time (speed 1: the .rrd flush policy is in wall and stream time); an
    identity FaultProxy thread in between tells the stream time at the kill."""
    tmp = tmp_path_factory.mktemp("kill9")
    port = harness.free_udp_port()
    a = harness.Estimate(tmp, port, name="A", idle_timeout=None)
    b = None
    a.wait_ready()
    with fp.FaultProxy(("127.0.0.1", port)).start(max_s=120) as proxy:
        emu = emulate(proxy.port, tmp, duration=25.0, speed="1")  # B must start (imports, numba cache) well before the end
        try:
            t_end = time.monotonic() + 120
            while (proxy.fwd.last_stream_us or 0) < KILL_AT_S * 1e6:
                assert emu.poll() is None and time.monotonic() < t_end
                time.sleep(0.005)
            a.kill(signal.SIGKILL)
            t_kill_s = proxy.fwd.last_stream_us * 1e-6
            a.wait(10)
            b = harness.Estimate(tmp, port, name="B", idle_timeout=2.0)
            b.wait_ready()
            t_ready_s = proxy.fwd.last_stream_us * 1e-6  # stream time when B listens (its start-up takes seconds)
            _o, err = harness.communicate(emu, 120)
            assert emu.returncode == 0, err[-2000:]
            assert b.wait(60) == 0, b.stderr[-2000:]
        finally:
            harness.stop(emu)
            a.kill()
            if b is not None:
                b.kill()
    return {"A": a, "B": b, "t_kill_s": t_kill_s, "t_ready_s": t_ready_s, "returncode_A": a.proc.returncode}


def test_kill9_first_rrd_readable_up_to_1s_before_the_kill(killed_and_restarted):
    r = killed_and_restarted
    assert r["returncode_A"] == -signal.SIGKILL
    n, t_last = harness.rrd_times(r["A"].rrd)
    assert n > 0
    assert t_last >= r["t_kill_s"] - 1.0, (t_last, r["t_kill_s"])


def test_kill9_restarted_estimator_realigns_and_converges_within_5s(killed_and_restarted):
    r = killed_and_restarted
    s = json.loads(r["B"].summary.read_text())
    assert s["initialised_s"] is not None and s["alignment"] == "in_flight"
    assert s["initialised_s"] <= r["t_ready_s"] + 5.0, (s["initialised_s"], r["t_ready_s"], r["t_kill_s"])
    assert s["position_rms_m"] <= RMS_LIMIT_M


# ------------------------------------------------------------------------------------- emulator restart
def test_emulator_restart_mid_stream_reinitialises(tmp_path):
    """Emulator A is killed mid-stream (SIGKILL at stream time ~8 s), emulator B starts from t = 0 (RESET
    bit): the estimator sees time going back, starts a new run and converges on it."""
    port = harness.free_udp_port()
    est = harness.Estimate(tmp_path, port, rrd=False, idle_timeout=20.0)
    try:
        est.wait_ready()
        with fp.FaultProxy(("127.0.0.1", port)).start(max_s=300) as proxy:
            a = emulate(proxy.port, tmp_path, duration=30.0, speed="3", seed=1, name="A")
            t_end = time.monotonic() + 120
            try:
                while (proxy.fwd.last_stream_us or 0) < 8e6:
                    assert a.poll() is None and time.monotonic() < t_end, a.stderr.read()[-2000:]
                    time.sleep(0.005)
            finally:
                harness.stop(a, signal.SIGKILL)
            b = emulate(proxy.port, tmp_path, duration=14.0, speed="3", seed=2, name="B")
            _o, err = harness.communicate(b, 180)
            assert b.returncode == 0, err[-2000:]
        est.kill(signal.SIGINT)
        assert est.wait(60) == 0, est.stderr[-2000:]
    finally:
        est.kill()
    s = json.loads(est.summary.read_text())
    assert s["link"]["restarts"] == 1 and s["runs"] == 2, s["link"]
    assert s["initialised_s"] is not None and s["initialised_s"] < 4.0  # the second run's alignment
    assert s["position_rms_m"] <= RMS_LIMIT_M  # (the summary reports the last run)
    assert s["flight_position_rms_m"] <= RMS_LIMIT_M


# ------------------------------------------------------------------------------------- SIGINT / SIGTERM
def _check_csv_complete(path: Path) -> int:
    lines = path.read_text().splitlines()
    assert len(lines) > 10
    width = len(lines[0].split(","))
    assert all(len(line.split(",")) == width for line in lines[1:]), "a truncated CSV row"
    return len(lines) - 1


@pytest.mark.parametrize("est_sig,emu_sig", [(signal.SIGINT, signal.SIGTERM), (signal.SIGTERM, signal.SIGINT)],
                         ids=["estimate-SIGINT,emulate-SIGTERM", "estimate-SIGTERM,emulate-SIGINT"])
def test_signals_leave_complete_files(tmp_path, est_sig, emu_sig):
    port = harness.free_udp_port()
    est = harness.Estimate(tmp_path, port, idle_timeout=None)
    tlog = tmp_path / "emu.tlog"
    emu = None
    try:
        est.wait_ready()
        emu = emulate(port, tmp_path, duration=60.0, speed="3", extra=["--tlog", str(tlog)])
        t_end = time.monotonic() + 120
        while not est.csv.exists() or est.csv.stat().st_size < 20_000:  # well into the stream
            assert emu.poll() is None and est.proc.poll() is None, est.stderr[-2000:]
            assert time.monotonic() < t_end
            time.sleep(0.05)
        est.kill(est_sig)
        assert est.wait(60) == 0, (est.proc.returncode, est.stderr[-2000:])
        emu.send_signal(emu_sig)
        emu.wait(60)
        emu_err = emu.stderr.read()
    finally:
        if emu is not None:
            harness.stop(emu)
        est.kill()
    assert "Traceback" not in est.stderr and "Traceback" not in emu_err, (est.stderr[-2000:], emu_err[-2000:])
    # estimator: summary JSON complete, the recording readable to its end, the CSV without a cut row
    s = json.loads(est.summary.read_text())
    assert s["initialised_s"] is not None and s["link"]["datagrams"] > 1000
    n, t_last = harness.rrd_times(est.rrd)
    assert n > 0 and t_last > 2.0
    rows = _check_csv_complete(est.csv)
    assert rows > 0
    # emulator: the .tlog ends on a whole record
    records, left = harness.read_tlog(tlog)
    assert records > 1000 and left == 0, (records, left)


# ------------------------------------------------------------------------------------- fuzz over UDP
def test_fuzz_into_running_estimator_over_udp(tmp_path):
    """10,000 fuzz datagrams of every kind into a running `rockethil estimate`, next to the good stream."""
    est_port = harness.free_udp_port()
    est = harness.Estimate(tmp_path, est_port, rrd=False, idle_timeout=3.0)
    emu = None
    tap = harness.udp_socket()
    n_sent = 0
    try:
        est.wait_ready()
        with fp.FaultProxy(("127.0.0.1", est_port)).start(max_s=300) as proxy:  # identity: tells the stream time
            # 30 s of stream at speed 2: room for the 10,000 fuzz datagrams (about 5 s) even on a loaded machine
            emu = emulate(proxy.port, tmp_path, duration=30.0, speed="2")
            fz = fp.Fuzzer(seed=9)
            t_end = time.monotonic() + 120
            while (proxy.fwd.last_stream_us or 0) < 3e6:  # aligned on the rail first
                assert emu.poll() is None and time.monotonic() < t_end
                time.sleep(0.01)
            while n_sent < 10_000 and emu.poll() is None:
                for _ in range(20):
                    tap.sendto(fz.next(proxy.fwd.last_stream_us or 0)[1], ("127.0.0.1", est_port))
                    n_sent += 1
                time.sleep(0.01)
            _o, err = harness.communicate(emu, 120)
            assert emu.returncode == 0, err[-2000:]
        rc = est.wait(60)
    finally:
        tap.close()
        if emu is not None:
            harness.stop(emu)
        est.kill()
    assert "Traceback" not in est.stderr, est.stderr[-3000:]
    assert rc == 0
    s = json.loads(est.summary.read_text())
    ticks = json.loads((tmp_path / "emu.json").read_text())["ticks"]
    assert n_sent == 10_000
    link = s["link"]
    assert link["datagrams"] == ticks + n_sent
    assert s["runs"] == 1 and link["restarts"] == 0 and s["position_rms_m"] <= RMS_LIMIT_M
    # every fuzz datagram was rejected or handled, and the emulator's ticks (and only those) were used
    rejected = sum(link[k] for k in ("malformed", "unknown_msg", "implausible", "unsigned_rejected", "bad_signature",
                                     "replayed", "foreign_sender"))
    assert rejected > n_sent // 2 and link["implausible"] > 0 and link["unknown_msg"] > 0
    used = link["sensor_received"] - sum(link[k] for k in ("sensor_duplicates", "sensor_late", "sensor_held",
                                                           "sensor_implausible_time"))
    assert abs(used - ticks) <= 3, link


# ------------------------------------------------------------------------------------- the whole flight
@pytest.mark.slow
def test_full_default_flight_through_the_proxy_process(tmp_path):
    """The whole default flight (133 s), emulate -> faultproxy (20 % loss, 2 % duplicates, reordering
    within 20 ms) -> estimate, as processes: converged (3D position RMS <= 5 m) and counting right."""
    speed = 3.0
    est_port = harness.free_udp_port()
    est = harness.Estimate(tmp_path, est_port, rrd=True, idle_timeout=4.0)
    proxy = None
    try:
        est.wait_ready()
        proxy, counts, proxy_port = start_proxy(
            tmp_path, est_port, *LOSSY, "--time-scale", str(speed), "--seed", "8", "--idle-exit", "3", "--max-s", "900")
        argv = harness.emulate_argv(proxy_port, duration=None, speed=str(speed),
                                    summary=tmp_path / "emu.json")
        emu = harness.start(argv)
        _o, err = harness.communicate(emu, 900)
        assert emu.returncode == 0, err[-2000:]
        assert proxy.wait(60) == 0
        assert est.wait(120) == 0, est.stderr[-2000:]
    finally:
        if proxy is not None:
            harness.stop(proxy)
        est.kill()
    assert check_proxied_run(tmp_path, counts, est) > 130_000  # the whole flight
    n, t_last = harness.rrd_times(est.rrd)
    assert n > 0 and t_last > 120.0


@pytest.mark.slow
def test_gap_through_the_proxy_process(tmp_path):
    """A 2 s gap (proxy --gap 10:2) between real processes: coasts, reports, reconverges within 5 s."""
    est_port = harness.free_udp_port()
    est = harness.Estimate(tmp_path, est_port, rrd=False, idle_timeout=3.0)
    proxy = None
    try:
        est.wait_ready()
        proxy, _counts, proxy_port = start_proxy(tmp_path, est_port, "--gap", "10:2", "--idle-exit", "2.5",
                                                 "--max-s", "300")
        emu = emulate(proxy_port, tmp_path, duration=20.0, speed="2")
        _o, err = harness.communicate(emu, 240)
        assert emu.returncode == 0, err[-2000:]
        assert est.wait(60) == 0
    finally:
        if proxy is not None:
            harness.stop(proxy)
        est.kill()
    import numpy as np

    rows = np.genfromtxt(est.csv, delimiter=",", names=True)
    t = rows[rows.dtype.names[0]]  # the CSV's time column (s)
    err = np.sqrt(sum(rows[f"err_pos_{a}_m"] ** 2 for a in "ned"))
    assert err[t >= 17.0].max() <= RMS_LIMIT_M
    s = json.loads(est.summary.read_text())
    assert s["runs"] == 1 and s["gaps"]["count"] == 1 and 1.9 <= s["gaps"]["max_s"] <= 2.1, s["gaps"]
