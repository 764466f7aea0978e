"""Magnetometer fusion (3-axis, body frame, microtesla).

Measurement model: z = C(q)^T m(p) + b_m + w, with C(q) = body-to-n0 rotation, b_m the magnetometer bias
state and m(p) the Earth field at the vehicle's n0 position p, in n0 axes:
  m(p) = m_n0 + G p,
m_n0 the Earth-field state (the field at the n0 origin: the World Magnetic Model's plus what the model
misses there) and G = dm/dp (3, 3) the model's gradient at the origin, in n0 axes, which includes the
turn of the local NED axes over the curved Earth (`estimator.initialise`: central differences of the WMM;
zero without the model). Over a sounding-rocket flight the field seen in n0 axes changes by about 0.2 uT
(10 km up and 5 km downrange at 38 N: -179 nT north, -162 nT down), 0.2 deg of attitude for a 48 uT field
if the state had to hold it; the linear model leaves under 1 nT there. With the global attitude error
(C_true = (I + [dtheta]x) C):
  dz/dtheta = C^T [m(p)]x,  dz/dm_n0 = C^T,  dz/dp = C^T G,  dz/db_m = I.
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
    noise_uT: float = 0.0163  # the default suite's (estimator.spec.FilterModel.mag_noise_uT)
    gate_prob: float = 0.9999


#: no field gradient (the field state alone: no World Magnetic Model, or a test)
NO_GRADIENT = np.zeros(9)


@njit(cache=True)
def predict(x: np.ndarray, grad_n0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Predicted body-frame field (3,) uT and its Jacobian H (3, NE) w.r.t. the error state; grad_n0 (9,)
    the field gradient G row-major, uT/m (compiled: the batched path `estimator.fastpath` fuses with it
    too)."""
    c = qdcm(x[S.XQ:S.XQ + 4].copy())
    p = x[S.XP:S.XP + 3]
    mn = np.empty(3)
    for i in range(3):
        mn[i] = x[S.XMN + i] + grad_n0[3 * i] * p[0] + grad_n0[3 * i + 1] * p[1] + grad_n0[3 * i + 2] * p[2]
    hz = mtv3(c, mn) + x[S.XMB:S.XMB + 3]
    sm = skew(mn)
    H = np.zeros((3, S.NE))
    for i in range(3):
        for j in range(3):
            H[i, S.ETH + j] = c[0, i] * sm[0, j] + c[1, i] * sm[1, j] + c[2, i] * sm[2, j]  # (C^T [m]x)_ij
            H[i, S.EMN + j] = c[j, i]
            H[i, S.EP + j] = c[0, i] * grad_n0[j] + c[1, i] * grad_n0[3 + j] + c[2, i] * grad_n0[6 + j]  # (C^T G)_ij
        H[i, S.EMB + i] = 1.0
    return hz, H


class MagFusion:
    def __init__(self, params: MagParams | None = None, grad_n0: np.ndarray | None = None):
        self.p = params or MagParams()
        self.count = Counter()
        #: the field model's gradient G (row-major (9,), uT/m, n0 axes; `predict`)
        self.grad_n0 = NO_GRADIENT.copy() if grad_n0 is None else np.ascontiguousarray(grad_n0, dtype=np.float64).reshape(9)

    def fuse(self, filt: Ekf, t_us: int, mag_uT) -> Innovation:
        filt.propagate_covariance()
        z = np.asarray(mag_uT, dtype=np.float64)
        hz, H = predict(filt.x, self.grad_n0)
        R = np.eye(3) * self.p.noise_uT**2
        return fuse(filt, "mag", t_us, z, hz, H, R, self.p.gate_prob, self.count)
