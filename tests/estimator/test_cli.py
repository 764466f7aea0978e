"""`rockethil estimate` as a process: real UDP socket, lockstep replies, SIGTERM leaves complete outputs."""

import json
import os
import signal
import socket
import subprocess
import sys
import time

import synth

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from test_e2e import read_scalars  # noqa: E402


def test_udp_listener_replies_in_lockstep_and_terminates_cleanly(tmp_path):
    s = synth.generate(synth.SynthConfig(rail_s=4.0, boost_s=2.0, coast_s=2.0, imu_hz=250.0))
    rrd, summ, csvp = tmp_path / "u.rrd", tmp_path / "u.json", tmp_path / "u.csv"
    c = s.cfg
    proc = subprocess.Popen([sys.executable, "-m", "rockethil.cli", "estimate", "--listen", "udp:127.0.0.1:0",
                             "--rrd", str(rrd), "--summary", str(summ), "--estimates", str(csvp),
                             "--lockstep-reply", "--pad", f"{c.lat_deg},{c.lon_deg},{c.alt_m}", "--declination", "8.5"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"))
    try:
        port = None
        t0 = time.monotonic()
        while port is None and time.monotonic() - t0 < 120:
            line = proc.stderr.readline()
            if "listening on udp:" in line:
                port = int(line.strip().rsplit(":", 1)[1])
        assert port
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(30.0)
        parser = mavlink.MAVLink(None)
        replies = 0
        for d in s.datagrams:  # lockstep: wait for the reply to each HIL_SENSOR before the next one
            sock.sendto(d, ("127.0.0.1", port))
            data = sock.recv(4096)
            (m,) = parser.parse_buffer(data)
            assert m.get_type() == "HIL_ACTUATOR_CONTROLS" and m.flags == 1 and m.mode == 0
            replies += 1
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err[-2000:]
    assert replies == len(s.datagrams)
    res = json.loads(summ.read_text())
    for k in ("position_rms_m", "position_max_m", "velocity_rms_mps", "tilt_rms_deg", "heading_rms_deg", "nees_mean"):
        assert k in res
    assert res["position_rms_m"] < 1.0
    assert res["link"]["sensor_received"] == len(s.datagrams)
    t, v = read_scalars(rrd, "/position/truth")
    assert len(t) > 100 and v.shape[1] == 3
    assert len(csvp.read_text().splitlines()) == res["samples"] + 1
    assert "position RMS" in out
