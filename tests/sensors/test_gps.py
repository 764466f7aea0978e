"""GNSS model: Gauss-Markov position error statistics, velocity noise, fix loss and reacquisition, latency."""

from __future__ import annotations

import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from emulator.sensors.config import SensorSuiteConfig
from emulator.sensors.gps import GpsConfig, GpsModel
from emulator.sensors.presets import GPS_PRESETS
from emulator.sensors.suite import SensorSuite

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sensors_truth import META, make_traj  # noqa: E402

GPS_COLS = ("t_us", "lat_rad", "lon_rad", "alt_m", "v_ned_mps", "f_body_mps2", "g_ned_mps2", "q_body_to_ned")


def gps(cfg: GpsConfig, traj, seed=3, latency_us=0):
    return GpsModel(cfg, seed, latency_us).measure({k: getattr(traj, k) for k in GPS_COLS})


def test_gauss_markov_variance_and_lag1_autocorrelation():
    """Stationary sigma and lag-1 autocorrelation k, judged by their standard errors.

    For an AR(1) with coefficient k: var(r1_hat) ~ (1 - k^2) / n; the sample variance of n correlated
    samples has relative standard error ~ sqrt(2 (1 + k^2) / ((1 - k^2) n)) (Bartlett).
    """
    k = 0.9
    cfg = GpsConfig(preset="t", horizontal_accuracy_m=1.5, vertical_accuracy_m=3.0, velocity_accuracy_mps=0.1,
                    decay_factor=k, rate_hz=10.0)
    n = 200_000
    traj = make_traj(n, dt_us=100_000)
    e = gps(cfg, traj)["pos_err_ned_m"]
    for axis, sigma in ((0, 1.5), (1, 1.5), (2, 3.0)):
        x = e[:, axis]
        r1 = np.corrcoef(x[:-1], x[1:])[0, 1]
        assert abs(r1 - k) < 5 * math.sqrt((1 - k * k) / n)
        rel_se = math.sqrt(2 * (1 + k * k) / ((1 - k * k) * n))
        assert abs(x.var() / sigma**2 - 1) < 5 * rel_se, (axis, x.var())


def test_matlab_defaults_decay_factor_and_reported_position():
    cfg = GPS_PRESETS["matlab-gpssensor"]
    assert cfg.k() == 0.999 and cfg.rate_hz == 1.0
    traj = make_traj(500, dt_us=1_000_000)
    r = gps(cfg, traj)
    # reported position = truth + error, converted with WGS84 radii: check the down axis exactly
    np.testing.assert_allclose(r["alt_m"], traj.alt_m - r["pos_err_ned_m"][:, 2], atol=1e-9)
    dn = (np.radians(r["lat_deg"]) - traj.lat_rad) * 6.36e6
    np.testing.assert_allclose(dn, r["pos_err_ned_m"][:, 0], rtol=3e-3)
    assert np.all(r["fix_type"] == 3) and np.all(r["eph_m"] == 1.6) and np.all(r["epv_m"] == 3.0)


def test_velocity_error_white_with_configured_sigma():
    cfg = GPS_PRESETS["ublox-m9"]
    n = 50_000
    traj = make_traj(n, dt_us=100_000)
    v = gps(cfg, traj)["v_ned_mps"]
    assert np.all(np.abs(v.std(axis=0) / 0.05 - 1) < 5 / math.sqrt(2 * n))
    r1 = np.corrcoef(v[:-1, 0], v[1:, 0])[0, 1]
    assert abs(r1) < 5 / math.sqrt(n)


def test_fix_lost_above_accel_limit_and_reacquired_after_reacquisition_time():
    cfg = replace(GPS_PRESETS["ublox-m9"], reacquisition_s=1.0)
    n = 100  # 10 s at 10 Hz
    f = np.tile([9.8, 0.0, 0.0], (n, 1))
    f[20:40, 0] = 9.8 + 5 * 9.80665  # 5 g of kinematic acceleration upwards from t = 2 s to 4 s
    traj = make_traj(n, dt_us=100_000)
    traj.f_body_mps2[:] = f
    r = gps(cfg, traj)
    fix = r["fix_type"]
    assert np.all(fix[:20] == 3) and np.all(fix[20:40] == 0)
    # clear from t = 4.0 s; fixed again once clear for 1 s (t = 5.0 s), i.e. sample 50
    assert np.all(fix[40:50] == 0) and np.all(fix[50:] == 3)
    assert np.isnan(r["lat_deg"][20:50]).all() and np.all(r["satellites"][20:50] == 0)


def test_export_limit_and_or_logic():
    n = 30
    traj = make_traj(n, dt_us=100_000, v_ned_mps=[0.0, 0.0, -520.0], alt_m=17000.0)
    base = replace(GPS_PRESETS["ublox-m9"], max_vertical_speed_mps=math.inf)
    assert np.all(gps(base, traj)["fix_type"] == 3)  # fast but below 18 km: AND logic keeps the fix
    assert np.all(gps(replace(base, export_logic="or"), traj)["fix_type"] == 0)
    traj = make_traj(n, dt_us=100_000, v_ned_mps=[0.0, 0.0, -520.0], alt_m=19000.0)
    assert np.all(gps(base, traj)["fix_type"] == 0)
    assert np.all(gps(replace(base, export_limit=False), traj)["fix_type"] == 3)
    traj = make_traj(n, dt_us=100_000, v_ned_mps=[510.0, 0.0, 0.0], alt_m=1000.0)
    assert np.all(gps(base, traj)["fix_type"] == 0)  # horizontal 510 > 500 m/s dynamic limit


def test_latency_delivery_in_tick_mode():
    cfg = SensorSuiteConfig(gps=(replace(GPS_PRESETS["px4-gazebo"], rate_hz=5.0, latency_s=0.12),))
    traj = make_traj(2001, dt_us=1000)
    suite = SensorSuite(cfg, 1, META, 1000)
    got = []
    for i in range(len(traj)):
        row = traj.row(i)
        for s in suite.step(row):
            got.append((row.t_us, s.t_us, s.t_deliver_us))
    assert [g[1] for g in got] == list(range(0, 2_000_001 - 120_000, 200_000))
    assert all(tick == t + 120_000 == d for tick, t, d in got)


LEVER_COLS = GPS_COLS + ("cg_from_nose_m", "omega_body_radps")


def _exact(**kw) -> GpsConfig:
    """A receiver without errors (every accuracy 0), so the report is the antenna's truth."""
    return GpsConfig(preset="t", horizontal_accuracy_m=0.0, vertical_accuracy_m=0.0, velocity_accuracy_mps=0.0,
                     rate_hz=10.0, export_limit=False, **kw)


def test_antenna_lever_arm_against_a_hand_computed_case():
    """Antenna 1.0 m ahead of the CG and 0.1 m right; body rate (6, 0, 0.5) rad/s (a spinning rocket with a
    yaw rate). Level, body x north: r = (1.0, 0.1, 0) m and omega x r = (0*0 - 0.5*0.1, 0.5*1.0 - 6*0,
    6*0.1 - 0*1.0) = (-0.05, 0.5, 0.6) m/s, so v_ant = v_cg + (-0.05, 0.5, 0.6) and the antenna sits 1.0 m
    north and 0.1 m east of the CG. Pitched up 90 deg (body x up): r is (0, 0.1, -1.0) m in NED and
    omega x r turns with it: C (-0.05, 0.5, 0.6) = (0.6, 0.5, 0.05) m/s."""
    import pymap3d

    v_cg = np.array([10.0, 0.0, -100.0])
    cases = (
        (np.array([1.0, 0.0, 0.0, 0.0]), np.array([1.0, 0.1, 0.0]), np.array([-0.05, 0.5, 0.6])),
        (np.array([math.sqrt(0.5), 0.0, math.sqrt(0.5), 0.0]), np.array([0.0, 0.1, -1.0]), np.array([0.6, 0.5, 0.05])),
    )
    for q, off_ned, dv_ned in cases:
        traj = make_traj(3, dt_us=100_000, q_body_to_ned=q, v_ned_mps=v_cg, cg_from_nose_m=2.0,
                         omega_body_radps=[6.0, 0.0, 0.5], f_body_mps2=[0.0, 0.0, 0.0], g_ned_mps2=[0.0, 0.0, 0.0])
        r = GpsModel(_exact(position_m=(1.0, 0.1, 0.0)), 3, 0).measure({k: getattr(traj, k) for k in LEVER_COLS})
        np.testing.assert_allclose(r["v_ned_mps"], np.broadcast_to(v_cg + dv_ned, (3, 3)), atol=1e-12)
        ned = pymap3d.geodetic2ned(r["lat_deg"][0], r["lon_deg"][0], r["alt_m"][0], math.degrees(traj.lat_rad[0]),
                                   math.degrees(traj.lon_rad[0]), traj.alt_m[0])
        np.testing.assert_allclose(ned, off_ned, atol=1e-5)
        # the one-epoch path gives the same fix, bit for bit
        m = GpsModel(_exact(position_m=(1.0, 0.1, 0.0)), 3, 0)
        s = m.tick(traj.row(0), int(traj.t_us[0]))
        assert s.lat_deg == r["lat_deg"][0] and s.alt_m == r["alt_m"][0]
        assert np.array_equal(s.v_ned_mps, r["v_ned_mps"][0])
    # no position: the centre of mass, as before
    r0 = GpsModel(_exact(), 3, 0).measure({k: getattr(traj, k) for k in GPS_COLS})
    np.testing.assert_allclose(r0["v_ned_mps"][0], v_cg, atol=1e-12)


def test_receiver_without_a_position_sits_at_the_primary_imu():
    from emulator.sensors.config import default_suite_config, load_sensor_config
    from emulator.sensors.presets import AVIONICS_BAY_M
    from rockethil.config import RawConfig

    assert default_suite_config().gps[0].position_m == AVIONICS_BAY_M
    raw = RawConfig(data={"sensors": {"imu": [{"preset": "icm42688", "position_m": [0.9, 0.02, 0.0]}],
                                      "gps": {"preset": "ublox-m9"}}}, path=None, directory=Path("."))
    assert load_sensor_config(raw).gps[0].position_m == (0.9, 0.02, 0.0)
    raw.data["sensors"]["gps"]["position_m"] = [0.5, 0.0, -0.05]
    assert load_sensor_config(raw).gps[0].position_m == (0.5, 0.0, -0.05)
