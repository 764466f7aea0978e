"""Real PX4 SITL in the loop (`rockethil run --px4`): arming, fins, EKF2 against the truth.

Run with ``PX4_BUILD_DIR=~/px4/PX4-Autopilot/build/px4_sitl_default python -m pytest -m px4 tests/px4``
(the whole-flight acceptance test also needs ``-m 'px4 and slow'`` or ``-m px4`` with slow allowed).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.px4


def _run(build: Path, out: Path, *extra: str, timeout: float = 1500.0) -> dict:
    pace = [] if "--speed" in extra else ["--lockstep"]
    argv = [sys.executable, "-m", "rockethil.cli", "run", "--px4", str(build), *pace, "--quiet",
            "--out", str(out), *extra]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"exit {r.returncode}\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module")
def boost(px4_build, tmp_path_factory) -> tuple[Path, dict]:
    """30 s of the thesis flight: the pad, ignition at 10 s, 20 s of boost, PX4 armed and flying the fins."""
    out = tmp_path_factory.mktemp("px4-boost")
    return out, _run(px4_build, out, "--duration", "30")


def test_files_and_sections(boost):
    out, summary = boost
    for name in ("px4.ulg", "flight.tlog", "truth.csv", "flight.rrd", "summary.json", "px4.log"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert "position_rms_m" in summary  # our estimator's, beside PX4's
    assert summary["px4"]["ulog"] == "px4.ulg"


def test_armed_on_the_pad_in_acro_and_flying_from_liftoff(boost):
    px = boost[1]["px4"]
    assert px["armed"] and px["armed_at_liftoff"]
    assert px["armed_at_s"] < px["liftoff_s"]
    assert px["nav_states"] == [10]  # NAVIGATION_STATE_ACRO throughout: no failsafe mode switch
    # the land detector: landed on the rail, in air within 1 s of the lift-off
    assert px["liftoff_s"] - 0.05 <= px["in_air_at_s"] <= px["liftoff_s"] + 1.0


def test_ekf2_tracks_the_boost(boost):
    px = boost[1]["px4"]
    w = px["liftoff_to_apogee"]  # lift-off to the end of the 30 s (the boost)
    assert w["altitude_max_m"] < 10.0 and w["horizontal_max_m"] < 10.0
    assert w["velocity_max_mps"] < 2.0 and w["attitude_max_deg"] < 5.0
    assert not px["ekf2_fault_flags_after_liftoff"] and px["filter_fault_flags_after_liftoff"] == 0


def test_fins_follow_px4_within_limits(boost):
    out, summary = boost
    px = summary["px4"]
    assert px["fins"]["within_limits"]
    emu = json.loads((out / "emulate.json").read_text())
    c = emu["commands"]
    assert c["applied"] > 0.7 * c["received"]  # armed from 5 s of 30: PX4 drove the fins
    assert c.get("invalid", 0) == 0


def _mean_rates(out: Path, t0: float, t1: float) -> np.ndarray:
    from rockethil.report import _read_csv_columns

    c = _read_csv_columns(out / "truth.csv")
    t = np.asarray(c["t_s"])
    m = (t >= t0) & (t <= t1)
    return np.array([np.mean(np.asarray(c[k])[m]) for k in ("p_radps", "q_radps", "r_radps")])


def test_positive_px4_torque_turns_the_rocket_positively(px4_build, tmp_path):
    """The sign chain end to end: PX4's roll, pitch and yaw trims (a torque offset added after its rate
    controller, larger than its integrators' limits) must roll, pitch and yaw the simulated rocket in
    the positive sense about body x, y, z (FRD); with negative trims, the opposite."""
    pos = _mean_rates(tmp_path / "pos", 11.0, 20.0) if _run(
        px4_build, tmp_path / "pos", "--duration", "20", "--px4-param", "TRIM_ROLL=0.5",
        "--px4-param", "TRIM_PITCH=0.5", "--px4-param", "TRIM_YAW=0.5") else None
    neg = _mean_rates(tmp_path / "neg", 11.0, 20.0) if _run(
        px4_build, tmp_path / "neg", "--duration", "20", "--px4-param", "TRIM_ROLL=-0.5",
        "--px4-param", "TRIM_PITCH=-0.5", "--px4-param", "TRIM_YAW=-0.5") else None
    assert np.all(pos > 1e-3), pos
    assert np.all(neg < -1e-3), neg


def test_px4_estimate_in_the_rerun_recording(boost):
    """One recording (the estimator's id) holding PX4's position as the layout's "px4" source, close to the truth's."""
    from rerun.chunk import RrdReader

    out, _ = boost
    reader = RrdReader(str(out / "flight.rrd"))
    assert len(reader.recordings()) == 1
    ts, vs = [], []
    truth_t, truth_v = [], []
    for ch in reader.stream():
        if ch.entity_path not in ("/position/px4", "/position/truth"):
            continue
        rb = ch.to_record_batch()
        col = [n for n in rb.schema.names if n.endswith("scalars")]
        if "sim_time" not in rb.schema.names or not col:
            continue
        t = rb.column("sim_time").cast("int64").to_numpy() * 1e-9
        v = np.array(rb.column(col[0]).to_pylist(), dtype=float)
        (ts if ch.entity_path == "/position/px4" else truth_t).append(t)
        (vs if ch.entity_path == "/position/px4" else truth_v).append(v)
    t, v = np.concatenate(ts), np.concatenate(vs)
    tt, tv = np.concatenate(truth_t), np.concatenate(truth_v)
    order = np.argsort(tt)
    m = (t > 11.0) & (t < 29.0)
    assert m.sum() > 100
    d_true = np.interp(t[m], tt[order], tv[order, 2])
    assert np.max(np.abs(v[m, 2] - d_true)) < 10.0  # PX4's down vs the truth's, in the same frame


def test_report_draws_px4_beside_ours(boost, tmp_path):
    out, _ = boost
    r = subprocess.run([sys.executable, "-m", "rockethil.cli", "report", str(out), "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert "PX4: " in r.stdout
    assert (tmp_path / "fig3_8_ned_errors.png").stat().st_size > 10_000


def test_speed_paces_the_lockstep(px4_build, tmp_path):
    """`--speed N` with PX4: the emulator's pacing holds the flight to N times real time at most."""
    _run(px4_build, tmp_path / "x2", "--speed", "2", "--duration", "12")
    emu = json.loads((tmp_path / "x2" / "emulate.json").read_text())
    assert emu["speed"] == 2.0
    assert emu["wall_time_s"] >= 0.95 * emu["sim_time_s"] / 2.0
    assert json.loads((tmp_path / "x2" / "summary.json").read_text())["px4"]["armed"]


@pytest.mark.slow
def test_thesis_flight_acceptance(px4_build, tmp_path):
    """The whole thesis flight, armed, fins driven by PX4: EKF2 within 10 m (altitude and horizontal) from
    lift-off to apogee, no EKF2 fault flag after lift-off, fins within limits, a stable flight."""
    s = _run(px4_build, tmp_path / "full")
    px = s["px4"]
    assert all(px["acceptance"].values()), px["acceptance"]
    w = px["liftoff_to_apogee"]
    assert w["altitude_max_m"] < 10.0 and w["horizontal_max_m"] < 10.0
    assert px["nav_states"] == [10]
    # stable: PX4's attitude error small and the fins far from their stops
    assert w["attitude_max_deg"] < 5.0
    assert max(px["fins"]["max_abs_deg"]) < 10.0
    emu = json.loads((tmp_path / "full" / "emulate.json").read_text())
    assert emu["events"][-2:] == ["apogee", "impact"]  # flown to the ground
    assert emu["commands"]["applied"] > 0.9 * emu["commands"]["received"]
