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

import math

import numpy as np
from numba import njit

from estimator import ekf as E
from estimator import state as S
from estimator.decode import GpsFix
from estimator.earth import LocalFrame
from estimator.ekf import Q_GPS_SIG_H, Q_GPS_SIG_V, Ekf, qdcm, skew
from estimator.fusion import Counter, Innovation, chi2_gate, gate_update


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
        self._rec = np.zeros((2, F_LEN))  # the records of `fuse_fix`

    def fuse(self, filt: Ekf, fix: GpsFix, t_now_us: int, lever_b_m: np.ndarray | None = None,
             omega_b_radps: np.ndarray | None = None) -> list[Innovation]:
        """Fuse one fix whose time of validity fix.t_us <= t_now_us (the current filter time).

        lever_b_m: the antenna relative to the navigation point (the IMU), body axes (FRD), m;
        omega_b_radps: not used (the rate of the time of validity comes from the history ring). The fix is
        that of the antenna (Groves 2013, eqs. 14.121 and 14.122): z_pos = p + C r + b_gps,
        z_vel = v + C (omega x r), with the attitude C and the rate omega of the fix's time of validity,
        from the history ring (`Ekf.attitude_at`): a rocket spinning at 6 rad/s turns 0.6 rad over a
        0.1 s latency, and the current attitude would put the antenna's 0.45 m/s about the axis 0.26 m/s
        off. Jacobians on the global attitude error (C_true = (I + [dtheta]x) C): d(C u) = -[C u]x dtheta;
        on the gyro bias (omega = w_meas - b_g): d(C (omega x r)) = C [r]x db_g.
        The prediction, the Jacobians and both updates are one compiled call (`fuse_fix`); the control
        (usability, outage, counters, integrity monitor) stays here."""
        out: list[Innovation] = []
        if fix.fix_type < 3:
            self.pos.skipped += 1
            self.vel.skipped += 1
            return out
        delay_s = (t_now_us - fix.t_us) * 1e-6
        if not 0.0 <= delay_s <= self.p.max_delay_s:
            self.pos.skipped += 1
            self.vel.skipped += 1
            return out
        outage = (self.last_fused_t_us is None or self.last_usable_t_us is None
                  or (fix.t_us - self.last_usable_t_us) * 1e-6 > self.p.reset_after_s)
        z = self.frame.geodetic_to_n0(fix.lat_deg, fix.lon_deg, fix.alt_m)
        has_vel = fix.v_ned_mps is not None
        if has_vel:
            zv = self.frame.c_ned_n0(fix.lat_deg, fix.lon_deg).T @ np.asarray(fix.v_ned_mps)
            sv = max(fix.sacc_mps if fix.sacc_mps else self.p.vel_noise_mps, self.p.vel_noise_floor_mps)
        else:
            zv, sv = _ZERO3, 0.0
        lever = lever_b_m is not None and bool(np.any(lever_b_m))
        rec = self._rec
        n = fuse_fix(filt.x, filt.P, filt.acc, filt.hist, filt.consts, filt.qparams, float(fix.t_us), delay_s, z,
                     has_vel, zv, np.ascontiguousarray(lever_b_m, dtype=np.float64) if lever else _ZERO3, lever,
                     self.p.pos_white_m**2, sv**2, chi2_gate(3, self.p.gate_prob), outage, rec)
        if n == 0:  # the time of validity is not in the history ring
            self.pos.skipped += 1
            self.vel.skipped += 1
            return out
        self.last_usable_t_us = fix.t_us
        inn = _innovation("gps_pos", fix.t_us, z, rec[0], self.pos)
        out.append(inn)
        if inn.fused:
            self.last_fused_t_us = fix.t_us
        if not outage:
            self.integrity.add(fix.t_us, inn.nis, rec[0, F_BGPS:F_BGPS + 3].copy(),
                               (filt.qparams[Q_GPS_SIG_H], filt.qparams[Q_GPS_SIG_V]))
        if not has_vel:
            self.vel.skipped += 1
            return out
        out.append(_innovation("gps_vel", fix.t_us, zv, rec[1], self.vel))
        return out


_ZERO3 = np.zeros(3)
# columns of a record of `fuse_fix` (one per update: position, velocity)
F_R = 0  # (3) innovation z - h(x)
F_VAR = 3  # (3) innovation variance diag(S)
F_NIS = 6
F_TR = 7  # test ratio NIS / gate
F_OK = 8  # 1.0 when fused
F_BGPS = 9  # (3) the GPS error state after the update
F_LEN = 12


def _innovation(sensor: str, t_us: int, z: np.ndarray, row: np.ndarray, counter: Counter) -> Innovation:
    """The `Innovation` of a record of `fuse_fix`, counted (as `estimator.fusion.fuse` counts it)."""
    ok = bool(row[F_OK])
    nis = float(row[F_NIS])
    counter.count(ok, nis, 3)
    return Innovation(sensor, t_us, np.asarray(z, dtype=np.float64), row[F_R:F_R + 3].copy(),
                      row[F_VAR:F_VAR + 3].copy(), nis, float(row[F_TR]), ok)


@njit(cache=True)
def _attitude_at(x: np.ndarray, acc: np.ndarray, hist: np.ndarray, q_hist: np.ndarray) -> np.ndarray:
    """`Ekf.attitude_at` on the filter's arrays."""
    i_last = (int(acc[E.ACC_HIST_I]) - 1) % hist.shape[0]
    q_last = hist[i_last, E.HIST_Q:E.HIST_Q + 4]
    q = E.qmul(E.qmul(x[S.XQ:S.XQ + 4].copy(), q_last * np.array([1.0, -1.0, -1.0, -1.0])), q_hist.copy())
    return q / math.sqrt(float(np.dot(q, q)))


@njit(cache=True)
def fuse_fix(x: np.ndarray, P: np.ndarray, acc: np.ndarray, hist: np.ndarray, consts: np.ndarray, qp: np.ndarray,
             t_fix_us: float, delay_s: float, z: np.ndarray, has_vel: bool, zv: np.ndarray, lever: np.ndarray,
             has_lever: bool, r_pos: float, r_vel: float, gate: float, force: bool, rec: np.ndarray) -> int:
    """The numerical part of `GpsFusion.fuse`: the nominal state at the fix's time of validity from the
    history ring, the covariance brought up to date, the position fix z (3,) n0 m fused (noise r_pos m^2 per
    axis; gate: the 3-dof chi-square gate; force: no gate, after an outage), then, if has_vel, the velocity
    zv (3,) n0 m/s (noise r_vel) predicted from the history the position update corrected; with the
    antenna at lever (3,) body m when has_lever. One record per update in rec (2, F_LEN).
    Returns 0 when the time of validity is not in the history ring (nothing done), else the records written."""
    h = E.history_at(hist, acc, t_fix_us)
    if h[0] <= 0.5:
        return 0
    hist_p = h[1:4]
    hist_q = h[7:11]
    omega_tv = h[11:14]
    if acc[E.ACC_DT] > 0.0:
        E.propagate_covariance(P, x, acc, consts, qp)
    # position: z = p(t_v) + C r + b_gps, H on the current error (dp(t_v) ~ dp - dv (t - t_v))
    hz = hist_p + x[S.XGB:S.XGB + 3]
    H = np.zeros((3, S.NE))
    H[:, S.EP:S.EP + 3] = np.eye(3)
    H[:, S.EV:S.EV + 3] = -delay_s * np.eye(3)
    H[:, S.EGB:S.EGB + 3] = np.eye(3)
    if has_lever:
        c_b = E.qdcm(_attitude_at(x, acc, hist, hist_q))  # at the time of validity
        cr = c_b @ lever
        hz = hz + cr
        H[:, S.ETH:S.ETH + 3] = -E.skew(cr)
    r = z - hz
    nis, tr, ok, var = gate_update(x, P, hist, H, r, np.eye(3) * r_pos, gate, force)
    _row(rec[0], r, var, nis, tr, ok, x)
    if not has_vel:
        return 1
    h = E.history_at(hist, acc, t_fix_us)  # the history ring carries the position update's correction
    hzv = h[4:7]
    Hv = np.zeros((3, S.NE))
    Hv[:, S.EV:S.EV + 3] = np.eye(3)
    if has_lever:
        c_b = E.qdcm(_attitude_at(x, acc, hist, h[7:11]))
        cwr = c_b @ E._cross(omega_tv, lever)  # a x b as numpy.cross forms it
        hzv = hzv + cwr
        Hv[:, S.ETH:S.ETH + 3] = -E.skew(cwr)
        Hv[:, S.EBG:S.EBG + 3] = c_b @ E.skew(lever)
    rv = zv - hzv
    nis, tr, ok, var = gate_update(x, P, hist, Hv, rv, np.eye(3) * r_vel, gate, force)
    _row(rec[1], rv, var, nis, tr, ok, x)
    return 2


@njit(cache=True)
def _row(row: np.ndarray, r: np.ndarray, var: np.ndarray, nis: float, tr: float, ok: bool, x: np.ndarray) -> None:
    row[F_R:F_R + 3] = r
    row[F_VAR:F_VAR + 3] = var
    row[F_NIS] = nis
    row[F_TR] = tr
    row[F_OK] = 1.0 if ok else 0.0
    row[F_BGPS:F_BGPS + 3] = x[S.XGB:S.XGB + 3]
