"""Serial links between real processes through a pseudo-terminal cable (`ptycable.PtyCable`): the
emulator at one end (`--target serial:DEV:BAUD`), our estimator (`estimate --listen serial:DEV:BAUD`) or
this test at the other; real tty devices opened with pyserial, real bytes."""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import time

import pytest

from linkhelpers import mavlink
from livehelpers import CONFIG, emulate_cmd, spawn
from ptycable import PtyCable

pytest.importorskip("serial")

ESTIMATE = [sys.executable, "-m", "rockethil.cli", "estimate"]


def test_emulator_to_estimator_over_a_serial_line_and_replies_back(tmp_path):
    est_json, emu_json = tmp_path / "est.json", tmp_path / "emu.json"
    with PtyCable() as cable:
        est, est_err = spawn([*ESTIMATE, "--listen", f"serial:{cable.b}:3000000",
                              "--no-rrd", "--summary", str(est_json), "--idle-timeout", "1.5", "--lockstep-reply"])
        proc = None
        try:
            est_err.wait_for(r"listening on serial:", 180)  # its kernels are loaded, the port is open
            proc = subprocess.run(emulate_cmd("--target", f"serial:{cable.a}:3000000", "--peer", "rockethil",
                                              "--duration", "2", "--speed", "max", "--summary-json", emu_json),
                                  capture_output=True, text=True, timeout=120)
            est.wait(timeout=60)
        finally:
            if est.poll() is None:
                est.kill()
        text = est_err.text()
        ab, ba = cable.bytes_ab, cable.bytes_ba
    assert proc.returncode == 0, proc.stderr
    assert est.returncode == 0, text
    s = json.loads(emu_json.read_text())
    e = json.loads(est_json.read_text())
    assert ab == s["bytes_sent"]  # every byte the emulator wrote crossed the line
    link = e["link"]
    assert s["ticks"] == 2000  # regrouped into about one group per tick (a pause inside a tick may split one)
    assert s["ticks"] <= link["datagrams"] <= s["ticks"] + 10
    assert link["malformed"] == 0 and link["sensor_lost"] == 0 and link["sender"] == [250, 51]
    assert e["sensors"]["gps_pos"]["fused"] >= 10 and e["sensors"]["baro"]["fused"] > 0
    assert e["position_rms_m"] < 10  # truth (SIM_STATE) came over the line too
    # and the way back: one HIL_ACTUATOR_CONTROLS per HIL_SENSOR, read by the emulator from the same line
    assert s["commands"]["received"] == s["ticks"] and s["received"]["malformed"]["total"] == 0
    assert ba == s["received"]["bytes"]


def test_hitl_profile_on_the_wire(tmp_path):
    """Default peer on a serial target is PX4 (HITL): heartbeat first, HIL_SENSOR and HIL_GPS only,
    never HIL_STATE_QUATERNION (even when asked), HIL_GPS time_usec in UTC."""
    with PtyCable() as cable:
        fd = os.open(cable.b, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            req = mavlink.MAVLink(None, 1, 1)
            proc, err = spawn(emulate_cmd("--target", f"serial:{cable.a}:921600", "--duration", "1.5",
                                          "--speed", "max", "--quiet"))
            data = bytearray()
            t_end = time.monotonic() + 120
            while time.monotonic() < t_end:
                if select.select([fd], [], [], 0.2)[0]:
                    if not data:  # the port is open: a PX4-like request for HIL_STATE_QUATERNION, to be denied
                        os.write(fd, mavlink.MAVLink_command_long_message(0, 0, 511, 0, 115, 5000, 0, 0, 0, 0,
                                                                          0).pack(req))
                    data += os.read(fd, 65536)
                elif proc.poll() is not None:
                    break
            proc.wait(timeout=30)
        finally:
            os.close(fd)
    assert proc.returncode == 0, err.text()
    m = mavlink.MAVLink(None)
    m.robust_parsing = True
    msgs = m.parse_buffer(bytes(data)) or []
    types = [x.get_type() for x in msgs]
    assert types[0] == "HEARTBEAT" and "BAD_DATA" not in types
    assert set(types) == {"HEARTBEAT", "HIL_SENSOR", "HIL_GPS", "COMMAND_ACK"}, set(types)
    ack = [x for x in msgs if x.get_type() == "COMMAND_ACK"]
    assert [(a.command, a.result) for a in ack] == [(511, 2)]  # denied: real hardware
    gps = [x for x in msgs if x.get_type() == "HIL_GPS"]
    assert gps and all(g.time_usec > 1_500_000_000 * 10**6 for g in gps)  # UNIX time, not simulation time
    sensors = [x for x in msgs if x.get_type() == "HIL_SENSOR" and x.id == 0]
    assert len(sensors) == 375  # PX4 sensor profile: 250 Hz


def test_baud_rate_too_low_is_refused_and_the_bandwidth_report(tmp_path):
    with PtyCable() as cable:
        r = subprocess.run(emulate_cmd("--target", f"serial:{cable.a}:57600", "--duration", "1"),
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 2
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and "57600 baud" in lines[0] and "needs" in lines[0] and "921600" in lines[0], r.stderr
        r = subprocess.run(emulate_cmd("--target", f"serial:{cable.a}:460800", "--duration", "0.2", "--speed", "max"),
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 0 and "warning" in r.stderr and "460800 baud" in r.stderr, r.stderr
    r = subprocess.run(emulate_cmd("--bandwidth", "--target", "serial:/dev/null:921600"), capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    rows = {ln.split()[0]: ln.split() for ln in r.stdout.splitlines() if ln.startswith("  ") and len(ln.split()) >= 4}
    assert float(rows["HIL_SENSOR"][1]) == pytest.approx(500.0, abs=1.0)  # two IMUs at 250 Hz (PX4 profile)
    assert 70 <= float(rows["HIL_SENSOR"][2]) <= 77  # bytes per frame: 12 + 65 at most (trailing zeros cut)
    assert "SIM_STATE" not in rows and "GPS_INPUT" not in rows
    assert "<- --target" in r.stdout


def test_serial_peer_that_never_reads_ends_the_run_with_one_line(tmp_path):
    summary, tlog = tmp_path / "s.json", tmp_path / "r.tlog"
    with PtyCable(relay=False) as cable:  # nothing reads end a: the tty buffer fills, writes block
        r = subprocess.run(emulate_cmd("--target", f"serial:{cable.a}:3000000", "--speed", "max",
                                       "--lockstep-timeout", "1", "--summary-json", summary, "--tlog", tlog),
                           capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("rockethil emulate: error: serial:") and "not reading" in last, r.stderr
    assert "Traceback" not in r.stderr
    assert "not reading" in json.loads(summary.read_text())["error"] and tlog.stat().st_size > 0


@pytest.mark.parametrize("cmd, expect", [
    (["emulate", "--target", "serial:/dev/no-such-tty:115200"], "does not exist"),
    (["emulate", "--target", "serial:/dev/null:fast"], "not an integer"),
    (["emulate", "--target", "serial:/dev/null:115200", "--lockstep"], "no lockstep"),
    (["estimate", "--listen", "serial:/dev/no-such-tty:115200", "--no-rrd"], "does not exist"),
    (["estimate", "--listen", "serial:/dev/null", "--no-rrd"], "serial:DEVICE:BAUD"),
])
def test_bad_serial_options_are_one_line_errors(cmd, expect):
    extra = ["--config", str(CONFIG)] if cmd[0] == "emulate" else []
    r = subprocess.run([sys.executable, "-m", "rockethil.cli", *cmd, *extra], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and expect in lines[0], r.stderr


def test_regrouper_rebuilds_the_ticks_from_any_split_of_the_byte_stream():
    """The emulator's datagrams, concatenated, garbage inserted, cut at random places: the regrouper
    gives back exactly the ticks (one group per primary HIL_SENSOR), and the garbage alone."""
    import random

    from emulator.link.emulator import Emulator
    from emulator.link.transport import CallbackTransport
    from estimator.serial_link import Regrouper
    from rockethil.config import load_config

    out = []
    Emulator(load_config(CONFIG), seed=2, transport=CallbackTransport(out.append), speed=None, duration_s=0.3).run()
    rng = random.Random(4)
    stream = bytearray()
    for k, d in enumerate(out):
        stream += d
        if k == 100:
            stream += b"\x00\xfd\x05garbage"
    rg = Regrouper(0)
    groups = []
    i = 0
    while i < len(stream):
        n = rng.randint(1, 400)
        groups += rg.feed(bytes(stream[i:i + n]))
        i += n
    last = rg.flush()
    groups += [last] if last else []
    # every tick whole and in order; the garbage alone (out as it is found, before the open tick 100)
    assert groups == out[:100] + [b"\x00\xfd\x05garbage"] + out[100:]
