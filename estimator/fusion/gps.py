"""GPS position and velocity fusion with latency and a Gauss-Markov position error.

Measurement model (n0 frame, metres / m/s):
  z_pos = p(t_v) + b_gps + w_pos,      w_pos white (receiver noise, quantisation)
  z_vel = v(t_v) + w_vel
where t_v is the fix's time of validity (HIL_GPS.time_usec) and b_gps the correlated error state
(first-order Gauss-Markov, propagated in `estimator.ekf`).

Latency: the prediction uses the nominal state at t_v from the history ring; the error state at t_v is
related to the current one by dp(t_v) ~ dp(t) - dv(t) (t - t_v), so H_pos = [I on pos, -(t - t_v) I on
vel, I on gps_bias]. This is the "delayed measurement with a forward-extrapolated Jacobian" approach
(Larsen et al. 1998, simplified; PX4 EKF2 instead runs the filter on a delayed horizon).

Control: a fix is used only with fix_type >= 3; its velocity only if present and not clipped (HIL_GPS
int16 at +-32767) -- GPS_INPUT velocity (float) is preferred. After an outage longer than
`reset_after_s`, the first fix is fused without the gate (the position uncertainty has grown, but a
nonlinear drift may still exceed the linear gate), as EKF2 resets to GPS after a timeout.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimator import state as S
from estimator.decode import GpsFix
from estimator.earth import LocalFrame
from estimator.ekf import Ekf
from estimator.fusion import Counter, Innovation, fuse


@dataclass
class GpsParams:
    pos_white_m: float = 0.3  # white part of the position noise (1 sigma per axis)
    vel_noise_mps: float = 0.1  # default when the fix carries no speed accuracy
    vel_noise_floor_mps: float = 0.05
    gate_prob: float = 0.9999
    reset_after_s: float = 3.0
    max_delay_s: float = 1.0


class GpsFusion:
    """Fuses GpsFix objects into an Ekf; keeps counters and the last fused time."""

    def __init__(self, frame: LocalFrame, params: GpsParams | None = None):
        self.frame = frame
        self.p = params or GpsParams()
        self.pos = Counter()
        self.vel = Counter()
        self.last_fused_t_us: int | None = None

    def fuse(self, filt: Ekf, fix: GpsFix, t_now_us: int) -> list[Innovation]:
        """Fuse one fix whose time of validity fix.t_us <= t_now_us (the current filter time)."""
        out: list[Innovation] = []
        if fix.fix_type < 3:
            self.pos.skipped += 1
            self.vel.skipped += 1
            return out
        delay_s = (t_now_us - fix.t_us) * 1e-6
        hist = filt.history(fix.t_us) if 0.0 <= delay_s <= self.p.max_delay_s else None
        if hist is None:
            self.pos.skipped += 1
            self.vel.skipped += 1
            return out
        filt.propagate_covariance()
        outage = self.last_fused_t_us is None or (fix.t_us - self.last_fused_t_us) * 1e-6 > self.p.reset_after_s
        # position
        z = self.frame.geodetic_to_n0(fix.lat_deg, fix.lon_deg, fix.alt_m)
        hz = hist[0:3] + filt.x[S.NOMINAL["gps_bias"].idx]
        H = np.zeros((3, S.NE))
        H[:, S.ERROR["pos"].idx] = np.eye(3)
        H[:, S.ERROR["vel"].idx] = -delay_s * np.eye(3)
        H[:, S.ERROR["gps_bias"].idx] = np.eye(3)
        R = np.eye(3) * self.p.pos_white_m**2
        inn = fuse(filt, "gps_pos", fix.t_us, z, hz, H, R, self.p.gate_prob, self.pos, force=outage)
        out.append(inn)
        if inn.fused:
            self.last_fused_t_us = fix.t_us
        # velocity
        if fix.v_ned_mps is None:
            self.vel.skipped += 1
            return out
        c = self.frame.c_ned_n0(fix.lat_deg, fix.lon_deg)
        zv = c.T @ np.asarray(fix.v_ned_mps)
        hist = filt.history(fix.t_us)  # the history ring carries the position update's correction
        hzv = hist[3:6]
        Hv = np.zeros((3, S.NE))
        Hv[:, S.ERROR["vel"].idx] = np.eye(3)
        sv = max(fix.sacc_mps if fix.sacc_mps else self.p.vel_noise_mps, self.p.vel_noise_floor_mps)
        out.append(fuse(filt, "gps_vel", fix.t_us, zv, hzv, Hv, np.eye(3) * sv**2, self.p.gate_prob, self.vel,
                        force=outage))
        return out
