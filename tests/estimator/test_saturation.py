"""Specific force the primary accelerometer cannot measure (`estimator.saturation`): the high-g backup's
errors and clipped samples as velocity (and attitude) covariance, the backup's reading kept free of the
primary's calibration, GNSS fixes inside a saturated run; and a parachute's opening shock beyond the
primary's 24 g, flown offline (simulator -> sensors -> MAVLink -> estimator), with and without the backup."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from estimator import ekf as E
from estimator import state as S
from estimator.saturation import BackupNoise, precompensate

ROOT = Path(__file__).resolve().parents[2]


def _noise(**kw) -> BackupNoise:
    p = dict(offset_mps2=0.4, temp_offset_mps2_per_k=0.0, scale=0.001, cross=0.02, white_mps2_rthz=0.05,
             primary_nd_mps2_rthz=0.002, range_mps2=235.0, gsens_radps_per_mps2=1.8e-5)
    p.update(kw)
    return BackupNoise(**p)


def test_backup_run_adds_the_held_errors_of_a_hand_computed_case():
    """GIVEN 500 backup samples of 1 ms at f = (-600, 50, 0) m/s^2 (a 61 g shock) THEN the velocity
    variance added per body axis is (sigma_b T)^2 + sigma_s^2 A_i^2 + sigma_m^2 sum_{j!=i} A_j^2 + q_w T,
    T = 0.5 s, A = |f| T: held errors grow with T^2, the white part with T."""
    n = _noise()
    f = np.array([-600.0, 50.0, 0.0])
    total = np.zeros(3)
    for k in range(500):
        v, th = n.add(k * 1000, f, 1e-3, clipped_axes=None, temperature_degc=25.0)
        assert np.all(v >= 0.0) and not th.any()
        total += v
    T, A = 0.5, np.abs(f) * 0.5
    q_w = 0.05**2 - 0.002**2
    want = (0.4 * T) ** 2 + 0.001**2 * A**2 + 0.02**2 * ((A**2).sum() - A**2) + q_w * T
    assert np.allclose(total, want, rtol=1e-9)
    assert n.substituted == 500 and n.last_t_us == 499_000
    # a new run starts from nothing: its first sample adds what one sample of a fresh run adds
    n.end_run()
    first, _ = n.add(600_000, f, 1e-3, None, 25.0)
    fresh, _ = _noise().add(0, f, 1e-3, None, 25.0)
    assert np.allclose(first, fresh)


def test_backup_offset_grows_with_the_distance_from_its_reference_temperature():
    cold, _ = _noise(temp_offset_mps2_per_k=0.1).add(0, np.zeros(3), 0.1, None, -5.0)
    ref, _ = _noise(temp_offset_mps2_per_k=0.1).add(0, np.zeros(3), 0.1, None, 25.0)
    assert math.isclose(cold[0] - 0.1 * (0.05**2 - 0.002**2), (math.hypot(0.4, 0.1 * 30.0) * 0.1) ** 2)
    assert math.isclose(ref[0] - 0.1 * (0.05**2 - 0.002**2), (0.4 * 0.1) ** 2)


def test_clipped_run_is_one_range_held_on_every_axis_and_the_gyro_g_sensitivity_on_the_clipped_one():
    """GIVEN 200 samples with the x axis clipped THEN the velocity variance is (range T)^2 on all three
    body axes (not only x) and the attitude variance (g-sensitivity range T)^2 on x only."""
    n = _noise()
    v_tot, th_tot = np.zeros(3), np.zeros(3)
    mask = np.array([True, False, False])
    for k in range(200):
        v, th = n.add(k * 1000, np.array([-235.0, 3.0, 1.0]), 1e-3, mask, None)
        v_tot += v
        th_tot += th
    T = 0.2
    assert np.allclose(v_tot, (235.0 * T) ** 2)
    assert np.allclose(th_tot, [(1.8e-5 * 235.0 * T) ** 2, 0.0, 0.0])
    assert n.clipped == 200


def test_to_filter_rotates_body_variances_into_n0():
    """GIVEN a vehicle yawed 90 deg WHEN a variance is added on body x THEN it lands on n0 east, in the
    velocity accumulator the next propagation adds, and an attitude variance in P's attitude block."""
    x0 = np.zeros(S.NX)
    x0[S.XQ:S.XQ + 4] = [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]  # yaw +90 deg
    filt = E.Ekf(np.zeros(16), np.zeros(E.Q_LEN), x0, np.eye(S.NE) * 1e-6)
    _noise().to_filter(filt, np.array([4.0, 0.0, 0.0]), np.array([0.0, 1e-4, 0.0]))
    qv = filt.acc[E.ACC_QV:E.ACC_QV + 9].reshape(3, 3)
    assert np.allclose(qv, np.diag([0.0, 4.0, 0.0]), atol=1e-12)
    th = filt.P[S.ETH:S.ETH + 3, S.ETH:S.ETH + 3] - np.eye(3) * 1e-6
    assert np.allclose(th, np.diag([1e-4, 0.0, 0.0]), atol=1e-12)


def test_precompensated_backup_reading_survives_the_primarys_correction():
    """GIVEN the primary's estimated offset, cross-axis and scale states WHEN a backup reading is
    precompensated and then corrected as `ekf.imu_step` corrects every reading THEN the backup's reading
    comes back to second order of the calibration terms; without it the primary's offset is applied to
    another part."""
    rng = np.random.default_rng(3)
    x = np.zeros(S.NX)
    x[S.XBA:S.XBA + 3] = [0.2, -0.15, 0.1]
    x[S.XMA:S.XMA + 6] = rng.normal(0.0, 0.005, 6)
    x[S.XSA:S.XSA + 3] = rng.normal(0.0, 0.002, 3)
    a = np.array([-580.0, 40.0, -25.0])

    def corrected(reading):  # the first-order correction of ekf.imu_step
        fm = reading - x[S.XBA:S.XBA + 3]
        m, s = x[S.XMA:S.XMA + 6], x[S.XSA:S.XSA + 3]
        return np.array([fm[0] - m[0] * fm[1] - m[1] * fm[2] - s[0] * fm[0],
                         fm[1] - m[2] * fm[0] - m[3] * fm[2] - s[1] * fm[1],
                         fm[2] - m[4] * fm[0] - m[5] * fm[1] - s[2] * fm[2]])

    back = corrected(precompensate(x, a))
    assert np.max(np.abs(back - a)) < 1e-4 * np.linalg.norm(a)
    assert np.max(np.abs(corrected(a) - a)) > 1.0  # what an uncompensated backup reading would suffer


def _chute_flight(sensors: dict | None, seed: int = 0):
    """The thesis rocket with a parachute in a 6.7 m/s wind: it weathercocks, and the chute opens at
    apogee while the motor still burns, a shock of about 65 g (the BMI088 clips at 24 g)."""
    from rockethil.config import load_config
    from rockethil.offline import run_flight

    over = {"recovery": {"enabled": True}, "environment": {"wind_ned_mps": [3.0, 6.0, 0.0]},
            "simulation": {"t_end_s": 60.0}}
    if sensors is not None:
        over["sensors"] = sensors
    return run_flight(load_config(ROOT / "rockethil" / "configs" / "thesis.toml", overrides=over), seed)


def test_opening_shock_with_the_high_g_backup_stays_consistent():
    """GIVEN the chute's 65 g opening shock and the default suite's ADXL375 THEN the backup stands in, the
    GPS is never flagged and the filter stays consistent (without the backup's errors in the covariance:
    a 9 m/s velocity error against a 0.1 m/s sigma, every later fix rejected, NEES in the thousands)."""
    summary, truth = _chute_flight(None)
    assert truth["max_specific_force_g"] > 30.0
    assert summary["link"]["highg_accel_used"] > 100 and summary["link"]["accel_clipped"] == 0
    assert not summary["gps_integrity"]["flagged_now"]
    assert summary["nees_mean"] < 15.0
    assert summary["position_max_m"] < 40.0
    assert summary["outside3_max"] <= 0.03


def test_opening_shock_clipped_without_a_backup_stays_consistent():
    """GIVEN the same shock with the BMI088 alone THEN the clipped samples widen the covariance, the fixes
    inside the clipped run are not fused, and the filter comes back on the GPS consistent (without:
    a 100 m/s error the filter was sure of, kilometres of position error)."""
    summary, truth = _chute_flight({"imu": [{"preset": "bmi088", "rate_hz": 1000.0, "position_m": [1.2, 0.0, 0.0]}]})
    assert truth["max_specific_force_g"] > 30.0
    assert summary["link"]["accel_clipped"] > 100 and summary["link"]["highg_accel_used"] == 0
    assert not summary["gps_integrity"]["flagged_now"]
    assert summary["nees_mean"] < 15.0
    assert summary["outside3_max"] <= 0.03


def test_saturated_samples_give_the_same_results_datagram_by_datagram(monkeypatch):
    """The batched replay (`feed_many`) hands every saturated sample to the per-datagram path: both give
    the same summary to the last bit on the clipped shock (the live path is `feed`)."""
    import json

    from estimator.pipeline import Estimator

    sensors = {"imu": [{"preset": "bmi088", "rate_hz": 1000.0, "position_m": [1.2, 0.0, 0.0]}]}
    batched, _ = _chute_flight(sensors)
    monkeypatch.setattr(Estimator, "feed_many", lambda self, datagrams: [self.feed(d) for d in datagrams] and None)
    single, _ = _chute_flight(sensors)
    assert batched["link"]["accel_clipped"] > 100
    assert json.dumps(batched, sort_keys=True, default=str) == json.dumps(single, sort_keys=True, default=str)


def test_gyro_clip_adds_the_unknown_rotation_then_ends_the_run():
    """One clipped sample adds one range times its interval of unknown rotation on the clipped axis; the
    third in a row ends the run (None); the filter may start again after half a second in range."""
    from estimator.saturation import GYRO_CLIP_RESTART, GyroClip

    g = GyroClip(34.7)
    assert not g.is_clipped(np.array([34.6, -1.0, 0.0])) and g.is_clipped(np.array([0.0, -34.7, 0.0]))
    var = g.add(1000, np.array([34.8, 0.0, 0.0]), 1e-3)
    assert np.allclose(var, [(34.7e-3) ** 2, 0.0, 0.0])
    assert np.allclose(g.add(2000, np.array([34.8, 0.0, 0.0]), 1e-3), [(2 * 34.7e-3) ** 2 - (34.7e-3) ** 2, 0, 0])
    assert GYRO_CLIP_RESTART == 3 and g.add(3000, np.array([34.8, 0.0, 0.0]), 1e-3) is None
    assert g.in_row == 0 and g.clipped == 3
    assert not g.quiet(3000 + 400_000) and g.quiet(3000 + 500_000)


def test_roll_beyond_the_gyro_range_ends_the_run_and_the_filter_realigns_in_flight():
    """GIVEN the thesis rocket rolled by its fins past the BMI088's 2000 deg/s (36.6 rad/s at burnout)
    THEN the clipped rate ends the filter run, the filter starts again in flight from the GNSS velocity and
    a fresh field sample once the rate is back in range, and the attitude stays within degrees (without: 40
    deg of tilt, 130 deg of heading, every later fix rejected, kilometres of position error)."""
    from rockethil.config import load_config
    from rockethil.offline import run_flight

    over = {"fins": {"time_reference": "ignition",
                     "schedule": [{"t_start_s": 0.0, "duration_s": 60.0, "roll_rad": 0.35, "pitch_rad": 0.0,
                                   "yaw_rad": 0.0}]},
            "simulation": {"t_end_s": 90.0}}
    summary, _ = run_flight(load_config(ROOT / "rockethil" / "configs" / "thesis.toml", overrides=over), 0)
    link = summary["link"]
    assert link["gyro_clipped"] > 100 and link["gyro_clip_restarts"] >= 1
    assert summary["alignment"] == "in_flight"
    assert not summary["gps_integrity"]["flagged_now"]
    assert summary["tilt_rms_deg"] < 2.0 and summary["heading_rms_deg"] < 3.0
    assert summary["position_max_m"] < 20.0
