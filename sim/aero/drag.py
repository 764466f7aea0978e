"""Zero-lift drag build-up per Mach number (Niskanen 2013, "OpenRocket technical documentation",
sec. 3.4 and app. B, after Barrowman 1967), power off (coasting base), fully turbulent boundary layer.

CD0 = friction (eqs. 3.78-3.85) + nose pressure/wave drag (eq. 3.86 subsonic; a cone of the same
fineness transonic and supersonic, app. B) + boat-tail pressure drag (eq. 3.88) + fin leading- and
trailing-edge pressure drag (eqs. 3.89-3.93, B.2) + base drag (eq. 3.94). On S = pi d^2/4.
"""

from __future__ import annotations

import math

import numpy as np

from sim.aero.geometry import Geometry


def _isa(h_m: float) -> tuple[float, float]:
    """Speed of sound m/s and kinematic viscosity m^2/s of the standard atmosphere at h (troposphere
    and lower stratosphere; Sutherland's law)."""
    t = 288.15 - 0.0065 * min(h_m, 11000.0)
    if h_m <= 11000.0:
        p = 101325.0 * (t / 288.15) ** 5.25588
    else:
        p = 22632.06 * math.exp(-9.80665 * (h_m - 11000.0) / (287.053 * 216.65))
    rho = p / (287.053 * t)
    mu = 1.458e-6 * t ** 1.5 / (t + 110.4)
    return math.sqrt(1.4 * 287.053 * t), mu / rho


def skin_friction(re: float, mach: float, rough_over_len: float) -> float:
    """Cf with compressibility: Niskanen eqs. 3.78-3.84 (turbulent, roughness-limited)."""
    re = max(re, 1e4)
    cf_turb = 1.0 / (1.50 * math.log(re) - 5.6) ** 2
    if rough_over_len > 0:
        re_crit = 51.0 * rough_over_len ** -1.039
        cf_rough = 0.032 * rough_over_len ** 0.2
    else:
        re_crit, cf_rough = math.inf, 0.0
    if mach < 1.0:
        k = 1.0 - 0.1 * mach * mach
        return (cf_rough if re > re_crit else cf_turb) * k
    cf_t = cf_turb / (1.0 + 0.15 * mach * mach) ** 0.58
    if re > re_crit:
        return max(cf_rough / (1.0 + 0.18 * mach * mach), cf_t)
    return cf_t


def base_drag(mach: float) -> float:
    """(CD)_base on the base area (Niskanen eq. 3.94)."""
    return 0.12 + 0.13 * mach * mach if mach < 1.0 else 0.25 / mach


def stagnation_drag(mach: float) -> float:
    """Stagnation-pressure drag of a blunt face (Niskanen eq. B.2)."""
    if mach < 1.0:
        q = 1.0 + mach * mach / 4.0 + mach ** 4 / 40.0
    else:
        q = 1.84 - 0.76 / mach ** 2 + 0.166 / mach ** 4 + 0.035 / mach ** 6
    return 0.85 * q


def rounded_le_drag(mach: float) -> float:
    """Rounded leading edge, flow normal to it (Niskanen eq. 3.89)."""
    if mach < 0.9:
        return (1.0 - mach * mach) ** -0.417 - 1.0
    if mach < 1.0:
        return 1.0 - 1.785 * (mach - 0.9)
    return 1.214 - 0.502 / mach ** 2 + 0.1095 / mach ** 4


def nose_pressure_drag(g: Geometry, mach: float) -> float:
    """Nose pressure drag on the body cross-section.

    Subsonic: 0.8 sin^2(phi), phi the angle between the nose surface and the body at the joint (0 for
    the tangent shapes; eq. 3.86). Transonic and supersonic: the cone of the same fineness, half-angle
    eps with sin(eps) = R / sqrt(R^2 + L^2): sin(eps) at Mach 1 and 2.1 sin^2(eps) + 0.5 sin(eps)/beta
    from Mach 1.3 (app. B, after Hoerner 1965), a cubic rise from Mach 0.8 to 1 and a linear
    interpolation from 1 to 1.3. Blunt-tipped and rounded shapes are treated as that cone (an
    approximation: app. B scales the cone by shape-specific tables)."""
    R, L = g.radius_m, g.nose.length_m
    x = np.array([L * (1 - 1e-4), L])
    slope = float(np.diff(g.nose_profile(x))[0] / np.diff(x)[0])
    sin_phi = math.sin(math.atan(max(slope, 0.0)))
    sub = 0.8 * sin_phi ** 2
    se = R / math.hypot(R, L)

    def sup(m):
        return 2.1 * se * se + 0.5 * se / math.sqrt(m * m - 1.0)

    m1 = max(se, sub)
    if mach <= 0.8:
        return sub
    if mach <= 1.0:
        t = (mach - 0.8) / 0.2
        return sub + (m1 - sub) * t ** 3
    if mach <= 1.3:
        t = (mach - 1.0) / 0.3
        return m1 + (max(sup(1.3), sub) - m1) * t
    return max(sup(mach), sub)


def drag_components(g: Geometry, mach: float) -> dict[str, float]:
    """Zero-lift drag coefficients on S by source at this Mach number (power off)."""
    sref = math.pi * g.radius_m ** 2
    L, d = g.body_length_m, g.body_diameter_m
    a_snd, nu = _isa(g.reynolds_alt_m)
    v = max(mach, 0.1) * a_snd  # at Mach 0 the Reynolds number of Mach 0.1 (the kernel interpolates between)
    cf = skin_friction(v * L / nu, mach, g.roughness_m / L)
    x = np.linspace(0.0, L, 4001)
    r = g.radius_at(x)
    drdx = np.gradient(r, x)
    a_wet_body = float(np.trapezoid(2.0 * math.pi * r * np.sqrt(1.0 + drdx * drdx), x))
    fins_wet = sum(2.0 * f.count * f.area_m2 * (1.0 + 2.0 * f.thickness_m / f.mac_m) for f in g.fins)
    fineness = L / d
    out = {"friction": cf * ((1.0 + 1.0 / (2.0 * fineness)) * a_wet_body + fins_wet) / sref}
    out["nose"] = nose_pressure_drag(g, mach)
    base_area = math.pi * (g.base_diameter_m / 2.0) ** 2
    out["base"] = base_drag(mach) * base_area / sref
    t = g.tail
    tail = 0.0
    if t is not None and t.aft_diameter_m < d:
        gamma = t.length_m / (d - t.aft_diameter_m)
        k = 1.0 if gamma < 1.0 else (3.0 - gamma) / 2.0 if gamma < 3.0 else 0.0
        # eq. 3.88: (A_base/A_boattail) CD_base on the boat-tail's annulus = CD_base on the base area
        tail = k * base_drag(mach) * base_area / sref
    elif t is not None:  # a flare: pressure drag as a nose of the same angle on the annulus (Niskanen, shoulders)
        tail = 0.0
    out["tail"] = tail
    fin_p = 0.0
    for f in g.fins:
        frontal = f.count * f.thickness_m * f.span_m
        cos2 = math.cos(f.le_sweep_rad) ** 2
        if f.profile == "square":
            le, te = stagnation_drag(mach), base_drag(mach)
        elif f.profile == "rounded":
            le, te = rounded_le_drag(mach), 0.5 * base_drag(mach)
        else:
            le, te = rounded_le_drag(mach), 0.0
        fin_p += (le * cos2 + te) * frontal / sref
    out["fins"] = fin_p
    return out


def cd0(g: Geometry, mach: float) -> float:
    return sum(drag_components(g, mach).values())
