"""The Earth and the air at the vehicle: geodetic position on the model's ellipsoid (exact, and the
second-order expansion about a reference that the RK4 stages use), J2 gravitation, and the US 1976
atmosphere table. The formulas are `earthmodel`'s; here they read the model's constants from P."""

from __future__ import annotations

import math

from earthmodel import geodesy as geo
from earthmodel.atmosphere import GAMMA_AIR, R_AIR, geopotential_m
from sim.kernel.workspace import A_GREF, A_GREF_OK, _kernel
from sim.layout import P_A, P_ATM_DH, P_ATM_EXP, P_ATM_H0, P_ATM_N, P_ATM_OFF, P_F, P_GM, P_J2


@_kernel(inline="always")
def geodetic_sc(P, x, y, z):
    """ECEF (m) -> (h m, sin lat, cos lat, sin lon, cos lon) on the model's ellipsoid (P_A, P_F):
    `earthmodel.geodesy.geodetic_sc`."""
    return geo.geodetic_sc(P[P_A], P[P_F], x, y, z)


@_kernel(inline="always")
def geodetic_ref(P, aux, x, y, z, h, sl, cl, so, co):
    """Store (x, y, z) ECEF and its geodetic position as the reference of `geodetic_lin`."""
    rn, rm = geo.radii_of_curvature(P[P_A], P[P_F] * (2.0 - P[P_F]), sl)  # prime-vertical N, meridian M
    aux[A_GREF] = x
    aux[A_GREF + 1] = y
    aux[A_GREF + 2] = z
    aux[A_GREF + 3] = h
    aux[A_GREF + 4] = sl
    aux[A_GREF + 5] = cl
    aux[A_GREF + 6] = so
    aux[A_GREF + 7] = co
    ok = cl > 0.1 and rn + h > 0.0 and rm + h > 0.0
    if ok:
        aux[A_GREF + 8] = 1.0 / (rm + h)
        aux[A_GREF + 9] = 1.0 / ((rn + h) * cl)
        aux[A_GREF + 10] = -0.5 * sl / (cl * (rm + h) * (rn + h))
    aux[A_GREF_OK] = 1.0 if ok else 0.0


@_kernel(inline="always")
def geodetic_lin(aux, x, y, z):
    """(h, sin lat, cos lat, sin lon, cos lon) at ECEF (x, y, z) near the `geodetic_ref` point.

    With d = r - r_ref resolved in the reference NED axes (dn, de, dd):
    dlat = dn/(M+h) - tan(lat) de^2 / (2 (M+h)(N+h)) (an eastward straight line leaves the parallel),
    dh = -dd + dn^2/(2(M+h)) + de^2/(2(N+h)) (the surface curving away), sin/cos of latitude to
    second order in dlat; longitude exactly (it depends on x, y only). Used only below 84 deg of
    latitude (`geodetic_ref`), where the neglected terms are < 1e-12 rad and 1e-8 m for |d| < 2 m.
    """
    dx = x - aux[A_GREF]
    dy = y - aux[A_GREF + 1]
    dz = z - aux[A_GREF + 2]
    sl = aux[A_GREF + 4]
    cl = aux[A_GREF + 5]
    so = aux[A_GREF + 6]
    co = aux[A_GREF + 7]
    kl = aux[A_GREF + 8]
    ko = aux[A_GREF + 9]
    t = co * dx + so * dy  # component along the meridian plane's horizontal
    dn = -sl * t + cl * dz
    de = -so * dx + co * dy
    dd = -cl * t - sl * dz
    h = aux[A_GREF + 3] - dd + 0.5 * (dn * dn * kl + de * de * ko * cl)
    dlat = dn * kl + aux[A_GREF + 10] * de * de
    c2 = 1.0 - 0.5 * dlat * dlat
    sl1 = sl * c2 + cl * dlat
    cl1 = cl * c2 - sl * dlat
    p = math.sqrt(x * x + y * y)
    return h, sl1, cl1, y / p, x / p


@_kernel
def ecef_to_geodetic(P, x, y, z):
    """ECEF (m) -> (lat rad, lon rad, h m) on the model's ellipsoid (see `geodetic_sc`)."""
    return geo.ecef_to_geodetic(P[P_A], P[P_F], x, y, z)


@_kernel(inline="always")
def gravitation(P, x, y, z):
    """Gravitation (m/s^2) at (x, y, z) m in Earth-centred axes: `earthmodel.geodesy.gravitation_j2`
    with the model's GM, J2 and a (NESC TM-2015-218675, WGS-84 J2 model)."""
    return geo.gravitation_j2(P[P_GM], P[P_J2], P[P_A], x, y, z)


@_kernel(inline="always")
def atmosphere(P, TB, h):
    """US Standard Atmosphere 1976 at geometric height h (m): (p Pa, rho kg/m^3, T K, a m/s).

    Interpolates the table built from `ambiance` on a geopotential-height grid (sim.atmosphere):
    H = r0 h / (r0 + h) with r0 = 6356766 m (US 1976); log-linear in pressure and density, linear in
    temperature; extrapolated beyond the ends.

    When P[P_ATM_EXP] is set, the table is followed by the nodes' pressure and density themselves
    (`sim.simulation.build_params`) and, inside the table, exp(lp) = p_i exp(w dlp) with the
    exponential of the small step (|w dlp| < 2.5e-3 on the 10 m grid) from its degree-5 Taylor
    polynomial (remainder < 4e-19, below double rounding): no exp() calls.
    """
    off = int(P[P_ATM_OFF])
    n = int(P[P_ATM_N])
    H = geopotential_m(h)
    u = (H - P[P_ATM_H0]) / P[P_ATM_DH]
    i = int(math.floor(u))
    if i < 0:
        i = 0
    elif i > n - 2:
        i = n - 2
    w = u - i
    T = TB[off + 2 * n + i] + w * (TB[off + 2 * n + i + 1] - TB[off + 2 * n + i])
    if T < 100.0:
        T = 100.0
    a = math.sqrt(GAMMA_AIR * R_AIR * T)
    dlp = TB[off + i + 1] - TB[off + i]
    dlr = TB[off + n + i + 1] - TB[off + n + i]
    if P[P_ATM_EXP] > 0.0 and 0.0 <= w <= 1.0:
        y = w * dlp
        ep = 1.0 + y * (1.0 + y * 0.5 * (1.0 + y * (1.0 / 3.0) * (1.0 + y * 0.25 * (1.0 + y * 0.2))))
        y = w * dlr
        er = 1.0 + y * (1.0 + y * 0.5 * (1.0 + y * (1.0 / 3.0) * (1.0 + y * 0.25 * (1.0 + y * 0.2))))
        return TB[off + 3 * n + i] * ep, TB[off + 4 * n + i] * er, T, a
    return math.exp(TB[off + i] + w * dlp), math.exp(TB[off + n + i] + w * dlr), T, a
