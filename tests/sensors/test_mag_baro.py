"""Magnetometer (WMM via pygeomag, frames, iron, noise, range) and barometer (standard atmosphere,
range -> invalid, quantization) models."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
from ambiance import Atmosphere
from pygeomag import GeoMag

from emulator.sensors.barometer import BaroConfig, BaroModel
from emulator.sensors.magnetometer import MagConfig, MagModel, WmmField, decimal_year
from emulator.sensors.presets import BARO_PRESETS, MAG_PRESETS

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sensors_truth import META, make_traj  # noqa: E402

MAG_COLS = ("t_us", "lat_rad", "lon_rad", "alt_m", "q_body_to_ned")
BARO_COLS = ("t_us", "p_static_pa", "t_static_k", "rho_kgpm3", "cg_from_nose_m", "q_body_to_ned")


def wmm() -> WmmField:
    return WmmField(META["date"], META["launch_lat_deg"], META["launch_lon_deg"], META["launch_alt_m"])


def mag(cfg: MagConfig, traj, seed=1):
    return MagModel(cfg, seed, 0.01, wmm()).measure({k: getattr(traj, k) for k in MAG_COLS})


def test_wmm_matches_pygeomag_wmm2025_directly():
    f = wmm()
    ref = GeoMag(coefficients_file="wmm/WMM_2025.COF").calculate(
        glat=META["launch_lat_deg"], glon=META["launch_lon_deg"], alt=META["launch_alt_m"] / 1000.0, time=decimal_year(META["date"]))
    np.testing.assert_allclose(f.exact_ned_T(META["launch_lat_deg"], META["launch_lon_deg"], META["launch_alt_m"]),
                               np.array([ref.x, ref.y, ref.z]) * 1e-9, rtol=1e-12)
    assert 40e-6 < math.sqrt(ref.x**2 + ref.y**2 + ref.z**2) * 1e-9 < 60e-6  # mid-latitude field strength


def test_grid_interpolation_error_far_below_noise():
    f = wmm()
    rng = np.random.default_rng(0)
    lat = META["launch_lat_deg"] + rng.uniform(-0.3, 0.3, 60)
    lon = META["launch_lon_deg"] + rng.uniform(-0.3, 0.3, 60)
    alt = rng.uniform(0.0, 40000.0, 60)
    got = f.field_ned_T(lat, lon, alt)
    exact = np.array([f.exact_ned_T(a, b, c) for a, b, c in zip(lat, lon, alt)])
    err = np.abs(got - exact).max()
    assert err < 0.5e-9  # < 0.5 nT, vs 15 nT rms noise of the best preset (RM3100)
    assert err < MAG_PRESETS["rm3100"].noise_rms_T / 30


def test_rest_on_rail_field_in_body_axes():
    traj = make_traj(20)
    cfg = MagConfig(preset="t", range_T=1.0)
    r = mag(cfg, traj)
    b = wmm().exact_ned_T(META["launch_lat_deg"], META["launch_lon_deg"], META["launch_alt_m"])
    # vertical rocket: body x = up, y = east, z = north
    np.testing.assert_allclose(r["field_T"][0], [-b[2], b[1], b[0]], atol=1e-13)


def test_hard_soft_iron_noise_range_resolution():
    traj = make_traj(20000)
    soft = ((1.1, 0.02, 0.0), (0.0, 0.95, 0.0), (0.0, 0.0, 1.0))
    cfg = MagConfig(preset="t", range_T=1.0, hard_iron_T=(1e-6, -2e-6, 3e-6), soft_iron=soft, noise_rms_T=1e-7)
    r = mag(cfg, traj)
    clean = mag(MagConfig(preset="t", range_T=1.0), traj)["field_T"][0]
    expect = np.asarray(soft) @ clean + np.array([1e-6, -2e-6, 3e-6])
    se = 1e-7 / math.sqrt(20000)
    np.testing.assert_allclose(r["field_T"].mean(axis=0), expect, atol=5 * se)
    assert np.all(np.abs(r["field_T"].std(axis=0) / 1e-7 - 1) < 5 / math.sqrt(2 * 20000))
    # range and resolution
    cfg = MagConfig(preset="t", range_T=30e-6, resolution_T=1e-7)
    r = mag(cfg, traj)
    assert r["clipped"].all() and np.abs(r["field_T"]).max() == 30e-6 and r["field_T"][0, 0] == -30e-6
    k = r["field_T"] / 1e-7
    np.testing.assert_allclose(k, np.round(k), atol=1e-6)


def baro(cfg: BaroConfig, traj, seed=1):
    return BaroModel(cfg, seed, 0.02).measure({k: getattr(traj, k) for k in BARO_COLS})


def test_baro_matches_standard_atmosphere_at_rest():
    traj = make_traj(5000)
    atm = Atmosphere(META["launch_alt_m"])
    cfg = BaroConfig(preset="t", p_min_pa=1000.0, p_max_pa=120000.0, noise_rms_pa=1.2)
    r = baro(cfg, traj)
    # sensor at the nose tip (position 0), CG 1.0 m aft, vertical: 1 m above the CG
    p_expect = float(atm.pressure[0]) - float(atm.density[0]) * 9.80665 * 1.0
    assert abs(r["pressure_pa"].mean() - p_expect) < 5 * 1.2 / math.sqrt(5000)
    assert abs(r["pressure_pa"].std() / 1.2 - 1) < 5 / math.sqrt(2 * 5000)
    np.testing.assert_allclose(r["temperature_degc"], float(atm.temperature[0]) - 273.15, atol=0.006)
    assert r["valid"].all()


def test_baro_out_of_range_saturates_invalid_never_extrapolated():
    for name, alt_bad, alt_ok in (("ms5611", 35000.0, 25000.0), ("bmp388", 10000.0, 8000.0)):
        cfg = BARO_PRESETS[name]
        for alt, ok in ((alt_bad, False), (alt_ok, True)):
            atm = Atmosphere(alt)
            traj = make_traj(50, p_static_pa=float(atm.pressure[0]), t_static_k=float(atm.temperature[0]),
                             rho_kgpm3=float(atm.density[0]), alt_m=alt)
            r = baro(cfg, traj)
            assert r["valid"].all() == ok and (~r["valid"]).all() == (not ok), (name, alt)
            if not ok:
                assert np.all(r["pressure_pa"] == cfg.p_min_pa)


def test_baro_quantization_exact():
    traj = make_traj(10, p_static_pa=95000.37)
    cfg = BaroConfig(preset="t", p_min_pa=1000.0, p_max_pa=120000.0, resolution_pa=1.0, position_m=(1.0, 0.0, 0.0))
    r = baro(cfg, traj)
    assert np.all(r["pressure_pa"] == 95000.0)


def test_baro_drift_is_a_random_walk_with_configured_rate():
    k, n, dt = 0.5, 20_000, 0.02  # Pa/sqrt(s), samples, s
    cfg = BaroConfig(preset="t", p_min_pa=1000.0, p_max_pa=120000.0, drift_rw_pa_per_sqrt_s=k)
    traj = make_traj(n, dt_us=20_000)
    r = baro(cfg, traj)
    inc = np.diff(r["pressure_pa"] - r["pressure_true_pa"])
    assert abs(inc.std() / (k * math.sqrt(dt)) - 1) < 5 / math.sqrt(2 * n)


def test_field_anomaly_is_drawn_per_run_with_the_models_error_model():
    """The local field departs from the WMM by a constant NED offset per run: its 1 sigma is the model's
    published error model at the site (pygeomag), the same offset for every magnetometer of the run, a
    new one for another seed; a configured sigma replaces it and zero turns it off."""
    from emulator.sensors.config import SensorSuiteConfig
    from emulator.sensors.suite import SensorSuite

    mcfg = (MAG_PRESETS["rm3100"], MagConfig(**{**MAG_PRESETS["rm3100"].__dict__, "instance": 1}))
    sigma = wmm().error_sigma_ned_T()
    assert np.all((sigma > 50e-9) & (sigma < 300e-9))  # WMM2025: 137, 89, 141 nT
    draws = []
    for seed in range(400):
        s = SensorSuite(SensorSuiteConfig(mag=mcfg), seed, META, 1000)
        mags = [m for _n, kind, m, _p in s.sensors if kind == "mag"]
        assert len(mags) == 2 and np.array_equal(mags[0].anomaly_ned_T, mags[1].anomaly_ned_T)
        draws.append(s.field_anomaly_ned_T)
    draws = np.array(draws)
    assert len({tuple(d) for d in draws}) == len(draws)
    np.testing.assert_allclose(draws.std(axis=0), sigma, rtol=0.12)  # 400 draws: 3.5 % sd of a sigma
    fixed = SensorSuite(SensorSuiteConfig(mag=mcfg, field_anomaly_sigma_ned_uT=(0.5, 0.0, 0.0)), 3, META, 1000)
    assert fixed.field_anomaly_ned_T[1] == 0.0 and fixed.field_anomaly_ned_T[2] == 0.0 and fixed.field_anomaly_ned_T[0] != 0.0
    off = SensorSuite(SensorSuiteConfig(mag=mcfg, field_anomaly_sigma_ned_uT=(0.0, 0.0, 0.0)), 3, META, 1000)
    assert not off.field_anomaly_ned_T.any()


def test_field_anomaly_is_in_the_reading_tick_and_batch_alike():
    traj = make_traj(n=50)
    cfg = MAG_PRESETS["rm3100"]
    a = np.array([1e-7, -2e-7, 3e-7])
    base = MagModel(cfg, 1, 0.01, wmm()).measure({k: getattr(traj, k) for k in MAG_COLS})
    shifted = MagModel(cfg, 1, 0.01, wmm(), a).measure({k: getattr(traj, k) for k in MAG_COLS})
    # the offset is in NED: in the sensor frame it is the rotated offset (the RM3100 preset has no soft iron)
    from emulator.sensors._util import rotate_ned_to_body
    expect = rotate_ned_to_body(traj.q_body_to_ned, np.tile(a, (len(traj.t_us), 1)))
    np.testing.assert_allclose(shifted["field_true_T"] - base["field_true_T"], expect, atol=1e-15)
    tick = MagModel(cfg, 1, 0.01, wmm(), a)
    for i in range(len(traj.t_us)):
        row = type("T", (), {k: getattr(traj, k)[i] for k in MAG_COLS})()
        assert np.array_equal(tick.tick(row, int(traj.t_us[i])).field_T, shifted["field_T"][i])
