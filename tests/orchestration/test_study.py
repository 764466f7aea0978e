"""Study statistics, the Parquet table and the plots, on synthetic rows with known answers."""

from __future__ import annotations

import math

import numpy as np
import pyarrow.parquet as pq
from scipy.stats import chi2

from rockethil import study


def rows_with_impacts(n=4000, seed=1):
    rng = np.random.default_rng(seed)
    # covariance with principal axes 40 m (along azimuth 30 deg) and 10 m
    az = math.radians(30.0)
    V = np.array([[math.cos(az), -math.sin(az)], [math.sin(az), math.cos(az)]])  # columns: major, minor (N, E)
    C = V @ np.diag([40.0**2, 10.0**2]) @ V.T
    pts = rng.multivariate_normal([100.0, -50.0], C, size=n)
    rows = []
    for i, (north, east) in enumerate(pts):
        rows.append({"run": i, "seed": i, "status": "ok", "impact_n_m": north, "impact_e_m": east,
                     "apogee_m": 12000 + rng.normal(0, 100), "nees_mean": rng.chisquare(3 * 50) / 50, "nees_dof": 3.0})
    return rows


def test_impact_ellipse_recovers_axes_and_orientation():
    rows = rows_with_impacts()
    e = study.impact_ellipse([r["impact_n_m"] for r in rows], [r["impact_e_m"] for r in rows])
    k = math.sqrt(chi2.ppf(0.95, 2))
    assert abs(e["semi_major_m"] / k - 40.0) < 2.0
    assert abs(e["semi_minor_m"] / k - 10.0) < 0.5
    assert abs(e["major_axis_azimuth_deg"] - 30.0) < 2.0
    assert abs(e["mean_ne_m"][0] - 100.0) < 3 and abs(e["mean_ne_m"][1] + 50.0) < 3
    # about 95 % of the points inside (binomial standard error 0.35 %)
    assert abs(e["fraction_inside"] - 0.95) < 0.015


def test_nees_band_accepts_consistent_and_rejects_overconfident():
    rng = np.random.default_rng(2)
    consistent = list(rng.chisquare(3, size=40))
    ok = study.nees_band(consistent, 3)
    lo, hi = ok["band"]
    assert math.isclose(lo, chi2.ppf(0.025, 120) / 40) and math.isclose(hi, chi2.ppf(0.975, 120) / 40)
    assert ok["consistent"]
    bad = study.nees_band([3 * x for x in consistent], 3)
    assert not bad["consistent"] and bad["verdict"].startswith("overconfident")
    assert study.nees_band(consistent, None)["available"] is False


def test_table_and_summary_keep_failed_runs(tmp_path):
    rows = rows_with_impacts(50)
    rows[3] = {"run": 3, "seed": 3, "status": "error", "error": "ValueError: boom"}
    rows[4]["in.motor.thrust_N"] = 612.5
    study.write_table(rows, tmp_path / "runs.parquet", metadata={"k": "v"})
    t = pq.read_table(tmp_path / "runs.parquet")
    assert t.num_rows == 50
    assert t.column("run").to_pylist() == list(range(50))
    assert t.column("status").to_pylist()[3] == "error"
    assert t.column("error").to_pylist()[3] == "ValueError: boom"
    assert t.column("apogee_m").to_pylist()[3] is None
    assert t.column("in.motor.thrust_N").to_pylist()[4] == 612.5
    assert t.schema.metadata[b"k"] == b"v"
    s = study.summarize(rows, meta={"base_seed": 0})
    assert s["runs"] == 50 and s["succeeded"] == 49 and s["failed"] == 1
    assert s["failures"] == [{"run": 3, "seed": 3, "error": "ValueError: boom"}]
    a = np.array([r["apogee_m"] for r in rows if r["status"] == "ok"])
    assert math.isclose(s["outputs"]["apogee_m"]["p50"], float(np.median(a)))
    assert s["nees_consistency"]["dof"] == 3


def test_plots_are_written(tmp_path):
    rows = rows_with_impacts(60)
    s = study.summarize(rows, meta={})
    study.plot_impacts(rows, s["impact_ellipse"], tmp_path / "impact.png")
    study.plot_apogee(rows, tmp_path / "apogee.png")
    study.plot_errors(rows, s["nees_consistency"], tmp_path / "errors.png")
    for name in ("impact.png", "apogee.png", "errors.png"):
        data = (tmp_path / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
