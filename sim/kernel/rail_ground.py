"""The vehicle held by the rail (one degree of freedom along it, with the Earth's rotation) and
fixed to the ground after impact."""

from __future__ import annotations

import math

from earthmodel.geodesy import quat_mul, quat_to_dcm
from sim.kernel.workspace import A_C9, A_DXS, A_FB, A_FE, A_GI, A_RE, A_XR, _kernel
from sim.kernel.environment import gravitation
from sim.kernel.forces import deriv
from sim.layout import (
    EARTH_FLAT, E_LAND_Q, E_LAND_RE, E_MODE, MODE_LANDED, N_X, P_EARTH, P_OMEGA, P_Q_RAIL, P_R0E, P_RAIL_U, X_Q,
    X_R, X_V, X_W,
)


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
