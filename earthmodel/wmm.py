"""The World Magnetic Model (pygeomag) shared by the sensor emulator and the estimator.

`model(year)` is pygeomag's `GeoMag` for the coefficient set of that year (WMM2010 ... WMM2025), one per
process: pygeomag reads and normalises its coefficient file on an instance's first `calculate` (about a
millisecond), and its `calculate` keeps no state between calls, so one loaded instance answers every call.
pygeomag is imported when first asked for.
"""

from __future__ import annotations

import functools


@functools.cache
def model(year: int | None = None):
    """pygeomag `GeoMag` with the coefficients for calendar `year` (None: the newest shipped set).
    Raises ValueError for a year no shipped set covers (pygeomag ships 2010-2029)."""
    from pygeomag import GeoMag

    gm = GeoMag() if year is None else GeoMag(base_year=int(year))
    gm.life_span  # reads the coefficients now (ValueError for a year without a set)
    return gm
