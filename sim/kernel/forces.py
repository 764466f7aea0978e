"""Forces, moments and the state derivative of the 6-DOF vehicle (inertial frame).

Equations (thesis = Demir 2021, ITU graduation project, chapter 2; NESC = NASA/TM-2015-218675):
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

from earthmodel import geodesy as geo
from earthmodel.geodesy import quat_to_dcm9
from sim.kernel.workspace import (
    A_ALPHA, A_ALT, A_BETA, A_CBI, A_CBN, A_CG, A_CGDOT, A_FB, A_GI, A_GREF, A_GREF_OK, A_I, A_M, A_MACH, A_MB, A_PS,
    A_QBAR, A_RE, A_RHO, A_SC, A_SOUND, A_TH, A_THRUST, A_TS, A_VAIR, A_VNED, _kernel, LIN_R2_POST,
)
from sim.kernel.environment import atmosphere, geodetic_lin, geodetic_ref, geodetic_sc, gravitation
from sim.kernel.vehicle import jet_damping, mass_properties, motor
from sim.kernel.aero import coef_at, mach_index
from sim.layout import (
    AERO_ALL_ANGLES, C_CD, C_CL0, C_CL_ALPHA, C_CL_DELTA, C_CL_P, C_CM_ALPHA, C_CM_DELTA, C_CM_Q, C_CN_BETA,
    C_CN_CROSS, C_CN_DELTA, C_CN_R, C_CN_REV, C_CP, C_CP_CROSS, C_CP_REV, C_CY_BETA, EARTH_FLAT, P_AERO_MODEL,
    P_ALT0, P_CG_PROP, P_CHUTE_CDA, P_CHUTE_INFL, P_DAMP_CG, P_EARTH, P_G0, P_LREF_B, P_LREF_C, P_OMEGA, P_SC0, P_SHEAR,
    P_I_TOTAL, P_M_PROP, P_SHEAR_H0, P_SREF, P_VMIN, P_WIND, X_Q, X_R, X_V, X_W,
)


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
    # body-to-inertial DCM: b_ij, row i = inertial axis, column j = body axis
    b00, b01, b02, b10, b11, b12, b20, b21, b22 = quat_to_dcm9(q0, q1, q2, q3)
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
        # NED axes in ECEF (columns of C_n2e, rows of C_e2n)
        nx, ny, nz, ex, ey, _ez, dx, dy, dz = geo.c_ecef_to_ned9(sl, cl, so, co)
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
