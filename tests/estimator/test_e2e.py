"""End to end: `rockethil emulate` and `rockethil estimate` as two processes over UDP (lockstep), then the
.rrd read back with rerun.chunk.RrdReader: truth and estimate entities exist and agree."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROCKETHIL = [sys.executable, "-m", "rockethil.cli"]


def _have_emulator() -> bool:
    try:
        import emulator.link.emulator  # noqa: F401
        import sim.simulation  # noqa: F401
    except Exception:
        return False
    return True


def read_scalars(rrd: Path, entity: str) -> tuple[np.ndarray, np.ndarray]:
    """(sim_time ns (n,), values (n, k)) of a Scalars entity in a recording."""
    from rerun.chunk import RrdReader

    ts, vs = [], []
    for ch in RrdReader(str(rrd)).stream():
        if ch.entity_path != entity:
            continue
        rb = ch.to_record_batch()
        names = rb.schema.names
        if "sim_time" not in names:
            continue
        t = rb.column("sim_time").cast("int64").to_numpy()
        v = rb.column([n for n in names if n.endswith("scalars")][0]).to_pylist()
        ts.append(t)
        vs += v
    t = np.concatenate(ts) if ts else np.zeros(0, dtype=np.int64)
    return t, np.array(vs, dtype=float)


@pytest.mark.slow
@pytest.mark.skipif(not _have_emulator(), reason="emulator/sim not available in this build")
def test_emulator_and_estimator_over_udp(tmp_path):
    rrd, summ = tmp_path / "run.rrd", tmp_path / "summary.json"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    est = subprocess.Popen(ROCKETHIL + ["estimate", "--listen", "udp:127.0.0.1:0", "--rrd", str(rrd), "--summary",
                                        str(summ), "--lockstep-reply", "--idle-timeout", "3", "--pad",
                                        "38.60,33.60,930.0"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        port = None
        t0 = time.monotonic()
        while port is None and time.monotonic() - t0 < 120:
            line = est.stderr.readline()
            if "listening on udp:" in line:
                port = int(line.strip().rsplit(":", 1)[1])
        assert port, "estimator did not start"
        emu = subprocess.run(ROCKETHIL + ["emulate", "--speed", "max", "--lockstep", "--duration", "12", "--target",
                                          f"udp:127.0.0.1:{port}", "--quiet"], capture_output=True, text=True,
                             timeout=300, env=env)
        assert emu.returncode == 0, emu.stderr[-2000:]
        out, err = est.communicate(timeout=120)
    finally:
        if est.poll() is None:
            est.kill()
    assert est.returncode == 0, err[-2000:]
    s = json.loads(summ.read_text())
    assert s["link"]["sensor_received"] >= 11000
    assert s["link"]["sensor_lost"] == 0 and s["link"]["malformed"] == 0
    assert s["position_rms_m"] < 1.0 and s["velocity_rms_mps"] < 0.15
    t_est, p_est = read_scalars(rrd, "/position/estimate")
    t_true, p_true = read_scalars(rrd, "/position/truth")
    assert len(t_est) > 900 and len(t_true) > 200  # estimate at 100 Hz, truth compared at 25 Hz
    common, i_e, i_t = np.intersect1d(t_est, t_true, return_indices=True)
    assert len(common) > 200
    err = np.linalg.norm(p_est[i_e] - p_true[i_t], axis=1)
    assert err.max() < 1.0
    t_err, e = read_scalars(rrd, "/error/position/estimate")
    _, s3 = read_scalars(rrd, "/error/position/estimate/3sigma")  # +3 sigma, -3 sigma per axis
    assert e.shape[1] == 3 and s3.shape == (len(e), 6) and np.all(s3[:, 0::2] > 0) and np.all(s3[:, 1::2] == -s3[:, 0::2])
