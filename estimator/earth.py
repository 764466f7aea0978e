"""The estimator's Earth model: WGS-84 ellipsoid, J2 gravitation, Earth rotation, the launch-site frame.

The formulas and constants are the shared ones of `earthmodel.geodesy` (the same the simulator's
default Earth model uses: a rotating WGS-84 Earth with J2 gravitation, docs/ARCHITECTURE.md); here
they get the estimator's array interface and its local frame n0. The estimator knows the rocket and
its world only through the link: it never imports `sim`. All functions are SI: radians, metres, m/s^2.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from earthmodel import geodesy as geo
from earthmodel.geodesy import GM_M3PS2  # noqa: F401 (estimator.ekf imports it from here)

A_M = geo.WGS84_A_M  # semi-major axis, m
F = geo.WGS84_F  # flattening
E2 = geo.WGS84_E2  # first eccentricity squared
B_M = geo.WGS84_B_M
J2 = geo.J2_WGS84  # second zonal harmonic (unnormalised)
OMEGA_E_RADPS = geo.OMEGA_EARTH_RADPS  # Earth rotation rate


@njit(cache=True)
def geodetic_to_ecef(lat_rad: float, lon_rad: float, h_m: float) -> np.ndarray:
    """WGS-84 geodetic (rad, rad, m ellipsoidal) -> ECEF position (3,) m."""
    out = np.empty(3)
    out[0], out[1], out[2] = geo.geodetic_to_ecef(A_M, E2, lat_rad, lon_rad, h_m)
    return out


@njit(cache=True)
def ecef_to_geodetic(r: np.ndarray) -> tuple[float, float, float]:
    """ECEF position (3,) m -> (lat rad, lon rad, ellipsoidal height m) (`earthmodel.geodesy.ecef_to_geodetic`)."""
    return geo.ecef_to_geodetic(A_M, F, r[0], r[1], r[2])


@njit(cache=True)
def n0_height_up(p_n0: np.ndarray, consts: np.ndarray) -> tuple[float, np.ndarray]:
    """Ellipsoidal height (m) of the n0 position p_n0 (3,) and the geodetic 'up' unit vector there in n0
    axes (3,), the gradient of the height w.r.t. p_n0; consts as `LocalFrame.consts`."""
    c = consts[3:12]  # C_n0_e, row-major
    r = np.empty(3)
    for i in range(3):
        r[i] = consts[i] + c[i] * p_n0[0] + c[3 + i] * p_n0[1] + c[6 + i] * p_n0[2]  # r0 + C^T p
    h, sl, cl, so, co = geo.geodetic_sc(A_M, F, r[0], r[1], r[2])
    ue = (cl * co, cl * so, sl)  # up, ECEF
    up = np.empty(3)
    for i in range(3):
        up[i] = c[3 * i] * ue[0] + c[3 * i + 1] * ue[1] + c[3 * i + 2] * ue[2]
    return h, up


@njit(cache=True)
def ecef_to_ned_matrix(lat_rad: float, lon_rad: float) -> np.ndarray:
    """C such that v_ned = C @ v_ecef, for the NED frame at (lat, lon). Shape (3, 3)."""
    c = np.empty((3, 3))
    (c[0, 0], c[0, 1], c[0, 2], c[1, 0], c[1, 1], c[1, 2], c[2, 0], c[2, 1],
     c[2, 2]) = geo.c_ecef_to_ned9(math.sin(lat_rad), math.cos(lat_rad), math.sin(lon_rad), math.cos(lon_rad))
    return c


@njit(cache=True)
def gravitation_ecef(r: np.ndarray) -> np.ndarray:
    """J2 gravitational acceleration (no centrifugal term) at ECEF position r (3,) m -> (3,) m/s^2
    (`earthmodel.geodesy.gravitation_j2`)."""
    out = np.empty(3)
    out[0], out[1], out[2] = geo.gravitation_j2(GM_M3PS2, J2, A_M, r[0], r[1], r[2])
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
