"""`rockethil import`: an OpenRocket design (.ork) read into a rockethil TOML configuration.

An .ork file is a zip archive holding one XML document (``rocket.ork``; older files are plain or
gzipped XML). Its ``<rocket>`` holds ``<stage>`` elements whose ``<subcomponents>`` are the body
components from the nose down (nosecone, bodytube, transition), each with its own subcomponents
(fin sets, inner tubes with a motor mount, rings, mass components, recovery devices). Lengths are in
metres; each component is positioned relative to its parent by ``<axialoffset method=...>`` (OpenRocket
``AxialMethod``: absolute = from the nose tip, top / middle / bottom = the component's top, middle or
bottom from the parent's, after = behind the previous sibling; body components of a stage follow one
another).

What is mapped (positions from the nose tip, metres):

- the nose cone -> ``[geometry.nose]`` (shape and length); body tubes -> ``[vehicle]`` length_m
  (nose tip to the aft end) and diameter_m (the largest body diameter, OpenRocket's default reference);
  one transition at the aft end -> ``[geometry.tail]`` (boat-tail or flare); trapezoidal fin sets ->
  ``[[geometry.fins]]``; the surface finish of the body -> ``[geometry] roughness_m`` (OpenRocket's
  finish table, ``ExternalComponent.Finish``).
- masses: every component's mass from its material (bulk density times volume, surface density times
  area, line density times length) or its stated mass (mass components, recovery devices), replaced by
  OpenRocket's mass and CG overrides (``overridemass`` / ``overridecg``, with or without the
  subcomponents) -> ``[vehicle]`` mass, dry CG and dry inertia. OpenRocket does not store moments of
  inertia; they are computed here from the same parts: a body of revolution (nose, tubes, transitions,
  rings, bulkheads) as thin slices, Ixx = sum dm (r_o^2 + r_i^2)/2 and Iyy = sum dm ((r_o^2 + r_i^2)/4 +
  (x - x_cg)^2); a fin set of N >= 2 fins as its planform at the fin's area centroid radius rho,
  Ixx = m rho^2 and Iyy = m (rho^2/2 + mean chord^2/12 + (x - x_cg)^2); packed items (mass
  components, parachutes, shock cords) as solid cylinders of their packed size; a part whose mass is
  overridden keeps its shape (its inertia scales with the mass; a moved CG moves it bodily).
- the motor: its designation and manufacturer are read from the motor mount of the default motor
  configuration; the thrust curve comes from a RASP .eng file given with ``--motor``. The motor's casing
  (total minus propellant mass of the .eng header) is added to the dry mass at the motor's middle; the
  propellant is a solid cylinder grain filling the motor (``[motor]`` grain_length_m / grain_radius_m).
- recovery: one parachute deployed at apogee -> ``[recovery]`` (drag area cd * pi d^2 / 4);
- launch: the first stored simulation's launch conditions (rod length and angle, site, average wind)
  -> ``[launch]`` and ``[environment]``, else OpenRocket's defaults.

What cannot be mapped stops the import with a one-line `UserError` naming the component and its kind
(elliptical / free-form / tube fins, pods, more than one stage, a transition that changes the body
diameter mid-body, clustered motors, nose shapes outside the geometry schema). Things that do not
change the flight model are reported as notes (a second parachute, component drag overrides).
"""

from __future__ import annotations

import argparse
import gzip
import math
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from xml.etree import ElementTree as ET

from rockethil.errors import UserError

#: OpenRocket's surface finishes (ExternalComponent.Finish), roughness height in metres
FINISH_ROUGHNESS_M = {
    "rough": 500e-6, "roughunfinished": 250e-6, "unfinished": 150e-6, "normal": 60e-6, "smooth": 20e-6,
    "optimum": 5e-6, "polished": 2e-6, "finishpolished": 0.5e-6, "mirror": 0.0,
}
BODY_KINDS = ("nosecone", "bodytube", "transition")
#: OpenRocket's default launch site and rod (Preferences) when the file stores no simulation
DEFAULT_SITE = dict(lat_deg=28.61, lon_deg=-80.6, alt_m=0.0, rail_length_m=1.0)
_N_SLICES = 200


def _err(comp: "Comp | None", text: str) -> UserError:
    where = f"{comp.kind} {comp.name!r}: " if comp is not None else ""
    return UserError(f"{where}{text}")


# ---------------------------------------------------------------------- reading the document
def read_document(path: str | os.PathLike) -> ET.Element:
    """The root ``<openrocket>`` element of an .ork file (zip, gzip or plain XML)."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise UserError(f"{str(p)!r}: no such file, expected an OpenRocket design (.ork)") from None
    except OSError as exc:
        raise UserError(f"{str(p)!r}: unreadable ({type(exc).__name__}), expected an OpenRocket design (.ork)") from None
    if data[:2] == b"PK":
        try:
            with zipfile.ZipFile(p) as zf:
                names = zf.namelist()
                name = "rocket.ork" if "rocket.ork" in names else next(
                    (n for n in names if n.endswith((".ork", ".xml")) and "/" not in n), None)
                if name is None:
                    raise UserError(f"{str(p)!r}: zip without rocket.ork, expected an OpenRocket design")
                data = zf.read(name)
        except zipfile.BadZipFile:
            raise UserError(f"{str(p)!r}: damaged zip archive, expected an OpenRocket design (.ork)") from None
    elif data[:2] == b"\x1f\x8b":
        try:
            data = gzip.decompress(data)
        except (OSError, EOFError):
            raise UserError(f"{str(p)!r}: damaged gzip data, expected an OpenRocket design (.ork)") from None
    try:
        root = ET.fromstring(data)
    except ET.ParseError as exc:
        raise UserError(f"{str(p)!r}: not well-formed XML ({exc}), expected an OpenRocket design (.ork)") from None
    if root.tag != "openrocket" or root.find("rocket") is None:
        raise UserError(f"{str(p)!r}: root element <{root.tag}>, expected <openrocket> with a <rocket>")
    return root


def _num(el: ET.Element, tag: str, default=None, comp: "Comp | None" = None, auto=None):
    """A number from child `tag`: 'auto' / 'auto 0.05' give `auto` (a callable or value) / 0.05."""
    child = el.find(tag)
    if child is None or child.text is None or not child.text.strip():
        if default is None:
            raise _err(comp, f"<{tag}> missing, expected a number")
        return default
    text = child.text.strip()
    if text.startswith("auto"):
        rest = text[4:].strip()
        if rest:
            text = rest
        elif auto is not None:
            return auto() if callable(auto) else auto
        else:
            raise _err(comp, f"<{tag}> = 'auto' cannot be resolved here, expected a number")
    try:
        value = float(text)
    except ValueError:
        raise _err(comp, f"<{tag}> = {text!r}, expected a number") from None
    if not math.isfinite(value):
        raise _err(comp, f"<{tag}> = {text!r}, expected a finite number")
    return value


def _text(el: ET.Element, tag: str, default: str = "") -> str:
    child = el.find(tag)
    return (child.text or "").strip() if child is not None else default


def _density(el: ET.Element, tag: str = "material", default: float = 0.0) -> float:
    m = el.find(tag)
    if m is None:
        return default
    try:
        return float(m.get("density", default))
    except ValueError:
        return default


# ---------------------------------------------------------------------- mass parts
@dataclass
class Part:
    """A mass element: mass (kg), CG (m from the nose tip), moments about its own CG (kg m^2)."""

    mass: float
    x: float
    ixx: float
    iyy: float

    def scaled(self, mass: float) -> "Part":
        k = mass / self.mass if self.mass > 0 else 0.0
        return Part(mass, self.x, self.ixx * k, self.iyy * k)


def combine(parts: list[Part]) -> Part:
    """Total mass, CG and inertia about the combined CG (parallel-axis theorem)."""
    m = sum(p.mass for p in parts)
    if m <= 0:
        return Part(0.0, 0.0, 0.0, 0.0)
    x = sum(p.mass * p.x for p in parts) / m
    return Part(m, x, sum(p.ixx for p in parts), sum(p.iyy + p.mass * (p.x - x) ** 2 for p in parts))


def revolve(x0: float, length: float, r_out, r_in, density: float) -> Part:
    """Body of revolution from x0 over `length` with outer/inner radius functions of the local x (thin slices)."""
    if length <= 0 or density <= 0:
        return Part(0.0, x0, 0.0, 0.0)
    dx = length / _N_SLICES
    slices = []
    for i in range(_N_SLICES):
        xl = (i + 0.5) * dx
        ro = max(r_out(xl), 0.0)
        ri = min(max(r_in(xl), 0.0), ro)
        dm = density * math.pi * (ro * ro - ri * ri) * dx
        slices.append(Part(dm, x0 + xl, dm * (ro * ro + ri * ri) / 2, dm * ((ro * ro + ri * ri) / 4 + dx * dx / 12)))
    return combine(slices)


def cylinder(x0: float, length: float, r_out: float, r_in: float, mass: float) -> Part:
    """A (hollow) cylinder of given mass from x0 over length."""
    return Part(mass, x0 + length / 2, mass * (r_out ** 2 + r_in ** 2) / 2,
                mass * ((r_out ** 2 + r_in ** 2) / 4 + length ** 2 / 12))


# ---------------------------------------------------------------------- nose and transition shapes
def shape_profile(shape: str, k: float):
    """Normalised profile f(u) in [0, 1] for u = x/L in [0, 1] (OpenRocket Transition.Shape)."""
    if shape == "conical":
        return lambda u: u
    if shape == "ogive":  # tangent ogive (k = 1) blended to a cone as OpenRocket's k -> 0; mass only
        def ogive(u, k=k):
            return k * _tangent_ogive(u) + (1 - k) * u
        return ogive
    if shape == "ellipsoid":
        return lambda u: math.sqrt(max(0.0, 1 - (1 - u) ** 2))
    if shape == "power":
        return lambda u: u ** k if k > 0 else 1.0
    if shape == "parabolic":
        return lambda u: (2 * u - k * u * u) / (2 - k)
    if shape == "haack":
        def haack(u, c=k):
            th = math.acos(max(-1.0, min(1.0, 1 - 2 * u)))
            return math.sqrt(max(0.0, th - math.sin(2 * th) / 2 + c * math.sin(th) ** 3) / math.pi)
        return haack
    raise ValueError(shape)


def _tangent_ogive(u: float, fineness: float = 4.0) -> float:
    # normalised tangent ogive for a given fineness L/R; the mass integral uses the real fineness (below)
    rho = (1 + fineness ** 2) / 2  # ogive radius over R
    return math.sqrt(max(0.0, rho * rho - (fineness * (1 - u)) ** 2)) + 1 - rho


def _profile_radius(shape: str, k: float, length: float, r0: float, r1: float):
    """Radius function of the local x for a nose (r0 = 0) or a transition from r0 to r1."""
    if shape == "ogive":
        big, small = max(r0, r1), min(r0, r1)
        dr = big - small
        fin = length / dr if dr > 0 else 1.0
        def f(u):
            return k * _tangent_ogive(u, fin) + (1 - k) * u
    else:
        f = shape_profile(shape, k)
    if r1 >= r0:
        return lambda x: r0 + (r1 - r0) * f(min(max(x / length, 0.0), 1.0))
    return lambda x: r1 + (r0 - r1) * f(min(max(1 - x / length, 0.0), 1.0))


def nose_shape(comp: "Comp", shape: str, k: float) -> dict:
    """The `[geometry.nose]` shape keys for OpenRocket's shape and shape parameter."""
    if shape == "conical" or (shape == "ogive" and k < 1e-3) or (shape == "power" and abs(k - 1) < 1e-6):
        return {"shape": "conical"}
    if shape == "ogive" and abs(k - 1) < 1e-6:
        return {"shape": "tangent_ogive"}
    if shape == "ellipsoid":
        return {"shape": "elliptical"}
    if shape == "haack" and abs(k) < 1e-6:
        return {"shape": "von_karman"}
    if shape == "haack" and abs(k - 1 / 3) < 1e-3:
        return {"shape": "lv_haack"}
    if shape == "parabolic" and abs(k - 1) < 1e-6:
        return {"shape": "parabolic"}
    if shape == "power":
        return {"shape": "power_series", "power": k}
    raise _err(comp, f"nose shape {shape!r} with shape parameter {k:g} has no [geometry.nose] shape "
                     "(conical, tangent ogive k = 1, ellipsoid, power, parabolic k = 1, Haack k = 0 or 1/3)")


# ---------------------------------------------------------------------- component tree
@dataclass
class Comp:
    kind: str
    name: str
    el: ET.Element
    x_top: float = 0.0
    length: float = 0.0
    radius: float = 0.0  # outer radius (body components: aft radius for transitions)
    inner_radius: float = 0.0  # inner surface (for 'auto' radii of inner parts)
    parts: list[Part] = field(default_factory=list)  # own mass parts
    children: list["Comp"] = field(default_factory=list)


@dataclass
class Design:
    """What the import reads out of an .ork file (positions from the nose tip, SI)."""

    name: str
    creator: str
    length_m: float
    diameter_m: float
    nose: dict
    tail: dict | None
    fins: list[dict]
    roughness_m: float | None
    dry: Part  # structure without motor
    motor: dict | None  # designation, manufacturer, x_top_m, length_m, diameter_m, mount
    recovery: dict | None
    launch: dict
    wind_ned_mps: tuple[float, float, float]
    cd_override: float | None
    notes: list[str]
    components: list[tuple[str, str, float, float]]  # kind, name, mass kg, cg m (after overrides)


def _axial(el: ET.Element, comp: Comp, parent: Comp, prev_bottom: float | None, default_method: str) -> float:
    """x of the component's top from the nose tip (OpenRocket AxialMethod)."""
    off_el = el.find("axialoffset")
    if off_el is None:
        off_el = el.find("position")
    method = default_method
    offset = 0.0
    if off_el is not None:
        method = (off_el.get("method") or off_el.get("type") or default_method).lower()
        try:
            offset = float((off_el.text or "0").strip())
        except ValueError:
            raise _err(comp, f"<axialoffset> = {off_el.text!r}, expected a number") from None
    if method == "absolute":
        return offset
    if method == "top":
        return parent.x_top + offset
    if method == "middle":
        return parent.x_top + (parent.length - comp.length) / 2 + offset
    if method == "bottom":
        return parent.x_top + parent.length - comp.length + offset
    if method == "after":
        return (parent.x_top if prev_bottom is None else prev_bottom) + offset
    raise _err(comp, f"<axialoffset method={method!r}>, expected absolute, top, middle, bottom or after")


class _Reader:
    def __init__(self, root: ET.Element, motor_config: str | None):
        self.root = root
        self.notes: list[str] = []
        self.motors: list[tuple[Comp, ET.Element]] = []
        self.fins: list[dict] = []
        self.chutes: list[tuple[Comp, dict]] = []
        self.bodies: list[Comp] = []
        rocket = root.find("rocket")
        self.rocket = rocket
        self.config_id = motor_config or self._default_config(rocket)

    @staticmethod
    def _default_config(rocket: ET.Element) -> str | None:
        configs = rocket.findall("motorconfiguration")
        for c in configs:
            if c.get("default") == "true":
                return c.get("configid")
        return configs[0].get("configid") if configs else None

    # -- the tree
    def read(self) -> Comp:
        top = Comp("rocket", _text(self.rocket, "name", "rocket"), self.rocket)
        stages = [s for s in _subs(self.rocket)]
        for s in stages:
            if s.tag != "stage":
                raise _err(Comp(s.tag, _text(s, "name", s.tag), s), "expected a <stage> directly in the rocket")
        if not stages:
            raise UserError("<rocket>: no <stage>, expected one stage with a nose cone and a body")
        if len(stages) > 1:
            names = ", ".join(repr(_text(s, "name", "stage")) for s in stages)
            raise _err(Comp("stage", _text(stages[1], "name", "stage"), stages[1]),
                       f"the design has {len(stages)} stages ({names}); rockethil flies one stage")
        x = 0.0
        for s in stages:
            stage = Comp("stage", _text(s, "name", "stage"), s, x_top=x)
            self._body_chain(stage)
            stage.length = sum(c.length for c in stage.children)
            x += stage.length
            top.children.append(stage)
        top.length = x
        return top

    def _body_chain(self, stage: Comp) -> None:
        prev_bottom = None
        for el in _subs(stage.el):
            comp = Comp(el.tag, _text(el, "name", el.tag), el)
            if el.tag not in BODY_KINDS:
                if el.tag in ("podset", "parallelstage"):
                    raise _err(comp, "pods and parallel boosters are not supported (one axisymmetric body)")
                raise _err(comp, "expected a nose cone, body tube or transition in the stage")
            self._body(comp, stage, prev_bottom)
            prev_bottom = comp.x_top + comp.length
            stage.children.append(comp)
            self.bodies.append(comp)

    def _prev_radius(self) -> float:
        return self.bodies[-1].radius if self.bodies else 0.0

    def _next_radius(self, comp: Comp) -> float:
        # first later body component with a stated (non-auto) radius
        seen = False
        for el in self._body_elements():
            if el is comp.el:
                seen = True
                continue
            if seen:
                for tag in ("foreradius", "radius", "aftradius"):
                    c = el.find(tag)
                    if c is not None and c.text:
                        t = c.text.strip()
                        if not t.startswith("auto") or len(t) > 4:
                            return float(t[4:].strip() if t.startswith("auto") else t)
        return self._prev_radius()

    def _body_elements(self):
        for s in _subs(self.rocket):
            yield from _subs(s)

    def _body(self, comp: Comp, stage: Comp, prev_bottom) -> None:
        el = comp.el
        comp.length = _num(el, "length", comp=comp)
        if comp.length <= 0:
            raise _err(comp, f"<length> = {comp.length:g}, expected > 0")
        comp.x_top = _axial(el, comp, stage, prev_bottom, "after")
        rho = _density(el)
        filled = _text(el, "filled") == "true" or _text(el, "thickness") == "filled"
        t = 0.0 if filled else _num(el, "thickness", 0.0, comp)
        if comp.kind == "bodytube":
            r = _num(el, "radius", None, comp, auto=lambda: self._prev_radius() or self._next_radius(comp))
            comp.radius = r
            comp.inner_radius = 0.0 if filled else max(r - t, 0.0)
            comp.parts.append(revolve(comp.x_top, comp.length, lambda x: r, lambda x: comp.inner_radius, rho))
            comp.r_fore = r
        else:
            shape = _text(el, "shape", "conical").lower()
            k = _num(el, "shapeparameter", 1.0 if shape == "ogive" else 0.0, comp)
            if comp.kind == "nosecone":
                if _text(el, "isflipped") == "true":
                    raise _err(comp, "a flipped nose cone (tail cone) is not supported, expected a nose at the tip")
                r0 = 0.0
                r1 = _num(el, "aftradius", None, comp, auto=lambda: self._next_radius(comp))
            else:
                r0 = _num(el, "foreradius", None, comp, auto=lambda: self._prev_radius())
                r1 = _num(el, "aftradius", None, comp, auto=lambda: self._next_radius(comp))
            try:
                prof = _profile_radius(shape, k, comp.length, r0, r1)
            except ValueError:
                raise _err(comp, f"<shape> = {shape!r}, expected conical, ogive, ellipsoid, power, parabolic or haack") from None
            comp.shape, comp.k, comp.r_fore, comp.radius = shape, k, r0, r1
            comp.parts.append(revolve(comp.x_top, comp.length, prof,
                                      (lambda x: 0.0) if filled else (lambda x: prof(x) - t), rho))
            comp.inner_radius = max(r1 - t, 0.0)
            # shoulders (inside the neighbouring tubes)
            for side in ("fore", "aft"):
                if comp.kind == "nosecone" and side == "fore":
                    continue
                sl = _num(el, f"{side}shoulderlength", 0.0, comp)
                if sl <= 0:
                    continue
                sr = _num(el, f"{side}shoulderradius", 0.0, comp)
                st = _num(el, f"{side}shoulderthickness", 0.0, comp)
                x0 = comp.x_top + comp.length if side == "aft" else comp.x_top - sl
                comp.parts.append(revolve(x0, sl, lambda x: sr, lambda x: sr - st, rho))
                if _text(el, f"{side}shouldercapped") == "true":
                    xc = x0 + sl - st if side == "aft" else x0
                    comp.parts.append(revolve(xc, st, lambda x: sr - st, lambda x: 0.0, rho))
        self._finish(comp)
        self._inner(comp)

    def _finish(self, comp: Comp) -> None:
        comp.finish = _text(comp.el, "finish", "")

    # -- inner / attached components
    def _inner(self, parent: Comp) -> None:
        prev_bottom = None
        siblings = list(_subs(parent.el))
        for el in siblings:
            comp = Comp(el.tag, _text(el, "name", el.tag), el)
            self._attached(comp, parent, prev_bottom, siblings)
            prev_bottom = comp.x_top + comp.length
            parent.children.append(comp)
            self._inner(comp)

    def _attached(self, comp: Comp, parent: Comp, prev_bottom, siblings) -> None:
        el, kind = comp.el, comp.kind
        rho = _density(el)
        count = int(_num(el, "instancecount", 1.0, comp))
        sep = _num(el, "instanceseparation", 0.0, comp)

        def place(length: float) -> None:
            comp.length = length
            comp.x_top = _axial(el, comp, parent, prev_bottom, "top")

        def instances(make) -> None:
            for i in range(max(count, 1)):
                comp.parts.append(make(comp.x_top + i * sep))

        parent_inner = parent.inner_radius or parent.radius
        if kind == "trapezoidfinset":
            cr = _num(el, "rootchord", comp=comp)
            ct = _num(el, "tipchord", comp=comp)
            span = _num(el, "height", comp=comp)
            sweep = _num(el, "sweeplength", comp=comp)
            thick = _num(el, "thickness", comp=comp)
            n = int(_num(el, "fincount", float(count), comp))
            cant = _num(el, "cant", 0.0, comp)  # degrees in the file
            place(cr)
            profile = _text(el, "crosssection", "square").lower()
            fin = {"count": n, "root_chord_m": cr, "tip_chord_m": ct, "span_m": span, "sweep_m": sweep,
                   "position_m": comp.x_top, "thickness_m": thick, "cant_deg": cant,
                   "profile": {"square": "square", "rounded": "rounded", "airfoil": "airfoil"}.get(profile, profile)}
            if n < 1:
                raise _err(comp, f"<fincount> = {n}, expected >= 1")
            self.fins.append(fin)
            area = (cr + ct) / 2 * span
            if area > 0:
                # planform centroid: chordwise from the root leading edge, spanwise from the root
                xc = (cr * cr + cr * ct + ct * ct + sweep * (cr + 2 * ct)) / (3 * (cr + ct))
                yc = span * (cr + 2 * ct) / (3 * (cr + ct))
                m = rho * area * thick * n
                rc = parent.radius + yc
                cbar = area / span
                comp.parts.append(Part(m, comp.x_top + xc, m * rc * rc, m * (rc * rc / 2 + cbar * cbar / 12)))
        elif kind in ("ellipticalfinset", "freeformfinset", "tubefinset"):
            raise _err(comp, "only trapezoidal fin sets map to [[geometry.fins]]; redraw it as a trapezoidal "
                             "fin set of the same root chord, span and area")
        elif kind in ("innertube", "tubecoupler", "bodytube"):
            r = _num(el, "outerradius", None, comp, auto=parent_inner) if el.find("outerradius") is not None else \
                _num(el, "radius", None, comp, auto=parent_inner)
            t = _num(el, "thickness", 0.0, comp)
            place(_num(el, "length", comp=comp))
            comp.radius, comp.inner_radius = r, max(r - t, 0.0)
            cluster = _text(el, "clusterconfiguration", "single")
            if cluster not in ("", "single"):
                n_cl = {"double": 2, "triple-line": 3, "triple": 3, "quad": 4, "quad-line": 4}.get(cluster, 2)
            else:
                n_cl = 1
            tube = revolve(comp.x_top, comp.length, lambda x: r, lambda x: r - t, rho)
            comp.parts.append(tube.scaled(tube.mass * n_cl))
            mount = el.find("motormount")
            if mount is not None:
                self._motor_mount(comp, mount, n_cl)
        elif kind in ("centeringring", "bulkhead", "engineblock"):
            length = _num(el, "length", comp=comp)
            place(length)
            ro = _num(el, "outerradius", None, comp, auto=parent_inner)
            if kind == "engineblock":
                ri = max(ro - _num(el, "thickness", 0.0, comp), 0.0)
            elif kind == "bulkhead":
                ri = 0.0
            else:
                tubes = [s for s in siblings if s.tag == "innertube"]
                ri_auto = 0.0
                if tubes:
                    ri_auto = _num(tubes[0], "outerradius", 0.0, comp)
                ri = _num(el, "innerradius", 0.0, comp, auto=ri_auto)
            instances(lambda x0: revolve(x0, length, lambda x: ro, lambda x: ri, rho))
        elif kind == "launchlug":
            r = _num(el, "radius", comp=comp)
            t = _num(el, "thickness", 0.0, comp)
            place(_num(el, "length", comp=comp))
            lug = revolve(0.0, comp.length, lambda x: r, lambda x: r - t, rho)
            rc = parent.radius + r
            instances(lambda x0: Part(lug.mass, x0 + comp.length / 2, lug.mass * rc * rc,
                                      lug.iyy + lug.mass * rc * rc / 2))
        elif kind == "railbutton":
            d = _num(el, "outerdiameter", 0.0, comp)
            h = _num(el, "height", 0.0, comp)
            place(d)
            m = rho * math.pi * d * d / 4 * h
            rc = parent.radius + h / 2
            instances(lambda x0: Part(m, x0 + d / 2, m * rc * rc, m * rc * rc / 2))
        elif kind in ("masscomponent", "parachute", "streamer", "shockcord"):
            pl = _num(el, "packedlength", 0.0, comp)
            pr = _num(el, "packedradius", 0.0, comp)
            place(pl)
            if kind == "masscomponent":
                m = _num(el, "mass", comp=comp)
            elif kind == "parachute":
                d = _num(el, "diameter", comp=comp)
                m = (_density(el) * math.pi * d * d / 4
                     + _num(el, "linecount", 0.0, comp) * _num(el, "linelength", 0.0, comp) * _density(el, "linematerial"))
                self._chute(comp, d)
            elif kind == "streamer":
                m = _density(el) * _num(el, "striplength", 0.0, comp) * _num(el, "stripwidth", 0.0, comp)
                self.notes.append(f"{kind} {comp.name!r}: a streamer has no [recovery] model; its mass is included")
            else:
                m = _density(el) * _num(el, "cordlength", 0.0, comp)
            comp.parts.append(cylinder(comp.x_top, pl, pr, 0.0, m))
        else:
            raise _err(comp, "component kind not known to the import (expected fins, tubes, rings, mass "
                             "components, recovery devices, launch lugs or rail buttons)")
        if el.find("overridecd") is not None and _text(el, "overridecd") and kind not in ("parachute",):
            self.notes.append(f"{kind} {comp.name!r}: its drag override is not mapped (drag is derived from the geometry)")

    def _chute(self, comp: Comp, diameter: float) -> None:
        el = comp.el
        cd_text = _text(el, "cd", "auto")
        cd = 0.8 if cd_text.startswith("auto") else _num(el, "cd", comp=comp)  # OpenRocket's default canopy CD
        event = _text(el, "deployevent", "ejection")
        self.chutes.append((comp, {"cd": cd, "diameter_m": diameter, "event": event,
                                   "delay_s": _num(el, "deploydelay", 0.0, comp),
                                   "altitude_m": _num(el, "deployaltitude", 0.0, comp)}))

    def _motor_mount(self, comp: Comp, mount: ET.Element, n_cluster: int) -> None:
        for m in mount.findall("motor"):
            if self.config_id is None or m.get("configid") == self.config_id:
                if n_cluster > 1:
                    raise _err(comp, f"a cluster of {n_cluster} motors is not supported, expected one motor")
                self.motors.append((comp, m))
                return


def _subs(el: ET.Element):
    s = el.find("subcomponents")
    return list(s) if s is not None else []


def _apply_overrides(comp: Comp, notes: list[str]) -> list[Part]:
    """The component's parts (with its subcomponents') after OpenRocket's mass and CG overrides."""
    el = comp.el
    own = list(comp.parts)
    subs: list[Part] = []
    for c in comp.children:
        subs.extend(_apply_overrides(c, notes))
    sub_mass = _text(el, "overridesubcomponentsmass") == "true"
    sub_cg = _text(el, "overridesubcomponentscg") == "true"
    if el.find("overridemass") is not None and _text(el, "overridemass"):
        m_new = _num(el, "overridemass", comp=comp)
        if m_new < 0:
            raise _err(comp, f"<overridemass> = {m_new:g}, expected >= 0")
        group = own + subs if sub_mass else own
        tot = combine(group)
        if tot.mass > 0:
            k = m_new / tot.mass
            group = [p.scaled(p.mass * k) for p in group]
        else:  # nothing to scale: a point-like mass at the component's middle
            group = [cylinder(comp.x_top, comp.length, comp.radius, 0.0, m_new)]
        if sub_mass:
            own, subs = group, []
        else:
            own = group
    if el.find("overridecg") is not None and _text(el, "overridecg"):
        x_new = comp.x_top + _num(el, "overridecg", comp=comp)
        group = own + subs if sub_cg else own
        tot = combine(group)
        shift = x_new - tot.x
        group = [Part(p.mass, p.x + shift, p.ixx, p.iyy) for p in group]
        if sub_cg:
            own, subs = group, []
        else:
            own = group
    comp.total = combine(own + subs)
    return own + subs


def _walk(comp: Comp):
    yield comp
    for c in comp.children:
        yield from _walk(c)


def read_design(path: str | os.PathLike, motor_config: str | None = None) -> Design:
    """Read an OpenRocket design into geometry, dry mass properties, motor choice and launch (SI)."""
    root = read_document(path)
    rd = _Reader(root, motor_config)
    top = rd.read()
    notes = rd.notes
    parts = _apply_overrides(top, notes)
    dry = combine(parts)
    if dry.mass <= 0:
        raise UserError(f"{str(path)!r}: the design has no mass (no materials, masses or overrides), expected a rocket")
    bodies = rd.bodies
    nose = bodies[0]
    if nose.kind != "nosecone":
        raise _err(nose, "the first body component must be a nose cone")
    length = bodies[-1].x_top + bodies[-1].length
    radii = [b.radius for b in bodies] + [getattr(b, "r_fore", b.radius) for b in bodies]
    diameter = 2 * max(radii)
    tail = None
    r_body = None
    for i, b in enumerate(bodies[1:], 1):
        if b.kind == "bodytube":
            if r_body is not None and abs(b.radius - r_body) > 1e-6:
                raise _err(b, f"body radius {b.radius:g} m differs from the body's {r_body:g} m; "
                              "[vehicle] has one body diameter")
            r_body = b.radius
        elif b.kind == "transition":
            if i != len(bodies) - 1:
                raise _err(b, "a transition between body sections (a diameter change) has no place in [geometry]; "
                              "only a boat-tail or flare at the aft end maps to [geometry.tail]")
            if b.shape != "conical":
                raise _err(b, f"transition shape {b.shape!r}: [geometry.tail] is conical")
            tail = {"length_m": b.length, "aft_diameter_m": 2 * b.radius, "position_m": b.x_top}
    if r_body is None:
        r_body = nose.radius
    if abs(nose.radius - r_body) > 1e-6:
        raise _err(nose, f"base radius {nose.radius:g} m differs from the body's {r_body:g} m")
    nose_geo = {**nose_shape(nose, nose.shape, nose.k), "length_m": nose.length}
    finishes = [getattr(b, "finish", "") for b in bodies if getattr(b, "finish", "")]
    rough = None
    if finishes:
        f = max(set(finishes), key=finishes.count)
        rough = FINISH_ROUGHNESS_M.get(f.lower())
        if rough is None:
            notes.append(f"surface finish {f!r} unknown; roughness left to the default")
    motor = None
    if len(rd.motors) > 1:
        names = ", ".join(f"{c.kind} {c.name!r}" for c, _ in rd.motors)
        raise _err(rd.motors[1][0], f"the design has {len(rd.motors)} motors ({names}), expected one")
    if rd.motors:
        mount, m = rd.motors[0]
        overhang = _num(mount.el.find("motormount"), "overhang", 0.0, mount)
        mlen = _num(m, "length", 0.0, mount)
        motor = {"designation": _text(m, "designation"), "manufacturer": _text(m, "manufacturer"),
                 "length_m": mlen, "diameter_m": _num(m, "diameter", 2 * mount.inner_radius, mount),
                 "aft_m": mount.x_top + mount.length + overhang, "mount": f"{mount.kind} {mount.name!r}"}
    recovery = None
    for comp, chute in rd.chutes:
        if recovery is None and chute["event"] in ("apogee", "ejection"):
            recovery = {**chute, "name": comp.name}
            if chute["event"] == "ejection":
                notes.append(f"parachute {comp.name!r} deploys at the motor's ejection charge in OpenRocket; "
                             "here at apogee plus its deploy delay")
        else:
            notes.append(f"parachute {comp.name!r} ({chute['event']}): [recovery] models one parachute at apogee; "
                         "this one is not flown (its mass is included)")
    launch, wind = _launch(root, rd.config_id)
    cd = None
    if rd.rocket.find("overridecd") is not None and _text(rd.rocket, "overridecd"):
        cd = _num(rd.rocket, "overridecd")
    comps = [(c.kind, c.name, c.total.mass, c.total.x) for c in _walk(top) if c.kind not in ("rocket",)]
    return Design(_text(rd.rocket, "name", Path(path).stem), root.get("creator", "OpenRocket"), length, diameter,
                  nose_geo, tail, rd.fins, rough, dry, motor, recovery, launch, wind, cd, notes, comps)


def _launch(root: ET.Element, config_id) -> tuple[dict, tuple[float, float, float]]:
    launch = dict(DEFAULT_SITE, elevation_deg=90.0, azimuth_deg=0.0, source="OpenRocket's default launch site")
    wind = (0.0, 0.0, 0.0)
    sims = root.findall("simulations/simulation")
    chosen = next((s for s in sims if _text(s, "conditions/configid") == config_id), sims[0] if sims else None)
    if chosen is None:
        return launch, wind
    c = chosen.find("conditions")
    if c is None:
        return launch, wind
    launch = {
        "lat_deg": _num(c, "launchlatitude", DEFAULT_SITE["lat_deg"]),
        "lon_deg": _num(c, "launchlongitude", DEFAULT_SITE["lon_deg"]),
        "alt_m": _num(c, "launchaltitude", 0.0),
        "rail_length_m": _num(c, "launchrodlength", DEFAULT_SITE["rail_length_m"]),
        # rod angle from the vertical (deg) and its direction (azimuth, deg)
        "elevation_deg": 90.0 - _num(c, "launchrodangle", 0.0),
        "azimuth_deg": _num(c, "launchroddirection", 0.0),
        "source": f"simulation {_text(chosen, 'name', '1')!r} of the design",
    }
    if launch["elevation_deg"] >= 90.0:
        launch["elevation_deg"] = 90.0
    speed = _num(c, "windaverage", 0.0)
    direction = _num(c, "winddirection", math.pi / 2)  # radians, the direction the wind comes from (pi/2: east)
    wind = tuple(0.0 if abs(w) < 1e-9 else w for w in (-speed * math.cos(direction), -speed * math.sin(direction), 0.0))
    return launch, wind


# ---------------------------------------------------------------------- TOML output
def _fmt(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        r = float(f"{v:.6g}")
        return repr(r) if abs(r) >= 1e-4 or r == 0 else f"{r:.6g}"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    raise TypeError(type(v))


def _table(name: str, values: dict, comments: dict | None = None) -> list[str]:
    lines = [f"[{name}]"] if not name.startswith("[[") else [name]
    for k, v in values.items():
        if v is None:
            continue
        c = (comments or {}).get(k)
        lines.append(f"{k} = {_fmt(v)}" + (f"  # {c}" if c else ""))
    return lines + [""]


def to_toml(design: Design, source: str, eng: tuple[str, float, float, float, float] | None,
            eng_ref: str | None) -> str:
    """The rockethil configuration text for `design` (eng: name, propellant kg, total kg, diameter m, length m)."""
    d = design
    out = [f"# {d.name}: imported from {source} ({d.creator}) by `rockethil import`.",
           "# Geometry, masses and motor come from the design; the aerodynamic coefficients are derived from",
           "# [geometry] by the simulator. Positions are metres aft of the nose tip.",
           f'name = {_fmt(d.name)}', f'description = {_fmt("OpenRocket design " + d.name + " (" + Path(source).name + ")")}', ""]
    dry = d.dry
    comments = {}
    motor_tbl: dict = {"kind": "none"}
    if d.motor is not None and eng is not None:
        name, prop, total, dia, mlen = eng
        mlen = d.motor["length_m"] or mlen
        dia = d.motor["diameter_m"] or dia
        x0 = d.motor["aft_m"] - mlen
        casing = max(total - prop, 0.0)
        casing_part = cylinder(x0, mlen, dia / 2, max(dia / 2 - 0.002, 0.0), casing)
        dry = combine([d.dry, casing_part])
        m0 = dry.mass + prop
        motor_tbl = {"kind": "eng", "eng_file": eng_ref, "propellant_cg_from_nose_m": x0 + mlen / 2,
                     "grain_length_m": mlen, "grain_radius_m": dia / 2, "nozzle_from_nose_m": x0 + mlen}
        comments = {"mass_initial_kg": f"structure {d.dry.mass:.4g} + motor {total:.4g} ({name}, {prop:.4g} propellant)",
                    "mass_final_kg": f"structure + motor casing {casing:.4g}"}
    else:
        m0 = dry.mass
    veh = {"length_m": d.length_m, "diameter_m": d.diameter_m, "mass_initial_kg": m0, "mass_final_kg": dry.mass,
           "cg_final_from_nose_m": dry.x, "inertia_final_kgm2": [dry.ixx, dry.iyy, dry.iyy]}
    comments["inertia_final_kgm2"] = "computed from the components' shapes (OpenRocket stores none)"
    out += _table("vehicle", veh, comments)
    mc = {"eng_file": f"{d.motor['manufacturer']} {d.motor['designation']} in {d.motor['mount']}"} if d.motor else {}
    mc["propellant_cg_from_nose_m"] = "the grain fills the motor"
    mc["nozzle_from_nose_m"] = "the motor's aft end"
    out += _table("motor", motor_tbl, mc)
    if d.cd_override is not None:
        out += _table("aero", {"cd": d.cd_override}, {"cd": "the design's drag override"})
    geo = {"roughness_m": d.roughness_m}
    out += _table("geometry", geo, {"roughness_m": "OpenRocket surface finish"})
    out += _table("geometry.nose", d.nose)
    if d.tail:
        out += _table("geometry.tail", d.tail)
    for f in d.fins:
        out += _table("[[geometry.fins]]", f)
    la = {k: v for k, v in d.launch.items() if k != "source"}
    out += [f"# launch: {d.launch['source']}"] + _table("launch", la)
    if any(d.wind_ned_mps):
        out += _table("environment", {"wind_ned_mps": list(d.wind_ned_mps)},
                      {"wind_ned_mps": "the design's average wind"})
    if d.recovery:
        r = d.recovery
        cda = r["cd"] * math.pi * r["diameter_m"] ** 2 / 4
        out += _table("recovery", {"enabled": True, "drag_area_m2": cda, "deploy_delay_s": r["delay_s"]},
                      {"drag_area_m2": f"parachute {r['name']!r}: cd {r['cd']:g} x pi ({r['diameter_m']:g} m)^2 / 4"})
    return "\n".join(out).rstrip() + "\n"


# ---------------------------------------------------------------------- command line
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("design", metavar="FILE.ork", help="OpenRocket design (.ork: zip or XML)")
    parser.add_argument("--out", metavar="FILE.toml", required=True, help="rockethil configuration to write")
    parser.add_argument("--motor", metavar="FILE.eng", default=None,
                        help="RASP .eng thrust curve of the design's motor (required when the design has a motor)")
    parser.add_argument("--motor-config", metavar="ID", default=None,
                        help="OpenRocket motor configuration id (default: the design's default configuration)")
    parser.add_argument("--force", action="store_true", help="overwrite --out if it exists")


def main(args: argparse.Namespace) -> int:
    from sim.config import read_eng

    design = read_design(args.design, args.motor_config)
    out = Path(args.out)
    if out.exists() and not args.force:
        raise UserError(f"--out {str(out)!r}: exists, expected a new file (or --force)")
    eng = ref = None
    if design.motor is not None:
        if args.motor is None:
            m = design.motor
            raise UserError(f"the design's motor is {m['manufacturer']} {m['designation']} (in {m['mount']}): "
                            "give its thrust curve with --motor FILE.eng")
        eng_path = Path(args.motor)
        name, prop, ts, fs = read_eng(eng_path)
        total, dia, mlen = _eng_header(eng_path)
        if total < prop:
            raise UserError(f"--motor {str(eng_path)!r}: total mass {total:g} kg < propellant {prop:g} kg")
        want = design.motor["designation"].replace("-", "").upper()
        if want and not (name.replace("-", "").upper().startswith(want) or want.startswith(name.replace("-", "").upper())):
            design.notes.append(f"the design's motor is {design.motor['designation']}; flying {name} from {eng_path.name}")
        eng = (name, prop, total, dia, mlen)
        try:
            ref = os.path.relpath(eng_path.resolve(), out.resolve().parent)
        except ValueError:  # another drive
            ref = str(eng_path.resolve())
        if ref.startswith(".."):  # outside the configuration's folder: an absolute path reads more plainly
            ref = str(eng_path.resolve())
    elif args.motor is not None:
        raise UserError(f"--motor {args.motor!r}: the design has no motor in its motor configuration")
    text = to_toml(design, str(args.design), eng, ref)
    out.write_text(text, encoding="utf-8")
    d = design
    print(f"{d.name}: length {d.length_m:.4g} m, diameter {d.diameter_m:.4g} m, structure {d.dry.mass:.4g} kg "
          f"(CG {d.dry.x:.4g} m), {len(d.fins)} fin set(s)" + (f", motor {eng[0]}" if eng else ", no motor"))
    for n in d.notes:
        print(f"  note: {n}")
    print(f"  wrote {out}")
    return 0


def _eng_header(path: Path) -> tuple[float, float, float]:
    """Total mass (kg), diameter (m) and length (m) from a RASP header (already validated by read_eng)."""
    for raw in path.read_text(encoding="utf-8").splitlines():
        line = raw.split(";", 1)[0].strip()
        if line:
            p = line.split()
            return float(p[5]), float(p[1]) / 1000.0, float(p[2]) / 1000.0
    raise UserError(f"--motor {str(path)!r}: no header")
