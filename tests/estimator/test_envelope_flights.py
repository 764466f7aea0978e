"""The estimator on the profile suite's hard cases, through the offline path (simulator -> sensors ->
MAVLink -> estimator in one process; `rockethil.offline.run_flight`), cut short to keep them quick:
the spin of `configs/profiles/highlat_spin.toml` and the high-g fix loss of
`configs/profiles/highg_supersonic.toml`. One seed each: quick guards of the models these flights need, not the 30-seed
acceptance (`python tools/bench.py ekf --profiles --seeds 30`)."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _fly(profile: str, t_end_s: float, seed: int = 0):
    from rockethil.config import load_config
    from rockethil.offline import run_flight

    raw = load_config(ROOT / "configs" / "profiles" / f"{profile}.toml",
                      overrides={"simulation": {"t_end_s": t_end_s}})
    return run_flight(raw, seed)


@pytest.mark.slow
def test_spinning_rocket_gps_velocity_is_never_rejected():
    """GIVEN the high-latitude flight up to its full 6 rad/s spin and the yaw commands (45 s) WHEN the
    antenna, 0.075 m off the axis, is fused THEN no GPS velocity fails the gate (with the arrival time's
    attitude about 40 of the 350 in flight did) and the velocity NIS is near its 3 dof."""
    summary, _truth = _fly("highlat_spin", 45.0)
    vel = summary["sensors"]["gps_vel"]
    assert vel["rejected"] == 0
    assert 1.5 < vel["nis_mean"] < 4.5
    assert summary["outside3_vel_n"] <= 0.01 and summary["outside3_vel_e"] <= 0.01


@pytest.mark.slow
def test_high_g_fix_loss_stays_inside_the_bars_and_three_sigma():
    """GIVEN the 18 g flight through its 11.8 s u-blox fix loss and the fix's return (24 s) WHEN the rail
    guides the vehicle after lift-off and the filter coasts on the IMU THEN the position error stays under
    the high-g bar (max 25 m) and every axis is inside 3 sigma for at least 99 % of the loss's samples."""
    summary, truth = _fly("highg_supersonic", 24.0)
    assert truth["gps_accel_loss_s"] > 10.0
    assert summary["position_max_m"] < 25.0
    assert summary["sensors"]["rail_guided"]["fused"] > 10
    assert summary["outside3_gpsloss_max"] <= 0.01
