"""The `[geometry]` table: a rocket described by its shape, read and validated.

All lengths in metres, positions measured aft from the nose tip. The body is the cylinder of
`[vehicle]` `length_m` and `diameter_m` (both required with a `[geometry]` table); the nose is part
of that length.

- ``[geometry]`` roughness_m [20e-6, paint in aircraft mass production (Niskanen 2013, table 3.2)],
  reynolds_alt_m [0] (the height whose standard air gives the Reynolds number of the skin-friction
  estimate), cg_reference = "mid_burn" | "ignition" | "burnout" ["mid_burn"] (the CG about which the
  damping and control moments are summed; the force terms always use the current CG).
- ``[geometry.nose]`` shape = "conical" | "tangent_ogive" | "von_karman" | "lv_haack" | "parabolic" |
  "elliptical" | "power_series", length_m (> 0, < vehicle.length_m), power (power series only, 0 < n <= 1).
- ``[geometry.tail]`` (optional: a boat-tail when aft_diameter_m < diameter, a flare when larger)
  length_m, aft_diameter_m, position_m (its fore end; the tail lies within the body,
  position_m + length_m <= vehicle.length_m, aft of the nose).
- ``[[geometry.fins]]`` (one or more sets, none allowed) count (1..8), root_chord_m, tip_chord_m (>= 0),
  span_m (root to tip), sweep_m (leading-edge sweep: tip leading edge aft of the root leading edge, may
  be negative), position_m (root leading edge), thickness_m [0.003], cant_deg [0, |cant| <= 15],
  profile = "square" | "rounded" | "airfoil" ["rounded"], control = true | false [false] (the set the
  `[fins]` schedule and the servo channels deflect, all-moving), control_effectiveness [1] (0..1: the
  fraction of the all-moving fin's derivative, e.g. a trailing-edge tab).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rockethil.config import Section
from rockethil.errors import ConfigError

NOSE_SHAPES = ("conical", "tangent_ogive", "von_karman", "lv_haack", "parabolic", "elliptical", "power_series")
FIN_PROFILES = ("square", "rounded", "airfoil")
CG_REFERENCES = ("mid_burn", "ignition", "burnout")


@dataclass
class Nose:
    shape: str
    length_m: float
    power: float = 0.5

    def radius_ratio(self, xi: np.ndarray, length_over_radius: float) -> np.ndarray:
        """r / R at xi = x / length (0 at the tip, 1 at the base): the profiles of Niskanen 2013, app. A."""
        xi = np.clip(np.asarray(xi, float), 0.0, 1.0)
        if self.shape == "conical":
            return xi
        if self.shape == "tangent_ogive":
            lam = length_over_radius
            rho = (1.0 + lam * lam) / 2.0  # ogive radius over R
            return np.sqrt(np.maximum(rho * rho - (lam * (1.0 - xi)) ** 2, 0.0)) + 1.0 - rho
        if self.shape in ("von_karman", "lv_haack"):
            th = np.arccos(1.0 - 2.0 * xi)
            c = 0.0 if self.shape == "von_karman" else 1.0 / 3.0
            return np.sqrt(np.maximum(th - np.sin(2.0 * th) / 2.0 + c * np.sin(th) ** 3, 0.0) / math.pi)
        if self.shape == "parabolic":
            return 2.0 * xi - xi * xi  # the full parabola (K = 1), tangent to the body
        if self.shape == "elliptical":
            return np.sqrt(np.maximum(1.0 - (1.0 - xi) ** 2, 0.0))
        return xi ** self.power  # power_series


@dataclass
class Tail:
    length_m: float
    aft_diameter_m: float
    position_m: float


@dataclass
class FinSet:
    count: int
    root_chord_m: float
    tip_chord_m: float
    span_m: float
    sweep_m: float
    position_m: float
    thickness_m: float = 0.003
    cant_deg: float = 0.0
    profile: str = "rounded"
    control: bool = False
    control_effectiveness: float = 1.0

    @property
    def area_m2(self) -> float:
        """Planform area of one fin."""
        return 0.5 * (self.root_chord_m + self.tip_chord_m) * self.span_m

    @property
    def mac_m(self) -> float:
        """Mean aerodynamic chord (Barrowman 1967)."""
        cr, ct = self.root_chord_m, self.tip_chord_m
        return (2.0 / 3.0) * (cr + ct - cr * ct / (cr + ct))

    @property
    def mac_le_m(self) -> float:
        """Leading edge of the mean aerodynamic chord, aft of the root leading edge."""
        cr, ct = self.root_chord_m, self.tip_chord_m
        return self.sweep_m / 3.0 * (cr + 2.0 * ct) / (cr + ct)

    @property
    def y_mac_m(self) -> float:
        """Spanwise position of the mean aerodynamic chord, from the root (Barrowman 1967)."""
        cr, ct = self.root_chord_m, self.tip_chord_m
        return self.span_m / 3.0 * (cr + 2.0 * ct) / (cr + ct)

    @property
    def midchord_sweep_rad(self) -> float:
        return math.atan2(self.sweep_m + 0.5 * self.tip_chord_m - 0.5 * self.root_chord_m, self.span_m)

    @property
    def le_sweep_rad(self) -> float:
        return math.atan2(self.sweep_m, self.span_m)

    @property
    def planform_centroid_m(self) -> float:
        """Centroid of the fin planform, from the nose tip."""
        cr, ct, xt = self.root_chord_m, self.tip_chord_m, self.sweep_m
        # trapezoid with root [0, cr] and tip [xt, xt + ct]: centroid of the area
        return self.position_m + (cr * cr + cr * ct + ct * ct + xt * (cr + 2.0 * ct)) / (3.0 * (cr + ct))


@dataclass
class Geometry:
    body_length_m: float
    body_diameter_m: float
    nose: Nose
    tail: Tail | None
    fins: list[FinSet] = field(default_factory=list)
    roughness_m: float = 20e-6
    reynolds_alt_m: float = 0.0
    cg_reference: str = "mid_burn"

    @property
    def radius_m(self) -> float:
        return 0.5 * self.body_diameter_m

    @property
    def base_diameter_m(self) -> float:
        """Diameter at the aft end (the tail's aft diameter when the tail ends at the base)."""
        t = self.tail
        if t is not None and abs(t.position_m + t.length_m - self.body_length_m) < 1e-9:
            return t.aft_diameter_m
        return self.body_diameter_m

    def nose_profile(self, x_m: np.ndarray) -> np.ndarray:
        """Nose radius (m) at x_m (m from the tip)."""
        n, R = self.nose, self.radius_m
        return R * n.radius_ratio(np.asarray(x_m, float) / n.length_m, n.length_m / R)

    def radius_at(self, x_m: np.ndarray) -> np.ndarray:
        """Body radius (m) at x_m from the nose tip (nose, cylinder, tail)."""
        x = np.asarray(x_m, float)
        r = np.where(x < self.nose.length_m, self.nose_profile(x), self.radius_m)
        t = self.tail
        if t is not None:
            f = np.clip((x - t.position_m) / t.length_m, 0.0, 1.0)
            rt = self.radius_m + f * (0.5 * t.aft_diameter_m - self.radius_m)
            r = np.where(x >= t.position_m, rt, r)
        return np.where((x < 0) | (x > self.body_length_m), 0.0, r)


# ---------------------------------------------------------------------- reader
def read_geometry(sec: Section, length_m: float, diameter_m: float) -> Geometry:
    """Read and validate `[geometry]` (see the module docstring) for a body of this length and diameter."""
    if not length_m > 0:
        raise ConfigError("vehicle.length_m: missing, a value > 0 is required with a [geometry] table")
    if not diameter_m > 0:
        raise ConfigError("vehicle.diameter_m: missing, a value > 0 is required with a [geometry] table")
    L, d = length_m, diameter_m
    rough = sec.float("roughness_m", 20e-6, ge=0.0, le=0.01)
    h_re = sec.float("reynolds_alt_m", 0.0, ge=-1000.0, le=80000.0)
    cg_ref = sec.str("cg_reference", "mid_burn", choices=CG_REFERENCES)
    ns = sec.section("nose")
    shape = ns.str("shape", choices=NOSE_SHAPES)
    nl = ns.float("length_m", gt=0.0, lt=L)
    power = 0.5
    if shape == "power_series":
        power = ns.float("power", 0.5, gt=0.0, le=1.0)
    ns.finish()
    nose = Nose(shape, nl, power)
    tail = None
    if sec.has("tail"):
        ts = sec.section("tail")
        tl = ts.float("length_m", gt=0.0)
        tad = ts.float("aft_diameter_m", ge=0.0, le=5.0 * d)
        tp = ts.float("position_m", ge=nl)
        if tp + tl > L + 1e-9:
            raise ts.fail("position_m", tp, f"a fore end with position_m + length_m <= vehicle.length_m ({L:g} m)")
        if tad == d:
            raise ts.fail("aft_diameter_m", tad, f"a diameter other than vehicle.diameter_m ({d:g} m): "
                          "a tail is a boat-tail (smaller) or a flare (larger)")
        ts.finish()
        tail = Tail(tl, tad, tp)
    fins = []
    for fs in sec.tables("fins", []):
        n = fs.int("count", ge=1, le=8)
        cr = fs.float("root_chord_m", gt=0.0)
        ct = fs.float("tip_chord_m", ge=0.0)
        span = fs.float("span_m", gt=0.0, le=10.0 * d)
        sweep = fs.float("sweep_m")
        if math.degrees(math.atan2(abs(sweep), span)) > 80.0:
            raise fs.fail("sweep_m", sweep, f"a leading-edge sweep within 80 deg (|sweep_m| <= {span * math.tan(math.radians(80)):.4g} m)")
        pos = fs.float("position_m", ge=0.0)
        if pos + cr > L + 1e-9:
            raise fs.fail("position_m", pos, f"a root leading edge with position_m + root_chord_m <= vehicle.length_m ({L:g} m)")
        if pos < nl:
            raise fs.fail("position_m", pos, f"fins on the cylindrical body, aft of the nose (>= {nl:g} m)")
        th = fs.float("thickness_m", 0.003, gt=0.0)
        if th > 0.5 * min(cr, span):
            raise fs.fail("thickness_m", th, f"a thickness below half the root chord and span ({0.5 * min(cr, span):g} m)")
        cant = fs.float("cant_deg", 0.0, ge=-15.0, le=15.0)
        prof = fs.str("profile", "rounded", choices=FIN_PROFILES)
        ctrl = fs.bool("control", False)
        eff = fs.float("control_effectiveness", 1.0, ge=0.0, le=1.0)
        fs.finish()
        fins.append(FinSet(n, cr, ct, span, sweep, pos, th, cant, prof, ctrl, eff))
    sec.finish()
    return Geometry(L, d, nose, tail, fins, rough, h_re, cg_ref)
