"""The shared Earth model (`earthmodel`) against pymap3d and ambiance, and its compiled and Python forms."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pymap3d
import pytest
from ambiance import Atmosphere

from earthmodel import atmosphere as atm
from earthmodel import geodesy as geo

A, F, E2 = geo.WGS84_A_M, geo.WGS84_F, geo.WGS84_E2
WGS84 = pymap3d.Ellipsoid.from_name("wgs84")


def _points(n=400, seed=3):
    rng = np.random.default_rng(seed)
    lat = np.concatenate([rng.uniform(-math.pi / 2, math.pi / 2, n), [0.0, 1e-9, math.radians(89.9999), -math.radians(89.99)]])
    lon = np.concatenate([rng.uniform(-math.pi, math.pi, n), [0.0, math.pi, -2.0, 3.0]])
    h = np.concatenate([rng.uniform(-1000.0, 120e3, n), [0.0, 50.0, 30e3, -400.0]])
    return lat, lon, h


def test_geodetic_to_ecef_matches_pymap3d():
    for lat, lon, h in zip(*_points()):
        x, y, z = geo.geodetic_to_ecef(A, E2, lat, lon, h)
        xr, yr, zr = pymap3d.geodetic2ecef(lat, lon, h, ell=WGS84, deg=False)
        assert abs(x - xr) < 1e-6 and abs(y - yr) < 1e-6 and abs(z - zr) < 1e-6, (lat, lon, h)


def test_ecef_to_geodetic_matches_pymap3d_and_round_trips():
    for lat, lon, h in zip(*_points()):
        x, y, z = pymap3d.geodetic2ecef(lat, lon, h, ell=WGS84, deg=False)
        la, lo, hh = geo.ecef_to_geodetic(A, F, x, y, z)
        lar, lor, hr = pymap3d.ecef2geodetic(x, y, z, ell=WGS84, deg=False)
        assert abs(la - lar) < 1e-12 and abs(hh - hr) < 1e-6, (lat, lon, h, la - lar, hh - hr)
        assert abs(math.remainder(lo - lor, 2 * math.pi)) < 1e-12 * max(1.0, 1.0 / max(math.cos(lat), 1e-9))
        # the sines and cosines of `geodetic_sc` are those of the angles
        h2, sl, cl, so, co = geo.geodetic_sc(A, F, x, y, z)
        assert h2 == hh and abs(sl - math.sin(la)) < 1e-15 and abs(cl - math.cos(la)) < 1e-15
        assert abs(so - math.sin(lo)) < 1e-15 and abs(co - math.cos(lo)) < 1e-15
    # on the polar axis, and a sphere (f = 0: geocentric latitude, h = |r| - a)
    assert geo.ecef_to_geodetic(A, F, 0.0, 0.0, -geo.WGS84_B_M - 10.0) == (-math.pi / 2, 0.0, 10.0)
    R = 6371000.0
    sphere = pymap3d.Ellipsoid(R, R, name="sphere")
    x, y, z = pymap3d.geodetic2ecef(0.7, -1.2, 2500.0, ell=sphere, deg=False)
    la, lo, hh = geo.ecef_to_geodetic(R, 0.0, x, y, z)
    assert abs(la - 0.7) < 1e-14 and abs(lo + 1.2) < 1e-14 and abs(hh - 2500.0) < 1e-8


def test_ned_rotation_matches_pymap3d():
    rng = np.random.default_rng(5)
    for lat, lon, h in list(zip(*_points(60)))[:60]:
        x0, y0, z0 = pymap3d.geodetic2ecef(lat, lon, h, ell=WGS84, deg=False)
        d = rng.normal(0.0, 1000.0, 3)
        sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
        n, e, dn = geo.ecef_to_ned(sl, cl, so, co, *d)
        nr, er, dr = pymap3d.ecef2ned(x0 + d[0], y0 + d[1], z0 + d[2], lat, lon, h, ell=WGS84, deg=False)
        assert np.allclose((n, e, dn), (nr, er, dr), rtol=0, atol=1e-6)
        C = np.array(geo.c_ecef_to_ned9(sl, cl, so, co)).reshape(3, 3)
        assert np.allclose(C @ d, (n, e, dn), rtol=0, atol=1e-9)
        assert np.allclose(C @ C.T, np.eye(3), rtol=0, atol=1e-15)
        # the NED-to-ECEF quaternion, from the angles and from their sines and cosines, is C^T
        for q in (geo.q_ned_to_ecef(lat, lon), geo.q_ned_to_ecef_sc(sl, cl, so, co)):
            assert np.allclose(np.array(geo.quat_to_dcm9(*q)).reshape(3, 3), C.T, rtol=0, atol=1e-15)


def test_radii_of_curvature_match_pymap3d():
    for lat in np.linspace(-1.5, 1.5, 31):
        n, m = geo.radii_of_curvature(A, E2, math.sin(lat))
        assert abs(n - pymap3d.rcurve.transverse(lat, WGS84, deg=False)) < 1e-7
        assert abs(m - pymap3d.rcurve.meridian(lat, WGS84, deg=False)) < 1e-7


def test_gravitation_is_the_gradient_of_the_j2_potential():
    """g = grad U with U = GM/r (1 - J2 (a/r)^2 P2(sin phi)), by central differences (independent of the formula)."""
    gm, j2 = geo.GM_M3PS2, geo.J2_WGS84

    def U(p):
        r = np.linalg.norm(p)
        s = p[2] / r
        return gm / r * (1.0 - j2 * (A / r) ** 2 * 0.5 * (3.0 * s * s - 1.0))

    for lat, lon, h in list(zip(*_points(20, seed=8)))[:20]:
        p = np.array(pymap3d.geodetic2ecef(lat, lon, h, ell=WGS84, deg=False))
        g = np.array(geo.gravitation_j2(gm, j2, A, *p))
        k = 1.0
        num = np.array([(U(p + k * e) - U(p - k * e)) / (2 * k) for e in np.eye(3)])
        assert np.allclose(g, num, rtol=0, atol=2e-8), (g, num)
        assert 9.7 < np.linalg.norm(g) < 9.9 or h > 10e3


def test_quaternion_helpers():
    rng = np.random.default_rng(11)
    for _ in range(200):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q = q if q[0] >= 0 else -q
        C = np.array(geo.quat_to_dcm9(*q))
        assert np.allclose(C.reshape(3, 3) @ C.reshape(3, 3).T, np.eye(3), atol=1e-14)
        assert np.allclose(geo.dcm_to_quat(C, 0), q, rtol=0, atol=1e-14)
        C2 = np.empty(9)
        geo.quat_to_dcm(*q, C2)
        assert np.array_equal(C, C2)
        a, b = rng.normal(size=4), rng.normal(size=4)
        # the rotation of a product is the product of the rotations
        ab = np.array(geo.quat_mul(*a, *b))
        Ca, Cb, Cab = (np.array(geo.quat_to_dcm9(*v)).reshape(3, 3) for v in (a, b, ab))
        assert np.allclose(Cab, Ca @ Cb, atol=1e-12)


def test_python_and_array_forms_are_bit_identical_to_the_compiled_ones():
    """The sensor models call `.py_func` on numpy arrays and Python floats, the kernels the compiled form."""
    rng = np.random.default_rng(2)
    q = rng.normal(size=(50, 4))
    rows = np.array([geo.quat_to_dcm9(*r) for r in q])
    cols = np.stack(geo.quat_to_dcm9.py_func(q[:, 0], q[:, 1], q[:, 2], q[:, 3]), axis=1)
    assert np.array_equal(rows, cols)
    sl = rng.uniform(-1, 1, 50)
    for s in sl:
        assert geo.radii_of_curvature(A, E2, s) == geo.radii_of_curvature.py_func(A, E2, float(s))
    lat, lon, h = _points(50)
    for la, lo, hh in zip(lat, lon, h):
        assert geo.geodetic_to_ecef(A, E2, la, lo, hh) == geo.geodetic_to_ecef.py_func(A, E2, float(la), float(lo), float(hh))
    for p in np.geomspace(1.0, 110000.0, 200):
        assert atm.pressure_altitude_geopotential_m(p) == atm.pressure_altitude_geopotential_m.py_func(float(p))


@pytest.mark.parametrize("h", [-1500.0, 0.0, 800.0, 5000.0, 10999.0, 15000.0, 25000.0, 40000.0, 49000.0, 60000.0,
                               75000.0])
def test_pressure_altitude_matches_ambiance(h):
    a = Atmosphere(h)
    p = float(a.pressure[0])
    # geopotential pressure altitude: exact in the troposphere, within the tabulated base pressures' rounding
    # above it (and below sea level, where ambiance starts a layer of its own at -5 km with a rounded base)
    tol = 1e-6 if 0.0 <= h < 11000.0 else (0.005 if h < 0.0 else 0.06)
    assert abs(atm.pressure_altitude_geopotential_m(p) - float(a.H[0])) < tol
    assert abs(atm.pressure_altitude_m(p) - h) < tol * 1.03
    b = Atmosphere.from_pressure(p)
    assert abs(atm.pressure_altitude_m(p) - float(b.h[0])) < tol * 1.03


@pytest.mark.parametrize("h", [0.0, 800.0, 5000.0, 10999.0, 15000.0, 25000.0, 40000.0, 60000.0])
def test_pressure_and_temperature_match_ambiance(h):
    """The forward relation (height -> pressure) inverts the pressure altitude, and the temperature at a
    pressure is ambiance's at that height (the barometer fusion's density ratio uses both)."""
    a = Atmosphere(h)
    p = atm.pressure_pa(h)
    assert abs(p / float(a.pressure[0]) - 1.0) < 2e-5
    assert abs(atm.pressure_altitude_m(p) - h) < 1e-6 * max(1.0, h)
    assert abs(atm.temperature_at_pressure_k(p) - float(a.temperature[0])) < 1e-3


def test_geopotential_height_matches_ambiance():
    for h in (-2000.0, 0.0, 11000.0, 47000.0, 80000.0):
        H = atm.geopotential_m(h)
        assert abs(H - float(Atmosphere.geom2geop_height(np.array([h]))[0])) < 1e-6
        assert abs(atm.geometric_m(H) - h) < 1e-8
    # the layer table starts at sea-level standard pressure and each base pressure follows from the one below
    for (hb, tb, lapse, pb), nxt in zip(atm.LAYERS, atm.LAYERS[1:]):
        assert abs(atm.pressure_altitude_geopotential_m(nxt[3]) - nxt[0]) < 0.05
    assert atm.pressure_altitude_geopotential_m(atm.P0_PA) == 0.0


def test_the_shared_model_imports_none_of_the_pieces():
    code = ("import sys, earthmodel, earthmodel.geodesy, earthmodel.atmosphere\n"
            "bad = [m for m in sys.modules if m.split('.')[0] in ('sim', 'emulator', 'estimator', 'rockethil')]\n"
            "sys.exit(1 if bad else 0)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
