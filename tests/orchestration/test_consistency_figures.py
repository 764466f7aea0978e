"""The orchestration side's consistency figures: share outside +-3 sigma per axis from the estimator's
truth-comparison table, and the receiver's high-g fix-loss intervals from the truth."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from rockethil.offline import TruthFigures, consistency_figures

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "sensors"))
from sensors_truth import make_traj  # noqa: E402


def test_share_outside_three_sigma_per_axis():
    n = 1000
    rng = np.random.default_rng(1)
    t = np.zeros((n, 21))
    t[:, 0] = np.arange(n) * 0.04
    t[:, 12:21] = 1.0  # every sigma 1
    t[:, 2:11] = rng.standard_normal((n, 9)) * 0.1  # well inside
    t[:100, 3] = 3.5  # position east: 10 % outside
    t[:5, 10] = -4.0  # attitude down (heading): 0.5 % outside
    t[5:10, 7] = np.nan  # velocity down not compared on some rows
    f = consistency_figures(t)
    assert f["outside3_pos_e"] == pytest.approx(0.10)
    assert f["outside3_att_d"] == pytest.approx(0.005)
    assert f["outside3_pos_n"] == 0.0 and f["outside3_vel_d"] == 0.0
    assert f["outside3_max"] == pytest.approx(0.10) and f["outside3_samples"] == n - 5
    assert consistency_figures(np.zeros((0, 21))) == {}


def test_fix_loss_intervals_follow_the_kinematic_acceleration():
    # 1 s at 1 kHz: level, body x north; specific force 5 g north from 0.2 to 0.4 s, else 1 g up (at rest)
    n = 1000
    f = np.tile([0.0, 0.0, -9.80665], (n, 1))
    f[200:400] = [5 * 9.80665, 0.0, -9.80665]
    traj = make_traj(n, f_body_mps2=f, g_ned_mps2=[0.0, 0.0, 9.80665], q_body_to_ned=[1.0, 0.0, 0.0, 0.0])
    fig = TruthFigures(accel_limit_mps2=4 * 9.80665, reacquisition_s=1.0)
    for i in range(n):
        fig(traj.row(i))
    t0 = traj.t_us[200] * 1e-6
    assert len(fig.over_limit) == 1
    assert fig.over_limit[0][0] == pytest.approx(t0)
    assert fig.over_limit[0][1] == pytest.approx(traj.t_us[399] * 1e-6 + 1.0)
    r = fig.result()
    assert r["gps_accel_loss_s"] == pytest.approx(0.199 + 1.0)
    assert r["max_specific_force_g"] == pytest.approx(np.hypot(5, 1))
