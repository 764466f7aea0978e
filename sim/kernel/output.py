"""The output row (sim.layout O_*) of a tick and `run_packed`, the one compiled entry point Python
calls (one entry point keeps numba's compile time short)."""

from __future__ import annotations

import math

from earthmodel import geodesy as geo
from earthmodel.geodesy import dcm_to_quat
from sim.kernel.workspace import (
    A_ALPHA, A_ALT, A_BETA, A_CBN, A_CG, A_CGDOT, A_DX, A_FE, A_GI, A_M, A_MACH, A_PS, A_QBAR, A_RE, A_RHO, A_SC, A_SOUND,
    A_TH, A_THRUST, A_TS, A_VAIR, A_VNED, _kernel, N_AUX, N_WK, W_AUX,
)
from sim.kernel.environment import ecef_to_geodetic
from sim.kernel.events import post
from sim.kernel.integration import tick
from sim.layout import (
    EARTH_FLAT, EV_APOGEE, EV_END, EV_IMPACT, E_FIN, E_FLAGS, E_MODE, E_PREV_ALT, E_PREV_VD, MODE_LANDED,
    MODE_RAIL, N_EV, N_OUT, N_X, O_ALPHA, O_ALT, O_BETA, O_CG, O_CGDOT, O_EULER, O_F, O_FIN, O_G, O_GRAVITATION, O_LAT,
    O_LON, O_MACH, O_MASS, O_NED, O_PHASE, O_PS, O_Q, O_QBAR, O_RE, O_RHO, O_RI, O_SOUND, O_THRUST, O_TS, O_VAIR,
    O_VI, O_VNED, O_W, O_WDOT, P_DT, P_EARTH, P_G0, P_OMEGA, P_R0E, P_SC0, P_STOP_IMPACT, P_THR_N, P_T_BURN,
    P_T_IGN, X_Q, X_R, X_V, X_W,
)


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
        OUT[O_NED], OUT[O_NED + 1], OUT[O_NED + 2] = geo.ecef_to_ned(sl, cl, so, co, dxe, dye, dze)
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
        g_n, g_e, g_d = geo.ecef_to_ned(sl, cl, so, co, gx, gy, gz)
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
    OUT[O_EULER], OUT[O_EULER + 1], OUT[O_EULER + 2] = geo.quat_to_euler321(qb0, qb1, qb2, qb3)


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
