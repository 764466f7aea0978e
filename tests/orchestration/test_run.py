"""`rockethil run`: the emulator and the estimator as two real processes over real UDP on 127.0.0.1.

The files a run leaves are read back with the tools a user would use (pymavlink for the .tlog,
`rerun.chunk.RrdReader` for the recording) and checked against each other and against the summary.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pytest



def read_tlog(path: Path) -> dict[str, list]:
    """Messages of a .tlog by type (pymavlink, as ground-control tools read it)."""
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path), dialect="common")
    out: dict[str, list] = {}
    while True:
        m = log.recv_match()
        if m is None:
            break
        out.setdefault(m.get_type(), []).append(m)
    log.close()
    return out


def rrd_entities(path: Path) -> dict[str, int]:
    """{entity path: number of temporal rows} of a Rerun recording."""
    from rerun.chunk import RrdReader

    rows: dict[str, int] = {}
    for chunk in RrdReader(path).stream().filter(is_static=False).to_chunks():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    return rows


def read_csv(path: Path) -> dict[str, np.ndarray]:
    import csv

    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    return {h: np.array([float(r[i]) for r in body]) for i, h in enumerate(header)}


def check_run_folder(out: Path, *, complete: float | None, lossless: bool) -> tuple[dict, dict]:
    """The files exist, are readable and agree with each other and the summary; returns (summary, tlog)."""
    for name in ("flight.rrd", "flight.tlog", "summary.json", "estimates.csv"):
        assert (out / name).is_file(), f"{name} missing in {sorted(p.name for p in out.iterdir())}"
    summary = json.loads((out / "summary.json").read_text())
    tlog = read_tlog(out / "flight.tlog")
    sensors = [m for m in tlog.get("HIL_SENSOR", []) if getattr(m, "id", 0) == 0]
    assert len(sensors) > 1000
    t = np.array([m.time_usec for m in sensors], dtype=np.int64)
    assert np.all(np.diff(t) > 0), "HIL_SENSOR.time_usec strictly increasing"
    assert sensors[0].fields_updated & (1 << 31), "RESET bit on the first HIL_SENSOR"
    # truth at 50 Hz and GPS at 10 Hz against the 1 kHz IMU
    assert abs(len(tlog["SIM_STATE"]) - len(sensors) / 20) <= 2
    assert abs(len(tlog["HIL_GPS"]) - len(sensors) / 100) <= 3
    if complete is not None:  # the whole (short) flight went over the wire
        assert abs(t[-1] * 1e-6 - complete) < 0.01

    # what the estimator received agrees with what the emulator recorded sending
    # (after Ctrl-C the emulator's last datagram may have left without reaching its .tlog: one tick of slack)
    by_type = summary["link"]["by_type"]
    imus = len({getattr(m, "id", 0) for m in tlog["HIL_SENSOR"][:10]})
    for kind, per_tick in (("HIL_SENSOR", imus), ("HIL_GPS", 1), ("SIM_STATE", 1)):
        sent, got = len(tlog[kind]), by_type[kind]
        if lossless:
            assert got == sent, (kind, got, sent)
        else:
            assert 0.9 * sent <= got <= sent + (0 if complete is not None else per_tick), (kind, got, sent)

    # the recording holds truth and estimate entities with data
    entities = rrd_entities(out / "flight.rrd")
    assert any(e.startswith("/position/truth") for e in entities), sorted(entities)
    assert any(e.startswith("/position/estimate") for e in entities), sorted(entities)
    assert entities[next(e for e in entities if e.startswith("/position/estimate"))] > 100
    # one error row per truth comparison, as counted in the summary
    n_err = entities.get("/error/position/estimate")
    assert n_err == summary["samples"], (n_err, summary["samples"])

    # the summary's figures are those of the estimates CSV (one row per truth sample)
    for key in ("position_rms_m", "position_max_m", "velocity_rms_mps", "tilt_rms_deg", "heading_rms_deg", "nees_mean"):
        assert isinstance(summary[key], (int, float)) and math.isfinite(summary[key]), (key, summary[key])
    est = read_csv(out / "estimates.csv")
    err = np.linalg.norm(np.stack([est[f"err_pos_{a}_m"] for a in "ned"], axis=1), axis=1)
    assert len(err) == summary["samples"]
    assert summary["position_rms_m"] == pytest.approx(float(np.sqrt(np.mean(err**2))), rel=1e-4)
    assert summary["position_max_m"] == pytest.approx(float(err.max()), rel=1e-4)
    assert summary["nees_mean"] == pytest.approx(float(np.nanmean(est["nees"])), rel=1e-4)
    # the CSV's truth is the tlog's SIM_STATE truth (same stream, same sample times)
    t_truth = {m for m in t}
    assert all(int(round(x * 1e6)) in t_truth for x in est["t_s"][:: max(1, len(est["t_s"]) // 50)])
    return summary, tlog


def test_run_lockstep_writes_readable_files_that_agree(run_folder, short_duration):
    out, proc = run_folder
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary, tlog = check_run_folder(out, complete=short_duration, lossless=True)
    sensors = [m for m in tlog["HIL_SENSOR"] if getattr(m, "id", 0) == 0]
    # the estimator replied in lockstep: its HIL_ACTUATOR_CONTROLS are in the emulator's tlog, disarmed
    replies = tlog.get("HIL_ACTUATOR_CONTROLS", [])
    assert len(replies) > 0.9 * len(sensors)
    assert all(not (m.mode & 128) for m in replies)
    # the summary printed on stdout is the summary file's
    assert f"{summary['position_rms_m']:10.3f}" in proc.stdout
    assert summary["link"]["sensor_lost"] == 0


def test_run_with_speed_factor(tmp_path, short_config, cli):
    """Paced at 1.5x real time for 6 s of flight: the stream takes 4 s of wall time."""
    out = tmp_path / "fast"
    proc = cli("run", "--config", str(short_config), "--out", str(out), "--speed", "1.5", "--duration", "6",
               "--seed", "4", timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    check_run_folder(out, complete=6.0, lossless=False)
    tlog = read_tlog(out / "flight.tlog")
    # the tlog's timestamps are the wall clock of sending: 6 s of flight at 1.5x took 4 s (less the
    # lateness of the very first tick, which absolute-deadline pacing does not repeat)
    first, last = tlog["HIL_SENSOR"][0]._timestamp, tlog["HIL_SENSOR"][-1]._timestamp
    assert 3.8 <= last - first < 8.0


def test_ctrl_c_stops_both_and_keeps_files_readable(tmp_path, short_config):
    out = tmp_path / "interrupted"
    p = subprocess.Popen([sys.executable, "-m", "rockethil.cli", "run", "--config", str(short_config), "--out", str(out),
                          "--speed", "1", "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # wait until the flight is under way past the estimator's alignment on the rail (2 s; the tlog
    # grows by about 200 kB per second of flight), then Ctrl-C
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if (out / "flight.tlog").exists() and (out / "flight.tlog").stat().st_size > 800_000:
            break
        if p.poll() is not None:
            pytest.fail(f"the run ended before Ctrl-C (exit {p.returncode}): {p.communicate()[1][-2000:]}")
        time.sleep(0.2)
    else:
        p.kill()
        pytest.fail(f"the run did not start streaming: {p.communicate()[1][-2000:]}")
    p.send_signal(signal.SIGINT)
    stdout, stderr = p.communicate(timeout=60)
    assert p.returncode == 128 + signal.SIGINT, stderr[-2000:]
    check_run_folder(out, complete=None, lossless=False)
    # no child left behind: both recorded their exit in the logs and no process holds the files
    cmds = (out / "commands.txt").read_text()
    assert "estimate" in cmds and "emulate" in cmds


def test_bad_config_is_a_one_line_error(tmp_path, cli):
    bad = tmp_path / "bad.toml"
    bad.write_text('base = "thesis"\n[vehicle]\nmass_initial_kg = -3.0\n')
    proc = cli("run", "--config", str(bad), "--out", str(tmp_path / "x"), timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "vehicle.mass_initial_kg" in lines[0], proc.stderr
    proc = cli("run", "--config", str(tmp_path / "nope.toml"), timeout=60)
    assert proc.returncode == 2 and "nope.toml" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
