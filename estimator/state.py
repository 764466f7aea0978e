"""The filter's state layout: declared once here, indexed by name everywhere else.

Nominal state ``x`` (length `NX`, float64) and error state ``dx`` / covariance ``P`` (`NE` x `NE`).

Frames and units
----------------
* ``n0``: the launch-site NED frame, a fixed Cartesian frame rigidly attached to the rotating Earth, with
  origin at the reference point (the surveyed pad, or the first GPS fix) on the WGS-84 ellipsoid.
  Position and velocity live in it (velocity relative to the Earth). Near the pad it coincides with the
  local NED frame; far away the two differ by the transport rotation, which `estimator.earth` applies
  when comparing with truth.
* ``q_body_to_n0``: Hamilton quaternion [w, x, y, z], v_n0 = q * v_body * q^-1; body axes FRD.
* Attitude error is the *global* small angle (Sola, "Quaternion kinematics for the error-state Kalman
  filter", 2017, sec. 7.2 "global angular error"): q_true = Exp(dtheta) (x) q_nominal, dtheta in n0.

Nominal state (NX = 47, error state NE = 52)
---------------------------------------------
q(4) [-], v_n0_mps(3), p_n0_m(3), gyro bias b_g (3) rad/s, accel bias b_a (3) m/s^2,
Earth field m_n0_uT (3) microtesla, magnetometer bias b_m (3) microtesla (body), baro bias b_baro (1) m,
GPS position error (Gauss-Markov) b_gps (3) m in n0, accelerometer cross-axis misalignment M_a (6, the
off-diagonal terms of a_meas = (I + M_a) f + b_a, dimensionless; `MISALIGN_IJ` gives (row, column)),
gyroscope cross-axis misalignment M_g and g-sensitivity k_g (6 and 3: w_meas = (I + M_g) w + b_g + k_g * f,
M_g in the same order, k_g per axis in (rad/s)/(m/s^2), f the specific force).

Why the misalignment states: a rocket's specific force points along body x for the whole burn (and on
the rail), so a cross-axis term m_zx (m_yx) adds m_zx f_x to the z (y) reading, which is exactly what a
pitch (yaw) tilt error of m_zx rad does. The bias/tilt separation the filter gets from the change of f_x
between rail (1 g) and burn (2 g) then lands on tilt + m: with the BMI088's 0.5 % cross-axis sensitivity
(0.29 deg) unmodelled, the filter reported 0.1 deg of tilt sigma for a 0.3 deg error (NEES 18-38 on the
real flight). With these states (prior sigma = the datasheet cross-axis figure) the covariance carries
that ambiguity honestly.

Why the gyro misalignment states: the rocket turns over at apogee (about 175 deg of pitch in 20 s on
the thesis flight), and a 0.5 % cross-axis term turns that into 0.9 deg of roll and yaw error. Around the
magnetic field vector the magnetometer cannot see it, and in the ballistic descent the accelerometer
cannot either, so unmodelled it stays (tilt error 0.8 deg against a 0.3 deg sigma after apogee). With
the states, the filter's covariance grows with the rotation and the magnetometer's view of the other two
axes during the turn estimates the terms, which corrects the third axis through their correlation.

Why the g-sensitivity states: a MEMS gyro reads about 0.1 deg/s per g of specific force along its axis
(BMI088). The rail measurement folds the 1 g of the rail into the bias; in the burn (2 g) and under the
drag of the supersonic descent (-2 to -3 g along body x) the roll rate is then off by 0.1-0.3 deg/s, and
in the descent the body axis points almost along the magnetic field, where the magnetometer cannot see
roll. The bias random walk cannot follow such steps; the burn (f_x changing from 1 to 2 g, with the
magnetometer seeing the roll) makes k_g observable before the descent needs it.

Why the scale-factor states (s_a, s_g: the diagonal of the same matrices, a = (I + diag(s_a) + M_a) f + b_a,
w = (I + diag(s_g) + M_g) w + ...): a MEMS part's sensitivity moves with temperature (BMI088 gyro 0.03 %/K:
0.9 % at -5 degC, 30 K below its reference), and a rocket spinning at 6 rad/s then integrates a roll error of
3 deg/s that the bias cannot absorb (it scales with the rate); an 18 g burn turns 0.1 % of accelerometer
scale into 0.18 m/s^2 along the thrust. Their prior is the datasheet's scale tolerance and temperature
coefficient times the sensor's distance from 25 degC at alignment (`estimator.spec`); the spin (gyro x),
the turn over at apogee (y, z) and the burn against GPS (accelerometer x) observe them.

Why the temperature coefficients (consider states k_Tg, k_Ta, in the error state only: 3 + 3, per axis,
gyro (rad/s)/K and accelerometer (m/s^2)/K): a MEMS bias moves with the sensor's temperature (BMI088 gyro
0.015 deg/s/K), b(T) = b + k_T (T - T_ref), and the bay cools by 0.6-2.4 K over the profile flights (the
sensor's first-order lag towards the falling static temperature): a ramp of the bias that a random walk
models badly (its variance grows linearly from the start; a ramp's error grows with (T - T_ref)^2 and is
the same error at every instant, not independent steps). The filter reads the sensor's temperature
(HIL_SENSOR, `estimator.decode.SensorTick.imu_temperature_degc`), takes T_ref at the filter's start (the
rest data measure b there) and carries k_T as Schmidt "consider" parameters (Schmidt 1966; Simon, Optimal
State Estimation, 2006, sec. 7.5; Brink, "Partial-update Schmidt-Kalman filter", JGCD 40(9), 2017): in the
covariance, with the datasheet's temperature coefficient as prior 1 sigma, entering the transition as
dtheta' = -C dk_Tg dT, dv' = -C dk_Ta dT (dT = T - T_ref), never updated (their Kalman gain rows are zero,
`estimator.ekf.update`) and never estimated (no nominal state: a flight's few kelvin of temperature change
do not observe them, and an estimate that the data cannot correct is not kept). Without a temperature the
filter keeps the random walk of `estimator.spec` instead.

The first 22 states are the thesis's insfilterMARG set (with a baro bias instead of nothing); the three
Gauss-Markov GPS-error states model the correlated GPS error so the filter stays consistent
(a white-noise GPS model is inconsistent: the GNSS error is nearly a slow bias).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Block(NamedTuple):
    """A contiguous block of a state vector: ``x[blk.idx]`` or ``x[blk.start:blk.stop]``."""

    start: int
    stop: int

    @property
    def idx(self) -> slice:
        return slice(self.start, self.stop)

    @property
    def size(self) -> int:
        return self.stop - self.start


def _layout(spec: list[tuple[str, int]]) -> dict[str, Block]:
    out: dict[str, Block] = {}
    i = 0
    for name, n in spec:
        out[name] = Block(i, i + n)
        i += n
    return out


#: nominal state blocks: name -> Block
NOMINAL = _layout(
    [
        ("q", 4),  # q_body_to_n0 [w, x, y, z]
        ("vel", 3),  # v_n0_mps
        ("pos", 3),  # p_n0_m
        ("gyro_bias", 3),  # rad/s, body
        ("accel_bias", 3),  # m/s^2, body
        ("mag_earth", 3),  # uT, n0
        ("mag_bias", 3),  # uT, body
        ("baro_bias", 1),  # m: a pressure offset as the height it makes at the pad (`estimator.fusion.baro`)
        ("gps_bias", 3),  # m, n0 (GPS position minus true position, Gauss-Markov)
        ("accel_misalign", 6),  # accelerometer cross-axis terms [xy, xz, yx, yz, zx, zy], dimensionless
        ("gyro_misalign", 6),  # gyroscope cross-axis terms, same order, dimensionless
        ("gyro_gsens", 3),  # gyroscope g-sensitivity per axis, (rad/s)/(m/s^2)
        ("accel_scale", 3),  # accelerometer scale-factor error per axis, dimensionless
        ("gyro_scale", 3),  # gyroscope scale-factor error per axis, dimensionless
    ]
)
#: error-state blocks: the quaternion becomes a 3-vector small angle, everything else is additive; the
#: consider parameters at the end have no nominal counterpart
ERROR = _layout(
    [
        ("theta", 3),  # rad, global (n0) small angle
        ("vel", 3),
        ("pos", 3),
        ("gyro_bias", 3),
        ("accel_bias", 3),
        ("mag_earth", 3),
        ("mag_bias", 3),
        ("baro_bias", 1),
        ("gps_bias", 3),
        ("accel_misalign", 6),
        ("gyro_misalign", 6),
        ("gyro_gsens", 3),
        ("accel_scale", 3),
        ("gyro_scale", 3),
        # consider parameters (last, contiguous from `CONSIDER_START`: covariance only, never updated)
        ("gyro_temp", 3),  # gyroscope bias temperature coefficient per axis, (rad/s)/K
        ("accel_temp", 3),  # accelerometer bias temperature coefficient per axis, (m/s^2)/K
    ]
)
NX = max(b.stop for b in NOMINAL.values())
NE = max(b.stop for b in ERROR.values())

# Integer start indices for the numba kernels (they cannot take dicts). Generated from the layout above.
XQ = NOMINAL["q"].start
XV = NOMINAL["vel"].start
XP = NOMINAL["pos"].start
XBG = NOMINAL["gyro_bias"].start
XBA = NOMINAL["accel_bias"].start
XMN = NOMINAL["mag_earth"].start
XMB = NOMINAL["mag_bias"].start
XBB = NOMINAL["baro_bias"].start
XGB = NOMINAL["gps_bias"].start
XMA = NOMINAL["accel_misalign"].start
XMG = NOMINAL["gyro_misalign"].start
XKG = NOMINAL["gyro_gsens"].start
XSA = NOMINAL["accel_scale"].start
XSG = NOMINAL["gyro_scale"].start

ETH = ERROR["theta"].start
EV = ERROR["vel"].start
EP = ERROR["pos"].start
EBG = ERROR["gyro_bias"].start
EBA = ERROR["accel_bias"].start
EMN = ERROR["mag_earth"].start
EMB = ERROR["mag_bias"].start
EBB = ERROR["baro_bias"].start
EGB = ERROR["gps_bias"].start
EMA = ERROR["accel_misalign"].start
EMG = ERROR["gyro_misalign"].start
EKG = ERROR["gyro_gsens"].start
ESA = ERROR["accel_scale"].start
ESG = ERROR["gyro_scale"].start
EGT = ERROR["gyro_temp"].start
EAT = ERROR["accel_temp"].start
#: the first consider parameter of the error state: blocks from here on have no nominal state and a zero gain
CONSIDER_START = EGT
CONSIDER_BLOCKS = ("gyro_temp", "accel_temp")
#: (row i, column j) of the misalignment matrix M (accelerometer M_a, gyroscope M_g) for component k
MISALIGN_IJ = ((0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1))

#: error blocks that are directly comparable with truth (used for NEES): attitude, velocity, position
NEES_BLOCKS = ("theta", "vel", "pos")


def nees_indices() -> np.ndarray:
    """Indices into the error state of the NEES blocks, shape (9,)."""
    return np.concatenate([np.arange(ERROR[b].start, ERROR[b].stop) for b in NEES_BLOCKS])


def nominal_names() -> list[str]:
    """One name per nominal-state component, e.g. ``vel[0]``, length NX."""
    return [f"{k}[{i}]" for k, b in NOMINAL.items() for i in range(b.size)]


def error_names() -> list[str]:
    """One name per error-state component, length NE."""
    return [f"{k}[{i}]" for k, b in ERROR.items() for i in range(b.size)]


def initial_nominal() -> np.ndarray:
    """A nominal state at rest, level, at the origin: identity quaternion, zeros elsewhere. Shape (NX,)."""
    x = np.zeros(NX)
    x[XQ] = 1.0
    return x
