"""The profile suite `configs/profiles/*.toml`: every profile loads (every table, through its owner's
loader) and flies the whole flight, and each is the flight its header says it is."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rockethil.config import check_config, load_config

PROFILES = Path(__file__).resolve().parents[2] / "configs" / "profiles"
G0 = 9.80665


def _fly(name: str):
    from emulator.sensors.config import load_sensor_config
    from sim.config import load_sim_config
    from sim.simulation import simulate

    raw = load_config(PROFILES / f"{name}.toml")
    check_config(raw)
    traj = simulate(load_sim_config(raw), None)
    return raw, load_sensor_config(raw), traj


def test_the_suite_has_the_four_kinds_of_flight():
    names = sorted(p.stem for p in PROFILES.glob("*.toml"))
    assert {"thesis", "highlat_spin", "hobby_suite", "highg_supersonic"} <= set(names)


@pytest.mark.parametrize("name", sorted(p.stem for p in PROFILES.glob("*.toml")))
def test_profile_loads_and_flies_to_the_ground(name):
    raw, _, traj = _fly(name)
    assert traj.phase[-1] == 5  # LANDED: a whole flight, not a divergence or a time-out
    assert -traj.ned_m[:, 2].min() > 1000.0  # apogee above the pad
    assert raw.data["name"] == f"profile-{name.replace('_', '-')}"


def test_profiles_differ_as_their_headers_say():
    _, _, thesis = _fly("thesis")
    assert 1.1 < thesis.mach.max() < 1.3 and np.abs(thesis.omega_body_radps[:, 0]).max() < 0.1

    raw, _, spin = _fly("highlat_spin")
    launch = raw.data["launch"]
    assert launch["lat_deg"] > 67.0 and launch["elevation_deg"] == 80.0 and launch["azimuth_deg"] == 30.0
    assert 5.0 < np.abs(spin.omega_body_radps[:, 0]).max() < 7.0  # roll spin-up to about 6 rad/s
    assert np.hypot(*raw.data["environment"]["wind_ned_mps"][:2]) == pytest.approx(8.0, abs=0.01)

    _, sensors, _ = _fly("hobby_suite")
    assert [c.preset for c in sensors.imu] == ["icm42688"]
    assert sensors.imu[0].accel.measurement_range == pytest.approx(16 * G0)
    assert [c.preset for c in sensors.mag] == ["lis3mdl"] and [c.preset for c in sensors.baro] == ["bmp388"]
    assert sensors.gps[0].rate_hz == 1.0

    raw, sensors, hg = _fly("highg_supersonic")
    f_g = np.linalg.norm(hg.f_body_mps2, axis=1) / G0
    assert 17.0 < f_g.max() < 19.5 and 2.3 < hg.mach.max() < 2.5
    assert raw.data["launch"]["lat_deg"] < 0  # a negative latitude on every command line that passes it
    # the receiver's "airborne < 4 g" model is exceeded for seconds (the estimator loses the fix)
    from emulator.sensors._util import rotate_body_to_ned

    a = np.linalg.norm(rotate_body_to_ned(hg.q_body_to_ned, hg.f_body_mps2) + hg.g_ned_mps2, axis=1)
    assert sensors.gps[0].max_accel_mps2 == pytest.approx(4 * G0)
    assert np.count_nonzero(a > 4 * G0) * (hg.t_us[1] - hg.t_us[0]) * 1e-6 > 8.0
