"""The kernel's fast paths against the exact ones: the exp-free atmosphere interpolation (the table
as `build_params` ships it to the kernel) and the linearised geodetic conversion of the RK4 stages."""

from __future__ import annotations

import math

import numpy as np
import pymap3d
from ambiance import Atmosphere
from numba import njit

from rockethil.config import load_config
from sim import kernel
from sim import layout as L
from sim.config import load_sim_config
from sim.simulation import WGS84_A_M, WGS84_F, build_params


def test_exp_free_atmosphere_matches_ambiance_and_exp_path():
    P, TB = build_params(load_sim_config(load_config(None)))
    assert P[L.P_ATM_EXP] == 1.0
    P_exp = P.copy()
    P_exp[L.P_ATM_EXP] = 0.0  # the exp() path on the same table
    rng = np.random.default_rng(4)
    h = np.concatenate([rng.uniform(-1000, 80000, 3000), [0.0, 11000.0, 20000.0, 32000.0, 47000.0, 51000.0, 71000.0]])
    ref = Atmosphere(h)
    p_ref, rho_ref = ref.pressure, ref.density
    for i, hi in enumerate(h):
        p, rho, T, a = kernel.atmosphere(P, TB, hi)
        pe, rhoe, Te, ae = kernel.atmosphere(P_exp, TB, hi)
        assert abs(p / pe - 1) < 1e-14 and abs(rho / rhoe - 1) < 1e-14, hi
        assert T == Te and a == ae
        assert abs(p / p_ref[i] - 1) < 2e-6 and abs(rho / rho_ref[i] - 1) < 2e-6, hi


@njit
def _lin_and_exact(P, aux, x, y, z, dx, dy, dz):
    h, sl, cl, so, co = kernel.geodetic_sc(P, x, y, z)
    kernel.geodetic_ref(P, aux, x, y, z, h, sl, cl, so, co)
    a = kernel.geodetic_lin(aux, x + dx, y + dy, z + dz)
    b = kernel.geodetic_sc(P, x + dx, y + dy, z + dz)
    return a, b, aux[kernel.A_GREF_OK]


def test_linearised_geodetic_matches_bowring():
    P = np.zeros(L.N_P)
    P[L.P_A], P[L.P_F] = WGS84_A_M, WGS84_F
    aux = np.zeros(kernel.N_AUX)
    rng = np.random.default_rng(5)
    worst = np.zeros(5)
    for _ in range(3000):
        lat, lon, h = rng.uniform(-83.9, 83.9), rng.uniform(-180, 180), rng.uniform(-1000, 100e3)
        x, y, z = pymap3d.geodetic2ecef(lat, lon, h)
        d = rng.normal(size=3)
        d *= rng.uniform(0, 2.0) / np.linalg.norm(d)  # up to 2 m: one 1 ms tick at Mach 6
        a, b, ok = _lin_and_exact(P, aux, x, y, z, *d)
        assert ok == 1.0
        worst = np.maximum(worst, np.abs(np.array(a) - np.array(b)))
    assert worst[0] < 2e-8, worst  # height, m (ECEF rounding is ~1e-9 m)
    assert worst[1:].max() < 1e-12, worst  # sin/cos of latitude and longitude
    # near the poles the expansion is not used
    x, y, z = pymap3d.geodetic2ecef(85.0, 10.0, 100.0)
    assert _lin_and_exact(P, aux, x, y, z, 0.1, 0.1, 0.1)[2] == 0.0
    assert math.isfinite(aux[kernel.A_GREF])


def test_step_n_equals_stepping():
    from sim.simulation import Simulation
    from sim.truth import Trajectory

    cfg = load_sim_config(load_config(None))
    a, b = Simulation(cfg), Simulation(cfg)
    cmd = np.array([0.0, 0.01, -0.02])
    ra = [a.step(cmd) for _ in range(10_400)]  # through ignition (10 s) and rail exit
    rb = [t for _ in range(2_600) for t in b.step_n(4, cmd)]
    ta, tb = Trajectory.from_truths(ra), Trajectory.from_truths(rb)
    for name in Trajectory.column_names():
        assert np.array_equal(getattr(ta, name), getattr(tb, name)), name
    assert [(e.name, e.t_s) for e in a.events] == [(e.name, e.t_s) for e in b.events]
    assert a.t_us == b.t_us and b.truth() is rb[-1]
