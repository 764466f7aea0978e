"""Magnetometer fusion (3-axis, body frame, microtesla).

Measurement model: z = C(q)^T m_n0 + b_m + w, with C(q) = body-to-n0 rotation, m_n0 the Earth-field
state and b_m the magnetometer bias state. With the global attitude error (C_true = (I + [dtheta]x) C):
  dz/dtheta = C^T [m_n0]x,  dz/dm_n0 = C^T,  dz/db_m = I.
(insfilterMARG fuses the same three-vector; Sola sec. 7.2 for the attitude-error Jacobian.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimator import state as S
from estimator.ekf import Ekf, qdcm, skew
from estimator.fusion import Counter, Innovation, fuse


@dataclass
class MagParams:
    noise_uT: float = 0.2
    gate_prob: float = 0.9999


def predict(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Predicted body-frame field (3,) uT and its Jacobian H (3, NE) w.r.t. the error state."""
    c = qdcm(x[S.NOMINAL["q"].idx].copy())
    mn = x[S.NOMINAL["mag_earth"].idx]
    hz = c.T @ mn + x[S.NOMINAL["mag_bias"].idx]
    H = np.zeros((3, S.NE))
    H[:, S.ERROR["theta"].idx] = c.T @ skew(mn)
    H[:, S.ERROR["mag_earth"].idx] = c.T
    H[:, S.ERROR["mag_bias"].idx] = np.eye(3)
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
