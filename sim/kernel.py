"""The compiled 6-DOF kernel: forces, derivative, RK4 tick, events and output row (numba).

Everything the simulator does per tick happens here, in one compiled function `tick`, called both by
`sim.simulation.Simulation.step` (one tick from Python) and by `run_ticks` (many ticks in a compiled
loop for the offline path), so both produce bit-identical trajectories.

Array layouts are in `sim.layout`. Frames: body FRD (x towards the nose), NED at the vehicle, ECEF,
and the inertial frame (launch NED for the flat Earth; ECI = ECEF at t = 0 for round Earths).

Equations (thesis = ../shared/reference/thesis-seed.txt, chapter 2; NESC = NASA/TM-2015-218675):
- translation in the inertial frame, dv/dt = F/m + gravitation (eq. 2.9; the body-axis form 2.19-2.26
  is the same law written in rotating axes, with sign slips in 2.30-2.32 that are not copied);
- rotation, I dw/dt = M - w x (I w) (eqs. 2.43-2.48 for a diagonal inertia; the full cross product
  is kept, the thesis's 2.45 misses a factor R);
- attitude by quaternion, dq/dt = q * (0, w) / 2 (replaces the singular Euler rates 2.67-2.69);
- aerodynamic force in wind axes (drag, side, lift; eq. 2.27) turned to body axes with eq. 2.28/2.65;
- aerodynamic moments eqs. 2.49-2.61: the force acting at the centre of pressure plus coefficient
  moments (fin control, damping, optional extra static terms).

Where the thesis text slips (derived here, not copied):
- 2.24-2.26 add +g sin(theta) to du/dt and subtract g cos(theta) sin/cos(phi) from dv/dt, dw/dt; the
  correct body-axis gravity (FRD, from 2.66 applied to (0, 0, +g) in NED, z down) is
  (-g sin(theta), g cos(theta) sin(phi), g cos(theta) cos(phi)), as 2.30-2.32 have it. 2.23 and 2.22
  write gravity as -g along z ("up" axis) which contradicts the z-down body axes. The kernel avoids
  the question by adding gravitation in the inertial frame.
- 2.30-2.32 subtract F_A/m as if the aerodynamic force components were drag magnitudes; here the
  body-axis aerodynamic force of 2.29 is added with its sign (drag opposes the airflow, lift and side
  force oppose alpha and beta).
- 2.18 repeats 2.17; the z equation is F_z = m (dw/dt + v P - u Q) (from 2.15).
- 2.39 has I_zz where I_xz belongs; 2.45 misses a factor: N = I_zz dR/dt + (I_yy - I_xx) P Q.
- 2.49-2.51 label both L and M as M_Ay and mix the axes of the CP offset; with the CP on the body
  axis the moment of the aerodynamic force about the CG is r x F with r = (x_cg - x_cp, 0, 0)
  (positions aft of the nose, body x forward): M = -r_x F_z (pitch), N = r_x F_y (yaw). A statically
  stable rocket (CP aft of CG) then weathercocks into the relative wind (tested).
- Damping terms (2.56-2.58) use the rates relative to the air mass (the Earth), and, as in the NESC
  brick, V not below a floor in d/(2V).
"""

from __future__ import annotations

import math
from functools import partial

import numpy as np
from numba import njit

from sim.layout import (
    AERO_ALL_ANGLES, C_CD, C_CL0, C_CN_CROSS, C_CN_REV, C_CP_CROSS, C_CP_REV, C_CL_ALPHA, C_CL_DELTA, C_CL_P, C_CM_ALPHA, C_CM_DELTA, C_CM_Q, C_CN_BETA, C_CN_DELTA, C_CN_R, C_CP,
    C_CY_BETA, E_ALT_APOGEE, E_FIN, E_FLAGS, E_LAND_Q, E_LAND_RE, E_MODE, E_PREV_ALT, E_PREV_VD, E_S, E_SDOT,
    E_T_APOGEE, E_T_CHUTE, E_T_IMPACT, E_T_RAIL_EXIT, E_V_RAIL_EXIT, EARTH_FLAT, EV_APOGEE,
    EV_BURNOUT, EV_END, EV_IGNITION, EV_IMPACT, EV_PARACHUTE, EV_RAIL_EXIT, MODE_FREE, MODE_LANDED, MODE_RAIL,
    N_EV, N_OUT, N_X, O_ALPHA, O_ALT, O_BETA, O_CG, O_EULER, O_F, O_FIN, O_G, O_GRAVITATION, O_LAT, O_LON,
    O_CGDOT, O_MACH, O_MASS, O_NED, O_PHASE, O_PS, O_Q, O_QBAR, O_RE, O_RHO, O_RI, O_SOUND, O_THRUST, O_TS, O_VAIR,
    O_VI, O_VNED, O_W, O_WDOT, P_A, P_AERO_MODEL, P_AERO_N, P_AERO_OFF, P_ALT0, P_ATM_DH, P_ATM_H0, P_ATM_N, P_ATM_OFF,
    P_CG_DRY, P_CG_PROP, P_CHUTE_CDA, P_CHUTE_DELAY, P_CHUTE_INFL, P_CHUTE_ON, P_DT, P_ATM_EXP, P_EARTH, P_F, P_FIN_N, P_FIN_OFF, P_G0,
    P_DAMP_CG, P_GM, P_GRAIN_L, P_GRAIN_R, P_GROUND_ALT, P_JET, P_NOZZLE_R, P_NOZZLE_X, P_I_DRY, P_I_TOTAL, P_J2, P_LREF_B, P_LREF_C,
    P_M_DRY, P_M_PROP, P_OMEGA, P_Q_RAIL, P_R0E, P_RAIL_LEN, P_RAIL_U, P_SC0, P_SHEAR, P_SHEAR_H0, P_SREF,
    P_STOP_IMPACT, P_T_BURN, P_T_END, P_T_IGN, P_THR_N, P_THR_OFF, P_VMIN, P_WIND, X_Q, X_R, X_V, X_W,
)

# Every kernel function is compiled by `_kernel`: cached, numpy's error model, and numba's reference
# counting off (`_nrt=False`). None of them allocates an array; they only read and write the arrays
# `run_packed` receives and views of them. With reference counting on, each call of a compiled
# function that passes arrays, and each slice, made atomic increments and decrements of the arrays'
# reference counts: four derivative evaluations per tick with six arrays each. perf put 14 % of the
# offline flight in numba's NRT_incref/NRT_decref; without them the flight ran about 20 % faster in
# paired runs, with a bit-identical trajectory. A function that allocates fails to
# compile under this flag (a typing error), it does not misbehave.
_kernel = partial(njit, cache=True, error_model="numpy", _nrt=False)

GAMMA_AIR = 1.4  # ratio of specific heats (US Standard Atmosphere 1976)
R_AIR = 287.05287  # specific gas constant of air, J/(kg K) (US 1976: R*/M0)

# Working arrays of the aux record filled by `forces` (indices into a small float array)
A_FB = 0  # (3) specific force from thrust + aero + chute, body, m/s^2
A_MB = 3  # (3) moment about the CG, body, N m
A_GI = 6  # (3) gravitation, inertial frame, m/s^2
A_M = 9  # mass, kg
A_CG = 10
A_CGDOT = 21  # rate of the CG position, m/s aft of the nose (see `forces`)
A_I = 11  # (3) principal inertia, kg m^2
A_MACH = 14
A_ALPHA = 15
A_BETA = 16
A_QBAR = 17
A_PS = 18
A_TS = 19
A_RHO = 20
A_ALT = 23  # geodetic height (22 unused)
A_VNED = 24  # (3) velocity relative to Earth, NED
A_THRUST = 27
A_VAIR = 28
A_SOUND = 29
A_CBN = 30  # (9) body-to-NED DCM, row-major
A_RE = 39  # (3) ECEF position
A_CBI = 42  # (9) body-to-inertial DCM, row-major
A_DX = 51  # (13) state derivative at the tick (for omega_dot)
A_FE = 64  # (3) specific force including any rail/ground reaction, body axes
A_XR = 67  # (13) scratch state (rail)
A_C9 = 80  # (9) scratch DCM
A_SC = 89  # (4) sin lat, cos lat, sin lon, cos lon (geodetic, at the vehicle)
# reference point of the linearised geodetic conversion (`forces` with lin=1 or 2), written by every
# exact evaluation (lin=0, or 2 beyond 0.5 m): ECEF position (3), h, sin/cos lat/lon (4), 1/(M+h), 1/((N+h) cos lat),
# -tan(lat) / (2 (M+h) (N+h))
A_GREF = 93
A_GREF_OK = 104  # 1.0 when the reference is usable (|latitude| < 84 deg)
A_DXS = 105  # (13) scratch derivative (rail and ground: `forces` is reached only through `deriv`)
A_TH = 118  # (4) Earth rotation angle omega t, its cosine and sine, 1.0 when valid: RK4 stages 2 and 3
# share their time, and so do stage 4 and the tick's final evaluation, so each pair calls sincos once
A_REST = 122  # 1.0 when `post` found the vehicle held at rest on the rail before ignition (see `tick`)
A_RFIN = 123  # (3) the fin deflection of that evaluation
N_AUX = 126
LIN_R2_POST = 0.25  # m^2: `forces` with lin=2 uses the geodetic expansion within 0.5 m of its reference
# tick work array: RK4 stages, trial state, aux
W_K1 = 0
W_K2 = 13
W_K3 = 26
W_K4 = 39
W_XT = 52
W_AUX = 65
W_CACHE = W_AUX + N_AUX  # 1: aux[A_DX] holds the derivative at the current state for fin W_CFIN
W_CFIN = W_CACHE + 1  # (3)
N_WK = W_CFIN + 3


# ====================================================================== small vector helpers
@_kernel(inline="always")
def quat_mul(a0, a1, a2, a3, b0, b1, b2, b3):
    """Hamilton product a * b of quaternions [w, x, y, z]."""
    return (
        a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
        a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
        a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
        a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0,
    )


@_kernel
def quat_to_dcm(q0, q1, q2, q3, C):
    """Fill C (9, row-major) with the rotation matrix of unit quaternion q: v_to = C v_from."""
    C[0] = q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3
    C[1] = 2.0 * (q1 * q2 - q0 * q3)
    C[2] = 2.0 * (q1 * q3 + q0 * q2)
    C[3] = 2.0 * (q1 * q2 + q0 * q3)
    C[4] = q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3
    C[5] = 2.0 * (q2 * q3 - q0 * q1)
    C[6] = 2.0 * (q1 * q3 - q0 * q2)
    C[7] = 2.0 * (q2 * q3 + q0 * q1)
    C[8] = q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3


@_kernel
def q_ned_to_ecef(lat, lon):
    """Quaternion of the NED-to-ECEF rotation at (lat, lon) rad: Rz(lon) * Ry(-lat - pi/2)."""
    hz = 0.5 * lon
    hy = 0.5 * (-lat - 0.5 * math.pi)
    return quat_mul(math.cos(hz), 0.0, 0.0, math.sin(hz), math.cos(hy), 0.0, math.sin(hy), 0.0)


@_kernel(inline="always")
def geodetic_sc(P, x, y, z):
    """ECEF (m) -> (h m, sin lat, cos lat, sin lon, cos lon) on the model's ellipsoid.

    Ellipsoid: Bowring's (1976) formula iterated twice from the reduced-latitude guess (sub-micrometre
    in height, ~1e-15 rad in latitude below 100 km; tests compare with pymap3d.ecef2geodetic), then
    h = p cos(lat) + z sin(lat) - a sqrt(1 - e^2 sin^2 lat). Sphere (P[P_F] == 0): geocentric
    latitude and h = |r| - R. No trigonometric calls: the angles themselves are `ecef_to_geodetic`.
    """
    a = P[P_A]
    f = P[P_F]
    p2 = x * x + y * y
    p = math.sqrt(p2)
    if p > 0.0:
        co = x / p
        so = y / p
    else:
        co = 1.0
        so = 0.0
    if f == 0.0:
        r = math.sqrt(p2 + z * z)
        return r - a, z / r, p / r, so, co
    b = a * (1.0 - f)
    e2 = f * (2.0 - f)
    ep2 = e2 / ((1.0 - f) * (1.0 - f))
    if p < 1e-9 * a:  # on the polar axis
        return abs(z) - b, (1.0 if z >= 0.0 else -1.0), 0.0, so, co
    # reduced latitude guess tan(beta) = (a z) / (b p)
    tb = (a * z) / (b * p)
    cb = 1.0 / math.sqrt(1.0 + tb * tb)
    sb = tb * cb
    num = z + ep2 * b * sb * sb * sb
    den = p - e2 * a * cb * cb * cb
    # second iteration: tan(beta) = (1 - f) tan(lat)
    tb = (1.0 - f) * num / den
    cb = 1.0 / math.sqrt(1.0 + tb * tb)
    sb = tb * cb
    num = z + ep2 * b * sb * sb * sb
    den = p - e2 * a * cb * cb * cb
    rr = math.sqrt(num * num + den * den)
    sl = num / rr
    cl = den / rr
    return p * cl + z * sl - a * math.sqrt(1.0 - e2 * sl * sl), sl, cl, so, co


@_kernel(inline="always")
def geodetic_ref(P, aux, x, y, z, h, sl, cl, so, co):
    """Store (x, y, z) ECEF and its geodetic position as the reference of `geodetic_lin`."""
    e2 = P[P_F] * (2.0 - P[P_F])
    w2 = 1.0 - e2 * sl * sl
    rn = P[P_A] / math.sqrt(w2)  # prime-vertical radius N
    rm = rn * (1.0 - e2) / w2  # meridian radius M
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
def q_ned_to_ecef_sc(sl, cl, so, co):
    """`q_ned_to_ecef` from sin/cos of latitude and longitude (half-angle formulas, no trig calls).

    q = qz(lon) * qy(-lat - pi/2); lon/2 in (-pi/2, pi/2] so cos(lon/2) >= 0; the half angle of the
    y rotation lies in [-pi/2, 0] so its cosine is >= 0 and its sine <= 0. Each pair uses the
    formula that does not cancel.
    """
    if co >= 0.0:
        cz = math.sqrt(0.5 * (1.0 + co))
        sz = so / (2.0 * cz)
    else:
        sz = math.sqrt(0.5 * (1.0 - co))
        if so < 0.0:
            sz = -sz
        cz = so / (2.0 * sz)
    if sl >= 0.0:
        sy = -math.sqrt(0.5 * (1.0 + sl))
        cy = -cl / (2.0 * sy)
    else:
        cy = math.sqrt(0.5 * (1.0 - sl))
        sy = -cl / (2.0 * cy)
    return quat_mul(cz, 0.0, 0.0, sz, cy, 0.0, sy, 0.0)


@_kernel(inline="always")
def dcm_to_quat(C, o):
    """Unit quaternion [w, x, y, z] with w >= 0 of the rotation matrix C[o:o + 9] (row-major,
    v_to = C v_from; the inverse of `quat_to_dcm`). Shepperd's method: the largest of 4w^2, 4x^2,
    4y^2, 4z^2 is taken from the diagonal, the others from the off-diagonal sums and differences."""
    c00 = C[o]
    c11 = C[o + 4]
    c22 = C[o + 8]
    tr = c00 + c11 + c22
    if tr >= c00 and tr >= c11 and tr >= c22:
        w4 = 2.0 * math.sqrt(1.0 + tr)  # 4 w
        k = 1.0 / w4
        q0 = 0.25 * w4
        q1 = (C[o + 7] - C[o + 5]) * k
        q2 = (C[o + 2] - C[o + 6]) * k
        q3 = (C[o + 3] - C[o + 1]) * k
    elif c00 >= c11 and c00 >= c22:
        x4 = 2.0 * math.sqrt(1.0 + 2.0 * c00 - tr)
        k = 1.0 / x4
        q0 = (C[o + 7] - C[o + 5]) * k
        q1 = 0.25 * x4
        q2 = (C[o + 1] + C[o + 3]) * k
        q3 = (C[o + 2] + C[o + 6]) * k
    elif c11 >= c22:
        y4 = 2.0 * math.sqrt(1.0 + 2.0 * c11 - tr)
        k = 1.0 / y4
        q0 = (C[o + 2] - C[o + 6]) * k
        q1 = (C[o + 1] + C[o + 3]) * k
        q2 = 0.25 * y4
        q3 = (C[o + 5] + C[o + 7]) * k
    else:
        z4 = 2.0 * math.sqrt(1.0 + 2.0 * c22 - tr)
        k = 1.0 / z4
        q0 = (C[o + 3] - C[o + 1]) * k
        q1 = (C[o + 2] + C[o + 6]) * k
        q2 = (C[o + 5] + C[o + 7]) * k
        q3 = 0.25 * z4
    if q0 < 0.0:
        return -q0, -q1, -q2, -q3
    return q0, q1, q2, q3


@_kernel
def ecef_to_geodetic(P, x, y, z):
    """ECEF (m) -> (lat rad, lon rad, h m) on the model's ellipsoid (see `geodetic_sc`)."""
    h, sl, cl, so, co = geodetic_sc(P, x, y, z)
    return math.atan2(sl, cl), math.atan2(so, co), h


@_kernel(inline="always")
def gravitation(P, x, y, z):
    """Gravitation (m/s^2) at (x, y, z) m, in the same Earth-centred axes (z = spin axis).

    Inverse square plus the J2 zonal term (NESC TM-2015-218675, WGS-84 J2 model):
      g_x = -GM x / r^3 [1 + 3/2 J2 (a/r)^2 (1 - 5 z^2/r^2)],  g_y likewise,
      g_z = -GM z / r^3 [1 + 3/2 J2 (a/r)^2 (3 - 5 z^2/r^2)].
    The field is symmetric about z, so ECI coordinates may be used directly.
    """
    r2 = x * x + y * y + z * z
    ir2 = 1.0 / r2
    k = -P[P_GM] * ir2 / math.sqrt(r2)
    j = 1.5 * P[P_J2] * P[P_A] * P[P_A] * ir2
    zz = 5.0 * z * z * ir2
    kxy = k * (1.0 + j * (1.0 - zz))
    return kxy * x, kxy * y, k * (1.0 + j * (3.0 - zz)) * z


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
    H = 6356766.0 * h / (6356766.0 + h)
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


@_kernel(inline="always")
def motor(P, TB, t, ts):
    """Thrust (N) and burnt fraction of the propellant at run time t (s).

    The thrust curve is piecewise linear in time since ignition; mass flow is proportional to thrust,
    so the burnt fraction is the impulse delivered so far over the total impulse (for a constant
    thrust this is the thesis's linear mass decrease, section 3.5). The curve's segment (or "not
    burning") is chosen at time `ts`, the middle of the integration step, and its linear formula is
    evaluated at t: a thrust step (ignition, burnout) on a tick boundary is then integrated exactly
    instead of being smeared by the RK4 stage that sits on the discontinuity.
    """
    n = int(P[P_THR_N])
    taus = ts - P[P_T_IGN]
    if n < 2 or taus < 0.0:
        return 0.0, 0.0
    off = int(P[P_THR_OFF])
    it = off  # times
    i_f = off + n  # thrust values
    i_i = off + 2 * n  # cumulative impulse at the nodes
    if taus >= TB[it + n - 1]:
        return 0.0, 1.0
    k = 0
    while k < n - 2 and taus >= TB[it + k + 1]:
        k += 1
    dtk = t - P[P_T_IGN] - TB[it + k]
    slope = (TB[i_f + k + 1] - TB[i_f + k]) / (TB[it + k + 1] - TB[it + k])
    thrust = max(TB[i_f + k] + slope * dtk, 0.0)
    impulse = TB[i_i + k] + TB[i_f + k] * dtk + 0.5 * slope * dtk * dtk
    frac = impulse / P[P_I_TOTAL] if P[P_I_TOTAL] > 0.0 else 0.0
    return thrust, min(max(frac, 0.0), 1.0)


@_kernel(inline="always")
def mass_properties(P, frac):
    """Mass (kg), CG (m aft of the nose) and principal inertia (kg m^2, body axes, about the CG).

    Structure (dry): mass, CG and inertia from the configuration. Propellant: a solid cylinder grain
    of fixed size whose density falls uniformly as it burns (its CG stays put), so the vehicle's CG
    moves towards the dry CG. Parallel-axis theorem about the combined CG:
      m = m_d + m_p,  x_cg = (m_d x_d + m_p x_p)/m,
      Ixx = Ixx_d + m_p r^2/2,
      Iyy = Izz(+) = I_d + m_d (x_d - x_cg)^2 + m_p (3 r^2 + l^2)/12 + m_p (x_p - x_cg)^2.
    """
    mp = P[P_M_PROP] * (1.0 - frac)
    md = P[P_M_DRY]
    m = md + mp
    cg = (md * P[P_CG_DRY] + mp * P[P_CG_PROP]) / m
    r = P[P_GRAIN_R]
    ln = P[P_GRAIN_L]
    dd = P[P_CG_DRY] - cg
    dp = P[P_CG_PROP] - cg
    trans = md * dd * dd + mp * (3.0 * r * r + ln * ln) / 12.0 + mp * dp * dp
    return m, cg, P[P_I_DRY] + 0.5 * mp * r * r, P[P_I_DRY + 1] + trans, P[P_I_DRY + 2] + trans


@_kernel(inline="always")
def jet_damping(P, thrust, cg):
    """Roll and pitch/yaw coefficients (N m s) of the burning motor's variable-mass moment, -k w.

    Angular momentum of the rocket's contents about the CG, H = I w (internal gas flow neglected), with
    the mass flow mdot leaving through the nozzle exit at l_e = x_e - x_cg behind the CG (Reynolds
    transport; Thomson, "Introduction to Space Dynamics", 1961, sec. 7.9; Cornelisse, Schoyer and
    Wakker, "Rocket Propulsion and Spaceflight Dynamics", 1979, ch. 14):
      d(I w)/dt = M - mdot (l_e^2 + r_e^2/4) w_perp  ->  I dw/dt = M - (dI/dt + mdot (l_e^2 + r_e^2/4)) w_perp.
    The exhaust carries away the angular momentum of the exit plane (jet damping, the C2R =
    mdot (L_ne - L_cg)^2 of Box, Bishop and Hunt 2009 plus the exit disk's r_e^2/4); dI/dt about the
    moving CG is that of the mass vanishing from the grain, whose density falls uniformly
    (sim.kernel.mass_properties): dI/dt = -mdot (k_g^2 + (x_p - x_cg)^2), k_g^2 = (3 r^2 + l^2)/12, the
    parallel-axis terms of the CG's own motion cancel (m_d d_d + m_p d_p = 0). So
      k_t = mdot ((x_e - x_cg)^2 + r_e^2/4 - k_g^2 - (x_p - x_cg)^2),   k_r = mdot (r_e^2 - r_g^2)/2.
    mdot = m_prop F / I_total (mass flow proportional to thrust, as in `motor`). RocketPy writes the same
    two terms about the dry CG (Flight.u_dot_generalized: T05 = mdot S_noz - dI/dt).
    """
    if P[P_JET] <= 0.0 or P[P_I_TOTAL] <= 0.0 or thrust <= 0.0:
        return 0.0, 0.0
    mdot = P[P_M_PROP] * thrust / P[P_I_TOTAL]
    le = P[P_NOZZLE_X] - cg
    re = P[P_NOZZLE_R]
    rg = P[P_GRAIN_R]
    lg = P[P_GRAIN_L]
    dp = P[P_CG_PROP] - cg
    kt = mdot * (le * le + 0.25 * re * re - (3.0 * rg * rg + lg * lg) / 12.0 - dp * dp)
    kr = mdot * 0.5 * (re * re - rg * rg)
    return kr, kt


@_kernel(inline="always")
def mach_index(P, TB, mach):
    """(i, w): interval and weight of `mach` on the coefficient Mach grid (clamped at the ends)."""
    off = int(P[P_AERO_OFF])
    n = int(P[P_AERO_N])
    if n == 1 or mach <= TB[off]:
        return 0, 0.0
    if mach >= TB[off + n - 1]:
        return n - 2, 1.0
    i = 0
    while TB[off + i + 1] < mach:
        i += 1
    return i, (mach - TB[off + i]) / (TB[off + i + 1] - TB[off + i])


@_kernel(inline="always")
def coef_at(P, TB, i, w, k):
    """Coefficient row k (sim.layout C_*) at Mach interval i, weight w (from `mach_index`)."""
    n = int(P[P_AERO_N])
    row = int(P[P_AERO_OFF]) + n * (1 + k) + i
    if n == 1:
        return TB[row]
    return TB[row] + w * (TB[row + 1] - TB[row])


@_kernel
def coef(P, TB, mach, k):
    """Aerodynamic coefficient row k at Mach number `mach` (linear in Mach, clamped at the ends)."""
    i, w = mach_index(P, TB, mach)
    return coef_at(P, TB, i, w, k)


@_kernel
def fin_schedule(P, TB, t):
    """Scheduled fin deflection (roll, pitch, yaw) rad at run time t s (zero outside segments)."""
    off = int(P[P_FIN_OFF])
    r = 0.0
    p = 0.0
    y = 0.0
    for k in range(int(P[P_FIN_N])):
        b = off + 5 * k
        if TB[b] <= t < TB[b + 1]:
            r += TB[b + 2]
            p += TB[b + 3]
            y += TB[b + 4]
    return r, p, y


# ====================================================================== forces and derivative
@_kernel(inline="always")
def forces(t, ts, X, fin, P, TB, t_chute, aux, lin):
    """Forces and moments on the vehicle in state X (inertial, see sim.layout) at run time t s
    (ts: the time that selects the thrust-curve segment, see `motor`).

    lin: 1: take the geodetic position (height, sin/cos of latitude and longitude) from a second-order
    expansion about the reference point stored by the last exact call (lin=0) instead of the
    Bowring solve. `tick` uses it for the RK4 stages 2-4, which lie within one tick's travel (< 1 m
    at 1 ms) of the exact evaluation at the start of the tick: the neglected terms are of order
    |d|^3/R^2 in height and |d|^2/R^2 in latitude (~1e-14 m and ~1e-14 rad for d = 1 m), far below
    the NESC tolerances (tests/sim/test_kernel_fastpaths.py checks the expansion). 2 (`post` in
    free flight): the expansion while the position is within sqrt(LIN_R2_POST) = 0.5 m of the
    reference, else the exact solve (which becomes the new reference): a slow vehicle refreshes the
    reference every few ticks instead of every tick, and the stages stay within 0.5 m plus one
    tick's travel of it.

    Fills `aux` (A_* indices): specific force of thrust + aero + parachute (body, m/s^2), moment
    about the CG (body, N m), gravitation (inertial, m/s^2), mass properties, air data, position and
    the body-to-inertial and body-to-NED DCMs (A_CBI, A_CBN, row-major).
    """
    earth = int(P[P_EARTH])
    w_e = P[P_OMEGA]
    q0 = X[X_Q]
    q1 = X[X_Q + 1]
    q2 = X[X_Q + 2]
    q3 = X[X_Q + 3]
    # body-to-inertial DCM (quat_to_dcm, inline): b_ij, row i = inertial axis, column j = body axis
    b00 = q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3
    b01 = 2.0 * (q1 * q2 - q0 * q3)
    b02 = 2.0 * (q1 * q3 + q0 * q2)
    b10 = 2.0 * (q1 * q2 + q0 * q3)
    b11 = q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3
    b12 = 2.0 * (q2 * q3 - q0 * q1)
    b20 = 2.0 * (q1 * q3 - q0 * q2)
    b21 = 2.0 * (q2 * q3 + q0 * q1)
    b22 = q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3
    aux[A_CBI] = b00
    aux[A_CBI + 1] = b01
    aux[A_CBI + 2] = b02
    aux[A_CBI + 3] = b10
    aux[A_CBI + 4] = b11
    aux[A_CBI + 5] = b12
    aux[A_CBI + 6] = b20
    aux[A_CBI + 7] = b21
    aux[A_CBI + 8] = b22
    rx = X[X_R]
    ry = X[X_R + 1]
    rz = X[X_R + 2]
    # ---------------- position, NED at the vehicle, Earth-relative velocity (NED), body-to-NED DCM
    if earth == EARTH_FLAT:
        n00, n01, n02 = b00, b01, b02
        n10, n11, n12 = b10, b11, b12
        n20, n21, n22 = b20, b21, b22
        vn = X[X_V]
        ve = X[X_V + 1]
        vd = X[X_V + 2]
        alt = P[P_ALT0] - rz
        sl = P[P_SC0]
        cl = P[P_SC0 + 1]
        so = P[P_SC0 + 2]
        co = P[P_SC0 + 3]
        gx = 0.0
        gy = 0.0
        gz = P[P_G0]
        aux[A_RE] = rx
        aux[A_RE + 1] = ry
        aux[A_RE + 2] = rz
    else:
        th = w_e * t
        if aux[A_TH + 3] == 1.0 and aux[A_TH] == th:
            c = aux[A_TH + 1]
            s = aux[A_TH + 2]
        else:
            c = math.cos(th)
            s = math.sin(th)
            aux[A_TH] = th
            aux[A_TH + 1] = c
            aux[A_TH + 2] = s
            aux[A_TH + 3] = 1.0
        # ECEF = Rz(theta) ECI, theta = omega t
        xe = c * rx + s * ry
        ye = -s * rx + c * ry
        ze = rz
        aux[A_RE] = xe
        aux[A_RE + 1] = ye
        aux[A_RE + 2] = ze
        use_lin = lin != 0 and aux[A_GREF_OK] == 1.0
        if use_lin and lin == 2:
            ddx = xe - aux[A_GREF]
            ddy = ye - aux[A_GREF + 1]
            ddz = ze - aux[A_GREF + 2]
            use_lin = ddx * ddx + ddy * ddy + ddz * ddz < LIN_R2_POST
        if use_lin:
            alt, sl, cl, so, co = geodetic_lin(aux, xe, ye, ze)
        else:
            alt, sl, cl, so, co = geodetic_sc(P, xe, ye, ze)
            geodetic_ref(P, aux, xe, ye, ze, alt, sl, cl, so, co)
        # velocity relative to Earth in ECI: v - omega x r, then ECEF axes
        vxi = X[X_V] + w_e * ry
        vyi = X[X_V + 1] - w_e * rx
        vzi = X[X_V + 2]
        vxe = c * vxi + s * vyi
        vye = -s * vxi + c * vyi
        vze = vzi
        # NED axes in ECEF (columns of C_n2e)
        nx = -sl * co
        ny = -sl * so
        nz = cl
        ex = -so
        ey = co
        dx = -cl * co
        dy = -cl * so
        dz = -sl
        vn = nx * vxe + ny * vye + nz * vze
        ve = ex * vxe + ey * vye
        vd = dx * vxe + dy * vye + dz * vze
        # C_b2n = C_n2e^T C_e2i^T C_b2i: NED axes expressed in ECI (ECI = Rz(-theta) ECEF) dotted
        # with the columns of C_b2i
        nxi = c * nx - s * ny
        nyi = s * nx + c * ny
        exi = c * ex - s * ey
        eyi = s * ex + c * ey
        dxi = c * dx - s * dy
        dyi = s * dx + c * dy
        n00 = nxi * b00 + nyi * b10 + nz * b20
        n01 = nxi * b01 + nyi * b11 + nz * b21
        n02 = nxi * b02 + nyi * b12 + nz * b22
        n10 = exi * b00 + eyi * b10
        n11 = exi * b01 + eyi * b11
        n12 = exi * b02 + eyi * b12
        n20 = dxi * b00 + dyi * b10 + dz * b20
        n21 = dxi * b01 + dyi * b11 + dz * b21
        n22 = dxi * b02 + dyi * b12 + dz * b22
        gx, gy, gz = gravitation(P, rx, ry, rz)
    aux[A_CBN] = n00
    aux[A_CBN + 1] = n01
    aux[A_CBN + 2] = n02
    aux[A_CBN + 3] = n10
    aux[A_CBN + 4] = n11
    aux[A_CBN + 5] = n12
    aux[A_CBN + 6] = n20
    aux[A_CBN + 7] = n21
    aux[A_CBN + 8] = n22
    aux[A_SC] = sl
    aux[A_SC + 1] = cl
    aux[A_SC + 2] = so
    aux[A_SC + 3] = co
    aux[A_ALT] = alt
    aux[A_VNED] = vn
    aux[A_VNED + 1] = ve
    aux[A_VNED + 2] = vd
    aux[A_GI] = gx
    aux[A_GI + 1] = gy
    aux[A_GI + 2] = gz
    # ---------------- air-relative velocity in body axes (wind = air velocity, NED, with shear)
    dh = alt - P[P_SHEAR_H0]
    an = vn - (P[P_WIND] + P[P_SHEAR] * dh)
    ae = ve - (P[P_WIND + 1] + P[P_SHEAR + 1] * dh)
    ad = vd - (P[P_WIND + 2] + P[P_SHEAR + 2] * dh)
    u = n00 * an + n10 * ae + n20 * ad
    v = n01 * an + n11 * ae + n21 * ad
    w = n02 * an + n12 * ae + n22 * ad
    uw = math.sqrt(u * u + w * w)
    V = math.sqrt(uw * uw + v * v)
    ps, rho, Ts, a_snd = atmosphere(P, TB, alt)
    mach = V / a_snd
    qbar = 0.5 * rho * V * V
    # alpha = atan2(w, u), beta = asin(v / V); their sines and cosines straight from (u, v, w)
    if V > 1e-9:
        iV = 1.0 / V  # one division, then products (the divisions sat on the critical path)
        alpha = math.atan2(w, u)
        sb = v * iV
        cb = uw * iV
        beta = math.asin(min(max(sb, -1.0), 1.0))
        if uw > 0.0:
            iuw = 1.0 / uw
            ca = u * iuw
            sa = w * iuw
        else:
            ca = 1.0
            sa = 0.0
    else:
        iV = 0.0
        alpha = 0.0
        beta = 0.0
        ca = 1.0
        sa = 0.0
        cb = 1.0
        sb = 0.0
    # ---------------- mass properties and thrust
    thrust, frac = motor(P, TB, t, ts)
    m, cg, ixx, iyy, izz = mass_properties(P, frac)
    # ---------------- aerodynamic force and moments
    mi, mw = mach_index(P, TB, mach)
    S = P[P_SREF]
    qS = qbar * S
    b = P[P_LREF_B]
    cref = P[P_LREF_C]
    Vd = max(V, P[P_VMIN])
    h2V = 0.5 / Vd  # d/(2V) = d h2V
    # damping uses body rates relative to the air mass (the Earth): w_b - C_b2i^T w_ie
    pe = X[X_W] - b20 * w_e
    qe = X[X_W + 1] - b21 * w_e
    re = X[X_W + 2] - b22 * w_e
    if P[P_AERO_MODEL] == AERO_ALL_ANGLES:
        # Valid at every angle of attack (sim.aero; Niskanen 2013 sec. 3.2 and 3.4.7, Jorgensen 1973):
        # total angle of attack A between body x and the air-relative velocity, sin A = Vc/V,
        # cos A = u/V, Vc = |(v, w)| the cross-flow speed. Normal force, opposing the cross-flow:
        #   CN = CN_alpha,pot sin A |cos A| + CN_cross sin^2 A,
        # the potential (Barrowman) part with the forward slope and CP for u >= 0 and the tail-first
        # ones for u < 0 (zero at 90 deg, CN_alpha A at small A), plus the body and fin cross-flow
        # drag (the body lift of small angles, the whole normal force broadside). It acts at the
        # CN-weighted mean of the two centres of pressure. Axial force CA = CD cos A: the zero-lift
        # drag at 0 deg, none broadside, pushing aft-to-fore when the flow comes from the tail.
        vc = math.sqrt(v * v + w * w)
        if V > 1e-9:
            sA = vc * iV
            cA = u * iV
        else:
            sA = 0.0
            cA = 1.0
        if cA >= 0.0:
            cn_pot = coef_at(P, TB, mi, mw, C_CL_ALPHA) * sA * cA
            x_pot = coef_at(P, TB, mi, mw, C_CP)
        else:
            cn_pot = -coef_at(P, TB, mi, mw, C_CN_REV) * sA * cA
            x_pot = coef_at(P, TB, mi, mw, C_CP_REV)
        cn_x = coef_at(P, TB, mi, mw, C_CN_CROSS) * sA * sA
        cn = cn_pot + cn_x
        if cn != 0.0:
            x_cp = (cn_pot * x_pot + cn_x * coef_at(P, TB, mi, mw, C_CP_CROSS)) / cn
        else:
            x_cp = x_pot
        fax = -qS * coef_at(P, TB, mi, mw, C_CD) * cA
        if vc > 1e-12:
            kn = -qS * cn / vc
            fay = kn * v
            faz = kn * w
        else:
            fay = 0.0
            faz = 0.0
        rcp = cg - x_cp
        sa_p = w * iV if V > 1e-9 else 0.0  # sin-like static terms (bounded when tumbling)
        sb_y = v * iV if V > 1e-9 else 0.0
        M_m = -rcp * faz + qS * cref * (
            coef_at(P, TB, mi, mw, C_CM_ALPHA) * sa_p + coef_at(P, TB, mi, mw, C_CM_DELTA) * fin[1]
            + coef_at(P, TB, mi, mw, C_CM_Q) * qe * cref * h2V
        )
        N_m = rcp * fay + qS * b * (
            coef_at(P, TB, mi, mw, C_CN_BETA) * sb_y + coef_at(P, TB, mi, mw, C_CN_DELTA) * fin[2]
            + coef_at(P, TB, mi, mw, C_CN_R) * re * b * h2V
        )
    else:
        # ---------------- linear model: wind axes (eq. 2.27) -> body (eqs. 2.28/2.29 = 2.65)
        fw_x = -qS * coef_at(P, TB, mi, mw, C_CD)  # drag, opposite the air-relative velocity
        fw_y = qS * coef_at(P, TB, mi, mw, C_CY_BETA) * beta  # side force (CY_beta < 0 opposes sideslip)
        fw_z = -qS * coef_at(P, TB, mi, mw, C_CL_ALPHA) * alpha  # lift, towards -z_wind for alpha > 0
        # T_w->b (eq. 2.65): rows (ca cb, -ca sb, -sa), (sb, cb, 0), (sa cb, -sa sb, ca)
        fax = ca * cb * fw_x - ca * sb * fw_y - sa * fw_z
        fay = sb * fw_x + cb * fw_y
        faz = sa * cb * fw_x - sa * sb * fw_y + ca * fw_z
        # ---------------- moments about the CG (eqs. 2.49-2.61)
        # Force at the CP: r_cp/cg = (x_cg - x_cp, 0, 0) in body axes (x forward, positions aft of nose),
        # M = r x F = (0, -r_x F_z, r_x F_y). With the CP aft of the CG this restores alpha and beta
        # (statically stable); the thesis's 2.50/2.51 carry these terms with their own sign convention.
        rcp = cg - coef_at(P, TB, mi, mw, C_CP)
        # eq. 2.60: M = Q S d [Cm_alpha alpha + Cm_delta delta_p + (d / 2V) Cm_q q]
        M_m = -rcp * faz + qS * cref * (
            coef_at(P, TB, mi, mw, C_CM_ALPHA) * alpha + coef_at(P, TB, mi, mw, C_CM_DELTA) * fin[1]
            + coef_at(P, TB, mi, mw, C_CM_Q) * qe * cref * h2V
        )
        # eq. 2.61: N = Q S d [Cn_beta beta + Cn_delta delta_y + (d / 2V) Cn_r r]
        N_m = rcp * fay + qS * b * (
            coef_at(P, TB, mi, mw, C_CN_BETA) * beta + coef_at(P, TB, mi, mw, C_CN_DELTA) * fin[2]
            + coef_at(P, TB, mi, mw, C_CN_R) * re * b * h2V
        )
    # eq. 2.59: L = Q S d [Cl_delta delta_r + (d / 2V) Cl_p p] (+ Cl_0, the fins' cant)
    L_m = qS * b * (coef_at(P, TB, mi, mw, C_CL_DELTA) * fin[0] + coef_at(P, TB, mi, mw, C_CL_P) * pe * b * h2V
                    + coef_at(P, TB, mi, mw, C_CL0))
    # ---------------- damping given about another CG: moved to the current one as the propellant burns.
    # Cm_q = -2 sum_i CN_alpha,i ((x_i - x_cg)/c)^2 (Barrowman damping, local angle of attack from the
    # pitch rate); with D = x_cg - x_ref and sum_i CN_alpha,i (x_i - x_ref) = CN_alpha (x_cp - x_ref):
    #   Cm_q(x_cg) = Cm_q(x_ref) + 2 CN_alpha (2 D (x_cp - x_ref) - D^2) / c^2   (likewise Cn_r with -CY_beta, b)
    xr = P[P_DAMP_CG]
    if xr >= 0.0:
        dcg = cg - xr
        arm = 2.0 * dcg * (coef_at(P, TB, mi, mw, C_CP) - xr) - dcg * dcg
        M_m += qS * cref * (2.0 * coef_at(P, TB, mi, mw, C_CL_ALPHA) * arm / (cref * cref)) * qe * cref * h2V
        N_m += qS * b * (-2.0 * coef_at(P, TB, mi, mw, C_CY_BETA) * arm / (b * b)) * re * b * h2V
    # ---------------- variable mass: jet damping and the inertia change of the burning motor (inertial rates)
    kr, kt = jet_damping(P, thrust, cg)
    L_m -= kr * X[X_W]
    M_m -= kt * X[X_W + 1]
    N_m -= kt * X[X_W + 2]
    # ---------------- thrust along body x through the CG (thesis 2.1); parachute drag through the CG
    fx = fax + thrust
    fy = fay
    fz = faz
    if t >= t_chute and V > 1e-9:
        cda = P[P_CHUTE_CDA]
        t_infl = P[P_CHUTE_INFL]
        if t < t_chute + t_infl:  # inflating: the drag area grows linearly (no step in the load)
            cda *= (t - t_chute) / t_infl
        k = -0.5 * rho * V * cda
        fx += k * u
        fy += k * v
        fz += k * w
    im = 1.0 / m
    aux[A_FB] = fx * im
    aux[A_FB + 1] = fy * im
    aux[A_FB + 2] = fz * im
    aux[A_MB] = L_m
    aux[A_MB + 1] = M_m
    aux[A_MB + 2] = N_m
    aux[A_M] = m
    aux[A_CG] = cg
    # CG motion in the body: from m x_cg = m_d x_d + m_p x_p with the grain's CG fixed, d(x_cg)/dt =
    # mdot_p (x_p - x_cg) / m, and mdot_p = -m_p0 thrust / I_total (mass flow proportional to thrust,
    # `motor`). A point of the structure at r = (x_cg - x, y, z) from the CG (body x forward, x aft of
    # the nose) moves at dr/dt = (d(x_cg)/dt, 0, 0): the IMU and GPS models add that motion (emulator.sensors).
    aux[A_CGDOT] = -P[P_M_PROP] * thrust / P[P_I_TOTAL] * (P[P_CG_PROP] - cg) / m if P[P_I_TOTAL] > 0.0 else 0.0
    aux[A_I] = ixx
    aux[A_I + 1] = iyy
    aux[A_I + 2] = izz
    aux[A_MACH] = mach
    aux[A_ALPHA] = alpha
    aux[A_BETA] = beta
    aux[A_QBAR] = qbar
    aux[A_PS] = ps
    aux[A_TS] = Ts
    aux[A_RHO] = rho
    aux[A_THRUST] = thrust
    aux[A_VAIR] = V
    aux[A_SOUND] = a_snd


@_kernel
def deriv(t, ts, X, fin, P, TB, t_chute, aux, dX, lin):
    """Time derivative dX of the free-flight state X (inertial frame) at run time t (lin: 0, 1 or 2,
    see `forces`)."""
    forces(t, ts, X, fin, P, TB, t_chute, aux, lin)
    fx = aux[A_FB]
    fy = aux[A_FB + 1]
    fz = aux[A_FB + 2]
    # translation (eq. 2.9 in the inertial frame): dv/dt = C_b2i f_body + gravitation
    dX[X_R] = X[X_V]
    dX[X_R + 1] = X[X_V + 1]
    dX[X_R + 2] = X[X_V + 2]
    c = A_CBI
    dX[X_V] = aux[c] * fx + aux[c + 1] * fy + aux[c + 2] * fz + aux[A_GI]
    dX[X_V + 1] = aux[c + 3] * fx + aux[c + 4] * fy + aux[c + 5] * fz + aux[A_GI + 1]
    dX[X_V + 2] = aux[c + 6] * fx + aux[c + 7] * fy + aux[c + 8] * fz + aux[A_GI + 2]
    # attitude: dq/dt = q * (0, w) / 2
    q0 = X[X_Q]
    q1 = X[X_Q + 1]
    q2 = X[X_Q + 2]
    q3 = X[X_Q + 3]
    p = X[X_W]
    q = X[X_W + 1]
    r = X[X_W + 2]
    dX[X_Q] = 0.5 * (-q1 * p - q2 * q - q3 * r)
    dX[X_Q + 1] = 0.5 * (q0 * p + q2 * r - q3 * q)
    dX[X_Q + 2] = 0.5 * (q0 * q - q1 * r + q3 * p)
    dX[X_Q + 3] = 0.5 * (q0 * r + q1 * q - q2 * p)
    # rotation (eqs. 2.46-2.48, principal axes): I dw/dt = M - w x (I w)
    ixx = aux[A_I]
    iyy = aux[A_I + 1]
    izz = aux[A_I + 2]
    dX[X_W] = (aux[A_MB] + (iyy - izz) * q * r) / ixx
    dX[X_W + 1] = (aux[A_MB + 1] + (izz - ixx) * p * r) / iyy
    dX[X_W + 2] = (aux[A_MB + 2] + (ixx - iyy) * p * q) / izz


# ====================================================================== rail
@_kernel
def rail_state(P, t, s, sdot, X, C9):
    """Fill the inertial state X of a vehicle at distance s (m), speed sdot (m/s) along the rail.

    C9: (9,) scratch array.
    """
    w_e = P[P_OMEGA]
    flat = int(P[P_EARTH]) == EARTH_FLAT
    xe = (0.0 if flat else P[P_R0E]) + s * P[P_RAIL_U]
    ye = (0.0 if flat else P[P_R0E + 1]) + s * P[P_RAIL_U + 1]
    ze = (0.0 if flat else P[P_R0E + 2]) + s * P[P_RAIL_U + 2]
    vxe = sdot * P[P_RAIL_U] - w_e * ye  # inertial velocity in ECEF axes: v_rel + omega x r
    vye = sdot * P[P_RAIL_U + 1] + w_e * xe
    vze = sdot * P[P_RAIL_U + 2]
    th = 0.0 if flat else w_e * t
    c = math.cos(th)
    s_ = math.sin(th)
    # ECI = Rz(-theta) ECEF
    X[X_R] = c * xe - s_ * ye
    X[X_R + 1] = s_ * xe + c * ye
    X[X_R + 2] = ze
    X[X_V] = c * vxe - s_ * vye
    X[X_V + 1] = s_ * vxe + c * vye
    X[X_V + 2] = vze
    # q_b2i = q_e2i(t) * q_b2e ; q_e2i = rotation about z by +theta
    hq = 0.5 * th
    a0, a1, a2, a3 = quat_mul(math.cos(hq), 0.0, 0.0, math.sin(hq),
                              P[P_Q_RAIL], P[P_Q_RAIL + 1], P[P_Q_RAIL + 2], P[P_Q_RAIL + 3])
    X[X_Q] = a0
    X[X_Q + 1] = a1
    X[X_Q + 2] = a2
    X[X_Q + 3] = a3
    # body rate relative to inertial = Earth rate resolved in body: C_b2e^T (0, 0, omega)
    quat_to_dcm(P[P_Q_RAIL], P[P_Q_RAIL + 1], P[P_Q_RAIL + 2], P[P_Q_RAIL + 3], C9)
    X[X_W] = C9[6] * w_e
    X[X_W + 1] = C9[7] * w_e
    X[X_W + 2] = C9[8] * w_e


@_kernel
def rail_accel(t, ts, s, sdot, fin, P, TB, aux):
    """Acceleration along the rail (m/s^2, relative to the Earth) at distance s, speed sdot.

    The along-rail component of (thrust + aero)/m + gravity (gravitation + centrifugal); Coriolis is
    normal to the rail and taken by it. The rail's stop holds the vehicle at s = 0 while the net
    acceleration points down the rail. Also fills aux (as `forces`), with aux[A_XR] the inertial
    state and aux[A_FE] the specific force in body axes including the rail reaction
    (a_inertial - gravitation).
    """
    Xr = aux[A_XR:A_XR + N_X]
    C = aux[A_C9:A_C9 + 9]
    rail_state(P, t, s, sdot, Xr, C)
    deriv(t, ts, Xr, fin, P, TB, math.inf, aux, aux[A_DXS:A_DXS + N_X], 0)
    w_e = P[P_OMEGA]
    # specific force from thrust + aero, ECEF axes: C_b2e f_b  (C = C_b2e from rail_state)
    fbx = aux[A_FB]
    fby = aux[A_FB + 1]
    fbz = aux[A_FB + 2]
    fx = C[0] * fbx + C[1] * fby + C[2] * fbz
    fy = C[3] * fbx + C[4] * fby + C[5] * fbz
    fz = C[6] * fbx + C[7] * fby + C[8] * fbz
    xe = aux[A_RE]
    ye = aux[A_RE + 1]
    ze = aux[A_RE + 2]
    if int(P[P_EARTH]) == EARTH_FLAT:
        Gx = aux[A_GI]
        Gy = aux[A_GI + 1]
        Gz = aux[A_GI + 2]
    else:
        Gx, Gy, Gz = gravitation(P, xe, ye, ze)
    # gravity = gravitation - omega x (omega x r) = gravitation + omega^2 (x, y, 0)
    gx = Gx + w_e * w_e * xe
    gy = Gy + w_e * w_e * ye
    ux = P[P_RAIL_U]
    uy = P[P_RAIL_U + 1]
    uz = P[P_RAIL_U + 2]
    acc = ux * (fx + gx) + uy * (fy + gy) + uz * (fz + Gz)
    if s <= 0.0 and sdot <= 0.0 and acc < 0.0:
        acc = 0.0
    # actual inertial acceleration in ECEF axes: acc u + 2 omega x v_rel + omega x (omega x r)
    vx = sdot * ux
    vy = sdot * uy
    ax = acc * ux - 2.0 * w_e * vy - w_e * w_e * xe - Gx
    ay = acc * uy + 2.0 * w_e * vx - w_e * w_e * ye - Gy
    az = acc * uz - Gz
    # to body axes: C_b2e^T
    aux[A_FE] = C[0] * ax + C[3] * ay + C[6] * az
    aux[A_FE + 1] = C[1] * ax + C[4] * ay + C[7] * az
    aux[A_FE + 2] = C[2] * ax + C[5] * ay + C[8] * az
    return acc


# ====================================================================== ground
@_kernel
def _land(P, X, EV, aux, t):
    """Freeze the vehicle on the ground: store its ECEF position and body-to-ECEF attitude."""
    EV[E_MODE] = MODE_LANDED
    EV[E_LAND_RE] = aux[A_RE]
    EV[E_LAND_RE + 1] = aux[A_RE + 1]
    EV[E_LAND_RE + 2] = aux[A_RE + 2]
    hq = 0.0 if int(P[P_EARTH]) == EARTH_FLAT else 0.5 * P[P_OMEGA] * t
    # q_b2e = q_i2e * q_b2i, q_i2e = rotation about z by -theta
    a0, a1, a2, a3 = quat_mul(math.cos(hq), 0.0, 0.0, -math.sin(hq), X[X_Q], X[X_Q + 1], X[X_Q + 2], X[X_Q + 3])
    EV[E_LAND_Q] = a0
    EV[E_LAND_Q + 1] = a1
    EV[E_LAND_Q + 2] = a2
    EV[E_LAND_Q + 3] = a3


@_kernel
def _landed_state(P, EV, t, X, C9):
    """Inertial state of a vehicle fixed to the Earth at the stored landing point."""
    w_e = P[P_OMEGA] if int(P[P_EARTH]) != EARTH_FLAT else 0.0
    th = w_e * t
    c = math.cos(th)
    s = math.sin(th)
    xe = EV[E_LAND_RE]
    ye = EV[E_LAND_RE + 1]
    X[X_R] = c * xe - s * ye
    X[X_R + 1] = s * xe + c * ye
    X[X_R + 2] = EV[E_LAND_RE + 2]
    X[X_V] = -w_e * X[X_R + 1]
    X[X_V + 1] = w_e * X[X_R]
    X[X_V + 2] = 0.0
    hq = 0.5 * th
    a0, a1, a2, a3 = quat_mul(math.cos(hq), 0.0, 0.0, math.sin(hq),
                              EV[E_LAND_Q], EV[E_LAND_Q + 1], EV[E_LAND_Q + 2], EV[E_LAND_Q + 3])
    X[X_Q] = a0
    X[X_Q + 1] = a1
    X[X_Q + 2] = a2
    X[X_Q + 3] = a3
    quat_to_dcm(EV[E_LAND_Q], EV[E_LAND_Q + 1], EV[E_LAND_Q + 2], EV[E_LAND_Q + 3], C9)
    X[X_W] = C9[6] * w_e  # Earth rate in body: C_b2e^T (0, 0, omega)
    X[X_W + 1] = C9[7] * w_e
    X[X_W + 2] = C9[8] * w_e


# ====================================================================== physics at a tick
@_kernel
def post(t, X, EV, fin, P, TB, aux):
    """Physics at the tick (for output and events): fills aux incl. A_FE (specific force, body, with
    any rail or ground reaction) and A_DX (derivative; omega_dot in A_DX + X_W)."""
    mode = int(EV[E_MODE])
    # thrust segment of the step that starts here (a thrust step on this tick counts as begun/ended),
    # which also makes the FREE-mode derivative equal the next step's first RK4 stage (reused)
    ts = t + 0.5 * P[P_DT]
    for i in range(N_X):
        aux[A_DX + i] = 0.0
    aux[A_REST] = 0.0
    if mode == MODE_RAIL:
        s = EV[E_S]
        sd = EV[E_SDOT]
        acc = rail_accel(t, ts, s, sd, fin, P, TB, aux)
        if s == 0.0 and sd == 0.0 and acc == 0.0 and ts < P[P_T_IGN] and aux[A_THRUST] == 0.0:
            # held at rest against the rail's stop, no thrust yet: everything in aux except the
            # inertial-frame quantities (A_CBI, A_GI, A_XR) is Earth-fixed and stays valid while
            # the vehicle keeps resting (`tick`'s rest path)
            aux[A_REST] = 1.0
            aux[A_RFIN] = fin[0]
            aux[A_RFIN + 1] = fin[1]
            aux[A_RFIN + 2] = fin[2]
    elif mode == MODE_LANDED:
        deriv(t, ts, X, fin, P, TB, EV[E_T_CHUTE], aux, aux[A_DXS:A_DXS + N_X], 0)
        # at rest on the ground: specific force = -(gravitation + centrifugal), body axes
        Cbi = aux[A_CBI:A_CBI + 9]
        w_e = P[P_OMEGA] if int(P[P_EARTH]) != EARTH_FLAT else 0.0
        ax = -w_e * w_e * X[X_R] - aux[A_GI]
        ay = -w_e * w_e * X[X_R + 1] - aux[A_GI + 1]
        az = -aux[A_GI + 2]
        aux[A_FE] = Cbi[0] * ax + Cbi[3] * ay + Cbi[6] * az
        aux[A_FE + 1] = Cbi[1] * ax + Cbi[4] * ay + Cbi[7] * az
        aux[A_FE + 2] = Cbi[2] * ax + Cbi[5] * ay + Cbi[8] * az
    else:
        deriv(t, ts, X, fin, P, TB, EV[E_T_CHUTE], aux, aux[A_DX:A_DX + N_X], 2)
        aux[A_FE] = aux[A_FB]
        aux[A_FE + 1] = aux[A_FB + 1]
        aux[A_FE + 2] = aux[A_FB + 2]


# ====================================================================== one tick
@_kernel
def tick(n, X, EV, fin_cmd, use_schedule, P, TB, OUT, WK):
    """Advance the state by one tick, from t = n dt to (n + 1) dt; the physics at the new time is left
    in WK's aux record for `output` (called by `run_packed` only for the rows it needs; OUT unused).

    X: (13,) inertial state (updated), EV: event state (updated), fin_cmd: (3,) rad (roll, pitch,
    yaw), used unless `use_schedule`; the fin deflection is held over the tick. WK: (N_WK,) scratch.
    Returns the bits of the events that happened during the tick (sim.layout.EV_*).
    """
    dt = P[P_DT]
    t0 = n * dt
    t1 = (n + 1) * dt
    tm = t0 + 0.5 * dt  # selects the thrust-curve segment for the whole step
    fin = EV[E_FIN:E_FIN + 3]
    if use_schedule:
        fr, fp, fy = fin_schedule(P, TB, t0)
        fin[0] = fr
        fin[1] = fp
        fin[2] = fy
    else:
        fin[0] = fin_cmd[0]
        fin[1] = fin_cmd[1]
        fin[2] = fin_cmd[2]
    aux = WK[W_AUX:W_AUX + N_AUX]
    bits = 0
    flags = int(EV[E_FLAGS])
    mode = int(EV[E_MODE])
    t_ign = P[P_T_IGN]
    if (flags & EV_IGNITION) == 0 and P[P_THR_N] >= 2 and (t0 <= t_ign < t1 or (n == 0 and t_ign < 0.0)):
        bits |= EV_IGNITION
    rest = (mode == MODE_RAIL and aux[A_REST] == 1.0 and t1 + 0.5 * dt < t_ign and aux[A_RFIN] == fin[0]
            and aux[A_RFIN + 1] == fin[1] and aux[A_RFIN + 2] == fin[2] and EV[E_S] == 0.0 and EV[E_SDOT] == 0.0)
    if rest:
        # waiting on the rail before ignition, held by the stop (the last `post` found the net
        # acceleration along the rail <= 0, no thrust, same fins): the vehicle stays fixed to the
        # Earth over the whole tick (thrust starts only after t1 + dt/2). Gravity, the wind and the
        # rail are Earth-fixed, so every Earth-relative quantity of `post` (air data, specific force
        # with the rail reaction in body axes, NED velocity, omega_dot, mass) is the one already in
        # aux; only the inertial state moves, analytically with the Earth's rotation.
        rail_state(P, t1, 0.0, 0.0, X, aux[A_C9:A_C9 + 9])
    elif mode == MODE_RAIL:
        # RK4 on (s, sdot) along the rail
        s = EV[E_S]
        sd = EV[E_SDOT]
        h = dt
        a1 = rail_accel(t0, tm, s, sd, fin, P, TB, aux)
        v2 = sd + 0.5 * h * a1
        a2 = rail_accel(t0 + 0.5 * h, tm, s + 0.5 * h * sd, v2, fin, P, TB, aux)
        v3 = sd + 0.5 * h * a2
        a3 = rail_accel(t0 + 0.5 * h, tm, s + 0.5 * h * v2, v3, fin, P, TB, aux)
        v4 = sd + h * a3
        a4 = rail_accel(t1, tm, s + h * v3, v4, fin, P, TB, aux)
        s_new = s + h / 6.0 * (sd + 2.0 * v2 + 2.0 * v3 + v4)
        sd_new = sd + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        if s_new <= 0.0 and sd_new <= 0.0:
            s_new = 0.0
            sd_new = 0.0
        EV[E_S] = s_new
        EV[E_SDOT] = sd_new
        rail_state(P, t1, s_new, sd_new, X, aux[A_C9:A_C9 + 9])
        if s_new >= P[P_RAIL_LEN]:
            EV[E_MODE] = MODE_FREE
            bits |= EV_RAIL_EXIT
            # time when s crossed the rail length, linear within the tick
            frac = (P[P_RAIL_LEN] - s) / (s_new - s) if s_new > s else 1.0
            EV[E_T_RAIL_EXIT] = t0 + frac * dt
            EV[E_V_RAIL_EXIT] = sd + frac * (sd_new - sd)
    elif mode == MODE_FREE:
        k1 = WK[W_K1:W_K1 + N_X]
        k2 = WK[W_K2:W_K2 + N_X]
        k3 = WK[W_K3:W_K3 + N_X]
        k4 = WK[W_K4:W_K4 + N_X]
        Xt = WK[W_XT:W_XT + N_X]
        tc = EV[E_T_CHUTE]
        if WK[W_CACHE] == 1.0 and WK[W_CFIN] == fin[0] and WK[W_CFIN + 1] == fin[1] and WK[W_CFIN + 2] == fin[2]:
            # the previous tick's `post` evaluated exactly this derivative (same t, X, fin, chute)
            for i in range(N_X):
                k1[i] = aux[A_DX + i]
        else:
            deriv(t0, tm, X, fin, P, TB, tc, aux, k1, 0)
        for i in range(N_X):
            Xt[i] = X[i] + 0.5 * dt * k1[i]
        deriv(t0 + 0.5 * dt, tm, Xt, fin, P, TB, tc, aux, k2, 1)
        for i in range(N_X):
            Xt[i] = X[i] + 0.5 * dt * k2[i]
        deriv(t0 + 0.5 * dt, tm, Xt, fin, P, TB, tc, aux, k3, 1)
        for i in range(N_X):
            Xt[i] = X[i] + dt * k3[i]
        deriv(t1, tm, Xt, fin, P, TB, tc, aux, k4, 1)
        for i in range(N_X):
            X[i] = X[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        qn = math.sqrt(X[X_Q] ** 2 + X[X_Q + 1] ** 2 + X[X_Q + 2] ** 2 + X[X_Q + 3] ** 2)
        for i in range(4):
            X[X_Q + i] /= qn
    else:
        _landed_state(P, EV, t1, X, aux[A_C9:A_C9 + 9])
    # ---------------- physics at the new time, then the events that need it
    if not rest:
        post(t1, X, EV, fin, P, TB, aux)
    mode = int(EV[E_MODE])
    t_bo = t_ign + P[P_T_BURN]
    if (flags & EV_BURNOUT) == 0 and P[P_THR_N] >= 2 and t0 < t_bo <= t1 + 1e-12:
        bits |= EV_BURNOUT
    vd = aux[A_VNED + 2]
    alt = aux[A_ALT]
    if mode == MODE_FREE:
        if (flags & EV_APOGEE) == 0 and EV[E_PREV_VD] < 0.0 and vd >= 0.0:
            bits |= EV_APOGEE
            frac = -EV[E_PREV_VD] / (vd - EV[E_PREV_VD])
            EV[E_T_APOGEE] = t0 + frac * dt
            EV[E_ALT_APOGEE] = max(alt, EV[E_PREV_ALT])
            if P[P_CHUTE_ON] > 0.0:
                EV[E_T_CHUTE] = EV[E_T_APOGEE] + P[P_CHUTE_DELAY]
        if (flags & EV_PARACHUTE) == 0 and t0 < EV[E_T_CHUTE] <= t1:
            bits |= EV_PARACHUTE
        if alt < P[P_GROUND_ALT] and vd > 0.0 and alt < EV[E_PREV_ALT]:
            bits |= EV_IMPACT
            frac = (EV[E_PREV_ALT] - P[P_GROUND_ALT]) / (EV[E_PREV_ALT] - alt)
            EV[E_T_IMPACT] = t0 + min(max(frac, 0.0), 1.0) * dt
            _land(P, X, EV, aux, t1)
            _landed_state(P, EV, t1, X, aux[A_C9:A_C9 + 9])
            post(t1, X, EV, fin, P, TB, aux)
            vd = aux[A_VNED + 2]
            alt = aux[A_ALT]
    EV[E_PREV_VD] = vd
    EV[E_PREV_ALT] = alt
    if (flags & EV_END) == 0 and t1 >= P[P_T_END] - 1e-9:
        bits |= EV_END
    EV[E_FLAGS] = flags | bits
    WK[W_CACHE] = 1.0 if (mode == MODE_FREE and bits == 0 and int(EV[E_MODE]) == MODE_FREE) else 0.0
    WK[W_CFIN] = fin[0]
    WK[W_CFIN + 1] = fin[1]
    WK[W_CFIN + 2] = fin[2]
    return bits


# ====================================================================== output row
@_kernel
def output(t, X, EV, fin, P, aux, OUT):
    """Fill OUT (sim.layout.O_*) at run time t from the state and the physics in aux (`post`)."""
    mode = int(EV[E_MODE])
    earth = int(P[P_EARTH])
    w_e = P[P_OMEGA]
    lat = math.atan2(aux[A_SC], aux[A_SC + 1])
    lon = math.atan2(aux[A_SC + 2], aux[A_SC + 3])
    alt = aux[A_ALT]
    # q_body_to_ned = q_n2i^-1 * q_b2i with q_n2i = q_e2i(t) * q_n2e(lat, lon)
    if earth == EARTH_FLAT:
        qb0 = X[X_Q]
        qb1 = X[X_Q + 1]
        qb2 = X[X_Q + 2]
        qb3 = X[X_Q + 3]
        OUT[O_NED] = X[X_R]
        OUT[O_NED + 1] = X[X_R + 1]
        OUT[O_NED + 2] = X[X_R + 2]
        # Earth-fixed position: the tangent plane at the launch point mapped into ECEF
        sl = P[P_SC0]
        cl = P[P_SC0 + 1]
        so = P[P_SC0 + 2]
        co = P[P_SC0 + 3]
        n_ = X[X_R]
        e_ = X[X_R + 1]
        d_ = X[X_R + 2]
        xe = P[P_R0E] - sl * co * n_ - so * e_ - cl * co * d_
        ye = P[P_R0E + 1] - sl * so * n_ + co * e_ - cl * so * d_
        ze = P[P_R0E + 2] + cl * n_ - sl * d_
        OUT[O_RE] = xe
        OUT[O_RE + 1] = ye
        OUT[O_RE + 2] = ze
        lat, lon, _h = ecef_to_geodetic(P, xe, ye, ze)
        g_n = 0.0
        g_e = 0.0
        g_d = P[P_G0]
        grav = P[P_G0]
    else:
        # q_body_to_ned from the body-to-NED DCM `forces` computed for this state (`dcm_to_quat`)
        qb0, qb1, qb2, qb3 = dcm_to_quat(aux, A_CBN)
        xe = aux[A_RE]
        ye = aux[A_RE + 1]
        ze = aux[A_RE + 2]
        OUT[O_RE] = xe
        OUT[O_RE + 1] = ye
        OUT[O_RE + 2] = ze
        # launch-point NED: C_n2e(lat0, lon0)^T (r_e - r0_e)   (as pymap3d.ecef2ned)
        dxe = xe - P[P_R0E]
        dye = ye - P[P_R0E + 1]
        dze = ze - P[P_R0E + 2]
        sl = P[P_SC0]
        cl = P[P_SC0 + 1]
        so = P[P_SC0 + 2]
        co = P[P_SC0 + 3]
        OUT[O_NED] = -sl * co * dxe - sl * so * dye + cl * dze
        OUT[O_NED + 1] = -so * dxe + co * dye
        OUT[O_NED + 2] = -cl * co * dxe - cl * so * dye - sl * dze
        # gravity (gravitation + centrifugal) in local NED; gravitation from the inertial-frame value
        # `forces` stored, turned to ECEF with that evaluation's rotation angle (A_TH)
        Gix = aux[A_GI]
        Giy = aux[A_GI + 1]
        Gz = aux[A_GI + 2]
        c = aux[A_TH + 1]
        s = aux[A_TH + 2]
        Gx = c * Gix + s * Giy
        Gy = -s * Gix + c * Giy
        grav = math.sqrt(Gix * Gix + Giy * Giy + Gz * Gz)
        gx = Gx + w_e * w_e * xe
        gy = Gy + w_e * w_e * ye
        gz = Gz
        sl = aux[A_SC]
        cl = aux[A_SC + 1]
        so = aux[A_SC + 2]
        co = aux[A_SC + 3]
        g_n = -sl * co * gx - sl * so * gy + cl * gz
        g_e = -so * gx + co * gy
        g_d = -cl * co * gx - cl * so * gy - sl * gz
    if qb0 < 0.0:  # one sign convention for the output quaternion: w >= 0
        qb0 = -qb0
        qb1 = -qb1
        qb2 = -qb2
        qb3 = -qb3
    # ---------------- phase (sim.truth.FlightPhase)
    if mode == MODE_RAIL:
        phase = 0 if (t < P[P_T_IGN] or P[P_THR_N] < 2) else 1
    elif mode == MODE_LANDED:
        phase = 5
    elif P[P_THR_N] >= 2 and t < P[P_T_IGN] + P[P_T_BURN]:
        phase = 2
    elif (int(EV[E_FLAGS]) & EV_APOGEE) == 0 and aux[A_VNED + 2] < 0.0:
        phase = 3
    else:
        phase = 4
    OUT[O_PHASE] = phase
    OUT[O_LAT] = lat
    OUT[O_LON] = lon
    OUT[O_ALT] = alt
    OUT[O_VNED] = aux[A_VNED]
    OUT[O_VNED + 1] = aux[A_VNED + 1]
    OUT[O_VNED + 2] = aux[A_VNED + 2]
    OUT[O_Q] = qb0
    OUT[O_Q + 1] = qb1
    OUT[O_Q + 2] = qb2
    OUT[O_Q + 3] = qb3
    for i in range(3):
        OUT[O_W + i] = X[X_W + i]
        OUT[O_WDOT + i] = aux[A_DX + X_W + i]
        OUT[O_FIN + i] = fin[i]
        OUT[O_RI + i] = X[X_R + i]
        OUT[O_VI + i] = X[X_V + i]
        OUT[O_F + i] = aux[A_FE + i]
    OUT[O_G] = g_n
    OUT[O_G + 1] = g_e
    OUT[O_G + 2] = g_d
    OUT[O_CG] = aux[A_CG]
    OUT[O_CGDOT] = aux[A_CGDOT]
    OUT[O_MASS] = aux[A_M]
    OUT[O_MACH] = aux[A_MACH]
    OUT[O_ALPHA] = aux[A_ALPHA]
    OUT[O_BETA] = aux[A_BETA]
    OUT[O_QBAR] = aux[A_QBAR]
    OUT[O_PS] = aux[A_PS]
    OUT[O_TS] = aux[A_TS]
    OUT[O_RHO] = aux[A_RHO]
    OUT[O_THRUST] = aux[A_THRUST]
    OUT[O_VAIR] = aux[A_VAIR]
    OUT[O_SOUND] = aux[A_SOUND]
    OUT[O_GRAVITATION] = grav
    # Euler 3-2-1 (roll, pitch, yaw) from q_body_to_ned
    OUT[O_EULER] = math.atan2(2.0 * (qb0 * qb1 + qb2 * qb3), 1.0 - 2.0 * (qb1 * qb1 + qb2 * qb2))
    OUT[O_EULER + 1] = math.asin(min(max(2.0 * (qb0 * qb2 - qb3 * qb1), -1.0), 1.0))
    OUT[O_EULER + 2] = math.atan2(2.0 * (qb0 * qb3 + qb1 * qb2), 1.0 - 2.0 * (qb2 * qb2 + qb3 * qb3))


@_kernel
def initial_output(X, EV, fin, P, TB, OUT, WK):
    """OUT at t = 0 (before the first tick); primes the event state."""
    aux = WK[W_AUX:W_AUX + N_AUX]
    post(0.0, X, EV, fin, P, TB, aux)
    EV[E_PREV_VD] = aux[A_VNED + 2]
    EV[E_PREV_ALT] = aux[A_ALT]
    output(0.0, X, EV, fin, P, aux, OUT)


@_kernel
def run_packed(n0, n_max, every, S, PT, n_p, use_schedule, OUT_ROWS, k0, EVBITS, stop_when_done):
    """The one compiled entry point used from Python: run up to n_max ticks from tick n0.

    S = [X (N_X), EV (N_EV), fin_cmd (3), OUT (N_OUT), WK (N_WK)] (updated), PT = [P (n_p), TB].
    n_max == 0 only fills OUT for the initial state (t = 0). Otherwise ticks run with the fin
    schedule (`use_schedule`) or the held fin_cmd; OUT_ROWS (K, N_OUT) receives the rows of ticks n
    with n % every == 0 from row k0 on (and the final tick when the run ends; rows that do not fit are
    dropped, K may be 0), EVBITS (n_max,) the event
    bits of each tick. Stops after a tick that ends the run (impact with stop-at-impact, or end time)
    when `stop_when_done`. Returns (ticks run, rows written). One entry point keeps the numba
    compile time short (every entry point compiles its own copy of the physics).
    """
    a = N_X
    b = a + N_EV
    c = b + 3
    d = c + N_OUT
    X = S[0:a]
    EV = S[a:b]
    fin_cmd = S[b:c]
    out = S[c:d]
    wk = S[d:d + N_WK]
    P = PT[0:n_p]
    TB = PT[n_p:]
    if n_max == 0:
        initial_output(X, EV, fin_cmd, P, TB, out, wk)
        return 0, 0
    k = 0
    i = 0
    while i < n_max:
        n = n0 + i
        bits = tick(n, X, EV, fin_cmd, use_schedule, P, TB, out, wk)
        EVBITS[i] = bits
        i += 1
        done = (bits & EV_END) != 0 or ((bits & EV_IMPACT) != 0 and P[P_STOP_IMPACT] > 0.0)
        emit = (n + 1) % every == 0 or (done and stop_when_done)
        if emit or i == n_max or (done and stop_when_done):
            # the output row only where it is used (emitted, or the state's row at the end of the call)
            output((n + 1) * P[P_DT], X, EV, EV[E_FIN:E_FIN + 3], P, wk[W_AUX:W_AUX + N_AUX], out)
        if emit:
            if k0 + k < OUT_ROWS.shape[0]:
                for j in range(N_OUT):
                    OUT_ROWS[k0 + k, j] = out[j]
                k += 1
        if done and stop_when_done:
            break
    return i, k
