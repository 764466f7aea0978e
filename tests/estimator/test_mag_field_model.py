"""The filter's Earth field along the trajectory: the World Magnetic Model's gradient in n0 axes."""

from __future__ import annotations

import numpy as np

from estimator.earth import LocalFrame
from estimator.initialise import field_gradient_n0, wmm_field

UTC_2026_US = 1_781_000_000 * 1_000_000  # mid 2026


def _field_n0(frame: LocalFrame, p_n0) -> np.ndarray:
    lat, lon, h = frame.n0_to_geodetic(np.asarray(p_n0, dtype=np.float64))
    _d, b_ned = wmm_field(lat, lon, h, UTC_2026_US)
    return frame.c_ned_n0(lat, lon).T @ b_ned


def test_linear_field_model_follows_the_wmm_over_a_flight():
    """At 10.5 km up and 5 km downrange the field in n0 axes has moved by more than 0.2 uT; the origin's
    field plus the gradient times the position is within 5 nT of the model up to 20 km (the filter's field
    state alone would be 0.2 uT, 0.25 deg of attitude, off)."""
    for lat, lon, alt in ((38.6, 33.4, 930.0), (67.9, 21.1, 330.0), (-33.9, 151.2, 20.0)):
        fr = LocalFrame(lat, lon, alt)
        m0 = _field_n0(fr, np.zeros(3))
        G = field_gradient_n0(fr, UTC_2026_US)
        for p in ([5000.0, 0.0, -10500.0], [-3000.0, 4000.0, -20000.0], [0.0, 0.0, 500.0]):
            p = np.array(p)
            true = _field_n0(fr, p)
            lin = m0 + G @ p
            assert np.abs(lin - true).max() < 5e-3, (lat, p, lin - true)
        far = np.array([5000.0, 0.0, -10500.0])
        assert np.abs(_field_n0(fr, far) - m0).max() > 0.1  # what a constant field would miss


def test_frame_turn_is_part_of_the_gradient():
    """Moving north by d turns the local NED axes by d / R about east (local north dips to [1, 0, d/R] in
    n0, local down to [-d/R, 0, 1]): the n0-axis field changes by (d / R) [-B_down, 0, B_north] beyond the
    change of the NED components themselves; the gradient carries that."""
    fr = LocalFrame(38.6, 33.4, 930.0)
    G = field_gradient_n0(fr, UTC_2026_US)
    _d, b = wmm_field(38.6, 33.4, 930.0, UTC_2026_US)
    lat1, lon1, h1 = fr.n0_to_geodetic(np.array([1000.0, 0.0, 0.0]))
    _d, b1 = wmm_field(lat1, lon1, h1, UTC_2026_US)
    ned_only = (b1 - b) / 1000.0  # the NED components' own change per metre north
    turn = G[:, 0] - ned_only
    r = 6.37e6
    assert abs(turn[0] + b[2] / r) < 0.05 * abs(b[2] / r)
    assert abs(turn[2] - b[0] / r) < 0.05 * abs(b[0] / r)


def test_field_prior_is_the_models_error_model_or_the_configured_sigma(tmp_path):
    """The filter's field prior: the configured `field_anomaly_sigma_ned_uT` when the specification has it
    (the sigma the emulator draws each run's anomaly with), else the model's published error model."""
    from pygeomag import GeoMag

    from estimator.initialise import wmm_error_sigma_uT
    from estimator.spec import filter_model, load_sensor_spec

    sig = wmm_error_sigma_uT(38.6, 33.4, 930.0, UTC_2026_US)
    u = GeoMag().calculate(38.6, 33.4, 0.93, 2026.45, allow_date_outside_lifespan=True).calculate_uncertainty()
    np.testing.assert_allclose(sig, np.array([u.x, u.y, u.z]) * 1e-3)
    f = tmp_path / "s.toml"
    f.write_text("[sensors]\nfield_anomaly_sigma_ned_uT = [0.2, 0.1, 0.3]\n")
    assert filter_model(load_sensor_spec(str(f))).mag_field_sigma_ned_uT == (0.2, 0.1, 0.3)
    f.write_text("[sensors]\nprofile = \"default\"\n")
    assert filter_model(load_sensor_spec(str(f))).mag_field_sigma_ned_uT is None
