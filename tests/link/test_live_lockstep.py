"""Lockstep with a test autopilot process (tests/link/autopilot.py): PX4's TCP 4560 contract and UDP
lockstep, fins commanded back, signing and malformed input on the command path, silence timeout,
and one-line errors. Every case runs `rockethil emulate` and the autopilot as separate processes."""

from __future__ import annotations

import hashlib
import json
import os
import socket
import time

import pytest

from livehelpers import autopilot_result, emulate_cmd, run_autopilot, spawn


def px4_run(tmp_path, ap_args, emu_args=(), name="px4"):
    summary = tmp_path / f"{name}.json"
    proc, err = spawn(emulate_cmd("--px4", "--px4-port", 0, "--speed", "max", "--summary-json", summary, *emu_args))
    port = int(err.wait_for(r"connect on TCP [\d.]+:(\d+)", 60).group(1))
    ap = run_autopilot(["--tcp", f"127.0.0.1:{port}", *ap_args])
    res = autopilot_result(ap, timeout=120)
    rc = proc.wait(timeout=60)
    text = err.text()
    return rc, text, res, (json.loads(summary.read_text()) if summary.exists() else None)


def udp_run(tmp_path, ap_args, emu_args=(), name="udp"):
    portfile = tmp_path / f"{name}.port"
    ap = run_autopilot(["--udp-port-file", portfile, *ap_args])
    t_end = time.monotonic() + 30
    while not portfile.exists():
        assert time.monotonic() < t_end and ap.poll() is None
        time.sleep(0.02)
    port = int(portfile.read_text())
    summary = tmp_path / f"{name}.json"
    proc, err = spawn(emulate_cmd("--target", f"udp:127.0.0.1:{port}", "--lockstep", "--speed", "max",
                                  "--summary-json", summary, *emu_args))
    rc = proc.wait(timeout=120)
    res = autopilot_result(ap, timeout=60)
    return rc, err.text(), res, (json.loads(summary.read_text()) if summary.exists() else None)


def assert_strict_lockstep(res, s):
    ls = s["lockstep"]
    assert ls["engaged"]
    # every HIL_SENSOR after the first reply was released by exactly one reply
    assert ls["lockstep_steps"] == ls["replies"] - ls["credits_left"]
    assert res["sensors"] == ls["free_run_steps"] + ls["lockstep_steps"]
    # the emulator read every reply: on silence it waited for them; a run that ends on its duration
    # drains the replies to its last steps (the test autopilot stamps each with its HIL_SENSOR's time,
    # as PX4 does, so the emulator knows when the last one is in)
    assert ls["replies"] == res["replies"]
    assert s["drain"]["end"] == (None if s["error"] else "last reply")  # a timeout ends without a drain


def injections_received(res, s):
    """How many of the autopilot's injections the emulator can have read in full, and whether one more
    may have arrived in part. The autopilot injects right after its reply number 10j-5 (j = 1, 2, ...),
    and datagrams on 127.0.0.1 arrive in order; a run that ends on its duration stops reading with its
    last replies (and the injection after one of them) still in flight."""
    r = s["lockstep"]["replies"]
    full = (r + 4) // 10  # injection j was followed by reply 10j-4, which the emulator read
    partial = r % 10 == 5 and full < res["injected"]
    assert full <= res["injected"]
    return full, partial


def test_px4_tcp_lockstep_and_fins_change_the_trajectory(tmp_path):
    common = ["--silent", "14", "--controls", "0,0.8,0"]
    rc, text, armed, s = px4_run(tmp_path, common + ["--arm-at", "0.9"], ["--duration", "2.5"], "armed")
    assert rc == 0, text
    assert_strict_lockstep(armed, s)
    assert armed["first_reply_at_sensor"] == 15  # silent start-up tolerated
    assert set(armed["dt_us"]) == {"4000"}  # PX4 profile: 250 Hz, no step skipped or repeated
    assert armed["hsq"] > 0 and [511, 0] in armed["acks"]  # HIL_STATE_QUATERNION on request, acknowledged
    assert s["commands"]["applied"] > 300 and s["commands"]["disarmed"] > 0

    rc, text, idle, s2 = px4_run(tmp_path, common, ["--duration", "2.5"], "disarmed")
    assert rc == 0, text
    assert s2["commands"].get("applied", 0) == 0 and s2["commands"]["disarmed"] > 0
    # PX4's link carries only what PX4 reads: no SIM_STATE, GPS_INPUT or SYSTEM_TIME; truth by request
    assert not {"SIM_STATE", "GPS_INPUT", "SYSTEM_TIME"} & set(armed["types"]), armed["types"]
    a = {round(r[0], -3): r for r in armed["hsq_state"]}
    b = {round(r[0], -3): r for r in idle["hsq_state"]}
    early = [t for t in a if t in b and t < 0.9e6]
    late = [t for t in a if t in b and t > 2.3e6]
    assert early and late
    for t in early:  # identical before the autopilot arms (same seed, deterministic flight)
        assert a[t][1:] == b[t][1:]
    # pitch fin commanded from 0.9 s: the attitude and the path diverge
    t = max(late)
    assert abs(a[t][7] - b[t][7]) > 0.02 or abs(a[t][8] - b[t][8]) > 0.02  # pitch or yaw, rad
    assert abs(a[t][4] - b[t][4]) + abs(a[t][5] - b[t][5]) > 0.5  # horizontal velocity, m/s


def test_lockstep_timeout_when_autopilot_goes_silent(tmp_path):
    rc, text, res, s = px4_run(tmp_path, ["--silent", "3", "--stop-after", "40", "--linger", "4"],
                               ["--lockstep-timeout", "1.5"], "silent")
    assert rc == 2
    last = text.strip().splitlines()[-1]
    assert last.startswith("rockethil emulate: error: lockstep: the autopilot sent no HIL_ACTUATOR_CONTROLS for 1.5 s")
    assert s["error"] and s["lockstep"]["credits_left"] == 0
    assert_strict_lockstep(res, s)  # nothing was sent to nudge it


def test_udp_lockstep_disarmed_peer_keeps_schedule(tmp_path):
    tlog = tmp_path / "ls.tlog"
    rc, text, res, s = udp_run(tmp_path, ["--silent", "0"], ["--duration", "1.0", "--tlog", tlog])
    assert rc == 0, text
    assert_strict_lockstep(res, s)
    assert set(res["dt_us"]) == {"1000"}  # default profile: 1 kHz
    assert s["commands"]["disarmed"] == s["lockstep"]["replies"] and "applied" not in s["commands"]
    # the .tlog holds what was received too, with its sender, in time order
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tlog))
    got, stamps = {}, []
    while (m := log.recv_match()) is not None:
        got[m.get_type()] = got.get(m.get_type(), 0) + 1
        stamps.append(m._timestamp)
    assert got["HIL_ACTUATOR_CONTROLS"] == s["lockstep"]["replies"]
    assert got["HEARTBEAT"] == s["sent"]["HEARTBEAT"] + 1 and got["COMMAND_LONG"] == 1
    assert got["HIL_SENSOR"] == s["sent"]["HIL_SENSOR"]
    assert all(b >= a for a, b in zip(stamps, stamps[1:])) and abs(stamps[0] - time.time()) < 600


def test_run_end_reads_replies_of_an_autopilot_on_its_own_clock(tmp_path):
    """An autopilot whose replies do not name the step they answer: the emulator reads them until the
    link has been quiet for DRAIN_QUIET_S, and still counts every one."""
    from emulator.link.emulator import DRAIN_MAX_S, DRAIN_QUIET_S

    rc, text, res, s = udp_run(tmp_path, ["--silent", "3", "--stamp", "own"], ["--duration", "0.5"], "own")
    assert rc == 0, text
    assert res["replies"] == s["lockstep"]["replies"] == s["commands"]["received"]
    assert s["drain"]["end"] == "quiet" and DRAIN_QUIET_S <= s["drain"]["s"] < DRAIN_MAX_S


def test_signing_accepts_signed_rejects_unsigned_forged_replayed(tmp_path):
    keyfile = tmp_path / "key.txt"
    keyfile.write_text("correct horse battery staple\n")
    raw_key = tmp_path / "key.bin"
    raw_key.write_bytes(hashlib.sha256(b"correct horse battery staple").digest())  # MAVProxy derivation
    rc, text, res, s = udp_run(tmp_path, ["--silent", "0", "--key", raw_key, "--inject", "signing", "--arm-at", "0",
                                          "--controls", "0.1,0.1,0.1"],
                               ["--duration", "0.6", "--signing-key", keyfile])
    assert rc == 0, text
    assert res["injected"] >= 5
    n, partial = injections_received(res, s)
    rej = s["received"]["rejected"]  # sent in this order: unsigned, forged, replayed
    assert n <= rej["replayed"] <= rej["bad_signature"] <= rej["unsigned"] <= n + partial
    assert_strict_lockstep(res, s)  # the forgeries released no step
    assert s["commands"]["applied"] == s["lockstep"]["replies"]
    assert res["signed_in"] > 0 and res["bad"] == 0  # the autopilot verified every packet with the key


def test_malformed_commands_never_crash_nor_swallow_good_ones(tmp_path):
    rc, text, res, s = udp_run(tmp_path, ["--silent", "0", "--inject", "malformed"], ["--duration", "0.6"])
    assert rc == 0, text
    assert res["injected"] >= 5
    n, partial = injections_received(res, s)
    m = s["received"]["malformed"]  # sent in this order: garbage, truncated, bad CRC, unknown id
    assert n <= m["unknown_msg"] <= m["bad_crc"] <= n + partial
    assert m["garbage"] >= m["bad_crc"]
    assert m["truncated"] >= m["bad_crc"]  # the cut packet (and garbage that happens to hold a start marker)
    assert_strict_lockstep(res, s)  # each good reply after a truncated datagram still counted


def test_foreign_system_id_ignored(tmp_path):
    rc, text, res, s = udp_run(tmp_path, ["--silent", "0", "--sysid", "42"], ["--duration", "0.3", "--lockstep-timeout", "30"])
    assert rc == 0, text
    assert s["received"]["rejected"]["foreign_system"] > 0
    assert not s["lockstep"]["engaged"] and s["commands"] == {}


def test_port_in_use_is_a_one_line_error(tmp_path):
    blocker = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    blocker.bind(("0.0.0.0", 0))
    blocker.listen(1)
    port = blocker.getsockname()[1]
    try:
        proc, err = spawn(emulate_cmd("--px4", "--px4-port", port))
        assert proc.wait(timeout=60) == 2
        lines = err.text().strip().splitlines()
        assert lines == [f"rockethil emulate: error: PX4 port {port}: already in use (another simulator running?)"]
    finally:
        blocker.close()


@pytest.mark.parametrize("target, msg", [
    ("udp:no-such-host.invalid:14560", "cannot resolve host"),
    ("udp:127.0.0.1:notaport", "expected udp:HOST:PORT"),
])
def test_bad_target_is_a_one_line_error(target, msg):
    proc, err = spawn(emulate_cmd("--target", target))
    assert proc.wait(timeout=60) == 2
    lines = err.text().strip().splitlines()
    assert len(lines) == 1 and msg in lines[0]


def test_sigint_stops_cleanly_with_summary_and_tlog(tmp_path):
    import signal

    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    summary, tlog = tmp_path / "s.json", tmp_path / "i.tlog"
    try:
        proc, err = spawn(emulate_cmd("--target", f"udp:127.0.0.1:{sink.getsockname()[1]}", "--summary-json", summary,
                                      "--tlog", tlog))
        err.wait_for(r"emulate: t=", 60)
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 130
    finally:
        sink.close()
    text = err.text()
    assert "pacing:" in text and text.strip().splitlines()[-1] == "rockethil emulate: interrupted"
    s = json.loads(summary.read_text())
    assert s["interrupted"] and s["sim_time_s"] > 0.0
    assert tlog.stat().st_size > 1000


def test_diverging_flight_ends_with_one_line_error_and_keeps_summary(tmp_path):
    """A configuration whose flight diverges (the thesis rocket with cd = 1e12, at ignition): the
    emulator stops at that tick, exit 2 with one line naming the time, and still writes its summary and
    a readable .tlog."""
    cfg = tmp_path / "div.toml"
    cfg.write_text('base = "thesis"\n[aero]\ncd = 1e12\n')
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    summary, tlog = tmp_path / "s.json", tmp_path / "d.tlog"
    try:
        cmd = emulate_cmd("--target", f"udp:127.0.0.1:{sink.getsockname()[1]}", "--speed", "max",
                          "--summary-json", summary, "--tlog", tlog)
        cmd[cmd.index("--config") + 1] = str(cfg)
        proc, err = spawn(cmd)
        assert proc.wait(timeout=120) == 2
    finally:
        sink.close()
    last = err.text().strip().splitlines()[-1]
    assert last.startswith("rockethil emulate: error: simulation: the state is not finite from t = "), last
    s = json.loads(summary.read_text())
    assert "not finite" in s["error"] and s["sim_time_s"] > 0.0 and s["drain"]["end"] is None
    assert tlog.stat().st_size > 1000
