"""In-kernel geodesy, gravitation and atmosphere table against pymap3d, ambiance and textbook values."""

from __future__ import annotations

import math

import numpy as np
import pymap3d
from ambiance import Atmosphere

from sim import kernel
from sim import layout as L
from sim.atmosphere import table
from sim.simulation import GM_M3PS2, J2_WGS84, WGS84_A_M, WGS84_F


def wgs84_params():
    P = np.zeros(L.N_P)
    P[L.P_A], P[L.P_F], P[L.P_GM], P[L.P_J2] = WGS84_A_M, WGS84_F, GM_M3PS2, J2_WGS84
    atm, h0, dh = table()
    P[L.P_ATM_OFF], P[L.P_ATM_N], P[L.P_ATM_H0], P[L.P_ATM_DH] = 0, atm.size // 3, h0, dh
    return P, atm


def test_geodetic_matches_pymap3d():
    P, _ = wgs84_params()
    rng = np.random.default_rng(1)
    lat = rng.uniform(-89.9, 89.9, 2000)
    lon = rng.uniform(-180, 180, 2000)
    h = rng.uniform(-1000, 100e3, 2000)
    x, y, z = pymap3d.geodetic2ecef(lat, lon, h)
    for i in range(lat.size):
        la, lo, hh = kernel.ecef_to_geodetic(P, x[i], y[i], z[i])
        assert abs(math.degrees(la) - lat[i]) < 1e-10
        assert abs(((math.degrees(lo) - lon[i]) + 180) % 360 - 180) < 1e-10
        assert abs(hh - h[i]) < 1e-6
    # the poles and the equator
    for la, hh in ((90.0, 500.0), (-90.0, 10.0), (0.0, 9144.0)):
        x, y, z = pymap3d.geodetic2ecef(la, 0.0, hh)
        out = kernel.ecef_to_geodetic(P, x, y, z)
        assert abs(math.degrees(out[0]) - la) < 1e-9 and abs(out[2] - hh) < 1e-6


def test_sphere_geodesy():
    P, _ = wgs84_params()
    P[L.P_A], P[L.P_F] = 6371007.1809, 0.0
    lat, lon, h = kernel.ecef_to_geodetic(P, 0.0, 3.0e6, 4.0e6)
    assert math.isclose(lat, math.atan2(4, 3)) and math.isclose(lon, math.pi / 2)
    assert math.isclose(h, 5.0e6 - 6371007.1809)


def test_j2_gravitation():
    P, _ = wgs84_params()
    # equator, 30000 ft: NESC localGravity at t = 0 is 32.10653595191867 ft/s^2
    g = kernel.gravitation(P, WGS84_A_M + 9144.0, 0.0, 0.0)
    assert abs(math.hypot(*g) / 0.3048 - 32.10653595191867) < 1e-8
    # pole: stronger, purely along -z; inverse square when J2 = 0
    b = WGS84_A_M * (1 - WGS84_F)
    gp = kernel.gravitation(P, 0.0, 0.0, b)
    assert gp[0] == 0 and gp[1] == 0 and -9.87 < gp[2] < -9.82
    P[L.P_J2] = 0.0
    gs = kernel.gravitation(P, 3.0e6, 4.0e6, 5.0e6)
    r = math.sqrt(50e12)
    assert np.allclose(gs, -GM_M3PS2 / r**3 * np.array([3e6, 4e6, 5e6]), rtol=1e-14)


def test_atmosphere_table_matches_ambiance():
    P, atm = wgs84_params()
    rng = np.random.default_rng(2)
    h = np.concatenate([rng.uniform(-1000, 80000, 3000), [0.0, 11000.0, 20000.0, 32000.0, 47000.0, 51000.0, 71000.0]])
    ref = Atmosphere(h)
    # (ambiance's properties recompute on every access: read each once)
    p_ref, rho_ref, t_ref, a_ref = ref.pressure, ref.density, ref.temperature, ref.speed_of_sound
    for i, hi in enumerate(h):
        p, rho, T, a = kernel.atmosphere(P, atm, hi)
        assert abs(p / p_ref[i] - 1) < 2e-6, hi
        assert abs(rho / rho_ref[i] - 1) < 2e-6, hi
        assert abs(T / t_ref[i] - 1) < 2e-6, hi
        assert abs(a / a_ref[i] - 1) < 1e-6, hi


def test_atmosphere_textbook_values():
    P, atm = wgs84_params()
    p, rho, T, a = kernel.atmosphere(P, atm, 0.0)
    assert math.isclose(p, 101325.0, rel_tol=1e-9) and math.isclose(rho, 1.225, rel_tol=1e-6)
    assert math.isclose(T, 288.15, rel_tol=1e-9) and math.isclose(a, 340.294, rel_tol=1e-5)
    # US Standard Atmosphere 1976 tables (geometric height): 10 km and 20 km
    p, rho, T, a = kernel.atmosphere(P, atm, 10000.0)
    assert math.isclose(p, 26499.9, rel_tol=1e-4) and math.isclose(rho, 0.41351, rel_tol=1e-4)
    assert math.isclose(T, 223.252, rel_tol=1e-5)
    p, rho, T, a = kernel.atmosphere(P, atm, 20000.0)
    assert math.isclose(p, 5529.3, rel_tol=1e-4) and math.isclose(T, 216.65, rel_tol=1e-6)


def test_ned_quaternion_from_sines_matches_angles():
    rng = np.random.default_rng(3)
    for lat, lon in list(zip(rng.uniform(-math.pi / 2, math.pi / 2, 500), rng.uniform(-math.pi, math.pi, 500))) + [
            (0.0, 0.0), (math.pi / 2, 0.0), (-math.pi / 2, 1.0), (0.3, math.pi), (-0.2, -math.pi / 2), (1e-12, -1e-12)]:
        a = np.array(kernel.q_ned_to_ecef(lat, lon))
        b = np.array(kernel.q_ned_to_ecef_sc(math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)))
        assert min(np.abs(a - b).max(), np.abs(a + b).max()) < 1e-15 * 4
        # and it rotates NED into ECEF as pymap3d does: north, east, down unit vectors
        C = np.empty(9)
        kernel.quat_to_dcm(*b, C)
        C = C.reshape(3, 3)
        lat_d, lon_d = math.degrees(lat), math.degrees(lon)
        for k, ned in enumerate(np.eye(3)):
            e = pymap3d.ned2ecef(*ned, lat_d, lon_d, 0.0, deg=True)
            o = pymap3d.ned2ecef(0.0, 0.0, 0.0, lat_d, lon_d, 0.0, deg=True)
            assert np.allclose(C[:, k], np.subtract(e, o), atol=1e-8)


def test_trajectory_ned_and_geodetic_match_pymap3d():
    from rockethil.config import load_config
    from sim.config import load_sim_config
    from sim.simulation import simulate

    tr = simulate(load_sim_config(load_config(None)), rate_hz=1.0)
    lat0, lon0, h0 = tr.meta["launch_lat_deg"], tr.meta["launch_lon_deg"], tr.meta["launch_alt_m"]
    x, y, z = tr.r_ecef_m.T
    n, e, d = pymap3d.ecef2ned(x, y, z, lat0, lon0, h0)
    assert np.abs(np.stack([n, e, d], 1) - tr.ned_m).max() < 1e-6
    lat, lon, h = pymap3d.ecef2geodetic(x, y, z)
    assert np.abs(lat - np.degrees(tr.lat_rad)).max() < 1e-10 and np.abs(h - tr.alt_m).max() < 1e-5
    assert np.abs(lon - np.degrees(tr.lon_rad)).max() < 1e-10
