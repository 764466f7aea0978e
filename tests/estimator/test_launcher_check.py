"""The launcher check at the rail alignment (`estimator.initialise`): the surveyed launcher is refused only
when the accelerometer's view of down cannot be explained by the accelerometer bias prior and the survey
(a Rayleigh gate at a 1e-6 false refusal), so a sensor with a large but possible bias keeps the survey."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
BAY = [1.2, 0.0, 0.0]


def _fly(accel_bias_z_mps2: float, launcher_error_deg=(0.0, 0.0, 0.0)):
    from rockethil.config import load_config
    from rockethil.offline import run_flight

    sensors = {"imu": [{"preset": "bmi088", "rate_hz": 1000.0, "position_m": BAY,
                        "accel": {"constant_bias": [0.0, 0.0, accel_bias_z_mps2]}},
                       {"preset": "adxl375", "rate_hz": 1000.0, "position_m": BAY}]}
    survey = {"pad_error_ned_m": [0.0, 0.0, 0.0], "launcher_error_deg": list(launcher_error_deg)}
    raw = load_config(ROOT / "configs" / "profiles" / "thesis.toml",
                      overrides={"simulation": {"t_end_s": 11.0}, "sensors": sensors, "launch": {"survey": survey}})
    summary, _truth = run_flight(raw, 0)
    return summary


def test_a_four_sigma_accelerometer_bias_keeps_the_surveyed_launcher():
    """GIVEN a BMI088 whose z axis (horizontal on the 89 deg rail) reads 71 mg off (3.6 sigma of its 20 mg
    turn-on offset: the accelerometer's down is 4-5 deg from the launcher's) and a right survey WHEN the
    filter aligns on the rail THEN the launcher is used (a 3-sigma gate refused it and levelled the
    accelerometer: 4-5 deg of tilt error) and the tilt error stays at the survey's size."""
    s = _fly(0.7)
    lc = s["launcher_check"]
    assert 4.0 < lc["tilt_difference_deg"] < lc["limit_deg"] and lc["used"], lc
    assert s["alignment"] == "launcher"
    assert s["tilt_max_deg"] < 0.3


def test_a_launcher_seven_degrees_off_is_still_refused():
    """GIVEN a survey that gives the rail 7 deg lower than it is (another rail, a typo) WHEN the filter
    aligns THEN the check refuses it, levels the accelerometer and the tilt error is not 7 deg."""
    s = _fly(0.0, (-7.0, 0.0, 0.0))
    lc = s["launcher_check"]
    assert not lc["used"] and lc["tilt_difference_deg"] > lc["limit_deg"], lc
    assert s["alignment"] == "static"
    assert s["tilt_max_deg"] < 2.0
