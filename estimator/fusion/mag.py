"""Magnetometer fusion (3-axis, body frame, microtesla).

Measurement model: z = C(q)^T m_n0 + b_m + w, with C(q) = body-to-n0 rotation, m_n0 the Earth-field
state and b_m the magnetometer bias state. With the global attitude error (C_true = (I + [dtheta]x) C):
  dz/dtheta = C^T [m_n0]x,  dz/dm_n0 = C^T,  dz/db_m = I.
(insfilterMARG fuses the same three-vector; Sola sec. 7.2 for the attitude-error Jacobian.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from estimator import state as S
from estimator.ekf import Ekf, mtv3, qdcm, skew
from estimator.fusion import Counter, Innovation, fuse


@dataclass
class MagParams:
    noise_uT: float = 0.034  # the default suite's (estimator.spec.FilterModel.mag_noise_uT)
    gate_prob: float = 0.9999


@njit(cache=True)
def predict(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Predicted body-frame field (3,) uT and its Jacobian H (3, NE) w.r.t. the error state (compiled: the
    batched path `estimator.fastpath` fuses with it too)."""
    c = qdcm(x[S.XQ:S.XQ + 4].copy())
    mn = x[S.XMN:S.XMN + 3]
    hz = mtv3(c, mn) + x[S.XMB:S.XMB + 3]
    sm = skew(mn)
    H = np.zeros((3, S.NE))
    for i in range(3):
        for j in range(3):
            H[i, S.ETH + j] = c[0, i] * sm[0, j] + c[1, i] * sm[1, j] + c[2, i] * sm[2, j]  # (C^T [m]x)_ij
            H[i, S.EMN + j] = c[j, i]
        H[i, S.EMB + i] = 1.0
    return hz, H


class MagFusion:
    def __init__(self, params: MagParams | None = None):
        self.p = params or MagParams()
        self.count = Counter()

    def fuse(self, filt: Ekf, t_us: int, mag_uT) -> Innovation:
        filt.propagate_covariance()
        z = np.asarray(mag_uT, dtype=np.float64)
        hz, H = predict(filt.x)
        R = np.eye(3) * self.p.noise_uT**2
        return fuse(filt, "mag", t_us, z, hz, H, R, self.p.gate_prob, self.count)
