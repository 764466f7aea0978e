"""Normal force, centre of pressure, damping and fin derivatives from the geometry (per Mach number).

Sources:
- Barrowman, J. S. (1967), "The practical calculation of the aerodynamic characteristics of slender
  finned vehicles", M.Sc. thesis, Catholic University of America (nose and transition CN_alpha and
  CP, fin CP at the quarter mean aerodynamic chord, fin-body interference 1 + R/(s + R));
- Niskanen, S. (2013), "OpenRocket technical documentation" (after his 2009 M.Sc. thesis): eq. 3.40
  single-fin CN_alpha (Diederich's planform correlation with the Prandtl-Glauert factor), 3.35 the
  supersonic fin CP, 3.51-3.54 multiple fins (N/2 with the 5-8 fin interference factors), 3.66 roll
  forcing, 3.69-3.70 roll damping, 3.26 body lift (K = 1.1 on the planform area, sin^2 alpha);
- Ackeret's linear supersonic theory (flat plate, 4/beta per radian) with the rectangular-panel tip
  loss 1 - 1/(2 beta A) (e.g. Anderson, "Modern Compressible Flow", ch. 9 / Bonney 1950) for fins
  above Mach 1.2; a cubic (Hermite) blend between Mach 0.8 and 1.2.
- the pitch damping sum Cm_q = -2 sum CN_alpha,i ((x_i - x_cg)/d)^2 (each component's local angle of
  attack changes by q (x_i - x_cg)/V; as Rocksim and OpenRocket sum it).

Reference area S = pi d^2/4 and length d of the body. All CN_alpha per radian on S.
"""

from __future__ import annotations

import math

import numpy as np

from sim.aero.geometry import FinSet, Geometry

M_SUB = 0.8  # below: Diederich / Prandtl-Glauert (Niskanen eq. 3.40)
M_SUP = 1.2  # above: linear supersonic theory
#: N/2 corrected for fin-fin interference, 5..8 fins (Niskanen 2013, eq. 3.54)
_FIN_INTERFERENCE = {5: 0.948, 6: 0.913, 7: 0.854, 8: 0.810}


def fin_count_factor(n: int) -> float:
    """Sum of sin^2 of the dihedral angles of n equally spaced fins, n/2 (Niskanen 2013, eq. 3.53; used
    for any n, as RocketPy does), times the fin-fin interference factor for 5-8 fins (eq. 3.54)."""
    return 0.5 * n * _FIN_INTERFERENCE.get(n, 1.0)


def _single_fin_sub(f: FinSet, sref: float, mach: float) -> float:
    beta = math.sqrt(max(1.0 - mach * mach, 1e-6))
    s2 = f.span_m * f.span_m
    return 2.0 * math.pi * s2 / sref / (1.0 + math.sqrt(1.0 + (beta * s2 / (f.area_m2 * math.cos(f.midchord_sweep_rad))) ** 2))


def _single_fin_sup(f: FinSet, sref: float, mach: float) -> float:
    beta = math.sqrt(mach * mach - 1.0)
    ar = 2.0 * f.span_m ** 2 / f.area_m2  # the panel with its image in the body (Niskanen's A)
    tip = max(1.0 - 1.0 / (2.0 * beta * ar), 0.3)
    return 4.0 / beta * tip * f.area_m2 / sref


def single_fin_cn_alpha(f: FinSet, sref: float, mach: float) -> float:
    """(CN_alpha)_1 of one fin alone, on sref, per radian of the fin's own angle of attack."""
    if mach <= M_SUB:
        return _single_fin_sub(f, sref, mach)
    if mach >= M_SUP:
        return _single_fin_sup(f, sref, mach)
    h = 1e-3  # Hermite blend between the two methods (values and slopes at the ends)
    y0, y1 = _single_fin_sub(f, sref, M_SUB), _single_fin_sup(f, sref, M_SUP)
    d0 = (y0 - _single_fin_sub(f, sref, M_SUB - h)) / h
    d1 = (_single_fin_sup(f, sref, M_SUP + h) - y1) / h
    w = M_SUP - M_SUB
    t = (mach - M_SUB) / w
    return ((2 * t ** 3 - 3 * t ** 2 + 1) * y0 + (t ** 3 - 2 * t ** 2 + t) * w * d0
            + (-2 * t ** 3 + 3 * t ** 2) * y1 + (t ** 3 - t ** 2) * w * d1)


def fin_body_interference(f: FinSet, radius_m: float) -> float:
    """K_T(B) = 1 + R/(s + R) (Barrowman 1967; Niskanen 2013, eq. 3.56)."""
    return 1.0 + radius_m / (f.span_m + radius_m)


def fin_cp_fraction(f: FinSet, mach: float) -> float:
    """Fin CP aft of the MAC leading edge, as a fraction of the MAC: 1/4 to Mach 0.5, Niskanen's eq. 3.35
    (A beta - 0.67)/(2 A beta - 1) from Mach 2, a smooth cubic between."""
    ar = 2.0 * f.span_m ** 2 / f.area_m2

    def sup(m):
        b = math.sqrt(m * m - 1.0)
        return (ar * b - 0.67) / (2.0 * ar * b - 1.0)

    if mach <= 0.5:
        return 0.25
    if mach >= 2.0:
        return sup(mach)
    t = (mach - 0.5) / 1.5
    return 0.25 + (sup(2.0) - 0.25) * t * t * (3.0 - 2.0 * t)


def fin_cp_m(f: FinSet, mach: float) -> float:
    return f.position_m + f.mac_le_m + fin_cp_fraction(f, mach) * f.mac_m


def fin_cp_reverse_m(f: FinSet) -> float:
    """Fin CP with the flow from the tail: the quarter-MAC of the fin seen from its trailing edge."""
    cr, ct = f.root_chord_m, f.tip_chord_m
    sweep_rev = cr - f.sweep_m - ct  # tip trailing edge ahead of the root trailing edge
    xf = sweep_rev / 3.0 * (cr + 2.0 * ct) / (cr + ct) + f.mac_m / 4.0
    return f.position_m + cr - xf


def nose_volume_m3(g: Geometry, n: int = 4001) -> float:
    x = np.linspace(0.0, g.nose.length_m, n)
    r = g.nose_profile(x)
    return float(np.trapezoid(math.pi * r * r, x))


def nose_cp_m(g: Geometry) -> float:
    """Barrowman's x_cp = L - V/A_base of the nose (exact for any profile; 2/3 L for a cone)."""
    return g.nose.length_m - nose_volume_m3(g) / (math.pi * g.radius_m ** 2)


def tail_cn_alpha(g: Geometry) -> float:
    t = g.tail
    return 2.0 * ((t.aft_diameter_m / g.body_diameter_m) ** 2 - 1.0)


def tail_cp_m(g: Geometry) -> float:
    """Barrowman's transition CP: X + (L/3)(1 + (1 - r)/(1 - r^2)), r = d_fore/d_aft."""
    t = g.tail
    r = g.body_diameter_m / t.aft_diameter_m if t.aft_diameter_m > 0 else 1e9
    if abs(1.0 - r * r) < 1e-12:
        return t.position_m + t.length_m / 2.0
    return t.position_m + t.length_m / 3.0 * (1.0 + (1.0 - r) / (1.0 - r * r))


def planform(g: Geometry, n: int = 4001) -> tuple[float, float]:
    """Body planform (side-view) area m^2 and its centroid m from the nose tip."""
    x = np.linspace(0.0, g.body_length_m, n)
    w = 2.0 * g.radius_at(x)
    a = float(np.trapezoid(w, x))
    return a, float(np.trapezoid(w * x, x)) / a


def components(g: Geometry, mach: float) -> list[tuple[str, float, float]]:
    """(name, CN_alpha on S per rad, CP m from the nose) of each component at this Mach number."""
    sref = math.pi * g.radius_m ** 2
    out = [("nose", 2.0, nose_cp_m(g))]
    if g.tail is not None:
        out.append(("tail", tail_cn_alpha(g), tail_cp_m(g)))
    for i, f in enumerate(g.fins):
        cn = fin_count_factor(f.count) * fin_body_interference(f, g.radius_m) * single_fin_cn_alpha(f, sref, mach)
        out.append((f"fins[{i}]", cn, fin_cp_m(f, mach)))
    return out


def normal_force(g: Geometry, mach: float) -> tuple[float, float]:
    """Total CN_alpha (per rad, on S) and CP (m from the nose) at small angle of attack."""
    comps = components(g, mach)
    cn = sum(c[1] for c in comps)
    return cn, sum(c[1] * c[2] for c in comps) / cn


def reverse_normal_force(g: Geometry, mach: float) -> tuple[float, float]:
    """CN_alpha and CP with the flow from the tail (tail-first flight, angle of attack near 180 deg).

    The fins lift as flat plates with the flow reversed (CP at the quarter-MAC from their trailing
    edge); the flat base acts as the leading end of a slender body, 2 (d_base/d)^2 at the base, and a
    tail transition adds 2 (1 - (d_base/d)^2) at its (mirrored) CP; the nose, now trailing, sits in
    separated flow and is taken to carry no potential lift (as Barrowman neglects the lift of aft
    bodies)."""
    sref = math.pi * g.radius_m ** 2
    L = g.body_length_m
    db = g.base_diameter_m / g.body_diameter_m
    terms = [(2.0 * db * db, L)]
    if g.tail is not None and db != 1.0:
        t = g.tail
        terms.append((2.0 * (1.0 - db * db), t.position_m + t.length_m - (tail_cp_m(g) - t.position_m)))
    for f in g.fins:
        cn = fin_count_factor(f.count) * fin_body_interference(f, g.radius_m) * single_fin_cn_alpha(f, sref, mach)
        terms.append((cn, fin_cp_reverse_m(f)))
    cn = sum(t[0] for t in terms)
    return cn, sum(t[0] * t[1] for t in terms) / cn


def crossflow(g: Geometry) -> tuple[float, float]:
    """Normal-force coefficient at 90 deg angle of attack (on S) and where it acts.

    Body: cross-flow drag of a cylinder, 1.1 on the planform area (Niskanen 2013, eqs. 3.26 and 3.57;
    Hoerner 1965, p. 3-11), which at small alpha is OpenRocket's body lift K A_plan/S sin^2 alpha.
    Fins: flat plates broadside to the flow, 1.2 on the exposed area of the fins normal to it (N/2
    fins for N >= 3)."""
    sref = math.pi * g.radius_m ** 2
    a_body, x_body = planform(g)
    c = 1.1 * a_body / sref
    m = c * x_body
    for f in g.fins:
        cf = 1.2 * fin_count_factor(f.count) * f.area_m2 / sref
        c += cf
        m += cf * f.planform_centroid_m
    return c, m / c


def pitch_damping(g: Geometry, mach: float, x_cg: float) -> float:
    """Cm_q (per rad, rates scaled by d/(2V)) about x_cg: -2 sum CN_alpha,i ((x_i - x_cg)/d)^2."""
    d = g.body_diameter_m
    return -2.0 * sum(abs(cn) * ((x - x_cg) / d) ** 2 for _, cn, x in components(g, mach))


def roll_damping(g: Geometry, mach: float) -> float:
    """Cl_p (per rad, p d/(2V)) of all fin sets: Niskanen 2013 eq. 3.69 with the strip sum 3.70,
    -2 N CN_alpha0 sum(c xi^2 dxi)/(S d^2), CN_alpha0 = 2 pi/beta subsonic, 4/beta supersonic."""
    sref = math.pi * g.radius_m ** 2
    d, r = g.body_diameter_m, g.radius_m
    if mach < M_SUB:
        a0 = 2.0 * math.pi / math.sqrt(1.0 - mach * mach)
    elif mach > M_SUP:
        a0 = 4.0 / math.sqrt(mach * mach - 1.0)
    else:  # linear across the transonic gap
        a_lo = 2.0 * math.pi / math.sqrt(1.0 - M_SUB ** 2)
        a_hi = 4.0 / math.sqrt(M_SUP ** 2 - 1.0)
        a0 = a_lo + (a_hi - a_lo) * (mach - M_SUB) / (M_SUP - M_SUB)
    total = 0.0
    for f in g.fins:
        cr, ct, s = f.root_chord_m, f.tip_chord_m, f.span_m
        strip = (cr + ct) / 2.0 * r * r * s + (cr + 2.0 * ct) / 3.0 * r * s * s + (cr + 3.0 * ct) / 12.0 * s ** 3
        total += f.count * a0 * strip * math.cos(math.radians(f.cant_deg))
    return -2.0 * total / (sref * d * d)


def roll_forcing_per_rad(g: Geometry, f: FinSet, mach: float) -> float:
    """Roll moment coefficient (on S d) per radian of equal deflection of every fin of the set:
    N (y_MAC + R) (CN_alpha)_1 / d (Niskanen 2013, eq. 3.66)."""
    sref = math.pi * g.radius_m ** 2
    return f.count * (f.y_mac_m + g.radius_m) * single_fin_cn_alpha(f, sref, mach) / g.body_diameter_m


def cant_roll_moment(g: Geometry, mach: float) -> float:
    """Cl_0: the roll moment coefficient of the fins' cant at zero roll rate (eq. 3.66, delta = cant)."""
    return sum(roll_forcing_per_rad(g, f, mach) * math.radians(f.cant_deg) for f in g.fins)


def control_derivatives(g: Geometry, mach: float, x_cg: float) -> tuple[float, float]:
    """(cl_delta, cm_delta) per radian of the control fin sets (`control = true`), all-moving, times
    control_effectiveness.

    Pitch: the fins deflected as elevators give a normal force N/2 (CN_alpha)_1 K_T(B) at the fin CP
    (the same sum of sin^2 as the angle of attack), Cm = -CN (x_f - x_cg)/d per rad (positive
    deflection nose down, as the kernel's convention; cn_delta = cm_delta for the yaw channel).
    Roll: every fin deflected differentially, eq. 3.66."""
    sref = math.pi * g.radius_m ** 2
    d = g.body_diameter_m
    cl = cm = 0.0
    for f in g.fins:
        if not f.control:
            continue
        e = f.control_effectiveness
        cn = fin_count_factor(f.count) * fin_body_interference(f, g.radius_m) * single_fin_cn_alpha(f, sref, mach)
        cm += -e * cn * (fin_cp_m(f, mach) - x_cg) / d
        cl += e * roll_forcing_per_rad(g, f, mach)
    return cl, cm
