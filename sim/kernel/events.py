"""The physics at the end of a tick (`post`: air data, specific force with any rail or ground
reaction, the derivative) and the events of the tick: ignition, burnout, apogee, parachute, impact
(which lands the vehicle) and the end of the run (sim.layout EV_*; rail exit is found by the rail's
integration in `sim.kernel.integration.tick`). The event times are interpolated linearly within the tick."""

from __future__ import annotations

from sim.kernel.workspace import (
    A_ALT, A_C9, A_CBI, A_DX, A_DXS, A_FB, A_FE, A_GI, A_REST, A_RFIN, A_THRUST, A_VNED, _kernel,
)
from sim.kernel.forces import deriv
from sim.kernel.rail_ground import _land, _landed_state, rail_accel
from sim.layout import (
    EARTH_FLAT, EV_APOGEE, EV_BURNOUT, EV_END, EV_IGNITION, EV_IMPACT, EV_PARACHUTE, E_ALT_APOGEE, E_MODE,
    E_PREV_ALT, E_PREV_VD, E_S, E_SDOT, E_T_APOGEE, E_T_CHUTE, E_T_IMPACT, MODE_FREE, MODE_LANDED, MODE_RAIL, N_X,
    P_CHUTE_DELAY, P_CHUTE_ON, P_DT, P_EARTH, P_GROUND_ALT, P_OMEGA, P_THR_N, P_T_BURN, P_T_END, P_T_IGN, X_R,
)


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


@_kernel(inline="always")
def ignition_event(n, t0, t1, flags, P):
    """EV_IGNITION when the motor ignites within the tick [t0, t1) (or before the run, at tick 0)."""
    t_ign = P[P_T_IGN]
    if (flags & EV_IGNITION) == 0 and P[P_THR_N] >= 2 and (t0 <= t_ign < t1 or (n == 0 and t_ign < 0.0)):
        return EV_IGNITION
    return 0


@_kernel(inline="always")
def flight_events(t0, t1, dt, flags, X, EV, fin, P, TB, aux):
    """The events found from the physics at t1 (`post`, in aux): burnout, apogee (vertical speed
    through zero; its time and height interpolated, the parachute timed from it), parachute, impact
    (height through the ground level while descending: the vehicle is landed and `post` recomputed)
    and the end time. Updates EV (times, previous vertical speed and height); returns the bits."""
    mode = int(EV[E_MODE])
    bits = 0
    t_bo = P[P_T_IGN] + P[P_T_BURN]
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
    return bits
