"""One tick: RK4 of the free-flight state or of (s, sdot) along the rail (rail exit found here), the
physics at the new time (`sim.kernel.events.post`, which the output row and the next tick's first
RK4 stage reuse) and the events of the tick (`sim.kernel.events`)."""

from __future__ import annotations

import math

from sim.kernel.workspace import (
    A_C9, A_DX, A_REST, A_RFIN, _kernel, N_AUX, W_AUX, W_CACHE, W_CFIN, W_K1, W_K2, W_K3, W_K4, W_XT,
)
from sim.kernel.aero import fin_schedule
from sim.kernel.forces import deriv
from sim.kernel.rail_ground import _landed_state, rail_accel, rail_state
from sim.kernel.events import flight_events, ignition_event, post
from sim.layout import (
    EV_RAIL_EXIT, E_FIN, E_FLAGS, E_MODE, E_S, E_SDOT, E_T_CHUTE, E_T_RAIL_EXIT, E_V_RAIL_EXIT, MODE_FREE,
    MODE_RAIL, N_X, P_DT, P_RAIL_LEN, P_T_IGN, X_Q,
)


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
    bits |= ignition_event(n, t0, t1, flags, P)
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
    bits |= flight_events(t0, t1, dt, flags, X, EV, fin, P, TB, aux)
    EV[E_FLAGS] = flags | bits
    WK[W_CACHE] = 1.0 if (mode == MODE_FREE and bits == 0 and int(EV[E_MODE]) == MODE_FREE) else 0.0
    WK[W_CFIN] = fin[0]
    WK[W_CFIN + 1] = fin[1]
    WK[W_CFIN + 2] = fin[2]
    return bits
