"""Static alignment on the launch rail, and lift-off detection.

Coarse alignment (Groves 2013, sec. 5.6.2 "leveling" and 6.1 "magnetic heading"): at rest the mean
specific force is f_b = -C^T g_n, so roll = atan2(-f_y, -f_z), pitch = atan2(f_x, sqrt(f_y^2 + f_z^2));
the levelled magnetometer gives the magnetic heading, plus the declination (if known) for true heading.
The Earth-field state is then the measured field rotated into n0 (consistent with the chosen heading),
so heading errors show up as a common rotation of attitude and field, resolved in flight by GPS
velocity under acceleration.
"""

from __future__ import annotations

import math

import numpy as np

from estimator.ekf import qdcm


def euler_to_quat(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """ZYX (yaw, pitch, roll) Euler angles, rad -> q_body_to_ned [w, x, y, z]."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ])


def quat_to_euler(q: np.ndarray) -> tuple[float, float, float]:
    """q_body_to_ned [w, x, y, z] -> (roll, pitch, yaw) rad, ZYX convention."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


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
