"""US Standard Atmosphere 1976: constants, geometric <-> geopotential height, pressure altitude.

The simulator's atmosphere itself is a table sampled from `ambiance` (`sim.atmosphere`); this module
holds what the pieces share: the gas constants and the pressure-altitude relation that the link's
encoder writes into HIL_SENSOR.pressure_alt and the estimator's barometer fusion inverts.

Layers (base geopotential height m, base temperature K, lapse rate K/m, base pressure Pa) of
U.S. Standard Atmosphere 1976 (NOAA-S/T 76-1562), Table 4, below 86 km geometric. Within a layer
(the inverse of the hydrostatic equations 33a/33b):
  L != 0:  H = Hb + Tb / L ((p / pb)^(-L R / g0) - 1)
  L == 0:  H = Hb - R Tb / g0 ln(p / pb)
Geopotential H and geometric h height: H = r0 h / (r0 + h), r0 = 6 356 766 m (eq. 18).
R = 287.05287 J/(kg K) as ICAO 1993 and `ambiance` (which the simulator's table comes from); the
tabulated base pressures are rounded to 7 digits, so above 11 km the result differs from
`ambiance.Atmosphere.from_pressure` by up to 6 cm (tests/earthmodel/test_earthmodel.py).
"""

from __future__ import annotations

import math

from earthmodel._jit import jit

G0_MPS2 = 9.80665  # standard gravity, m/s^2
R_AIR = 287.05287  # specific gas constant of air, J/(kg K) (ICAO 1993; US 1976 R*/M0)
GAMMA_AIR = 1.4  # ratio of specific heats
R0_GEOPOTENTIAL_M = 6356766.0  # US 1976 effective Earth radius for geopotential height
P0_PA = 101325.0  # sea-level standard pressure
#: (base geopotential height m, base temperature K, lapse rate K/m, base pressure Pa)
LAYERS = (
    (0.0, 288.15, -0.0065, 101325.0),
    (11000.0, 216.65, 0.0, 22632.06),
    (20000.0, 216.65, 0.001, 5474.889),
    (32000.0, 228.65, 0.0028, 868.0187),
    (47000.0, 270.65, 0.0, 110.9063),
    (51000.0, 270.65, -0.0028, 66.93887),
    (71000.0, 214.65, -0.002, 3.956420),
)


@jit(inline="always")
def geopotential_m(h_m):
    """Geopotential height (m') of geometric height h_m (m): r0 h / (r0 + h) (US 1976 eq. 18)."""
    return R0_GEOPOTENTIAL_M * h_m / (R0_GEOPOTENTIAL_M + h_m)


@jit(inline="always")
def geometric_m(H_m):
    """Geometric height (m) of geopotential height H_m (m'): r0 H / (r0 - H)."""
    return R0_GEOPOTENTIAL_M * H_m / (R0_GEOPOTENTIAL_M - H_m)


@jit(inline="always")
def layer_at_pressure(p_pa):
    """The `LAYERS` row whose pressure range holds p_pa (the lowest layer at and above sea-level pressure,
    the top layer below the top base pressure)."""
    layer = LAYERS[0]
    for row in LAYERS:
        if p_pa <= row[3]:
            layer = row
    return layer


@jit
def pressure_altitude_geopotential_m(p_pa):
    """Geopotential pressure altitude (m') of static pressure p_pa (Pa > 0): the layer equations
    inverted (module docstring); below the lowest layer's base pressure, the lowest layer's formula,
    above the top layer's base the top layer's."""
    hb, tb, lapse, pb = layer_at_pressure(p_pa)
    if lapse == 0.0:
        return hb - R_AIR * tb / G0_MPS2 * math.log(p_pa / pb)
    return hb + tb / lapse * ((p_pa / pb) ** (-lapse * R_AIR / G0_MPS2) - 1.0)


@jit
def pressure_altitude_m(p_pa):
    """Geometric pressure altitude (m) of static pressure p_pa (Pa > 0) in the US 1976 atmosphere."""
    return geometric_m(pressure_altitude_geopotential_m(p_pa))


@jit
def temperature_at_pressure_k(p_pa):
    """US 1976 temperature (K) at static pressure p_pa (Pa > 0): the layer of `pressure_altitude_m` and
    the temperature at its geopotential height."""
    hb, tb, lapse, pb = layer_at_pressure(p_pa)
    if lapse == 0.0:
        return tb
    return tb + lapse * (pressure_altitude_geopotential_m(p_pa) - hb)


@jit
def pressure_pa(h_m):
    """US 1976 static pressure (Pa) at geometric height h_m (m): the inverse of `pressure_altitude_m`."""
    H = geopotential_m(h_m)
    layer = LAYERS[0]
    for row in LAYERS:
        if H >= row[0]:
            layer = row
    hb, tb, lapse, pb = layer
    if lapse == 0.0:
        return pb * math.exp(-G0_MPS2 * (H - hb) / (R_AIR * tb))
    return pb * ((tb + lapse * (H - hb)) / tb) ** (-G0_MPS2 / (R_AIR * lapse))
