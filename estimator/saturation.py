"""Specific force the primary accelerometer cannot measure: samples taken from the high-g backup while the
primary saturates, and samples clipped at the primary's range with no backup to take from.

The filter's error model (`estimator.ekf`) is the primary's: its bias, scale and cross-axis states are the
primary part's. A backup reading is another part with its own errors, which the filter does not estimate,
so while it stands in:

* its reading is pre-compensated for the primary's estimated calibration (`precompensate`): the filter's
  correction f = (I - M - S)(a - b) (first order, `ekf.imu_step`) then returns the backup's reading to
  second order, instead of applying the primary's offset and cross-axis terms to another part;
* its own errors enter the velocity covariance (`BackupNoise`): per body axis i, over the run of consecutive
  substituted samples (duration T, A_j = the integral of |f_j| over the run),
      var_i = sigma_b^2 T^2 + sigma_s^2 A_i^2 + sigma_m^2 sum_{j != i} A_j^2 + q_w T,
  constant errors held over the run (offset sigma_b: the datasheet's zero-g offset and its temperature
  coefficient times the distance from 25 degC; scale sigma_s; cross-axis sigma_m) and the white part q_w
  (the backup's noise density and quantization beyond the primary's, which the process noise already
  carries). Each sample adds the growth of var since the previous one, rotated into the navigation frame.

A clipped sample (the primary at its range, no backup in range) misses an unknown excess on each clipped
axis: taken as an error held over the clipped run with 1 sigma of one measurement range, on all three axes
alike (the part's cross-axis terms carry a share of the excess into the other axes, and the vehicle turns
during the run: an error confined to the clipped axis would let the barometer's vertical information
decide the horizontal velocity through that one direction). It lets the first GNSS fixes after the run
through their gates instead of leaving the filter sure of a velocity that is metres per second off. The
gyroscope's g-sensitivity is corrected with the clipped reading too, so the same excess times the
g-sensitivity's 1 sigma is an attitude-rate error held over the run (gyro axis i with accelerometer axis i,
as `ekf.imu_step` models it).

A GNSS fix whose time of validity lies inside such a run is not fused (`last_t_us`): the filter fuses a
late fix through the history of its own states (`estimator.fusion.gps`) with the covariance of now, and
inside a run the error grows by metres per second between the fix's time and now, which the fix does not
see; the update would then leave a velocity error the covariance no longer holds.

A gyroscope at its range (`GyroClip`) misses an unknown excess rate: one clipped sample is one range times
its interval of unknown rotation (2 deg at 1 kHz for a +-2000 deg/s part), added to the attitude
covariance; `GYRO_CLIP_RESTART` clipped samples in a row are beyond what a small-angle error state can
carry, so the filter run ends there and the filter starts again in flight (`estimator.align.
flight_alignment`: attitude from the GNSS velocity and the field) once the rate has been back in range for
`GYRO_CLIP_QUIET_S` (a rate hovering at the range would otherwise end one run after another).
"""

from __future__ import annotations

import math

import numpy as np

from estimator import ekf as E
from estimator import state as S

#: the backup's offset is referred to its datasheet's reference temperature
T_REF_DEGC = 25.0
#: without an IMU temperature, the distance from the reference taken for the offset's temperature part
T_SPREAD_K = 25.0
#: clipped gyro samples in a row that end the filter run (`GyroClip`)
GYRO_CLIP_RESTART = 3
#: time in range after a clipped sample before the filter may start again, s
GYRO_CLIP_QUIET_S = 0.5


def precompensate(x: np.ndarray, accel_mps2: np.ndarray) -> np.ndarray:
    """The reading to hand to `ekf.imu_step` so that its correction with the primary's estimated bias,
    cross-axis and scale states (x) returns `accel_mps2` to second order: b + a + (M + S) a."""
    a0, a1, a2 = float(accel_mps2[0]), float(accel_mps2[1]), float(accel_mps2[2])
    ma, sa = x[S.XMA:S.XMA + 6], x[S.XSA:S.XSA + 3]
    return np.array([x[S.XBA] + a0 + ma[0] * a1 + ma[1] * a2 + sa[0] * a0,
                     x[S.XBA + 1] + a1 + ma[2] * a0 + ma[3] * a2 + sa[1] * a1,
                     x[S.XBA + 2] + a2 + ma[4] * a0 + ma[5] * a1 + sa[2] * a2])


class BackupNoise:
    """The velocity covariance of the samples of one filter run that the primary accelerometer could not
    give (module docstring). `add` per such sample, `end_run` at the first sample the primary gives again.

    Backup figures (1 sigma): offset_mps2 (zero-g offset), temp_offset_mps2_per_k (offset temperature
    coefficient), scale (fraction), cross (fraction per term), white_mps2_rthz (noise density and
    quantization in quadrature); primary_nd_mps2_rthz: what the filter's process noise already carries;
    range_mps2: the primary's range (the clipped case's 1 sigma); gsens_radps_per_mps2: the primary gyro's
    g-sensitivity (1 sigma per axis)."""

    def __init__(self, offset_mps2: float, temp_offset_mps2_per_k: float, scale: float, cross: float,
                 white_mps2_rthz: float, primary_nd_mps2_rthz: float, range_mps2: float,
                 gsens_radps_per_mps2: float = 0.0):
        self.offset = float(offset_mps2)
        self.temp_offset = float(temp_offset_mps2_per_k)
        self.scale = float(scale)
        self.cross = float(cross)
        self.q_white = max(0.0, float(white_mps2_rthz) ** 2 - float(primary_nd_mps2_rthz) ** 2)
        self.range = float(range_mps2)
        self.gsens = float(gsens_radps_per_mps2)
        self.substituted = 0  # samples taken from the backup
        self.clipped = 0  # samples clipped with no backup
        self.last_t_us = -1  # time of the latest of either (GNSS fixes up to it are not fused)
        self.gps_skipped = 0
        self.end_run()

    def end_run(self) -> None:
        self._a = np.zeros(3)  # integral of |f| of its backup samples, body axes
        self._t_sub = 0.0  # duration of its backup samples
        self._t_clip = np.zeros(3)  # clipped time per axis
        self._t_clip_any = 0.0  # time with any axis clipped
        self._var = np.zeros(3)  # the velocity variance added so far in the run, body axes
        self._var_th = np.zeros(3)  # and the attitude variance
        self.active = False

    def _offset_sigma(self, temperature_degc: float | None) -> float:
        d_t = T_SPREAD_K if temperature_degc is None or not math.isfinite(temperature_degc) else abs(
            temperature_degc - T_REF_DEGC)
        return math.hypot(self.offset, self.temp_offset * d_t)

    def add(self, t_us: int, f_body_mps2: np.ndarray, dt_s: float, clipped_axes: np.ndarray | None,
            temperature_degc: float | None) -> tuple[np.ndarray, np.ndarray]:
        """The body-axis variances (3,) of velocity and attitude this sample adds: `clipped_axes` None for a
        backup sample, else the (3,) bool mask of the primary's clipped axes."""
        self.last_t_us = t_us
        if dt_s <= 0.0:
            return np.zeros(3), np.zeros(3)
        self.active = True
        if clipped_axes is None:
            self.substituted += 1
            self._t_sub += dt_s
            self._a += np.abs(np.asarray(f_body_mps2, dtype=np.float64)) * dt_s
        else:
            self.clipped += 1
            self._t_clip += np.where(clipped_axes, dt_s, 0.0)
            self._t_clip_any += dt_s
        a2 = self._a * self._a
        var = ((self._offset_sigma(temperature_degc) * self._t_sub) ** 2 + self.scale**2 * a2
               + self.cross**2 * (a2.sum() - a2) + self.q_white * self._t_sub + (self.range * self._t_clip_any) ** 2)
        grow = np.maximum(var - self._var, 0.0)
        self._var = self._var + grow
        var_th = (self.gsens * self.range * self._t_clip) ** 2
        grow_th = var_th - self._var_th
        self._var_th = var_th
        return grow, grow_th

    def to_filter(self, filt: E.Ekf, var_v_body: np.ndarray, var_th_body: np.ndarray) -> None:
        """Add body-axis variances (3,) of velocity (to the velocity covariance the next propagation adds)
        and of attitude (to the covariance) in n0 axes: C diag(var) C^T, C the nominal body-to-n0 rotation."""
        if not (np.any(var_v_body > 0.0) or np.any(var_th_body > 0.0)):
            return
        c = E.qdcm(filt.x[S.XQ:S.XQ + 4])
        filt.acc[E.ACC_QV:E.ACC_QV + 9] += ((c * var_v_body) @ c.T).reshape(9)
        if np.any(var_th_body > 0.0):
            filt.P[S.ETH:S.ETH + 3, S.ETH:S.ETH + 3] += (c * var_th_body) @ c.T


class GyroClip:
    """Clipped gyroscope samples (module docstring): `add` per primary sample returns the body-axis
    attitude variance (3,) it adds, or None when the run of clipped samples reached `GYRO_CLIP_RESTART`
    (the filter run must end)."""

    def __init__(self, range_radps: float):
        self.range = float(range_radps)
        self.clipped = 0  # clipped samples
        self.restarts = 0  # filter runs ended by clipping (counted by the caller)
        self.in_row = 0
        self._t_clip = np.zeros(3)
        self.last_t_us: int | None = None  # the latest clipped sample

    def quiet(self, t_us: int) -> bool:
        """Whether the gyro has been in range for `GYRO_CLIP_QUIET_S` (or never clipped)."""
        return self.last_t_us is None or t_us - self.last_t_us >= GYRO_CLIP_QUIET_S * 1e6

    def is_clipped(self, gyro_radps: np.ndarray) -> bool:
        lim = self.range
        return abs(gyro_radps[0]) >= lim or abs(gyro_radps[1]) >= lim or abs(gyro_radps[2]) >= lim

    def add(self, t_us: int, gyro_radps: np.ndarray, dt_s: float) -> np.ndarray | None:
        """A clipped sample over an interval of dt_s: the attitude variance it adds (body axes), held over
        the run of clipped samples, or None at the run's `GYRO_CLIP_RESTART`th sample."""
        self.clipped += 1
        self.in_row += 1
        self.last_t_us = t_us
        if self.in_row >= GYRO_CLIP_RESTART:
            self.end_run()
            return None
        before = (self.range * self._t_clip) ** 2
        self._t_clip += np.where(np.abs(np.asarray(gyro_radps)) >= self.range, max(dt_s, 0.0), 0.0)
        return (self.range * self._t_clip) ** 2 - before

    def end_run(self) -> None:
        self.in_row = 0
        self._t_clip = np.zeros(3)
