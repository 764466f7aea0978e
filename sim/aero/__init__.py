"""Aerodynamic coefficients derived from the rocket's geometry (`[geometry]`), per Mach number.

`derive_coefficients` returns the kernel's coefficient rows (`sim.layout.COEF_NAMES`) on a Mach grid:
Barrowman normal force and CP with compressibility (`sim.aero.barrowman`), a zero-lift drag build-up
(`sim.aero.drag`), pitch/yaw and roll damping, the cant roll moment, the fin control derivatives, and
the all-angle terms (tail-first normal force and CP, cross-flow normal force at 90 deg and where it
acts). It runs once when the configuration is loaded; the kernel interpolates the table.
"""

from __future__ import annotations

import math

from sim.aero.barrowman import (
    cant_roll_moment, components, control_derivatives, crossflow, normal_force, pitch_damping,
    reverse_normal_force, roll_damping,
)
from sim.aero.drag import cd0, drag_components
from sim.aero.geometry import FinSet, Geometry, Nose, Tail, read_geometry

__all__ = ["Geometry", "Nose", "Tail", "FinSet", "read_geometry", "derive_coefficients", "DEFAULT_MACH",
           "components", "drag_components", "format_table", "reference_cg"]

#: the Mach grid of a derived table (dense through the transonic range)
DEFAULT_MACH = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.95, 1.0, 1.05, 1.1, 1.2, 1.3, 1.5,
                1.75, 2.0, 2.5, 3.0, 4.0, 5.0]


def reference_cg(g: Geometry, m0: float, mf: float, cg_dry: float, cg_prop: float) -> float:
    """The CG (m from the nose) about which the damping and control moments are summed."""
    wet = (mf * cg_dry + (m0 - mf) * cg_prop) / m0
    return {"ignition": wet, "burnout": cg_dry, "mid_burn": 0.5 * (wet + cg_dry)}[g.cg_reference]


def derive_coefficients(g: Geometry, mach: list[float], x_cg: float) -> dict[str, list[float]]:
    """Every coefficient row over `mach`, on S = pi d^2/4 and d (moments about x_cg where they depend on it)."""
    out: dict[str, list[float]] = {k: [] for k in (
        "cd", "cl_alpha", "cy_beta", "cl_delta", "cl_p", "cm_alpha", "cm_delta", "cm_q", "cn_beta", "cn_delta",
        "cn_r", "cp_from_nose_m", "cl_0", "cn_alpha_reverse", "cp_reverse_from_nose_m", "cn_crossflow",
        "cp_crossflow_from_nose_m")}
    cc, xc = crossflow(g)
    for m in mach:
        cn, cp = normal_force(g, m)
        cnr, cpr = reverse_normal_force(g, m)
        cl_d, cm_d = control_derivatives(g, m, x_cg)
        cmq = pitch_damping(g, m, x_cg)
        for k, v in (("cd", cd0(g, m)), ("cl_alpha", cn), ("cy_beta", -cn), ("cl_delta", cl_d),
                     ("cl_p", roll_damping(g, m)), ("cm_alpha", 0.0), ("cm_delta", cm_d), ("cm_q", cmq),
                     ("cn_beta", 0.0), ("cn_delta", cm_d), ("cn_r", cmq), ("cp_from_nose_m", cp),
                     ("cl_0", cant_roll_moment(g, m)), ("cn_alpha_reverse", cnr), ("cp_reverse_from_nose_m", cpr),
                     ("cn_crossflow", cc), ("cp_crossflow_from_nose_m", xc)):
            out[k].append(float(v))
    return out


def format_table(mach: list[float], coefs: dict[str, list[float]], diameter_m: float, cg_wet: float,
                 cg_dry: float, derived: set[str] | None = None) -> str:
    """The table `rockethil simulate --aero` prints: one row per Mach number."""
    lines = []
    if derived is not None:
        given = sorted(set(coefs) - derived)
        lines.append("derived from [geometry]" + (f"; given in [aero]: {', '.join(given)}" if given else ""))
    lines.append(f"static margin in calibres of d = {diameter_m:g} m about the CG at ignition ({cg_wet:.3f} m) "
                 f"and burnout ({cg_dry:.3f} m)")
    lines.append("  Mach  CN_alpha    CP_m      CD    Cm_q    Cl_p  Cm_delta  Cl_delta   Cl_0  margin_ign  margin_burn")
    for i, m in enumerate(mach):
        cp = coefs["cp_from_nose_m"][i]
        row = (f"{m:6.2f} {coefs['cl_alpha'][i]:9.3f} {cp:7.4f} {coefs['cd'][i]:7.4f} {coefs['cm_q'][i]:7.0f} "
               f"{coefs['cl_p'][i]:7.2f} {coefs['cm_delta'][i]:9.3f} {coefs['cl_delta'][i]:9.3f} "
               f"{coefs['cl_0'][i]:6.3f}")
        if diameter_m > 0:
            row += f" {(cp - cg_wet) / diameter_m:11.2f} {(cp - cg_dry) / diameter_m:12.2f}"
        lines.append(row)
    if "cn_crossflow" in coefs:
        lines.append(f"all angles: CN at 90 deg {coefs['cn_crossflow'][0]:.2f} at {coefs['cp_crossflow_from_nose_m'][0]:.3f} m; "
                     f"tail-first CN_alpha {coefs['cn_alpha_reverse'][0]:.2f} at {coefs['cp_reverse_from_nose_m'][0]:.3f} m (Mach {mach[0]:g})")
    return "\n".join(lines)
