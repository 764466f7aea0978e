"""The vehicle's motor and mass: thrust curve and burnt fraction, mass properties of the burning
grain (parallel-axis theorem), and the variable-mass (jet damping) moment coefficients."""

from __future__ import annotations

from sim.kernel.workspace import _kernel
from sim.layout import (
    P_CG_DRY, P_CG_PROP, P_GRAIN_L, P_GRAIN_R, P_I_DRY, P_I_TOTAL, P_JET, P_M_DRY, P_M_PROP, P_NOZZLE_R,
    P_NOZZLE_X, P_THR_N, P_THR_OFF, P_T_IGN,
)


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
