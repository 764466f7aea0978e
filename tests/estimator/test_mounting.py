"""Sensor mounting (`estimator.mounting`): HIL_SENSOR carries each part's readings in its own axes, and the
estimator turns them into body axes with the configuration's `orientation_deg`, the same way on both of its
paths; a flight with the IMU rolled 90 deg and the magnetometer turned stays consistent."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from emulator.sensors._util import dcm_body_to_sensor
from estimator import mounting

ROOT = Path(__file__).resolve().parents[2]


def test_body_from_sensor_inverts_the_emulators_mounting():
    rng = np.random.default_rng(5)
    for _ in range(20):
        o = rng.uniform(-180.0, 180.0, 3)
        c = mounting.body_from_sensor(o)
        assert np.allclose(c @ dcm_body_to_sensor(o), np.eye(3), atol=1e-12)
    assert mounting.body_from_sensor((0.0, 0.0, 0.0)) is None
    c = mounting.body_from_sensor((90.0, 0.0, 0.0))
    assert np.array_equal(np.abs(c), [[1, 0, 0], [0, 0, 1], [0, 1, 0]])  # exact zeros at right angles


def test_one_reading_and_columns_turn_to_the_same_bits():
    rng = np.random.default_rng(6)
    c = mounting.body_from_sensor((12.5, -31.0, 77.0))
    rows = rng.normal(0.0, 30.0, (50, 7))
    want = np.array([mounting.turn(c, r[2:5]) for r in rows])
    mounting.turn_columns(c, rows, 2)
    assert np.array_equal(rows[:, 2:5], want)


def _flight(orientations: bool):
    from rockethil.config import load_config
    from rockethil.offline import run_flight

    imu = {"preset": "bmi088", "rate_hz": 1000.0, "position_m": [1.2, 0.0, 0.0]}
    mag = {"preset": "rm3100", "rate_hz": 100.0}
    if orientations:
        imu["orientation_deg"] = [90.0, 0.0, 0.0]
        mag["orientation_deg"] = [180.0, 0.0, 90.0]
    over = {"sensors": {"imu": [imu], "mag": [mag]}, "simulation": {"t_end_s": 60.0}}
    return run_flight(load_config(ROOT / "rockethil" / "configs" / "thesis.toml", overrides=over), 0)


def test_a_turned_imu_and_magnetometer_fly_as_the_straight_ones():
    """GIVEN the IMU rolled 90 deg on its board and the magnetometer turned 180/90 deg THEN the filter is
    as accurate and consistent as with both along the body axes (readings taken as body axes: 42 deg of
    tilt, 108 deg of heading, NEES 1e5)."""
    turned, _ = _flight(True)
    straight, _ = _flight(False)
    assert turned["tilt_rms_deg"] < 0.5 and turned["heading_rms_deg"] < 0.5
    assert turned["nees_mean"] < 15.0 and turned["outside3_max"] <= 0.03
    assert abs(turned["position_rms_m"] - straight["position_rms_m"]) < 0.2
    assert not turned["sensor_model"]["notes"]


def test_turned_parts_give_the_same_results_datagram_by_datagram(monkeypatch):
    import json

    from estimator.pipeline import Estimator

    batched, _ = _flight(True)
    monkeypatch.setattr(Estimator, "feed_many", lambda self, datagrams: [self.feed(d) for d in datagrams] and None)
    single, _ = _flight(True)
    assert json.dumps(batched, sort_keys=True, default=str) == json.dumps(single, sort_keys=True, default=str)


def test_a_part_at_an_odd_angle_is_named_in_the_notes():
    from emulator.sensors.config import load_sensor_config
    from estimator.spec import filter_model
    from rockethil.config import load_config

    raw = load_config(ROOT / "rockethil" / "configs" / "thesis.toml", overrides={"sensors": {"imu": [
        {"preset": "bmi088", "rate_hz": 1000.0, "orientation_deg": [0.0, 0.0, 45.0]}]}})
    m = filter_model(load_sensor_config(raw))
    assert m.imu_orientations_deg == {0: (0.0, 0.0, 45.0)}
    assert any("orientation_deg [0.0, 0.0, 45.0]" in n for n in m.notes)
