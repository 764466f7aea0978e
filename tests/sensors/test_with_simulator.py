"""The sensors on the real simulator's thesis flight: rest on the rail, WMM, atmosphere, GPS outage, CLI."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from ambiance import Atmosphere

from emulator.sensors._util import G0_MPS2, rotate_body_to_ned, rotate_ned_to_body
from emulator.sensors.config import SensorSuiteConfig, default_suite_config
from emulator.sensors.imu import ImuConfig, InertialParams
from emulator.sensors.magnetometer import MagConfig
from emulator.sensors.barometer import BaroConfig
from emulator.sensors.presets import GPS_PRESETS
from emulator.sensors.suite import SensorSuite


@pytest.fixture(scope="module")
def flight():
    from rockethil.config import load_config
    from sim.config import load_sim_config
    from sim.simulation import simulate

    return simulate(load_sim_config(load_config(None)))


def test_rest_on_rail_with_real_truth(flight):
    rail = flight.slice(slice(0, int(9.0e3)))  # 9 s of the 10 s wait on the rail (1 ms ticks)
    assert np.all(rail.phase == 0)
    clean = SensorSuiteConfig(
        imu=(ImuConfig(preset="t", accel=InertialParams(measurement_range=1e3), gyro=InertialParams(measurement_range=1e3),
                       temperature_resolution_degc=0.0, position_m=(float(rail.cg_from_nose_m[0]), 0.0, 0.0)),),
        mag=(MagConfig(preset="t", range_T=1.0, noise_rms_T=15e-9),),
        baro=(BaroConfig(preset="t", p_min_pa=1e3, p_max_pa=1.2e5, noise_rms_pa=1.2, position_m=(float(rail.cg_from_nose_m[0]), 0, 0)),),
        field_anomaly_sigma_ned_uT=(0.0, 0.0, 0.0),  # the model's field exactly
    )
    r = SensorSuite(clean, 4, flight.meta, int(flight.meta["dt_us"])).batch(rail)
    acc = r["imu0"]["accel_mps2"]
    # g pointing up: on an 87 deg rail, body x is 3 deg off vertical
    el = math.radians(flight.meta["rail_elevation_deg"])
    assert abs(np.linalg.norm(acc[0]) - 9.80) < 0.02
    assert abs(acc[0, 0] - np.linalg.norm(acc[0]) * math.sin(el)) < 1e-6
    w = np.linalg.norm(r["imu0"]["gyro_radps"][0])
    assert abs(w - 7.292115e-5) < 1e-9  # Earth rate
    # magnetometer vs WMM at the pad, within the noise
    suite = SensorSuite(clean, 4, flight.meta, 1000)
    b_ned = suite.wmm.exact_ned_T(flight.meta["launch_lat_deg"], flight.meta["launch_lon_deg"], float(rail.alt_m[0]))
    b_body = rotate_ned_to_body(rail.q_body_to_ned[:1], b_ned[None])[0]
    n = len(r["mag0"]["t_us"])
    assert np.all(np.abs(r["mag0"]["field_T"].mean(axis=0) - b_body) < 5 * 15e-9 / math.sqrt(n))
    # barometer vs the standard atmosphere at the launch height
    atm = Atmosphere(float(rail.alt_m[0]))
    nb = len(r["baro0"]["t_us"])
    assert abs(r["baro0"]["pressure_pa"].mean() - float(atm.pressure[0])) < 5 * 1.2 / math.sqrt(nb) + 0.05


def test_default_suite_flies_the_thesis_flight(flight):
    r = SensorSuite(default_suite_config(), 1, flight.meta, int(flight.meta["dt_us"])).batch(flight)
    acc = r["imu0"]["accel_mps2"]
    assert np.isfinite(acc).all() and len(acc) == len(flight)
    i_burn = np.searchsorted(flight.t_us, 20_000_000)
    assert acc[i_burn, 0] > 15.0  # thrusting: specific force along the axis
    assert r["baro0"]["valid"].all()  # apogee ~8 km: inside the MS5611 range
    assert np.all(r["gps0"]["fix_type"] == 3)  # < 4 g, < 500 m/s, < 18 km: the M9 keeps its fix


def test_gps_drops_fix_during_boost_and_recovers(flight):
    # a receiver with a 2 g dynamic limit loses its fix during the ~2.9 g boost
    gps = replace(GPS_PRESETS["ublox-m9"], max_accel_mps2=2 * G0_MPS2, reacquisition_s=2.0)
    r = SensorSuite(SensorSuiteConfig(gps=(gps,)), 1, flight.meta, 1000).batch(flight)
    t = r["gps0"]["t_us"] * 1e-6
    fix = r["gps0"]["fix_type"]
    rows = np.searchsorted(flight.t_us, r["gps0"]["t_us"])
    a_kin = np.linalg.norm(rotate_body_to_ned(flight.q_body_to_ned[rows], flight.f_body_mps2[rows])
                           + flight.g_ned_mps2[rows], axis=1)
    assert np.all(fix[a_kin > 2 * G0_MPS2] == 0)  # no fix while the dynamic limit is exceeded
    lost = t[fix == 0]
    assert len(lost) > 0 and lost.min() > 9.9 and np.all(fix[t < 10.0] == 3)
    assert np.all(fix[t > lost.max() + 0.05] == 3) and lost.max() < t.max()  # reacquired after the outage


def test_cli_static_and_flight(tmp_path):
    from rockethil.cli import main

    out = tmp_path / "rest.npz"
    assert main(["sensors", "--static", "--duration", "5", "--seed", "2", "--out", str(out)]) == 0
    d = np.load(out)
    assert d["imu0/accel_mps2"].shape == (5001, 3) and d["gps0/t_deliver_us"][0] == 100_000
    assert abs(np.linalg.norm(d["imu0/accel_mps2"].mean(axis=0)) - 9.8) < 0.6
    out2 = tmp_path / "flight"
    assert main(["sensors", "--duration", "20", "--out", str(out2)]) == 0
    d = np.load(str(out2) + ".npz")
    assert d["imu0/t_us"][-1] == 20_000_000 and d["baro0/valid"].all()
    assert main(["sensors", "--duration", "-1", "--out", str(out2)]) == 2


def test_tick_equals_batch_on_real_flight_through_ignition(flight):
    part = flight.slice(slice(9500, 12500))  # 9.5 s .. 12.5 s: rail wait, ignition, rail exit
    cfg = default_suite_config()
    b = SensorSuite(cfg, 5, flight.meta, 1000).batch(part)
    suite = SensorSuite(cfg, 5, flight.meta, 1000)
    acc, gps_lat = [], []
    for i in range(len(part)):
        for s in suite.step(part.row(i)):
            if type(s).__name__ == "ImuSample" and s.instance == 0:
                acc.append(s.accel_mps2)
            elif type(s).__name__ == "GpsSample":
                gps_lat.append(s.lat_deg)
    np.testing.assert_array_equal(np.array(acc), b["imu0"]["accel_mps2"])
    np.testing.assert_array_equal(np.array(gps_lat), b["gps0"]["lat_deg"])
    assert b["imu0"]["accel_mps2"][-1, 0] > 15.0  # thrust is on
