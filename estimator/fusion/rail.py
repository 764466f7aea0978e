"""Launch-rail constraints: at rest before ignition, and guided along the rail after it.

* zero velocity (a ZUPT): z = v = 0 with sigma `vel_sigma_mps` (the rail holds the vehicle still);
* the surveyed pad position, when given: z = p = p_pad with sigma `pos_sigma_m`. This makes the GPS
  Gauss-Markov error observable (z_gps - p_pad = b_gps), which no filter can do from GPS alone.
Both stop for good at lift-off (detected in `estimator.align.LiftoffDetector`).

* guided (after lift-off, while the vehicle is still on a rail of known length `rail_length_m`): the
  rail holds the body axis along it, so the velocity has no body-lateral part, z = [C^T v]_y,z = 0
  with sigma `guided_sigma_mps` (button clearance and rail whip) -- the non-holonomic constraint of
  land navigation (Groves 2013, sec. 13.1.2), exact for a rail. Jacobians with the global attitude
  error (C_true = (I + [dtheta]x) C): d(C^T v)/dv = C^T, d(C^T v)/dtheta = C^T [v]x.
  Why: under thrust the accelerometer's cross-axis terms put m_yx f_x, m_zx f_x into the lateral
  reading (0.5 % of an 18 g burn: 0.9 m/s^2), which at rest (1 g) hide in the bias and the launcher
  survey; a receiver that loses its fix under high g leaves nothing else to see them before its fix
  returns. The lateral velocity they build on the rail (m times the exit speed: 0.2 m/s at 45 m/s)
  measures them to a few 1e-4. It stops at 0.9 of the rail length travelled from lift-off (the
  filter's own distance), after `guided_max_s`, or after `guided_max_rejects` gate rejections in a row
  (a wrong rail length: the vehicle has left the rail and turns into the wind).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimator import state as S
from estimator.ekf import Ekf, qdcm, skew
from estimator.fusion import Counter, Innovation, fuse


@dataclass
class RailParams:
    vel_sigma_mps: float = 0.02
    pos_sigma_m: float = 0.05
    rate_hz: float = 10.0
    gate_prob: float = 0.99999
    #: the rail's length (distance the vehicle travels on it), m; None: no guided constraint
    rail_length_m: float | None = None
    guided_sigma_mps: float = 0.05
    guided_rate_hz: float = 100.0
    guided_max_s: float = 3.0
    guided_max_rejects: int = 3


class RailFusion:
    def __init__(self, pad_n0_m: np.ndarray | None, params: RailParams | None = None):
        self.pad = None if pad_n0_m is None else np.asarray(pad_n0_m, dtype=np.float64)
        self.p = params or RailParams()
        self.vel = Counter()
        self.pos = Counter()
        self.guided = Counter()
        self.last_t_us: int | None = None
        self._guide_start: tuple[int, np.ndarray] | None = None  # (t_us, p_n0) at lift-off
        self._guide_done = self.p.rail_length_m is None
        self._guide_last_us: int | None = None
        self._guide_rejects = 0

    def guiding(self) -> bool:
        """Whether the guided constraint may still apply (lift-off not yet followed by the rail exit)."""
        return not self._guide_done

    def stop_guiding(self) -> None:
        self._guide_done = True

    def fuse_guided(self, filt: Ekf, t_us: int) -> list[Innovation]:
        """The guided constraint for an IMU sample at t_us after lift-off (see the module docstring)."""
        if self._guide_done:
            return []
        x = filt.x
        p = x[S.XP:S.XP + 3]
        if self._guide_start is None:
            self._guide_start = (t_us, p.copy())
        t0, p0 = self._guide_start
        if (float(np.linalg.norm(p - p0)) >= 0.9 * self.p.rail_length_m
                or (t_us - t0) * 1e-6 > self.p.guided_max_s):
            self._guide_done = True
            return []
        if self._guide_last_us is not None and (t_us - self._guide_last_us) * 1e-6 < 1.0 / self.p.guided_rate_hz - 1e-9:
            return []
        self._guide_last_us = t_us
        filt.propagate_covariance()
        c = qdcm(x[S.XQ:S.XQ + 4].copy())
        v = x[S.XV:S.XV + 3].copy()
        ct = c.T
        hv = ct @ v
        hth = ct @ skew(v)
        H = np.zeros((2, S.NE))
        H[:, S.EV:S.EV + 3] = ct[1:3]
        H[:, S.ETH:S.ETH + 3] = hth[1:3]
        inn = fuse(filt, "rail_guided", t_us, np.zeros(2), hv[1:3], H, np.eye(2) * self.p.guided_sigma_mps**2,
                   self.p.gate_prob, self.guided)
        self._guide_rejects = 0 if inn.fused else self._guide_rejects + 1
        if self._guide_rejects >= self.p.guided_max_rejects:
            self._guide_done = True
        return [inn]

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
