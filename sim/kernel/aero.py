"""The aerodynamic coefficient tables (linear in Mach, clamped at the ends) and the scheduled fin
deflection. The forces and moments they make are `sim.kernel.forces`."""

from __future__ import annotations

from sim.kernel.workspace import _kernel
from sim.layout import P_AERO_N, P_AERO_OFF, P_FIN_N, P_FIN_OFF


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
