"""Launch-rail constraints while the vehicle sits still before ignition.

* zero velocity (a ZUPT): z = v = 0 with sigma `vel_sigma_mps` (the rail holds the vehicle still);
* the surveyed pad position, when given: z = p = p_pad with sigma `pos_sigma_m`. This makes the GPS
  Gauss-Markov error observable (z_gps - p_pad = b_gps), which no filter can do from GPS alone.
Both stop for good at lift-off (detected in `estimator.align.LiftoffDetector`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimator import state as S
from estimator.ekf import Ekf
from estimator.fusion import Counter, Innovation, fuse


@dataclass
class RailParams:
    vel_sigma_mps: float = 0.02
    pos_sigma_m: float = 0.05
    rate_hz: float = 10.0
    gate_prob: float = 0.99999


class RailFusion:
    def __init__(self, pad_n0_m: np.ndarray | None, params: RailParams | None = None):
        self.pad = None if pad_n0_m is None else np.asarray(pad_n0_m, dtype=np.float64)
        self.p = params or RailParams()
        self.vel = Counter()
        self.pos = Counter()
        self.last_t_us: int | None = None

    def due(self, t_us: int) -> bool:
        return self.last_t_us is None or (t_us - self.last_t_us) * 1e-6 >= 1.0 / self.p.rate_hz - 1e-9

    def fuse(self, filt: Ekf, t_us: int) -> list[Innovation]:
        self.last_t_us = t_us
        filt.propagate_covariance()
        out = []
        H = np.zeros((3, S.NE))
        H[:, S.ERROR["vel"].idx] = np.eye(3)
        out.append(fuse(filt, "rail_vel", t_us, np.zeros(3), filt.x[S.NOMINAL["vel"].idx].copy(), H,
                        np.eye(3) * self.p.vel_sigma_mps**2, self.p.gate_prob, self.vel))
        if self.pad is not None:
            H = np.zeros((3, S.NE))
            H[:, S.ERROR["pos"].idx] = np.eye(3)
            out.append(fuse(filt, "pad_pos", t_us, self.pad, filt.x[S.NOMINAL["pos"].idx].copy(), H,
                            np.eye(3) * self.p.pos_sigma_m**2, self.p.gate_prob, self.pos))
        return out
