"""The estimator's own Earth model: WGS-84 ellipsoid, J2 gravitation, Earth rotation.

Independent of `sim` on purpose (the estimator knows the rocket and its world only through the link).
It matches the simulator's default Earth model as announced in docs/ARCHITECTURE.md: a rotating WGS-84
Earth with J2 gravitation.

Formulas: geodetic <-> ECEF from the WGS-84 definition (NIMA TR8350.2, ch. 4 and 10); J2 gravitation
from the zonal harmonic expansion truncated after J2 (e.g. Groves, "Principles of GNSS, inertial and
multisensor integrated navigation", 2nd ed., eq. 2.142). All functions are SI: radians, metres, m/s^2.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

A_M = 6378137.0  # WGS-84 semi-major axis, m
F = 1.0 / 298.257223563  # flattening
E2 = F * (2.0 - F)  # first eccentricity squared
B_M = A_M * (1.0 - F)
GM_M3PS2 = 3.986004418e14  # Earth gravitational parameter
J2 = 1.082629821313e-3  # WGS-84 (EGM96) second zonal harmonic (unnormalised)
OMEGA_E_RADPS = 7.292115e-5  # Earth rotation rate


@njit(cache=True)
def geodetic_to_ecef(lat_rad: float, lon_rad: float, h_m: float) -> np.ndarray:
    """WGS-84 geodetic (rad, rad, m ellipsoidal) -> ECEF position (3,) m."""
    s, c = math.sin(lat_rad), math.cos(lat_rad)
    rn = A_M / math.sqrt(1.0 - E2 * s * s)
    out = np.empty(3)
    out[0] = (rn + h_m) * c * math.cos(lon_rad)
    out[1] = (rn + h_m) * c * math.sin(lon_rad)
    out[2] = (rn * (1.0 - E2) + h_m) * s
    return out


@njit(cache=True)
def ecef_to_geodetic(r: np.ndarray) -> tuple[float, float, float]:
    """ECEF position (3,) m -> (lat rad, lon rad, ellipsoidal height m). Iterative, exact to < 1 mm."""
    x, y, z = r[0], r[1], r[2]
    p = math.sqrt(x * x + y * y)
    lon = math.atan2(y, x)
    lat = math.atan2(z, p * (1.0 - E2))
    h = 0.0
    for _ in range(6):
        s = math.sin(lat)
        rn = A_M / math.sqrt(1.0 - E2 * s * s)
        c = math.cos(lat)
        if abs(c) > 1e-9:
            h = p / c - rn
        else:
            h = abs(z) - B_M
        lat = math.atan2(z, p * (1.0 - E2 * rn / (rn + h)))
    return lat, lon, h


@njit(cache=True)
def n0_height_up(p_n0: np.ndarray, consts: np.ndarray) -> tuple[float, np.ndarray]:
    """Ellipsoidal height (m) of the n0 position p_n0 (3,) and the geodetic 'up' unit vector there in n0
    axes (3,), the gradient of the height w.r.t. p_n0; consts as `LocalFrame.consts`."""
    c = consts[3:12]  # C_n0_e, row-major
    r = np.empty(3)
    for i in range(3):
        r[i] = consts[i] + c[i] * p_n0[0] + c[3 + i] * p_n0[1] + c[6 + i] * p_n0[2]  # r0 + C^T p
    lat, lon, h = ecef_to_geodetic(r)
    cl = math.cos(lat)
    ue = (cl * math.cos(lon), cl * math.sin(lon), math.sin(lat))  # up, ECEF
    up = np.empty(3)
    for i in range(3):
        up[i] = c[3 * i] * ue[0] + c[3 * i + 1] * ue[1] + c[3 * i + 2] * ue[2]
    return h, up


@njit(cache=True)
def ecef_to_ned_matrix(lat_rad: float, lon_rad: float) -> np.ndarray:
    """C such that v_ned = C @ v_ecef, for the NED frame at (lat, lon). Shape (3, 3)."""
    sl, cl = math.sin(lat_rad), math.cos(lat_rad)
    so, co = math.sin(lon_rad), math.cos(lon_rad)
    c = np.empty((3, 3))
    c[0, 0] = -sl * co
    c[0, 1] = -sl * so
    c[0, 2] = cl
    c[1, 0] = -so
    c[1, 1] = co
    c[1, 2] = 0.0
    c[2, 0] = -cl * co
    c[2, 1] = -cl * so
    c[2, 2] = -sl
    return c


@njit(cache=True)
def gravitation_ecef(r: np.ndarray) -> np.ndarray:
    """J2 gravitational acceleration (no centrifugal term) at ECEF position r (3,) m -> (3,) m/s^2.

    g = -GM/r^3 * [x (1 + k (1 - 5 z^2/r^2)), y (1 + k (1 - 5 z^2/r^2)), z (1 + k (3 - 5 z^2/r^2))],
    k = 1.5 J2 (a/r)^2.
    """
    x, y, z = r[0], r[1], r[2]
    r2 = x * x + y * y + z * z
    rn = math.sqrt(r2)
    k = 1.5 * J2 * A_M * A_M / r2
    zz = 5.0 * z * z / r2
    m = -GM_M3PS2 / (r2 * rn)
    out = np.empty(3)
    out[0] = m * x * (1.0 + k * (1.0 - zz))
    out[1] = m * y * (1.0 + k * (1.0 - zz))
    out[2] = m * z * (1.0 + k * (3.0 - zz))
    return out


@njit(cache=True)
def gravity_ecef(r: np.ndarray) -> np.ndarray:
    """Gravity = J2 gravitation + centrifugal acceleration of the rotating Earth, ECEF (3,) m/s^2."""
    g = gravitation_ecef(r)
    w2 = OMEGA_E_RADPS * OMEGA_E_RADPS
    g[0] += w2 * r[0]
    g[1] += w2 * r[1]
    return g


class LocalFrame:
    """The launch-site frame n0: NED axes at a reference point, fixed to the Earth.

    p_n0 = C_n0_e @ (r_ecef - r0_ecef); the Earth rate in n0 is C_n0_e @ [0, 0, OMEGA_E].
    """

    def __init__(self, lat_deg: float, lon_deg: float, alt_m: float):
        self.lat0_rad = math.radians(lat_deg)
        self.lon0_rad = math.radians(lon_deg)
        self.alt0_m = float(alt_m)
        self.r0_ecef = geodetic_to_ecef(self.lat0_rad, self.lon0_rad, self.alt0_m)
        self.c_n0_e = ecef_to_ned_matrix(self.lat0_rad, self.lon0_rad)
        self.omega_ie_n0 = self.c_n0_e @ np.array([0.0, 0.0, OMEGA_E_RADPS])

    def consts(self) -> np.ndarray:
        """Packed constants for the numba kernels: [r0_ecef(3), C_n0_e row-major(9), omega_ie_n0(3)], (15,)."""
        return np.concatenate([self.r0_ecef, self.c_n0_e.ravel(), self.omega_ie_n0])

    def geodetic_to_n0(self, lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
        """WGS-84 geodetic (deg, deg, m) -> n0 position (3,) m."""
        r = geodetic_to_ecef(math.radians(lat_deg), math.radians(lon_deg), alt_m)
        return self.c_n0_e @ (r - self.r0_ecef)

    def n0_to_geodetic(self, p_n0: np.ndarray) -> tuple[float, float, float]:
        """n0 position (3,) m -> (lat deg, lon deg, ellipsoidal height m)."""
        lat, lon, h = ecef_to_geodetic(self.r0_ecef + self.c_n0_e.T @ p_n0)
        return math.degrees(lat), math.degrees(lon), h

    def c_ned_n0(self, lat_deg: float, lon_deg: float) -> np.ndarray:
        """C such that v_ned(at lat, lon) = C @ v_n0. Shape (3, 3)."""
        return ecef_to_ned_matrix(math.radians(lat_deg), math.radians(lon_deg)) @ self.c_n0_e.T

    def up_n0(self, p_n0: np.ndarray) -> np.ndarray:
        """Geodetic 'up' unit vector at p_n0 expressed in n0, (3,): the gradient of height w.r.t. p_n0."""
        lat, lon, _ = ecef_to_geodetic(self.r0_ecef + self.c_n0_e.T @ p_n0)
        c = self.c_ned_n0(math.degrees(lat), math.degrees(lon))
        return -c[2, :]
