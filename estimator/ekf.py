"""Error-state (multiplicative) EKF core: nominal-state propagation, covariance propagation, update.

Following Sola, "Quaternion kinematics for the error-state Kalman filter" (2017): the nominal state
integrates the IMU without noise (sec. 5.3), the error state is a small global angle plus additive
errors (sec. 7, global angular error), the update estimates the error and injects it into the nominal
state (sec. 6.3). As in PX4 EKF2, the nominal state is propagated at the IMU rate from delta angles and
delta velocities while the covariance is propagated at a lower rate on the accumulated increments.

Mechanisation in the Earth-fixed launch frame n0 (see `estimator.state`), ECEF-style (Groves 2013,
sec. 5.3):  q' = Exp(-w_ie dt) (x) q (x) Exp(dtheta_b);
            v' = v + C(q) dv_b + (g(r) - 2 w_ie x v) dt,   g = J2 gravitation + centrifugal;
            p' = p + (v + v') dt / 2.
The kernels are numba-compiled (``cache=True``); their array arguments are the only state.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from earthmodel.geodesy import quat_mul as _qmul_s  # Hamilton product of scalar quaternions
from earthmodel.geodesy import quat_to_dcm9
from estimator.earth import gravity_ecef, GM_M3PS2
from estimator.state import (
    NE, NX, XQ, XV, XP, XBG, XBA, XMN, XMB, XBB, XGB, XMA, XMG, XKG, XSA, XSG,
    ETH, EV, EP, EBG, EBA, EMN, EMB, EBB, EGB, EMA, EMG, EKG, ESA, ESG, EGT, EAT, CONSIDER_START,
)

#: accel_misalign / gyro_misalign component k -> (row, column) of M_a / M_g, as numba-friendly tuples (state.MISALIGN_IJ)
_MI = (0, 0, 1, 1, 2, 2)
_MJ = (1, 2, 0, 2, 0, 1)
#: the rows of `transition`'s Phi that are not the identity's: attitude, velocity, position, GNSS error
PHI_ROWS = np.array(sorted([*range(ETH, ETH + 3), *range(EV, EV + 3), *range(EP, EP + 3), *range(EGB, EGB + 3)]),
                    dtype=np.int64)

#: history ring length (IMU samples) for the delayed GPS measurement
HIST_LEN = 1024
#: columns of a history row: t_us, p(3), v(3), q_body_to_n0 (4), corrected body rate omega (3) rad/s
HIST_COLS = 14
HIST_P = 1
HIST_V = 4
HIST_Q = 7
HIST_W = 11

# accumulator layout (one array, used by imu_step and propagate_covariance)
ACC_DV = 0  # sum of C(q) dv_b over the interval, n0, m/s (3)
ACC_DT = 3  # sum of dt, s
ACC_N = 4  # number of IMU samples
ACC_WPREV = 5  # previous bias-corrected gyro, rad/s (3)
ACC_FPREV = 8  # previous bias-corrected specific force, m/s^2 (3)
ACC_HAVE_PREV = 11
ACC_HIST_I = 12  # next write index into the history ring
ACC_HIST_N = 13  # number of valid rows in the ring
ACC_DTH = 14  # sum of the body delta angles over the interval, rad (3)
ACC_QV = 17  # velocity noise of specific-force steps over the interval, n0, (m/s)^2 (3 x 3, row-major)
# the sensor temperature (`set_temperature`): the bias's temperature dependence (state.py, consider states)
ACC_TEMP_D = 26  # T - T_ref of the latest usable reading (held while there is none), K
ACC_TEMP_OK = 27  # 1 while the IMU reports a usable temperature
ACC_TEMP_REF = 28  # T_ref, degC: the first usable reading (valid when ACC_TEMP_HAVE_REF is 1)
ACC_TEMP_HAVE_REF = 29
ACC_TEMP_LAST = 30  # the previous reading, degC (NaN: none)
ACC_SDT = 31  # sum of (T - T_ref) dt over the interval, K s
ACC_DT_NOTEMP = 32  # sum of dt over the interval without a usable temperature, s
ACC_LEN = 33
#: a change of the specific force between two IMU samples beyond this (m/s^2; 1 g in a sample, a jerk of
#: 1e4 m/s^3 at 1 kHz) is a step (ignition, burnout, a staging or deployment shock), not a smooth signal
STEP_MPS2 = 10.0

# packed constants (estimator.earth.LocalFrame.consts)
C_R0 = 0
C_CNE = 3
C_WIE = 12

# process-noise parameter vector (Ekf.qparams)
Q_GYRO = 0  # gyro white noise density^2, rad^2/s
Q_ACCEL = 1  # accel white noise density^2, m^2/s^3
Q_GYRO_BIAS = 2  # gyro bias random walk^2, rad^2/s^3
Q_ACCEL_BIAS = 3  # accel bias random walk^2, m^2/s^5
Q_MAG_EARTH = 4  # Earth field random walk^2, uT^2/s
Q_MAG_BIAS = 5  # mag bias random walk^2, uT^2/s
Q_BARO_BIAS = 6  # baro bias random walk^2, m^2/s
Q_GPS_SIG_H = 7  # GPS Gauss-Markov sigma, horizontal, m
Q_GPS_SIG_V = 8  # vertical
Q_GPS_TAU = 9  # correlation time, s
#: the bias random walks' temperature part, (unit)^2/s^3 (gyro) and /s^5 (accel): added to Q_GYRO_BIAS /
#: Q_ACCEL_BIAS only while the IMU reports no usable temperature (with one, the consider states carry it)
Q_GYRO_BIAS_T = 10
Q_ACCEL_BIAS_T = 11
Q_LEN = 12
#: a temperature reading is usable when finite, within these limits (degC: `decode.LIMITS`) and within
#: TEMP_JUMP_K of the previous reading (a single corrupted value is not taken, nor the one after it; a
#: real step is taken from its second sample on). Exactly 0.0 is what a sender without a temperature
#: sensor puts in the field: no reading (the state is held), not a usable one
TEMP_MIN_DEGC = -100.0
TEMP_MAX_DEGC = 200.0
TEMP_JUMP_K = 2.0


@njit(cache=True, inline="always")
def _qexp_s(v0: float, v1: float, v2: float) -> tuple[float, float, float, float]:
    """Exp of a rotation vector (v0, v1, v2) rad -> unit quaternion (w, x, y, z) (Sola eq. 101)."""
    ang = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    if ang < 1e-9:
        o0, o1, o2, o3 = 1.0, 0.5 * v0, 0.5 * v1, 0.5 * v2
    else:
        s = math.sin(0.5 * ang) / ang
        o0, o1, o2, o3 = math.cos(0.5 * ang), s * v0, s * v1, s * v2
    n = math.sqrt(o0 ** 2 + o1 ** 2 + o2 ** 2 + o3 ** 2)
    return o0 / n, o1 / n, o2 / n, o3 / n


@njit(cache=True)
def qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a (x) b, [w, x, y, z] (`_qmul_s` on arrays)."""
    out = np.empty(4)
    out[0], out[1], out[2], out[3] = _qmul_s(a[0], a[1], a[2], a[3], b[0], b[1], b[2], b[3])
    return out


@njit(cache=True)
def qexp(v: np.ndarray) -> np.ndarray:
    """Exp of a rotation vector (3,) rad -> unit quaternion [w, x, y, z] (Sola eq. 101; `_qexp_s` on arrays)."""
    out = np.empty(4)
    out[0], out[1], out[2], out[3] = _qexp_s(v[0], v[1], v[2])
    return out


@njit(cache=True)
def qlog(q: np.ndarray) -> np.ndarray:
    """Log of a unit quaternion -> rotation vector (3,) rad, shortest rotation."""
    w = q[0]
    v = q[1:4].copy()
    if w < 0.0:
        w = -w
        v = -v
    n = math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
    if n < 1e-12:
        return 2.0 * v
    return v * (2.0 * math.atan2(n, w) / n)


@njit(cache=True)
def qdcm(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of q_a_to_b: v_b = C @ v_a. Shape (3, 3)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    c = np.empty((3, 3))
    c[0, 0], c[0, 1], c[0, 2], c[1, 0], c[1, 1], c[1, 2], c[2, 0], c[2, 1], c[2, 2] = quat_to_dcm9(w, x, y, z)
    return c


@njit(cache=True)
def skew(v: np.ndarray) -> np.ndarray:
    """[v]x such that [v]x @ u = v x u. Shape (3, 3)."""
    s = np.zeros((3, 3))
    s[0, 1] = -v[2]
    s[0, 2] = v[1]
    s[1, 0] = v[2]
    s[1, 2] = -v[0]
    s[2, 0] = -v[1]
    s[2, 1] = v[0]
    return s


@njit(cache=True)
def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.empty(3)
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    return out


@njit(cache=True, inline="always")
def mv3(c: np.ndarray, v: np.ndarray) -> np.ndarray:
    """c @ v for a (3, 3) matrix and a (3,) vector, written out: numba sends `@` to BLAS, whose call costs
    more than the nine products."""
    out = np.empty(3)
    for i in range(3):
        out[i] = c[i, 0] * v[0] + c[i, 1] * v[1] + c[i, 2] * v[2]
    return out


@njit(cache=True, inline="always")
def mtv3(c: np.ndarray, v: np.ndarray) -> np.ndarray:
    """c.T @ v for a (3, 3) matrix and a (3,) vector (see `mv3`)."""
    out = np.empty(3)
    for i in range(3):
        out[i] = c[0, i] * v[0] + c[1, i] * v[1] + c[2, i] * v[2]
    return out


@njit(cache=True)
def gravity_n0(p: np.ndarray, consts: np.ndarray) -> np.ndarray:
    """Gravity (J2 gravitation + centrifugal) at n0 position p (3,) m, expressed in n0, (3,) m/s^2."""
    cne = consts[C_CNE:C_CNE + 9].reshape((3, 3))
    r = consts[C_R0:C_R0 + 3] + mtv3(cne, p)
    return mv3(cne, gravity_ecef(r))


@njit(cache=True)
def set_temperature(acc: np.ndarray, temp_degc: float) -> None:
    """The IMU's temperature reading (degC) of the sample about to be integrated (`imu_step`), into the
    accumulator's temperature slots. Call it only for samples that carry the IMU's temperature (not for
    HIL_SENSOR ticks whose temperature field is the barometer's, `decode.SensorTick.imu_temperature_degc`).

    A usable reading (finite, within TEMP_MIN_DEGC .. TEMP_MAX_DEGC, within TEMP_JUMP_K of the previous
    reading) sets ACC_TEMP_D = T - T_ref (T_ref: the first usable reading of the filter) and ACC_TEMP_OK; an
    unusable one clears ACC_TEMP_OK (the bias's temperature part then goes back to its random walk,
    `process_noise`) and holds ACC_TEMP_D; exactly 0.0 (no temperature sensor) changes nothing.
    A quantized reading (BMI088: 0.125 K, ICM-42688: 1/132.48 K) is used as it is: its error, at most half
    a step, is a bias error of k_T times that (BMI088 gyro: 1.6e-5 rad/s at most, 9.5e-6 rad/s rms), about
    the bias random walk's floor over a flight (`spec.GYRO_BIAS_RW_FLOOR`: 1e-5 rad/s in 100 s).
    """
    t = temp_degc
    if t == 0.0:
        return
    last = acc[ACC_TEMP_LAST]
    acc[ACC_TEMP_LAST] = t
    ok = TEMP_MIN_DEGC <= t <= TEMP_MAX_DEGC and last != 0.0 and abs(t - last) <= TEMP_JUMP_K
    if not ok:
        acc[ACC_TEMP_OK] = 0.0
        return
    if acc[ACC_TEMP_HAVE_REF] < 0.5:
        acc[ACC_TEMP_REF] = t
        acc[ACC_TEMP_HAVE_REF] = 1.0
    acc[ACC_TEMP_D] = t - acc[ACC_TEMP_REF]
    acc[ACC_TEMP_OK] = 1.0


@njit(cache=True)
def imu_step(x: np.ndarray, acc: np.ndarray, hist: np.ndarray, t_us: float, gyro: np.ndarray,
             accel: np.ndarray, dt: float, consts: np.ndarray) -> None:
    """Propagate the nominal state over one IMU interval (in place) and accumulate for the covariance.

    x: nominal state (NX,); acc: accumulator (ACC_LEN,); hist: history ring (HIST_LEN, HIST_COLS);
    gyro: angular rate relative to inertial space, body, rad/s (3,); accel: specific force, body, m/s^2;
    dt: interval ending at this sample, s. Increments by the trapezoidal rule on bias-corrected samples,
    with the first-order rotation compensation of the velocity increment (dv += dtheta x dv / 2).
    Written in scalars: this runs for every IMU sample, and small arrays cost more than the arithmetic.
    """
    fm0 = accel[0] - x[XBA]
    fm1 = accel[1] - x[XBA + 1]
    fm2 = accel[2] - x[XBA + 2]
    # f = (I + M_a)^-1 (a - b_a) ~ (a - b_a) - M_a (a - b_a)  (M_a ~ 1e-2: the second order is 1e-4 of it);
    # M_a's off-diagonal terms in the order of state.MISALIGN_IJ: (0,1) (0,2) (1,0) (1,2) (2,0) (2,1)
    # (the scale-factor errors s_a are the diagonal of the same first-order inverse)
    f0 = fm0 - x[XMA] * fm1 - x[XMA + 1] * fm2 - x[XSA] * fm0
    f1 = fm1 - x[XMA + 2] * fm0 - x[XMA + 3] * fm2 - x[XSA + 1] * fm1
    f2 = fm2 - x[XMA + 4] * fm0 - x[XMA + 5] * fm1 - x[XSA + 2] * fm2
    # w = (I + M_g)^-1 (g - b_g - k_g * f) ~ wm - M_g wm, as for the accelerometer
    wm0 = gyro[0] - x[XBG] - x[XKG] * f0
    wm1 = gyro[1] - x[XBG + 1] - x[XKG + 1] * f1
    wm2 = gyro[2] - x[XBG + 2] - x[XKG + 2] * f2
    w0 = wm0 - x[XMG] * wm1 - x[XMG + 1] * wm2 - x[XSG] * wm0
    w1 = wm1 - x[XMG + 2] * wm0 - x[XMG + 3] * wm2 - x[XSG + 1] * wm1
    w2 = wm2 - x[XMG + 4] * wm0 - x[XMG + 5] * wm1 - x[XSG + 2] * wm2
    if acc[ACC_HAVE_PREV] > 0.5 and dt > 0.0:
        d0 = 0.5 * (w0 + acc[ACC_WPREV]) * dt
        d1 = 0.5 * (w1 + acc[ACC_WPREV + 1]) * dt
        d2 = 0.5 * (w2 + acc[ACC_WPREV + 2]) * dt
        b0 = 0.5 * (f0 + acc[ACC_FPREV]) * dt
        b1 = 0.5 * (f1 + acc[ACC_FPREV + 1]) * dt
        b2 = 0.5 * (f2 + acc[ACC_FPREV + 2]) * dt
        # rotation compensation: dv += dtheta x dv / 2
        b0, b1, b2 = (b0 + 0.5 * (d1 * b2 - d2 * b1), b1 + 0.5 * (d2 * b0 - d0 * b2), b2 + 0.5 * (d0 * b1 - d1 * b0))
        q0, q1, q2, q3 = x[XQ], x[XQ + 1], x[XQ + 2], x[XQ + 3]
        # a step of the specific force inside the interval (sampled, not band-limited: the thrust of a
        # motor that lights or burns out between two samples): the trapezoid takes half of it for the
        # whole interval, the truth has it from some unknown instant on, so the increment is off by up
        # to half the step times dt, either way. That bound is taken as the 1 sigma of a velocity error
        # along the step: (C s dt / 2)(C s dt / 2)^T, s = f - f_prev (the rotation over one sample is
        # left out of C)
        s0 = f0 - acc[ACC_FPREV]
        s1 = f1 - acc[ACC_FPREV + 1]
        s2 = f2 - acc[ACC_FPREV + 2]
        if s0 * s0 + s1 * s1 + s2 * s2 > STEP_MPS2 * STEP_MPS2:
            h = 0.5 * dt
            e0 = h * ((q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3) * s0 + 2.0 * (q1 * q2 - q0 * q3) * s1
                      + 2.0 * (q1 * q3 + q0 * q2) * s2)
            e1 = h * (2.0 * (q1 * q2 + q0 * q3) * s0 + (q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3) * s1
                      + 2.0 * (q2 * q3 - q0 * q1) * s2)
            e2 = h * (2.0 * (q1 * q3 - q0 * q2) * s0 + 2.0 * (q2 * q3 + q0 * q1) * s1
                      + (q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3) * s2)
            acc[ACC_QV] += e0 * e0
            acc[ACC_QV + 1] += e0 * e1
            acc[ACC_QV + 2] += e0 * e2
            acc[ACC_QV + 3] += e1 * e0
            acc[ACC_QV + 4] += e1 * e1
            acc[ACC_QV + 5] += e1 * e2
            acc[ACC_QV + 6] += e2 * e0
            acc[ACC_QV + 7] += e2 * e1
            acc[ACC_QV + 8] += e2 * e2
        # C(q) dv_b (as qdcm)
        n0 = ((q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3) * b0 + 2.0 * (q1 * q2 - q0 * q3) * b1
              + 2.0 * (q1 * q3 + q0 * q2) * b2)
        n1 = (2.0 * (q1 * q2 + q0 * q3) * b0 + (q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3) * b1
              + 2.0 * (q2 * q3 - q0 * q1) * b2)
        n2 = (2.0 * (q1 * q3 - q0 * q2) * b0 + 2.0 * (q2 * q3 + q0 * q1) * b1
              + (q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3) * b2)
        wie = consts[C_WIE:C_WIE + 3]
        # q' = Exp(-w_ie dt) (x) q (x) Exp(dtheta)
        e0, e1, e2, e3 = _qexp_s(d0, d1, d2)
        a0, a1, a2, a3 = _qmul_s(q0, q1, q2, q3, e0, e1, e2, e3)
        e0, e1, e2, e3 = _qexp_s(-wie[0] * dt, -wie[1] * dt, -wie[2] * dt)
        a0, a1, a2, a3 = _qmul_s(e0, e1, e2, e3, a0, a1, a2, a3)
        s = math.sqrt(a0 ** 2 + a1 ** 2 + a2 ** 2 + a3 ** 2)
        x[XQ] = a0 / s
        x[XQ + 1] = a1 / s
        x[XQ + 2] = a2 / s
        x[XQ + 3] = a3 / s
        v0, v1, v2 = x[XV], x[XV + 1], x[XV + 2]
        g = gravity_n0(x[XP:XP + 3], consts)
        # v' = v + C dv_b + (g - 2 w_ie x v) dt;  p' = p + (v + v') dt / 2
        u0 = v0 + n0 + (g[0] - 2.0 * (wie[1] * v2 - wie[2] * v1)) * dt
        u1 = v1 + n1 + (g[1] - 2.0 * (wie[2] * v0 - wie[0] * v2)) * dt
        u2 = v2 + n2 + (g[2] - 2.0 * (wie[0] * v1 - wie[1] * v0)) * dt
        x[XV] = u0
        x[XV + 1] = u1
        x[XV + 2] = u2
        x[XP] += 0.5 * (v0 + u0) * dt
        x[XP + 1] += 0.5 * (v1 + u1) * dt
        x[XP + 2] += 0.5 * (v2 + u2) * dt
        acc[ACC_DV] += n0
        acc[ACC_DV + 1] += n1
        acc[ACC_DV + 2] += n2
        acc[ACC_DTH] += d0
        acc[ACC_DTH + 1] += d1
        acc[ACC_DTH + 2] += d2
        acc[ACC_DT] += dt
        acc[ACC_N] += 1.0
        acc[ACC_SDT] += acc[ACC_TEMP_D] * dt
        if acc[ACC_TEMP_OK] < 0.5:
            acc[ACC_DT_NOTEMP] += dt
    acc[ACC_WPREV] = w0
    acc[ACC_WPREV + 1] = w1
    acc[ACC_WPREV + 2] = w2
    acc[ACC_FPREV] = f0
    acc[ACC_FPREV + 1] = f1
    acc[ACC_FPREV + 2] = f2
    acc[ACC_HAVE_PREV] = 1.0
    i = int(acc[ACC_HIST_I])
    hist[i, 0] = t_us
    for k in range(3):
        hist[i, HIST_P + k] = x[XP + k]
        hist[i, HIST_V + k] = x[XV + k]
    for k in range(4):
        hist[i, HIST_Q + k] = x[XQ + k]
    hist[i, HIST_W] = w0
    hist[i, HIST_W + 1] = w1
    hist[i, HIST_W + 2] = w2
    acc[ACC_HIST_I] = (i + 1) % hist.shape[0]
    acc[ACC_HIST_N] = min(acc[ACC_HIST_N] + 1.0, hist.shape[0])


#: where each block's rows sit among PHI_ROWS (the rows `transition_rows` writes)
_RT = int(np.searchsorted(PHI_ROWS, ETH))
_RV = int(np.searchsorted(PHI_ROWS, EV))
_RP = int(np.searchsorted(PHI_ROWS, EP))
_RG = int(np.searchsorted(PHI_ROWS, EGB))
assert all(PHI_ROWS[r + k] == e + k for r, e in ((_RT, ETH), (_RV, EV), (_RP, EP), (_RG, EGB)) for k in range(3))


@njit(cache=True)
def transition_rows(x: np.ndarray, dv_n0: np.ndarray, dt: float, consts: np.ndarray, tau_gps: float,
                    dth_b: np.ndarray, phi: np.ndarray, dtemp_k: float = 0.0) -> None:
    """The rows PHI_ROWS of the error-state transition matrix Phi (the others are the identity's) into
    phi (len(PHI_ROWS), NE), over an interval dt with accumulated dv_n0 (3,) m/s and body delta angle
    dth_b (3,) rad; dtemp_k: the sensor's mean T - T_ref over the interval, K. Row r of phi is row
    PHI_ROWS[r] of Phi (`transition` gives the whole matrix).

    Continuous error dynamics (Sola sec. 7.2, global error; Groves eq. 14.63 for the Earth terms):
      dtheta' = -[w_ie]x dtheta - C db_g - C dM_g w - C (dk_g * f) - C dk_Tg dT
      dv'     = -[C f]x dtheta - C db_a - C dM_a f - C dk_Ta dT - 2 [w_ie]x dv + G dp,   G = GM/r^3 (3 u u^T - I)
      dp'     = dv,   db_gps' = -db_gps / tau;  other states random walks.
    Phi = I + F dt (+ the dt^2 terms of the position row), with [C f]x dt replaced by [dv_n0]x
    (the accumulated increment); the misalignment column uses the body increment C^T dv_n0 (the
    attitude changes by well under a degree over one covariance interval).
    Written element by element into the rows (no (NE, NE) matrix, no temporaries per block): this runs at
    the covariance rate.
    """
    phi[:, :] = 0.0
    for r in range(PHI_ROWS.shape[0]):
        phi[r, PHI_ROWS[r]] = 1.0
    c = qdcm(x[XQ:XQ + 4])
    wie = consts[C_WIE:C_WIE + 3]
    sw = skew(wie)
    sdv = skew(dv_n0)
    for i in range(3):
        for j in range(3):
            phi[_RT + i, ETH + j] -= sw[i, j] * dt
            phi[_RT + i, EBG + j] = -c[i, j] * dt
            phi[_RV + i, ETH + j] = -sdv[i, j]
            phi[_RV + i, EV + j] -= 2.0 * sw[i, j] * dt
            phi[_RV + i, EBA + j] = -c[i, j] * dt
    cne = consts[C_CNE:C_CNE + 9].reshape((3, 3))
    r = mv3(cne, consts[C_R0:C_R0 + 3]) + x[XP:XP + 3]
    rn = math.sqrt(r[0] ** 2 + r[1] ** 2 + r[2] ** 2)
    u = r / rn
    k = GM_M3PS2 / (rn * rn * rn)
    for i in range(3):
        for j in range(3):
            gij = k * (3.0 * u[i] * u[j] - (1.0 if i == j else 0.0))
            phi[_RV + i, EP + j] = gij * dt
    for i in range(3):
        for j in range(3):
            phi[_RP + i, EV + j] = (1.0 if i == j else 0.0) * dt
            # second-order terms of the position row (Phi = I + F dt + F^2 dt^2 / 2)
            phi[_RP + i, ETH + j] = -0.5 * sdv[i, j] * dt
            phi[_RP + i, EBA + j] = -0.5 * c[i, j] * dt * dt
    # gyro bias -> attitude -> velocity: [dv_n0]x C dt / 2, column by column (as `mv3`)
    for j in range(3):
        for i in range(3):
            phi[_RV + i, EBG + j] = 0.5 * dt * (sdv[i, 0] * c[0, j] + sdv[i, 1] * c[1, j] + sdv[i, 2] * c[2, j])
    e = math.exp(-dt / tau_gps)
    for i in range(3):
        phi[_RG + i, EGB + i] = e
    # accelerometer misalignment: d(dv)/dm_ij = -C[:, i] f_j dt, f_j dt ~ (C^T dv_n0)_j
    dvb = mtv3(c, dv_n0)
    for k in range(6):
        ci = _MI[k]
        fj = dvb[_MJ[k]]
        for r_ in range(3):
            phi[_RV + r_, EMA + k] = -c[r_, ci] * fj
            phi[_RP + r_, EMA + k] = -0.5 * c[r_, ci] * fj * dt
    # gyroscope misalignment: d(dtheta)/dm_ij = -C[:, i] w_j dt = -C[:, i] dth_b_j
    for k in range(6):
        _gyro_error_column(phi, EMG + k, c, _MI[k], dth_b[_MJ[k]], sdv)
    # gyroscope g-sensitivity: d(dtheta)/dk_i = -C[:, i] f_i dt ~ -C[:, i] (C^T dv_n0)_i
    for i in range(3):
        _gyro_error_column(phi, EKG + i, c, i, dvb[i], sdv)
    # scale factors (the diagonal terms of M): accelerometer -C[:, i] f_i dt, gyroscope -C[:, i] dth_b_i
    for i in range(3):
        for r_ in range(3):
            phi[_RV + r_, ESA + i] = -c[r_, i] * dvb[i]
            phi[_RP + r_, ESA + i] = -0.5 * c[r_, i] * dvb[i] * dt
        _gyro_error_column(phi, ESG + i, c, i, dth_b[i], sdv)
    # bias temperature coefficients (consider states): the bias columns times dT (b = b_state + k_T dT)
    for i in range(3):
        _gyro_error_column(phi, EGT + i, c, i, dtemp_k * dt, sdv)
        for r_ in range(3):
            phi[_RV + r_, EAT + i] = -c[r_, i] * dtemp_k * dt
            phi[_RP + r_, EAT + i] = -0.5 * c[r_, i] * dtemp_k * dt * dt


@njit(cache=True, inline="always")
def _gyro_error_column(phi: np.ndarray, j: int, c: np.ndarray, ci: int, s: float, sdv: np.ndarray) -> None:
    """Column j of Phi's rows (`transition_rows`) for a gyro error state whose attitude effect over the
    interval is att = -C[:, ci] s rad per unit: the attitude rows, and its share of the velocity error,
    -[dv_n0]x att / 2 (as for the bias)."""
    a0 = -c[0, ci] * s
    a1 = -c[1, ci] * s
    a2 = -c[2, ci] * s
    phi[_RT, j] = a0
    phi[_RT + 1, j] = a1
    phi[_RT + 2, j] = a2
    for i in range(3):
        phi[_RV + i, j] = -0.5 * (sdv[i, 0] * a0 + sdv[i, 1] * a1 + sdv[i, 2] * a2)


@njit(cache=True)
def transition(x: np.ndarray, dv_n0: np.ndarray, dt: float, consts: np.ndarray, tau_gps: float,
               dth_b: np.ndarray, dtemp_k: float = 0.0) -> np.ndarray:
    """Error-state transition matrix Phi (NE, NE) (`transition_rows`: the rows that differ from the
    identity's, PHI_ROWS, where `sparse_sandwich` reads them)."""
    rows = np.empty((PHI_ROWS.shape[0], NE))
    transition_rows(x, dv_n0, dt, consts, tau_gps, dth_b, rows, dtemp_k)
    phi = np.eye(NE)
    for r in range(PHI_ROWS.shape[0]):
        phi[PHI_ROWS[r], :] = rows[r]
    return phi


@njit(cache=True)
def add_process_noise(P: np.ndarray, dt: float, qp: np.ndarray, dt_notemp: float = -1.0) -> None:
    """P += Q, the discrete process noise (NE, NE) for an interval dt (white-noise spectral densities in
    qp), added entry by entry where Q is not zero (`process_noise` gives Q itself). The biases'
    temperature random walks (Q_GYRO_BIAS_T, Q_ACCEL_BIAS_T) count over dt_notemp s of the interval, the
    time without a usable temperature (negative: all of it)."""
    dtn = dt if dt_notemp < 0.0 else dt_notemp
    for i in range(3):
        P[ETH + i, ETH + i] += qp[Q_GYRO] * dt
        P[EV + i, EV + i] += qp[Q_ACCEL] * dt
        P[EP + i, EP + i] += qp[Q_ACCEL] * dt * dt * dt / 3.0
        P[EV + i, EP + i] += qp[Q_ACCEL] * dt * dt / 2.0
        P[EP + i, EV + i] += qp[Q_ACCEL] * dt * dt / 2.0
        P[EBG + i, EBG + i] += qp[Q_GYRO_BIAS] * dt + qp[Q_GYRO_BIAS_T] * dtn
        P[EBA + i, EBA + i] += qp[Q_ACCEL_BIAS] * dt + qp[Q_ACCEL_BIAS_T] * dtn
        P[EMN + i, EMN + i] += qp[Q_MAG_EARTH] * dt
        P[EMB + i, EMB + i] += qp[Q_MAG_BIAS] * dt
    P[EBB, EBB] += qp[Q_BARO_BIAS] * dt
    e2 = 1.0 - math.exp(-2.0 * dt / qp[Q_GPS_TAU])
    P[EGB, EGB] += qp[Q_GPS_SIG_H] ** 2 * e2
    P[EGB + 1, EGB + 1] += qp[Q_GPS_SIG_H] ** 2 * e2
    P[EGB + 2, EGB + 2] += qp[Q_GPS_SIG_V] ** 2 * e2


@njit(cache=True)
def process_noise(dt: float, qp: np.ndarray, dt_notemp: float = -1.0) -> np.ndarray:
    """Discrete process noise Q (NE, NE) for an interval dt; white-noise spectral densities in qp
    (`add_process_noise`; dt_notemp there)."""
    qd = np.zeros((NE, NE))
    add_process_noise(qd, dt, qp, dt_notemp)
    return qd


@njit(cache=True)
def sparse_sandwich(phi: np.ndarray, P: np.ndarray, scan_rows: np.ndarray) -> None:
    """P <- phi P phi^T in place, for a symmetric P and a phi that is the identity but for the rows
    scan_rows (ascending; the others are not read).

    With phi = I + F: phi P phi^T = P + G + G^T + F G^T, G = F P. Only the rows of the attitude,
    velocity, position and GNSS-error states move (F's other rows are zero), each touching a dozen
    columns: G has about 12 rows, built from about 90 non-zeros, instead of two dense 40 x 40 products.
    The moved rows and columns are symmetrised.
    """
    rows = np.empty((scan_rows.shape[0], phi.shape[1]))
    for r in range(scan_rows.shape[0]):
        rows[r] = phi[scan_rows[r]]
    sandwich_rows(rows, scan_rows, P)


@njit(cache=True)
def sandwich_rows(phi_rows: np.ndarray, scan_rows: np.ndarray, P: np.ndarray) -> None:
    """`sparse_sandwich` with the rows of phi that differ from the identity's given as phi_rows
    (len(scan_rows), n): row r is phi's row scan_rows[r] (`transition_rows`)."""
    n = phi_rows.shape[1]
    m = scan_rows.shape[0]
    rows = np.empty(m, np.int64)  # rows of F that are not zero
    cols = np.empty((m, n), np.int64)  # their non-zero columns
    vals = np.empty((m, n))  # and values
    cnt = np.zeros(m, np.int64)
    nr = 0
    for ri in range(m):
        i = scan_rows[ri]
        c = 0
        for k in range(n):
            v = phi_rows[ri, k] - (1.0 if k == i else 0.0)
            if v != 0.0:
                cols[nr, c] = k
                vals[nr, c] = v
                c += 1
        if c:
            rows[nr] = i
            cnt[nr] = c
            nr += 1
    g = np.zeros((nr, n))  # G = F P, its non-zero rows
    for r in range(nr):
        gr = g[r]
        for a in range(cnt[r]):
            f = vals[r, a]
            pk = P[cols[r, a]]
            for j in range(n):
                gr[j] += f * pk[j]
    fgt = np.zeros((nr, nr))  # F G^T on the moved rows and columns
    for r in range(nr):
        for s in range(nr):
            v = 0.0
            for a in range(cnt[r]):
                v += vals[r, a] * g[s, cols[r, a]]
            fgt[r, s] = v
    for r in range(nr):
        i = rows[r]
        pi = P[i]
        gr = g[r]
        for j in range(n):
            pi[j] += gr[j]
    for r in range(nr):
        i = rows[r]
        gr = g[r]
        for j in range(n):
            P[j, i] += gr[j]
    for r in range(nr):
        for s in range(nr):
            P[rows[r], rows[s]] += fgt[r, s]
    for r in range(nr):
        i = rows[r]
        for j in range(n):
            v = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = v
            P[j, i] = v


@njit(cache=True)
def propagate_covariance(P: np.ndarray, x: np.ndarray, acc: np.ndarray, consts: np.ndarray,
                         qp: np.ndarray) -> None:
    """P <- Phi P Phi^T + Q over the accumulated interval (in place); resets the accumulator."""
    dt = acc[ACC_DT]
    if dt <= 0.0:
        return
    rows = np.empty((PHI_ROWS.shape[0], NE))
    transition_rows(x, acc[ACC_DV:ACC_DV + 3], dt, consts, qp[Q_GPS_TAU], acc[ACC_DTH:ACC_DTH + 3], rows,
                    acc[ACC_SDT] / dt)
    sandwich_rows(rows, PHI_ROWS, P)
    add_process_noise(P, dt, qp, acc[ACC_DT_NOTEMP])
    for i in range(3):
        for j in range(3):
            P[EV + i, EV + j] += acc[ACC_QV + 3 * i + j]
    acc[ACC_QV:ACC_QV + 9] = 0.0
    acc[ACC_DV:ACC_DV + 3] = 0.0
    acc[ACC_DTH:ACC_DTH + 3] = 0.0
    acc[ACC_DT] = 0.0
    acc[ACC_N] = 0.0
    acc[ACC_SDT] = 0.0
    acc[ACC_DT_NOTEMP] = 0.0


@njit(cache=True)
def inject(x: np.ndarray, dx: np.ndarray) -> None:
    """Inject an error-state estimate dx (NE,) into the nominal state x (NX,) in place (Sola sec. 6.3.2).

    q <- Exp(dtheta) (x) q (global error); all other blocks additive.
    """
    q = qmul(qexp(dx[ETH:ETH + 3]), x[XQ:XQ + 4].copy())
    x[XQ:XQ + 4] = q / math.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)
    x[XV:XV + 3] += dx[EV:EV + 3]
    x[XP:XP + 3] += dx[EP:EP + 3]
    x[XBG:XBG + 3] += dx[EBG:EBG + 3]
    x[XBA:XBA + 3] += dx[EBA:EBA + 3]
    x[XMN:XMN + 3] += dx[EMN:EMN + 3]
    x[XMB:XMB + 3] += dx[EMB:EMB + 3]
    x[XBB] += dx[EBB]
    x[XGB:XGB + 3] += dx[EGB:EGB + 3]
    x[XMA:XMA + 6] += dx[EMA:EMA + 6]
    x[XMG:XMG + 6] += dx[EMG:EMG + 6]
    x[XKG:XKG + 3] += dx[EKG:EKG + 3]
    x[XSA:XSA + 3] += dx[ESA:ESA + 3]
    x[XSG:XSG + 3] += dx[ESG:ESG + 3]


@njit(cache=True)
def _nonzero_cols(H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(cols (m, n), count (m,)): the columns of each row of H that are not zero (a measurement Jacobian
    touches a few error states: 3 to 12 of 40)."""
    m, n = H.shape
    cols = np.empty((m, n), np.int64)
    cnt = np.zeros(m, np.int64)
    for i in range(m):
        for k in range(n):
            if H[i, k] != 0.0:
                cols[i, cnt[i]] = k
                cnt[i] += 1
    return cols, cnt


@njit(cache=True)
def _hp_s(P: np.ndarray, H: np.ndarray, R: np.ndarray, cols: np.ndarray, cnt: np.ndarray
          ) -> tuple[np.ndarray, np.ndarray]:
    """(H P (m, n), S = H P H^T + R (m, m)) over the non-zeros of H."""
    m, n = H.shape
    hp = np.zeros((m, n))
    for i in range(m):
        for a in range(cnt[i]):
            k = cols[i, a]
            h = H[i, k]
            for j in range(n):
                hp[i, j] += h * P[k, j]
    S = R.copy()
    for i in range(m):
        for j in range(m):
            v = 0.0
            for a in range(cnt[j]):
                k = cols[j, a]
                v += hp[i, k] * H[j, k]
            S[i, j] += v
    return hp, S


@njit(cache=True)
def innovation_stats(P: np.ndarray, H: np.ndarray, r: np.ndarray, R: np.ndarray) -> tuple[float, np.ndarray]:
    """NIS = r^T S^-1 r and S = H P H^T + R for innovation r (m,), H (m, NE), R (m, m)."""
    cols, cnt = _nonzero_cols(H)
    _hp, S = _hp_s(P, H, R, cols, cnt)
    nis = float(r @ np.linalg.solve(S, r))
    return nis, S


@njit(cache=True)
def update(x: np.ndarray, P: np.ndarray, H: np.ndarray, r: np.ndarray, R: np.ndarray,
           hist: np.ndarray) -> None:
    """Kalman update with the Joseph form, then error injection (in place).

    K = P H^T S^-1 with the rows of the consider states (state.CONSIDER_START on) zero (Schmidt-Kalman:
    they are not updated, their covariance and cross-covariances follow from the Joseph form, which holds
    for any gain); dx = K r; P <- (I - K H) P (I - K H)^T + K R K^T (symmetrised). The Joseph form is
    multiplied out in the order that needs no (n, n) x (n, n) product: A = (I - K H) P = P - K (H P),
    then A (I - K H)^T = A - (A H^T) K^T, all over the non-zeros of H (O(n^2 m)).
    The position/velocity correction is also applied to the history ring, so that a later delayed
    measurement is predicted from corrected past states (no double counting of this update).
    """
    m, n = H.shape
    cols, cnt = _nonzero_cols(H)
    hp, S = _hp_s(P, H, R, cols, cnt)
    kt = np.linalg.solve(S, hp)  # K^T (m, n): S symmetric, so (S^-1 H P)^T = P H^T S^-1
    for i in range(m):
        for a in range(CONSIDER_START, n):
            kt[i, a] = 0.0
    dx = np.zeros(n)
    for i in range(m):
        for a in range(n):
            dx[a] += kt[i, a] * r[i]
    A = P.copy()
    for a in range(n):
        for i in range(m):
            k = kt[i, a]
            for b in range(n):
                A[a, b] -= k * hp[i, b]
    B = np.zeros((n, m))  # A H^T
    for j in range(m):
        for c in range(cnt[j]):
            k = cols[j, c]
            h = H[j, k]
            for a in range(n):
                B[a, j] += A[a, k] * h
    C = R @ kt  # R K^T (m, n)
    for a in range(n):
        for j in range(m):
            bj = B[a, j]
            ka = kt[j, a]
            for b in range(n):
                A[a, b] += ka * C[j, b] - bj * kt[j, b]
    for a in range(n):
        for b in range(a, n):
            v = 0.5 * (A[a, b] + A[b, a])
            P[a, b] = v
            P[b, a] = v
    inject(x, dx)
    for i in range(hist.shape[0]):
        for j in range(3):
            hist[i, 1 + j] += dx[EP + j]
            hist[i, 4 + j] += dx[EV + j]


@njit(cache=True)
def history_at(hist: np.ndarray, acc: np.ndarray, t_us: float) -> np.ndarray:
    """Nominal [p(3), v(3), q(4), omega(3)] at time t_us, linearly interpolated from the history ring
    (q between two consecutive IMU samples, renormalised).

    Returns HIST_COLS values [found, p(3), v(3), q(4), omega(3)]; found = 0 if t_us is outside the
    buffered span.
    """
    out = np.zeros(HIST_COLS)
    n = int(acc[ACC_HIST_N])
    L = hist.shape[0]
    i_last = (int(acc[ACC_HIST_I]) - 1) % L
    if n == 0:
        return out
    newer = i_last
    for k in range(n):
        i = (i_last - k) % L
        if hist[i, 0] <= t_us:
            if k == 0:
                out[0] = 1.0
                out[1:] = hist[i, 1:]
                return out
            t0 = hist[i, 0]
            t1 = hist[newer, 0]
            a = (t_us - t0) / (t1 - t0) if t1 > t0 else 0.0
            out[0] = 1.0
            out[1:] = hist[i, 1:] + a * (hist[newer, 1:] - hist[i, 1:])
            qn = math.sqrt(out[HIST_Q] ** 2 + out[HIST_Q + 1] ** 2 + out[HIST_Q + 2] ** 2 + out[HIST_Q + 3] ** 2)
            if qn > 0.0:
                for j in range(4):
                    out[HIST_Q + j] /= qn
            return out
        newer = i
    return out


class Ekf:
    """The filter's arrays and the Python-side entry points. All arrays float64, SI (mag in uT).

    Attributes: x (NX,) nominal state; P (NE, NE) error covariance; acc accumulator; hist history
    ring; consts packed Earth/frame constants (LocalFrame.consts()); qparams process-noise vector.
    """

    def __init__(self, consts: np.ndarray, qparams: np.ndarray, x0: np.ndarray, P0: np.ndarray):
        assert x0.shape == (NX,) and P0.shape == (NE, NE) and qparams.shape == (Q_LEN,)
        self.consts = np.ascontiguousarray(consts, dtype=np.float64)
        self.qparams = np.ascontiguousarray(qparams, dtype=np.float64)
        self.x = np.array(x0, dtype=np.float64)
        self.P = np.array(P0, dtype=np.float64)
        self.acc = np.zeros(ACC_LEN)
        self.hist = np.zeros((HIST_LEN, HIST_COLS))

    def imu(self, t_us: int, gyro: np.ndarray, accel: np.ndarray, dt: float) -> None:
        """One IMU sample (body rates rad/s, specific force m/s^2) ending an interval of dt s."""
        imu_step(self.x, self.acc, self.hist, float(t_us), gyro, accel, dt, self.consts)

    def temperature(self, temp_degc: float) -> None:
        """The IMU's temperature reading (degC) for the next sample (`set_temperature`)."""
        set_temperature(self.acc, temp_degc)

    def propagate_covariance(self) -> None:
        """Bring P up to the current nominal time (call before any fusion or NEES evaluation)."""
        if self.acc[ACC_DT] > 0.0:
            propagate_covariance(self.P, self.x, self.acc, self.consts, self.qparams)

    @property
    def pending_dt(self) -> float:
        """Time since the last covariance propagation, s."""
        return float(self.acc[ACC_DT])

    def history(self, t_us: int) -> np.ndarray | None:
        """Nominal (p_n0 (3,), v_n0 (3,), q_body_to_n0 (4,), corrected body rate (3,)) at t_us as one (13,)
        array, or None if not buffered."""
        h = history_at(self.hist, self.acc, float(t_us))
        return h[1:] if h[0] > 0.5 else None

    def attitude_at(self, q_hist: np.ndarray) -> np.ndarray:
        """The attitude q_body_to_n0 at a past time whose history row holds q_hist, with the corrections
        made after the newest row: q_x (x) q_last^-1 (x) q_hist = Exp(dtheta) (x) q_hist, q_last the
        newest row's (written by the IMU sample q_x was propagated to, Exp(dtheta) the global corrections
        of the updates since). The history's attitudes are not corrected by updates, unlike its positions
        and velocities (`update`: a quaternion product per row and update would cost more than the
        update); the corrections between q_hist's row and the newest are left out (those of the updates
        within the delay: well under a milliradian)."""
        i_last = (int(self.acc[ACC_HIST_I]) - 1) % self.hist.shape[0]
        q_last = self.hist[i_last, HIST_Q:HIST_Q + 4]
        q = qmul(qmul(self.x[XQ:XQ + 4].copy(), q_last * np.array([1.0, -1.0, -1.0, -1.0])),
                 np.ascontiguousarray(q_hist, dtype=np.float64))
        return q / math.sqrt(float(q @ q))

    def warmup(self) -> None:
        """Compile (or load from cache) every kernel once, on throw-away arrays."""
        e = Ekf(self.consts, self.qparams, self.x, self.P)
        z3 = np.zeros(3)
        e.temperature(20.0)
        e.imu(0, z3, np.array([0.0, 0.0, -9.8]), 0.0)
        e.imu(1000, z3, np.array([0.0, 0.0, -9.8]), 1e-3)
        e.propagate_covariance()
        H = np.zeros((1, NE))
        H[0, EP] = 1.0
        innovation_stats(e.P, H, np.zeros(1), np.eye(1))
        update(e.x, e.P, H, np.zeros(1), np.eye(1), e.hist)
        e.history(500)
        qlog(e.x[XQ:XQ + 4].copy())
