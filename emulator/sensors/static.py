"""Truth of a vehicle standing still on the launch rail (for `rockethil sensors --static`, Allan records, tests).

The rail points at elevation `rail_elevation_deg` (90 = vertical) and azimuth `rail_azimuth_deg`
(from north, clockwise); body x lies along the rail towards the nose, so
q_body_to_ned = q_z(azimuth) * q_y(elevation) (Hamilton), which for a vertical rail turns body x to up.
At rest relative to the rotating Earth (WGS84):
- angular rate relative to inertial = Earth rate, NED components Omega [cos lat, 0, -sin lat]
  (Titterton & Weston eq. 3.71), resolved in body axes;
- specific force f = -g_ned, g the normal gravity (Somigliana, WGS84, with the free-air correction
  -3.086e-6 /s^2 per metre; gravitation plus centrifugal), so a vertical rocket reads about +9.80 on body x;
- static pressure, temperature, density of the US Standard Atmosphere 1976 (`ambiance`) at the launch
  altitude.
Columns are broadcast views (no memory per row except t_us), so hours at 1 kHz are cheap.
"""

from __future__ import annotations

import math

import numpy as np

from earthmodel.geodesy import OMEGA_EARTH_RADPS, WGS84_A_M, WGS84_E2, geodetic_to_ecef
from emulator.sensors._util import rotate_ned_to_body


def normal_gravity_mps2(lat_rad: float, h_m: float) -> float:
    """WGS84 normal gravity (Somigliana closed form) with the linear free-air correction, m/s^2."""
    s2 = math.sin(lat_rad) ** 2
    g0 = 9.7803253359 * (1.0 + 0.00193185265241 * s2) / math.sqrt(1.0 - 0.00669437999013 * s2)
    return g0 - 3.086e-6 * h_m


def rail_quaternion(elevation_deg: float, azimuth_deg: float) -> np.ndarray:
    """q_body_to_ned [w, x, y, z] of a vehicle on a rail: yaw = azimuth, then pitch = elevation."""
    p, y = math.radians(elevation_deg) / 2.0, math.radians(azimuth_deg) / 2.0
    qz = np.array([math.cos(y), 0.0, 0.0, math.sin(y)])
    qy = np.array([math.cos(p), 0.0, math.sin(p), 0.0])
    w1, x1, y1, z1 = qz
    w2, x2, y2, z2 = qy
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def rail_trajectory(meta: dict, duration_s: float, dt_us: int, *, rail_elevation_deg: float = 90.0,
                    rail_azimuth_deg: float = 0.0, cg_from_nose_m: float = 1.0):
    """A `sim.truth.Trajectory` of `duration_s` seconds at tick `dt_us` of the vehicle at rest on the rail.

    meta: launch_lat_deg, launch_lon_deg, launch_alt_m (and date, passed through); returned in `.meta`
    with dt_us. Rows t_us = 0, dt_us, ... (N = floor(duration / dt) + 1).
    """
    from ambiance import Atmosphere

    from sim.truth import FlightPhase, Trajectory

    n = int(round(duration_s * 1e6)) // int(dt_us) + 1
    lat = math.radians(float(meta["launch_lat_deg"]))
    lon = math.radians(float(meta["launch_lon_deg"]))
    h = float(meta["launch_alt_m"])
    q = rail_quaternion(rail_elevation_deg, rail_azimuth_deg)
    g = normal_gravity_mps2(lat, h)
    g_ned = np.array([0.0, 0.0, g])
    f_body = rotate_ned_to_body(q[None], -g_ned[None])[0]
    w_ned = OMEGA_EARTH_RADPS * np.array([math.cos(lat), 0.0, -math.sin(lat)])
    w_body = rotate_ned_to_body(q[None], w_ned[None])[0]
    atm = Atmosphere(max(h, -5000.0))
    r_ecef = np.array(geodetic_to_ecef.py_func(WGS84_A_M, WGS84_E2, lat, lon, h))

    def col(v, width=None):
        v = np.asarray(v, dtype=float)
        return np.broadcast_to(v, (n,) + v.shape)

    traj = Trajectory(
        t_us=np.arange(n, dtype=np.int64) * int(dt_us),
        phase=np.broadcast_to(np.int64(FlightPhase.RAIL_WAIT), (n,)),
        lat_rad=col(lat), lon_rad=col(lon), alt_m=col(h), r_ecef_m=col(r_ecef), ned_m=col(np.zeros(3)),
        v_ned_mps=col(np.zeros(3)), q_body_to_ned=col(q), omega_body_radps=col(w_body),
        omega_dot_body_radps2=col(np.zeros(3)), f_body_mps2=col(f_body), g_ned_mps2=col(g_ned),
        cg_from_nose_m=col(cg_from_nose_m), mass_kg=col(1.0), mach=col(0.0), alpha_rad=col(0.0), beta_rad=col(0.0),
        qbar_pa=col(0.0), p_static_pa=col(float(atm.pressure[0])), t_static_k=col(float(atm.temperature[0])),
        rho_kgpm3=col(float(atm.density[0])), fin_rad=col(np.zeros(3)),
        meta={**dict(meta), "dt_us": int(dt_us)},
    )
    return traj
