"""earthmodel.wmm: one loaded World Magnetic Model per coefficient set, chosen by the flight's year, for
the emulator and the estimator alike."""

import datetime as dt

import numpy as np
import pytest
from pygeomag import GeoMag

from earthmodel import wmm
from estimator.initialise import wmm_field


def _unix_us(year: int, month: int, day: int) -> int:
    return int(dt.datetime(year, month, day, tzinfo=dt.timezone.utc).timestamp() * 1e6)


def test_one_loaded_model_per_coefficient_set():
    assert wmm.model(2026) is wmm.model(2026)
    assert wmm.model(2022) is not wmm.model(2026)
    assert wmm.model(2022).model != wmm.model(2026).model  # WMM-2020 against WMM-2025
    with pytest.raises(ValueError):
        wmm.model(2035)


def test_estimator_uses_the_coefficients_of_the_flights_year():
    """A 2022 flight: the estimator's field is WMM2020's (what the emulator draws its truth from), not
    WMM2025 carried back three years (which differs here by tens of nT)."""
    lat, lon, alt_m = 39.0, -8.0, 100.0
    year = 2022 + (dt.date(2022, 3, 1) - dt.date(2022, 1, 1)).days / 365
    _decl, field_uT = wmm_field(lat, lon, alt_m, _unix_us(2022, 3, 1))
    want = GeoMag(base_year=2022).calculate(lat, lon, alt_m / 1000, year, allow_date_outside_lifespan=True)
    newest = GeoMag().calculate(lat, lon, alt_m / 1000, year, allow_date_outside_lifespan=True)
    assert np.allclose(field_uT, np.array([want.x, want.y, want.z]) * 1e-3, rtol=0, atol=1e-9)
    assert np.max(np.abs(field_uT - np.array([newest.x, newest.y, newest.z]) * 1e-3)) > 0.01


def test_a_year_without_coefficients_falls_back_to_the_newest_set():
    _decl, field_uT = wmm_field(39.0, -8.0, 100.0, _unix_us(2031, 6, 1))
    assert field_uT is not None and 20.0 < np.linalg.norm(field_uT) < 70.0
