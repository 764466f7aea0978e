"""IMU model: truth cases (rest, free fall, rotation, lever arm, mounting), each error term, saturation,
quantization, white-noise level."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from emulator.sensors._util import G0_MPS2, grid_top

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sensors_truth import META, make_traj  # noqa: E402
from emulator.sensors.imu import ImuConfig, ImuModel, InertialParams
from emulator.sensors.presets import IMU_PRESETS
from emulator.sensors.static import OMEGA_EARTH_RADPS

BIG = 1e6


def clean(**kw) -> ImuConfig:
    """An error-free IMU (huge range, no quantization, no noise), parameters overridable per triad."""
    acc = InertialParams(measurement_range=BIG, **kw.pop("accel", {}))
    gyr = InertialParams(measurement_range=BIG, **kw.pop("gyro", {}))
    kw.setdefault("position_m", (1.0, 0.0, 0.0))  # at the CG of the hand-made truth (1.0 m aft of the nose)
    return ImuConfig(preset="test", accel=acc, gyro=gyr, temperature_resolution_degc=0.0, **kw)


def run(cfg: ImuConfig, traj, seed: int = 1, dt_s: float = 1e-3) -> dict:
    m = ImuModel(cfg, seed, dt_s)
    return m.measure({k: getattr(traj, k) for k in ("t_us", "f_body_mps2", "omega_body_radps",
                                                    "omega_dot_body_radps2", "cg_from_nose_m", "t_static_k")})


def test_rest_on_vertical_rail_reads_g_up_and_earth_rate():
    traj = make_traj(50)
    r = run(clean(), traj)
    g = np.linalg.norm(traj.f_body_mps2[0])
    assert 9.79 < g < 9.81
    np.testing.assert_allclose(r["accel_mps2"], np.tile([g, 0.0, 0.0], (50, 1)), atol=1e-12)
    lat = math.radians(META["launch_lat_deg"])
    # body x up, z north: Earth rate [cos lat, 0, -sin lat] NED -> body [sin lat, 0, cos lat]
    np.testing.assert_allclose(r["gyro_radps"], np.tile(OMEGA_EARTH_RADPS * np.array([math.sin(lat), 0, math.cos(lat)]), (50, 1)),
                               rtol=0, atol=1e-18)
    assert not r["accel_clipped"].any() and not r["gyro_clipped"].any()


def test_free_fall_reads_zero():
    traj = make_traj(10, f_body_mps2=[0.0, 0.0, 0.0], omega_body_radps=[0.0, 0.0, 0.0])
    r = run(clean(), traj)
    assert np.all(r["accel_mps2"] == 0.0) and np.all(r["gyro_radps"] == 0.0)


def test_lever_arm_centripetal_and_tangential():
    # CG 1.0 m aft of the nose, IMU 0.5 m aft of the nose: r = [0.5, 0, 0] (ahead of the CG)
    w, wd = 3.0, 2.0
    traj = make_traj(5, f_body_mps2=[0, 0, 0], omega_body_radps=[0, 0, w], omega_dot_body_radps2=[0, 0, wd],
                     cg_from_nose_m=1.0)
    r = run(clean(position_m=(0.5, 0.0, 0.0)), traj)
    # omega_dot x r = [0, wd*0.5, 0]; omega x (omega x r) = [-w^2*0.5, 0, 0]
    np.testing.assert_allclose(r["accel_mps2"][0], [-w * w * 0.5, wd * 0.5, 0.0], atol=1e-12)
    np.testing.assert_allclose(r["gyro_radps"][0], [0, 0, w], atol=1e-15)


def test_mounting_rotation_yaw_90():
    traj = make_traj(3, f_body_mps2=[1.0, 2.0, 3.0], omega_body_radps=[0.1, 0.2, 0.3])
    r = run(clean(orientation_deg=(0.0, 0.0, 90.0)), traj)
    # sensor x = body y, sensor y = -body x
    np.testing.assert_allclose(r["accel_mps2"][0], [2.0, -1.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(r["gyro_radps"][0], [0.2, -0.1, 0.3], atol=1e-12)


def test_constant_bias_scale_misalignment_exact():
    mis = ((0.0, 1.0, 0.0), (0.0, 0.0, 0.0), (2.0, 0.0, 0.0))
    cfg = clean(accel=dict(constant_bias=(0.1, -0.2, 0.3), scale_factor_pct=(1.0, 0.0, 0.0), misalignment_pct=mis))
    traj = make_traj(2, f_body_mps2=[10.0, 5.0, 0.0], omega_body_radps=[0, 0, 0])
    r = run(cfg, traj)
    expect = np.array([10.0 * 1.01 + 5.0 * 0.01 + 0.1, 5.0 - 0.2, 10.0 * 0.02 + 0.3])
    np.testing.assert_allclose(r["accel_mps2"][0], expect, atol=1e-12)


def test_temperature_bias_and_scale_and_g_sensitivity():
    # ambient 15 degC + 5 self-heating = 20 degC -> dT = -5 K from the 25 degC reference
    cfg = clean(accel=dict(temperature_bias=(0.01, 0.0, 0.0), temperature_scale_factor_pct=(0.0, 0.1, 0.0)),
                gyro=dict(g_sensitivity=(0.0, 0.0, 1e-3)), self_heating_degc=5.0)
    traj = make_traj(2, f_body_mps2=[0.0, 10.0, 9.0], omega_body_radps=[0, 0, 0], t_static_k=288.15)
    r = run(cfg, traj)
    np.testing.assert_allclose(r["temperature_degc"], 20.0, atol=1e-12)
    np.testing.assert_allclose(r["accel_mps2"][0], [0.01 * -5.0, 10.0 * (1 - 0.1 * 5 / 100), 9.0], atol=1e-12)
    np.testing.assert_allclose(r["gyro_radps"][0], [0, 0, 1e-3 * 9.0], atol=1e-15)


def test_saturation_is_exact_and_flagged():
    rng_ = 24 * G0_MPS2
    res = G0_MPS2 / 1365.0
    cfg = ImuConfig(preset="t", accel=InertialParams(measurement_range=rng_, resolution=res),
                    gyro=InertialParams(measurement_range=1.0), temperature_resolution_degc=0.0, position_m=(1.0, 0.0, 0.0))
    traj = make_traj(3, f_body_mps2=[30 * G0_MPS2, -300.0, 1.0], omega_body_radps=[0.5, 2.0, -5.0])
    r = run(cfg, traj)
    top = grid_top(rng_, res)
    assert top == rng_  # 24 g = 32760 LSB of 1/1365 g: on the grid, so a clipped axis reads exactly +-24 g
    assert r["accel_mps2"][0, 0] == top and r["accel_mps2"][0, 1] == -top
    assert r["gyro_radps"][0, 1] == 1.0 and r["gyro_radps"][0, 2] == -1.0 and r["gyro_radps"][0, 0] == 0.5
    assert r["accel_clipped"].all() and r["gyro_clipped"].all()
    traj = make_traj(3, f_body_mps2=[1.0, 2.0, 3.0], omega_body_radps=[0.1, 0.2, 0.3])
    r = run(cfg, traj)
    assert not r["accel_clipped"].any() and not r["gyro_clipped"].any()
    # a range off the grid clips to the last grid point inside it
    cfg = ImuConfig(preset="t", accel=InertialParams(measurement_range=10.05, resolution=0.1),
                    gyro=InertialParams(measurement_range=1.0), temperature_resolution_degc=0.0, position_m=(1.0, 0.0, 0.0))
    r = run(cfg, make_traj(2, f_body_mps2=[50.0, -50.0, 10.04]))
    assert r["accel_mps2"][0, 0] == 0.1 * 100 and r["accel_mps2"][0, 1] == -0.1 * 100 and r["accel_mps2"][0, 2] == 0.1 * 100


def test_quantization_is_exact():
    res = 0.01
    cfg = ImuConfig(preset="t", accel=InertialParams(measurement_range=100.0, resolution=res),
                    gyro=InertialParams(measurement_range=10.0, resolution=1e-3), temperature_resolution_degc=0.0, position_m=(1.0, 0.0, 0.0))
    vals = np.array([1.234, -1.2351, 0.0049])
    traj = make_traj(4, f_body_mps2=vals, omega_body_radps=[0.00149, -0.0016, 0.5])
    r = run(cfg, traj)
    np.testing.assert_array_equal(r["accel_mps2"][0], res * np.floor(vals / res + 0.5))
    np.testing.assert_array_equal(r["gyro_radps"][0], 1e-3 * np.floor(np.array([0.00149, -0.0016, 0.5]) / 1e-3 + 0.5))
    # every reading is on the grid
    k = r["accel_mps2"] / res
    np.testing.assert_allclose(k, np.round(k), atol=1e-9)


def test_white_noise_sigma_is_noise_density_times_sqrt_rate():
    nd_a, nd_g, fs = 2e-3, 3e-4, 1000.0
    cfg = clean(accel=dict(noise_density=nd_a), gyro=dict(noise_density=nd_g))
    n = 200_000
    traj = make_traj(n, f_body_mps2=[0, 0, 0], omega_body_radps=[0, 0, 0])
    r = run(cfg, traj)
    se = 1.0 / math.sqrt(2 * n)  # relative standard error of a sample sigma
    for y, nd in ((r["accel_mps2"], nd_a), (r["gyro_radps"], nd_g)):
        ratio = y.std(axis=0) / (nd * math.sqrt(fs))
        assert np.all(np.abs(ratio - 1) < 5 * se), ratio


def test_turn_on_bias_per_run_from_seed():
    cfg = clean(gyro=dict(turn_on_bias=(0.01, 0.01, 0.01)))
    traj = make_traj(2, omega_body_radps=[0, 0, 0])
    a = run(cfg, traj, seed=5)["gyro_radps"][0]
    b = run(cfg, traj, seed=5)["gyro_radps"][0]
    c = run(cfg, traj, seed=6)["gyro_radps"][0]
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    draws = np.array([run(cfg, traj, seed=s)["gyro_radps"][0] for s in range(400)]).ravel()
    assert abs(draws.std() / 0.01 - 1) < 5 / math.sqrt(2 * draws.size)
    assert abs(draws.mean()) < 5 * 0.01 / math.sqrt(draws.size)


def test_accel_only_part_has_nan_gyro():
    traj = make_traj(5)
    r = run(IMU_PRESETS["adxl375"], traj)
    assert np.isnan(r["gyro_radps"]).all() and np.isfinite(r["accel_mps2"]).all()
    # 49 mg LSB grid
    k = r["accel_mps2"] / (0.049 * G0_MPS2)
    np.testing.assert_allclose(k, np.round(k), atol=1e-9)


@pytest.mark.parametrize("name", sorted(IMU_PRESETS))
def test_presets_at_rest_read_about_one_g(name):
    traj = make_traj(2000)
    r = run(IMU_PRESETS[name], traj)
    cfg = IMU_PRESETS[name]
    dev = r["accel_mps2"].mean(axis=0) - traj.f_body_mps2[0]
    # within 4 sigma of the turn-on offset, plus temperature bias (dT < 10 K), misalignment and one LSB
    tol = 4 * np.asarray(cfg.accel.turn_on_bias) + 10 * np.abs(cfg.accel.temperature_bias) + 0.03 * 9.8 + cfg.accel.resolution + 0.05
    assert np.all(np.abs(dev) < tol), (dev, tol)
    if IMU_PRESETS[name].gyro is not None:
        assert np.linalg.norm(r["gyro_radps"].mean(axis=0)) < 0.1
        assert r["gyro_radps"].std(axis=0).min() > 0  # never perfectly constant (PX4 marks stale sensors)


def test_sensor_temperature_lags_ambient():
    # ambient steps from 25 degC to 5 degC at t = 0; tau = 100 s: after 100 s the sensor is 1/e of the way back
    n = 100_001
    cfg = clean(thermal_tau_s=100.0, self_heating_degc=0.0)
    amb = np.full(n, 278.15)
    amb[0] = 298.15
    traj = make_traj(n, t_static_k=amb)
    temp = run(cfg, traj)["temperature_degc"]
    assert temp[0] == pytest.approx(25.0)
    assert temp[-1] == pytest.approx(5.0 + 20.0 * math.exp(-1.0), abs=1e-3)
    assert np.all(np.diff(temp) <= 0)


def test_unit_calibration_is_drawn_per_run_from_the_spreads():
    """Scale factor, cross-axis terms, temperature coefficients and g-sensitivity of each run's unit: the
    fixed value plus spread x N(0, 1), each term on its own (the cross-axis matrix is not symmetric), a
    new unit per seed; the turn-on draws and the noise do not move when spreads are added."""
    spread = dict(scale_factor_spread_pct=(0.3, 0.3, 0.3), misalignment_spread_pct=((0, 0.5, 0.5), (0.5, 0, 0.5), (0.5, 0.5, 0)),
                  temperature_bias_spread=(2e-3, 2e-3, 2e-3), temperature_scale_factor_spread_pct=(0.01, 0.01, 0.01))
    cfg = clean(accel=dict(turn_on_bias=(0.2, 0.2, 0.2), scale_factor_pct=(1.0, 0.0, 0.0), **spread),
                gyro=dict(g_sensitivity=(1e-4, 0.0, 0.0), g_sensitivity_spread=(2e-4, 2e-4, 2e-4)))
    mis, sf, gs = [], [], []
    for seed in range(300):
        m = ImuModel(cfg, seed, 1e-3)
        p = m.accel.p
        mis.append(np.array(p.misalignment_pct))
        sf.append(p.scale_factor_pct)
        gs.append(m.gyro.p.g_sensitivity)
        assert p.misalignment_spread_pct == ((0.0, 0.0, 0.0),) * 3  # the unit's values, not the part's spread
    mis, sf, gs = np.array(mis), np.array(sf), np.array(gs)
    off = [(i, j) for i in range(3) for j in range(3) if i != j]
    for i, j in off:
        assert abs(mis[:, i, j].std() - 0.5) < 0.06 and abs(mis[:, i, j].mean()) < 0.1
    assert np.all(mis[:, [0, 1, 2], [0, 1, 2]] == 0.0)
    assert abs(np.corrcoef(mis[:, 0, 1], mis[:, 1, 0])[0, 1]) < 0.2  # terms drawn on their own
    assert abs(sf[:, 0].mean() - 1.0) < 0.06 and abs(sf[:, 1].std() - 0.3) < 0.04
    assert abs(gs[:, 0].mean() - 1e-4) < 4e-5 and abs(gs[:, 2].std() - 2e-4) < 3e-5
    # the same seed without spreads: the same turn-on bias, and the same readings where no term differs
    plain = clean(accel=dict(turn_on_bias=(0.2, 0.2, 0.2), scale_factor_pct=(1.0, 0.0, 0.0)),
                  gyro=dict(g_sensitivity=(1e-4, 0.0, 0.0)))
    assert np.array_equal(ImuModel(plain, 7, 1e-3).accel.bias0, ImuModel(cfg, 7, 1e-3).accel.bias0)


def test_presets_give_their_calibration_figures_as_spreads():
    p = IMU_PRESETS["bmi088"]
    assert p.accel.misalignment_pct == ((0.0, 0.0, 0.0),) * 3 and p.accel.misalignment_spread_pct[0][1] == 0.5
    assert p.gyro.g_sensitivity == (0.0, 0.0, 0.0) and p.gyro.g_sensitivity_spread[0] > 0.0
    a, b = ImuModel(p, 1, 1e-3), ImuModel(p, 2, 1e-3)
    assert np.array(a.gyro.p.misalignment_pct)[0, 1] != np.array(b.gyro.p.misalignment_pct)[0, 1]
