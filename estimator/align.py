"""Alignment (static on the launch rail, or in flight) and lift-off detection.

Coarse alignment (Groves 2013, sec. 5.6.2 "leveling" and 6.1 "magnetic heading"): at rest the mean
specific force is f_b = -C^T g_n, so roll = atan2(-f_y, -f_z), pitch = atan2(f_x, sqrt(f_y^2 + f_z^2));
the levelled magnetometer gives the magnetic heading, plus the declination (if known) for true heading.
The Earth-field state is then the measured field rotated into n0 (consistent with the chosen heading),
so heading errors show up as a common rotation of attitude and field, resolved in flight by GPS
velocity under acceleration.

In-flight alignment (`flight_alignment`), for an estimator started or restarted after lift-off: attitude
from the GPS velocity direction (body x) and the magnetometer against the World Magnetic Model (TRIAD),
position and velocity from the GPS fix. It needs a vehicle flying nose first (before apogee).
"""

from __future__ import annotations

import math

import numpy as np

from earthmodel.geodesy import euler321_to_quat, quat_to_euler321
from estimator.ekf import qdcm
from estimator.summary import dcm_to_quat


def euler_to_quat(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """ZYX (yaw, pitch, roll) Euler angles, rad -> q_body_to_ned [w, x, y, z]."""
    return np.array(euler321_to_quat.py_func(roll, pitch, yaw))


def quat_to_euler(q: np.ndarray) -> tuple[float, float, float]:
    """q_body_to_ned [w, x, y, z] -> (roll, pitch, yaw) rad, ZYX convention."""
    w, x, y, z = q
    return quat_to_euler321.py_func(w, x, y, z)


def quat_to_euler_rows(q: np.ndarray) -> np.ndarray:
    """`quat_to_euler` of each row of q (n, 4) -> (n, 3) rad: roll, pitch, yaw."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    out = np.empty((len(q), 3))
    out[:, 0] = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    out[:, 1] = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    out[:, 2] = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return out


def coarse_alignment(f_mean_b: np.ndarray, m_mean_b_uT: np.ndarray | None, declination_rad: float = 0.0
                     ) -> tuple[np.ndarray, np.ndarray | None]:
    """Mean specific force (3,) m/s^2 and mean field (3,) uT, body FRD, at rest -> (q_body_to_ned (4,),
    Earth field in NED (3,) uT or None). Heading 0 if no magnetometer."""
    fx, fy, fz = f_mean_b
    roll = math.atan2(-fy, -fz)
    pitch = math.atan2(fx, math.hypot(fy, fz))
    yaw = 0.0
    if m_mean_b_uT is not None:
        q_level = euler_to_quat(roll, pitch, 0.0)
        m_h = qdcm(q_level) @ np.asarray(m_mean_b_uT, dtype=np.float64)  # levelled field
        yaw = math.atan2(-m_h[1], m_h[0]) + declination_rad
    q = euler_to_quat(roll, pitch, yaw)
    m_n = None if m_mean_b_uT is None else qdcm(q) @ np.asarray(m_mean_b_uT, dtype=np.float64)
    return q, m_n


class StaticAccumulator:
    """Running means of specific force, angular rate and field while the vehicle sits still."""

    def __init__(self) -> None:
        self.n_imu = 0
        self.f_sum = np.zeros(3)
        self.w_sum = np.zeros(3)
        self.n_mag = 0
        self.m_sum = np.zeros(3)
        self.t0_us: int | None = None

    def add_imu(self, t_us: int, gyro, accel) -> None:
        if self.t0_us is None:
            self.t0_us = t_us
        self.n_imu += 1
        self.f_sum += accel
        self.w_sum += gyro

    def add_mag(self, m) -> None:
        self.n_mag += 1
        self.m_sum += m

    def span_s(self, t_us: int) -> float:
        return 0.0 if self.t0_us is None else (t_us - self.t0_us) * 1e-6

    @property
    def f_mean(self) -> np.ndarray:
        return self.f_sum / max(self.n_imu, 1)

    @property
    def w_mean(self) -> np.ndarray:
        return self.w_sum / max(self.n_imu, 1)

    @property
    def m_mean(self) -> np.ndarray | None:
        return self.m_sum / self.n_mag if self.n_mag else None


class LiftoffDetector:
    """Lift-off when |f| exceeds the rest value by `threshold_mps2` for `n_consecutive` IMU samples."""

    def __init__(self, g_ref_mps2: float = 9.80, threshold_mps2: float = 3.0, n_consecutive: int = 5):
        self.g_ref = g_ref_mps2
        self.threshold = threshold_mps2
        self.n = n_consecutive
        self.count = 0
        self.t_liftoff_us: int | None = None

    @property
    def flying(self) -> bool:
        return self.t_liftoff_us is not None

    def update(self, t_us: int, accel) -> bool:
        if self.t_liftoff_us is not None:
            return True
        a = math.sqrt(accel[0] ** 2 + accel[1] ** 2 + accel[2] ** 2)
        if a - self.g_ref > self.threshold:
            self.count += 1
            if self.count >= self.n:
                self.t_liftoff_us = t_us
                return True
        else:
            self.count = 0
        return False


def is_static_sample(gyro_radps, accel_mps2, g_ref_mps2: float = 9.80, f_tol_mps2: float = 1.5,
                     w_max_radps: float = 0.2) -> bool:
    """Could this IMU sample come from a vehicle at rest? |f| within f_tol of g and |w| below w_max.

    Rest is necessary for the static alignment (the mean specific force is then -g); a sample that fails
    this (an estimator started in flight, or in the coast after burnout where |f| < g) restarts the
    accumulation. The tolerances cover the default suite's noise (accelerometer 0.05 m/s^2 rms per
    sample, gyro 8e-3 rad/s rms) with a wide margin and reject any powered or ballistic flight.
    """
    f = math.sqrt(accel_mps2[0] ** 2 + accel_mps2[1] ** 2 + accel_mps2[2] ** 2)
    w = math.sqrt(gyro_radps[0] ** 2 + gyro_radps[1] ** 2 + gyro_radps[2] ** 2)
    return abs(f - g_ref_mps2) < f_tol_mps2 and w < w_max_radps


def flight_alignment(v_n0_mps: np.ndarray, m_body_uT: np.ndarray, m_ref_n0_uT: np.ndarray) -> np.ndarray:
    """In-flight alignment of a vehicle flying nose first: q_body_to_n0 (4,) by TRIAD (Shuster & Oh 1981).

    Primary pair: the body x axis and the direction of the GPS velocity (a statically stable rocket
    weathercocks into its air-relative velocity; the angle of attack and the wind are the error, a few
    degrees at the speeds where this is used). Secondary pair: the measured field (body) and the World
    Magnetic Model's field (n0), which fixes the roll about the velocity. Raises ValueError when the two
    reference directions are nearly parallel (no roll information).
    """
    b1 = np.array([1.0, 0.0, 0.0])
    r1 = np.asarray(v_n0_mps, dtype=np.float64) / np.linalg.norm(v_n0_mps)
    b2 = np.cross(b1, np.asarray(m_body_uT, dtype=np.float64))
    r2 = np.cross(r1, np.asarray(m_ref_n0_uT, dtype=np.float64))
    nb, nr = np.linalg.norm(b2), np.linalg.norm(r2)
    if nb < 0.1 * np.linalg.norm(m_body_uT) or nr < 0.1 * np.linalg.norm(m_ref_n0_uT):
        raise ValueError("velocity and magnetic field nearly parallel: roll unobservable")
    b2, r2 = b2 / nb, r2 / nr
    tb = np.column_stack([b1, b2, np.cross(b1, b2)])
    tr = np.column_stack([r1, r2, np.cross(r1, r2)])
    c_b2n = tr @ tb.T  # v_n0 = C v_body
    return dcm_to_quat(c_b2n)
