"""Default binds, the emulator's own system id, a peer that never reads, and the px4 peer profile
(only what PX4 reads; UTC in HIL_GPS time_usec; fixes whose velocity does not fit HIL_GPS withheld)."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from datetime import datetime, timezone

import numpy as np
import pytest

from emulator.link import encode as enc
from emulator.link.config import LinkConfig
from emulator.link.emulator import Emulator
from emulator.link.transport import CallbackTransport, default_bind
from emulator.sensors.samples import GpsSample
from rockethil.config import load_config

from livehelpers import CONFIG, decode_datagram, emulate_cmd, spawn


def _gps(v_ned, t_us=200_000):
    return GpsSample(t_us=t_us, t_deliver_us=t_us + 100_000, instance=0, fix_type=3, lat_deg=38.6, lon_deg=33.6,
                     alt_m=930.0, v_ned_mps=np.asarray(v_ned, dtype=float), eph_m=1.5, epv_m=3.0, sacc_mps=0.3,
                     satellites=12)


def test_emulator_identity_is_not_px4s():
    assert LinkConfig().system_id not in (1, 245, 255)  # PX4/ArduPilot, MAVSDK, QGroundControl/MAVProxy
    assert LinkConfig().command_system_id == 1  # it takes commands from PX4


def test_default_bind_is_loopback_or_the_one_interface_that_reaches_the_target():
    assert default_bind() == "127.0.0.1"
    assert default_bind("127.0.0.1") == default_bind("localhost") == "127.0.0.1"
    remote = default_bind("192.0.2.1")  # TEST-NET-1: routed (an interface address) or unroutable (0.0.0.0)
    assert remote == "0.0.0.0" or not remote.startswith("127.")


def _run_inprocess(peer, duration_s=1.3, **cfg):
    raw = load_config(CONFIG)
    out = []
    emu = Emulator(raw, seed=3, transport=CallbackTransport(out.append), speed=None, duration_s=duration_s,
                   peer=peer, link_config=LinkConfig(**cfg) if cfg else None)
    s = emu.run()
    return emu, s, [decode_datagram(d) for d in out]


def test_px4_profile_sends_only_what_px4_reads_with_utc_gps_time():
    emu, s, dgs = _run_inprocess("px4", utc_start="2024-06-01T10:00:00Z")
    types = {m.get_type() for dg in dgs for m in dg}
    assert types == {"HEARTBEAT", "HIL_SENSOR", "HIL_GPS"}, types  # no SIM_STATE, GPS_INPUT, SYSTEM_TIME
    assert dgs[0][0].get_type() == "HEARTBEAT"  # PX4 HITL wants a heartbeat before the stream
    assert (dgs[0][0].get_srcSystem(), dgs[0][0].get_srcComponent()) == (250, 51)
    start_us = int(datetime(2024, 6, 1, 10, tzinfo=timezone.utc).timestamp() * 1e6)
    gps = [m for dg in dgs for m in dg if m.get_type() == "HIL_GPS"]
    assert len(gps) >= 10
    sim_t = [g.t_us for g in emu.sensors.gps_log] if hasattr(emu.sensors, "gps_log") else None
    for g in gps:  # UNIX time of the fix's time of validity: on the 10 Hz grid after the flight's start
        dt_us = g.time_usec - start_us
        assert 0 < dt_us < 2_000_000 and dt_us % 100_000 == 0, g.time_usec
    assert sim_t is None or len(sim_t) >= len(gps)
    seqs = [m.get_seq() for dg in dgs for m in dg]
    assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:]))  # the heartbeat first keeps seq in order
    assert s["peer"] == "px4" and s["system_id"] == 250


def test_rockethil_profile_keeps_truth_gps_input_and_simulation_time():
    _, s, dgs = _run_inprocess("rockethil")
    types = {m.get_type() for dg in dgs for m in dg}
    assert {"SIM_STATE", "GPS_INPUT", "SYSTEM_TIME", "HIL_GPS", "HIL_SENSOR", "HEARTBEAT"} <= types
    gps = [m for dg in dgs for m in dg if m.get_type() == "HIL_GPS"]
    assert gps and all(0 < g.time_usec < 2_000_000 for g in gps)  # time of validity on the simulation timeline


def test_px4_profile_withholds_a_fix_whose_velocity_does_not_fit_hil_gps():
    assert enc.hil_gps_velocity_fits(_gps([327.66, 0.0, -327.66]))
    assert not enc.hil_gps_velocity_fits(_gps([0.0, 0.0, -327.67]))
    assert not enc.hil_gps_velocity_fits(_gps([0.0, 362.0, 0.0]))
    raw = load_config(CONFIG)
    for peer, n_gps, withheld in (("px4", 1, 1), ("rockethil", 2, 0)):
        emu = Emulator(raw, seed=0, transport=CallbackTransport(lambda d: None), speed=None, peer=peer)
        emu.truth = emu.sim.truth()
        packets, _ = emu._encode(emu.truth, [_gps([0.0, 0.0, -333.0], 100_000), _gps([0.0, 0.0, -300.0], 200_000)])
        msgs = [m for p in packets for m in decode_datagram(p) if m.get_type() == "HIL_GPS"]
        assert len(msgs) == n_gps and emu.gps_withheld == withheld
        if peer == "rockethil":  # our estimator reads +-32767 as "clipped: do not fuse"
            assert msgs[0].vd == -32767 and msgs[1].vd == -30000
        else:
            assert msgs[0].vd == -30000


def _connect_and_never_read(port: int):
    code = ("import socket, sys, time\n"
            "s = socket.socket()\n"
            "s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # a small window, before connecting\n"
            "s.connect(('127.0.0.1', int(sys.argv[1])))\n"
            "print('connected', flush=True)\n"
            "time.sleep(120)\n")
    return subprocess.Popen([sys.executable, "-c", code, str(port)], stdout=subprocess.PIPE, text=True)


def test_px4_peer_that_connects_and_never_reads_ends_the_run_with_one_line(tmp_path):
    summary, tlog = tmp_path / "s.json", tmp_path / "run.tlog"
    cfg = tmp_path / "fast.toml"  # IMUs at 1 kHz: the flight's stream (10 MB) is more than the kernel buffers
    cfg.write_text(CONFIG.read_text() + "\n[link]\npx4_imu_rate_hz = 1000.0\n")
    cmd = emulate_cmd("--px4", "--px4-port", 0, "--speed", "max", "--lockstep-timeout", "1.5",
                      "--summary-json", summary, "--tlog", tlog)
    cmd[cmd.index(str(CONFIG))] = str(cfg)
    proc, err = spawn(cmd)
    m = err.wait_for(r"connect on TCP ([\d.]+):(\d+)", 60)
    assert m.group(1) == "127.0.0.1"  # loopback unless --bind says otherwise
    peer = _connect_and_never_read(int(m.group(2)))
    try:
        t0 = time.monotonic()
        rc = proc.wait(timeout=120)
        took = time.monotonic() - t0
        text = err.text()
    finally:
        peer.kill()
        peer.wait()
    assert rc == 2, text
    last = text.strip().splitlines()[-1]
    assert last.startswith("rockethil emulate: error:") and "not reading" in last and "1.5 s" in last, last
    assert "Traceback" not in text
    s = json.loads(summary.read_text())
    assert "not reading" in s["error"] and s["datagrams_sent"] > 100 and s["lockstep"]["replies"] == 0
    assert tlog.stat().st_size > 100_000  # every tick sent before the stall is recorded
    assert took < 100


@pytest.mark.parametrize("bind, expect", [(None, "127.0.0.1"), ("0.0.0.0", "0.0.0.0")])
def test_bind_option_for_the_px4_port_and_the_udp_socket(bind, expect):
    extra = [] if bind is None else ["--bind", bind]
    proc, err = spawn(emulate_cmd("--px4", "--px4-port", 0, "--connect-timeout", "0.5", *extra))
    m = err.wait_for(r"connect on TCP ([\d.]+):(\d+)", 60)
    assert m.group(1) == expect
    assert proc.wait(timeout=60) == 2  # nobody connects: one-line error
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    try:
        proc, err = spawn(emulate_cmd("--target", f"udp:127.0.0.1:{rx.getsockname()[1]}", "--duration", "0.05",
                                      "--speed", "max", *extra))
        m = err.wait_for(r"streaming to udp:\S+ from ([\d.]+):(\d+)", 60)
        assert m.group(1) == expect
        assert proc.wait(timeout=60) == 0
        rx.settimeout(5)
        data, addr = rx.recvfrom(65535)
        assert addr[0] == "127.0.0.1" and decode_datagram(data)
    finally:
        rx.close()


def test_px4_port_bound_to_loopback_refuses_other_interfaces():
    own = default_bind("192.0.2.1")
    if own in ("0.0.0.0",) or own.startswith("127."):
        pytest.skip("no non-loopback interface on this machine")
    proc, err = spawn(emulate_cmd("--px4", "--px4-port", 0, "--connect-timeout", "3"))
    port = int(err.wait_for(r"connect on TCP [\d.]+:(\d+)", 60).group(1))
    try:
        with pytest.raises(ConnectionRefusedError):
            socket.create_connection((own, port), timeout=2).close()
    finally:
        proc.wait(timeout=60)
