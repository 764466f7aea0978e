"""Aiding-sensor fusion: one module per measurement, all reporting the same `Innovation` record.

Each module separates *control* (is this measurement usable: validity, clipping, timing) from
*fusion* (prediction, Jacobian, innovation, chi-square gate, Joseph update), as PX4 EKF2 does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.stats import chi2

from estimator import ekf as _ekf


@dataclass(slots=True)
class Innovation:
    """The uniform innovation record of one (vector) measurement.

    sensor: 'gps_pos', 'gps_vel', 'baro', 'mag', 'rail_vel', 'pad_pos'; t_us: time of validity;
    observation z (m,), predicted hz (m,), innovation r = z - hz (m,), innovation variance diag(S) (m,),
    nis = r^T S^-1 r, test_ratio = nis / gate (fused only if <= 1), fused flag. Units: the sensor's SI unit.
    """

    sensor: str
    t_us: int
    observation: np.ndarray
    innovation: np.ndarray
    variance: np.ndarray
    nis: float
    test_ratio: float
    fused: bool


class Counter:
    """Fused / rejected counts of one sensor, and the mean NIS of the fused measurements with its degrees
    of freedom (a consistent filter's mean NIS is about the measurement dimension)."""

    __slots__ = ("fused", "rejected", "skipped", "nis_sum", "dof")

    def __init__(self) -> None:
        self.fused = 0
        self.rejected = 0  # failed the innovation gate
        self.skipped = 0  # not usable (invalid, clipped, stale, no delayed state)
        self.nis_sum = 0.0
        self.dof = 0

    def count(self, fused: bool, nis: float, dof: int) -> None:
        """One gated measurement of dimension dof: fused (its NIS summed) or rejected."""
        if fused:
            self.fused += 1
            self.nis_sum += float(nis)
            self.dof = dof
        else:
            self.rejected += 1

    def as_dict(self) -> dict:
        nis = round(self.nis_sum / self.fused, 3) if self.fused else None
        return {"fused": self.fused, "rejected": self.rejected, "skipped": self.skipped, "nis_mean": nis,
                "dof": self.dof}


_GATES: dict[tuple[int, float], float] = {}


def chi2_gate(m: int, prob: float) -> float:
    """Chi-square quantile for m degrees of freedom at probability prob (cached)."""
    key = (m, prob)
    g = _GATES.get(key)
    if g is None:
        g = float(chi2.ppf(prob, m))
        _GATES[key] = g
    return g


@njit(cache=True)
def gate_update(x: np.ndarray, P: np.ndarray, hist: np.ndarray, H: np.ndarray, r: np.ndarray, R: np.ndarray,
                gate: float, force: bool) -> tuple[float, float, bool, np.ndarray]:
    """The fusion step shared by `fuse` and the batched path (`estimator.fastpath`): NIS of innovation r
    (m,) with Jacobian H (m, NE) and noise R (m, m), the test ratio NIS / gate, and the Joseph update of
    x, P (and the history ring) when the ratio is <= 1 (or `force`) and the NIS finite.
    Returns (nis, test ratio, fused, innovation variance diag(S) (m,))."""
    nis, S = _ekf.innovation_stats(P, H, r, R)
    tr = nis / gate
    ok = (tr <= 1.0 or force) and math.isfinite(nis)
    if ok:
        _ekf.update(x, P, H, r, R, hist)
    return nis, tr, ok, np.diag(S).copy()


def fuse(filt: _ekf.Ekf, sensor: str, t_us: int, z: np.ndarray, hz: np.ndarray, H: np.ndarray,
         R: np.ndarray, gate_prob: float, counter: Counter, force: bool = False) -> Innovation:
    """Gate and fuse z (m,) with prediction hz (m,), Jacobian H (m, NE) w.r.t. the error state, noise R (m, m).

    The chi-square gate at probability gate_prob rejects outliers (counted); force=True fuses regardless
    (used for a reset after an outage, where the test ratio is still reported).
    """
    r = np.ascontiguousarray(z - hz, dtype=np.float64)
    H = np.ascontiguousarray(H, dtype=np.float64)
    R = np.ascontiguousarray(R, dtype=np.float64)
    nis, tr, ok, var = gate_update(filt.x, filt.P, filt.hist, H, r, R, chi2_gate(len(r), gate_prob), bool(force))
    counter.count(ok, nis, len(r))
    return Innovation(sensor, t_us, np.asarray(z, dtype=np.float64), r, var, float(nis), float(tr), bool(ok))
