"""Barometric altitude fusion.

Pressure -> altitude with the US Standard Atmosphere 1976 (`earthmodel.atmosphere.pressure_altitude_m`:
hydrostatic inverse per layer, then geopotential -> geometric height with r0 = 6 356 766 m). Measurement model:
  z = h(p) + k b_baro + w,   h(p) = ellipsoidal height of the n0 position p, b_baro the baro-bias state
(a pressure offset: the sensor's own and the site's non-standard sea-level pressure, as the height it
makes at the pad), k = rho_pad / rho(z) (`density_ratio`), w white with sigma `noise_m`.
Jacobian: dh/dp = up_n0(p)^T (the local vertical in n0), dz/db_baro = k.

Control: only samples the link marks valid (the emulator sends baro bits only for valid samples);
the first sample after initialisation sets the bias (see `estimator.align`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from earthmodel.atmosphere import pressure_altitude_m, temperature_at_pressure_k
from earthmodel.atmosphere import pressure_pa as pressure_pa_at
from estimator import state as S
from estimator.earth import LocalFrame, n0_height_up
from estimator.ekf import Ekf
from estimator.fusion import Counter, Innovation, fuse

@njit(cache=True)
def density_ratio(h_ref_m: float, pressure_pa: float) -> float:
    """rho(h_ref) / rho(p): the US 1976 air density at the reference height over the density at the
    measured pressure (rho = p / (R T)). A pressure offset b_p reads as the height -b_p / (rho g): this
    ratio times the height it makes at the reference."""
    p_ref = pressure_pa_at(h_ref_m)
    rho_ref = p_ref / temperature_at_pressure_k(p_ref)
    rho = pressure_pa / temperature_at_pressure_k(pressure_pa)
    return rho_ref / rho if rho > 0.0 else 1.0


@njit(cache=True)
def predict(x: np.ndarray, consts: np.ndarray, pressure_pa: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(z (1,) pressure altitude m, predicted z (1,): height of the nominal position + baro bias, H (1, NE));
    consts as `LocalFrame.consts`. Compiled: the batched path `estimator.fastpath` fuses with it too.

    The bias state is a pressure offset expressed as the height it makes at the reference point (the
    origin of n0: the pad), b; at the measured pressure the same offset reads k = rho_ref / rho times
    as much (`density_ratio`): z = h + k b. A constant pressure error (the MS5611's +-1.5 mbar
    absolute accuracy, 4.2 m at sea level) is 2.7 m more at 5 km, which a bias in metres would have to
    walk through while the receiver has no fix."""
    h, up = n0_height_up(x[S.XP:S.XP + 3], consts)
    h_ref, _up0 = n0_height_up(np.zeros(3), consts)
    k = density_ratio(h_ref, pressure_pa)
    z = np.empty(1)
    z[0] = pressure_altitude_m(pressure_pa)
    hz = np.empty(1)
    hz[0] = h + k * x[S.XBB]
    H = np.zeros((1, S.NE))
    for i in range(3):
        H[0, S.EP + i] = up[i]
    H[0, S.EBB] = k
    return z, hz, H


@dataclass
class BaroParams:
    noise_m: float = 1.0
    gate_prob: float = 0.9999


class BaroFusion:
    def __init__(self, frame: LocalFrame, params: BaroParams | None = None):
        self.frame = frame
        self.p = params or BaroParams()
        self.count = Counter()

    def fuse(self, filt: Ekf, t_us: int, pressure_pa: float) -> Innovation | None:
        if not (pressure_pa > 0.0 and math.isfinite(pressure_pa)):
            self.count.skipped += 1
            return None
        filt.propagate_covariance()
        z, hz, H = predict(filt.x, filt.consts, pressure_pa)
        R = np.array([[self.p.noise_m**2]])
        return fuse(filt, "baro", t_us, z, hz, H, R, self.p.gate_prob, self.count)
