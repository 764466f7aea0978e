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
`reset_after_s` (no usable fix *received*: fixes that arrive and fail the gate are not an outage), the
first fix is fused without the gate (the position uncertainty has grown, but a nonlinear drift may still
exceed the linear gate), as EKF2 resets to GPS after a timeout. A receiver that keeps reporting a
position the filter rejects (a jump, a spoofer) therefore stays rejected, and the integrity monitor
flags it.

Integrity monitor (`IntegrityMonitor`), two tests on every fix, either raising the flag:
- innovation: the mean position NIS over the last `window` fixes, each clipped at the gate (so one
  outlier, already rejected, cannot raise the alarm alone), against chi2inv(1 - alarm_prob, 3 window) /
  window. It catches a persistent offset the gate keeps rejecting.
- GPS error: the estimated Gauss-Markov GPS error b against its stationary prior (sigma_h, sigma_h,
  sigma_v): b^T Sigma^-1 b > chi2inv(1 - alarm_prob, 3). A slow spoofing ramp passes the gate (each step
  is small) and, with a surveyed pad and GPS velocity holding the position, the filter absorbs it into
  b -- which a real receiver's error never reaches: at 1 m/s the flag rises within ~8 s, long before
  the estimate is off by tens of metres.
The flag is advisory (reported in the summary); fusion goes on.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from estimator import state as S
from estimator.decode import GpsFix
from estimator.earth import LocalFrame
from estimator.ekf import Q_GPS_SIG_H, Q_GPS_SIG_V, Ekf, qdcm, skew
from estimator.fusion import Counter, Innovation, chi2_gate, fuse


@dataclass
class GpsParams:
    pos_white_m: float = 0.05  # white part of the position noise (1 sigma per axis; estimator.spec.GPS_POS_WHITE_M)
    vel_noise_mps: float = 0.1  # default when the fix carries no speed accuracy
    vel_noise_floor_mps: float = 0.05
    gate_prob: float = 0.9999
    reset_after_s: float = 3.0
    max_delay_s: float = 1.0
    integrity_window: int = 20  # fixes (2 s at the default suite's 10 Hz)
    integrity_alarm_prob: float = 1e-6  # false-alarm probability of one window of a consistent filter


class IntegrityMonitor:
    """Windowed mean of the clipped position NIS (see the module docstring); first flag time kept."""

    def __init__(self, window: int, alarm_prob: float, gate_prob: float, m: int = 3):
        self.window = int(window)
        self.clip = chi2_gate(m, gate_prob)
        self.threshold = chi2_gate(m * self.window, 1.0 - alarm_prob) / self.window
        self.bias_threshold = chi2_gate(m, 1.0 - alarm_prob)
        self.max_bias_nis = 0.0
        self.first_reason: str | None = None
        self.recent: deque[float] = deque(maxlen=self.window)
        self.flagged = False
        self.first_flag_us: int | None = None
        self.flagged_fixes = 0
        self.max_mean = 0.0

    def add(self, t_us: int, nis: float, b_gps_m: np.ndarray, sigma_hv_m: tuple[float, float]) -> bool:
        """Record one fix: its position NIS (non-finite counts as the clip value) and the GPS-error
        estimate after it (n0, m) with the model's stationary sigmas. True while flagged."""
        self.recent.append(min(nis, self.clip) if nis == nis else self.clip)
        sh, sv = sigma_hv_m
        nb = float((b_gps_m[0] ** 2 + b_gps_m[1] ** 2) / sh**2 + b_gps_m[2] ** 2 / sv**2)
        self.max_bias_nis = max(self.max_bias_nis, nb)
        reason = None
        if nb > self.bias_threshold:
            reason = "gps_error"
        if len(self.recent) == self.window:
            mean = sum(self.recent) / self.window
            self.max_mean = max(self.max_mean, mean)
            if mean > self.threshold:
                reason = "innovation"
        self.flagged = reason is not None
        if self.flagged:
            self.flagged_fixes += 1
            if self.first_flag_us is None:
                self.first_flag_us = t_us
                self.first_reason = reason
        return self.flagged

    def as_dict(self) -> dict:
        return {"flagged_now": self.flagged, "first_flag_s": None if self.first_flag_us is None else self.first_flag_us * 1e-6,
                "first_reason": self.first_reason, "flagged_fixes": self.flagged_fixes, "window_fixes": self.window,
                "threshold_mean_nis": self.threshold, "max_mean_nis": self.max_mean,
                "threshold_gps_error_nis": self.bias_threshold, "max_gps_error_nis": self.max_bias_nis}


class GpsFusion:
    """Fuses GpsFix objects into an Ekf; keeps counters and the last fused time."""

    def __init__(self, frame: LocalFrame, params: GpsParams | None = None):
        self.frame = frame
        self.p = params or GpsParams()
        self.pos = Counter()
        self.vel = Counter()
        self.last_fused_t_us: int | None = None
        self.last_usable_t_us: int | None = None  # time of validity of the last fix offered to the gate
        self.integrity = IntegrityMonitor(self.p.integrity_window, self.p.integrity_alarm_prob, self.p.gate_prob)

    def fuse(self, filt: Ekf, fix: GpsFix, t_now_us: int, lever_b_m: np.ndarray | None = None,
             omega_b_radps: np.ndarray | None = None) -> list[Innovation]:
        """Fuse one fix whose time of validity fix.t_us <= t_now_us (the current filter time).

        lever_b_m: the antenna relative to the navigation point (the IMU), body axes (FRD), m; omega_b_radps
        the body rate (bias-corrected gyro). The fix is that of the antenna (Groves 2013, eqs. 14.121 and
        14.122): z_pos = p + C r + b_gps, z_vel = v + C (omega x r). Jacobians on the global attitude error
        (C_true = (I + [dtheta]x) C): d(C u) = -[C u]x dtheta; on the gyro bias (omega = w_meas - b_g):
        d(C (omega x r)) = C [r]x db_g. The attitude and rate are the current ones, not those at the
        fix's time of validity (an error under |omega_dot| latency |r| and |omega| latency |r omega|)."""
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
        outage = (self.last_fused_t_us is None or self.last_usable_t_us is None
                  or (fix.t_us - self.last_usable_t_us) * 1e-6 > self.p.reset_after_s)
        self.last_usable_t_us = fix.t_us
        # position
        z = self.frame.geodetic_to_n0(fix.lat_deg, fix.lon_deg, fix.alt_m)
        hz = hist[0:3] + filt.x[S.NOMINAL["gps_bias"].idx]
        H = np.zeros((3, S.NE))
        H[:, S.ERROR["pos"].idx] = np.eye(3)
        H[:, S.ERROR["vel"].idx] = -delay_s * np.eye(3)
        H[:, S.ERROR["gps_bias"].idx] = np.eye(3)
        lever = lever_b_m is not None and bool(np.any(lever_b_m))
        if lever:
            c_b = qdcm(filt.x[S.NOMINAL["q"].idx].copy())
            cr = c_b @ lever_b_m
            hz = hz + cr
            H[:, S.ERROR["theta"].idx] = -skew(cr)
        R = np.eye(3) * self.p.pos_white_m**2
        inn = fuse(filt, "gps_pos", fix.t_us, z, hz, H, R, self.p.gate_prob, self.pos, force=outage)
        out.append(inn)
        if inn.fused:
            self.last_fused_t_us = fix.t_us
        if not outage:
            self.integrity.add(fix.t_us, inn.nis, filt.x[S.NOMINAL["gps_bias"].idx],
                               (filt.qparams[Q_GPS_SIG_H], filt.qparams[Q_GPS_SIG_V]))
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
        if lever and omega_b_radps is not None:
            c_b = qdcm(filt.x[S.NOMINAL["q"].idx].copy())
            cwr = c_b @ np.cross(omega_b_radps, lever_b_m)
            hzv = hzv + cwr
            Hv[:, S.ERROR["theta"].idx] = -skew(cwr)
            Hv[:, S.ERROR["gyro_bias"].idx] = c_b @ skew(lever_b_m)
        sv = max(fix.sacc_mps if fix.sacc_mps else self.p.vel_noise_mps, self.p.vel_noise_floor_mps)
        out.append(fuse(filt, "gps_vel", fix.t_us, zv, hzv, Hv, np.eye(3) * sv**2, self.p.gate_prob, self.vel,
                        force=outage))
        return out
