"""US Standard Atmosphere 1976 table for the compiled kernel, built once from `ambiance`.

`ambiance` implements the ICAO 1993 standard atmosphere, identical to the US Standard Atmosphere
1976 below 81 km geometric height. It cannot run inside numba, so it is sampled once on a fine grid
of *geopotential* height (`H0_M` .. `H1_M`, step `DH_M`, so that the layer boundaries at 0, 11, 20,
32, 47, 51 and 71 km geopotential fall on grid nodes) and the kernel interpolates
(`sim.kernel.atmosphere`, geometric h -> geopotential H = r0 h / (r0 + h), r0 = 6356766 m,
`earthmodel.atmosphere`):
log-linear for pressure and density (exact in isothermal layers, ~1e-7 in gradient layers), linear for
temperature (exact: T is linear in H within a layer).
tests/sim/test_geodesy_atmosphere.py checks the interpolation against ambiance and textbook values.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from earthmodel.atmosphere import R0_GEOPOTENTIAL_M, geometric_m

H0_M = -2000.0  # lowest geopotential height of the table, m (ambiance's range starts at -5 km)
H1_M = 79000.0  # highest geopotential height, m (~80 km geometric; above it the kernel extrapolates)
DH_M = 10.0  # table step, m
R0_M = R0_GEOPOTENTIAL_M  # US 1976 effective Earth radius for geopotential height


@lru_cache(maxsize=1)
def table() -> tuple[np.ndarray, float, float]:
    """(flat array [ln p (n), ln rho (n), T (n)], first geopotential height m, step m) of US 1976."""
    from ambiance import Atmosphere

    H = np.arange(H0_M, H1_M + 0.5 * DH_M, DH_M)
    h = geometric_m.py_func(H)  # geometric height of each geopotential node
    atm = Atmosphere(h)
    flat = np.concatenate([np.log(atm.pressure), np.log(atm.density), atm.temperature]).astype(float)
    return flat, H0_M, DH_M
