"""Recompute the RocketPy reference figures of `tests/data/rocketpy_barrowman.json`.

RocketPy (https://github.com/RocketPy-Team/RocketPy, `rocketpy.Rocket.total_lift_coeff_der` and
`rocketpy.Rocket.cp_position`) implements Barrowman's method (Barrowman 1967) with the compressibility
and fin-planform corrections of the OpenRocket technical documentation (Niskanen 2013): nose
CN_alpha = 2, fins after Diederich's planform correlation with the Prandtl-Glauert factor, fin-body
interference 1 + R/(s + R), boat-tails 2 ((d_aft/d)^2 - (d_fore/d)^2). The geometries below are written
in rockethil's `[geometry]` schema; `tests/sim/test_aero.py` derives the same quantities with
`sim.aero` and compares them (within 2 %).

RocketPy is not a dependency of rockethil: run this in an environment that has it, e.g.

    python -m venv /tmp/rpy && /tmp/rpy/bin/pip install rocketpy==1.13.0
    /tmp/rpy/bin/python tools/rocketpy_reference.py            # prints the table
    /tmp/rpy/bin/python tools/rocketpy_reference.py --write    # rewrites the JSON file
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

OUT = Path(__file__).resolve().parents[1] / "tests" / "data" / "rocketpy_barrowman.json"
MACH = [0.0, 0.3, 0.5, 0.7, 1.5, 2.0, 3.0]

#: Geometries in the `[vehicle]` + `[geometry]` schema of rockethil (metres, positions from the nose tip).
GEOMETRIES = {
    "thesis": {
        "vehicle": {"length_m": 3.0, "diameter_m": 0.15},
        "geometry": {
            "nose": {"shape": "tangent_ogive", "length_m": 0.6},
            "fins": [{"count": 4, "root_chord_m": 0.15, "tip_chord_m": 0.075, "span_m": 0.15, "sweep_m": 0.075,
                      "position_m": 2.85, "thickness_m": 0.003}],
        },
    },
    "haack_boattail_3fins": {
        "vehicle": {"length_m": 2.2, "diameter_m": 0.1},
        "geometry": {
            "nose": {"shape": "von_karman", "length_m": 0.5},
            "tail": {"length_m": 0.1, "aft_diameter_m": 0.07, "position_m": 2.1},
            "fins": [{"count": 3, "root_chord_m": 0.2, "tip_chord_m": 0.08, "span_m": 0.11, "sweep_m": 0.12,
                      "position_m": 1.88, "thickness_m": 0.004}],
        },
    },
    "conical_6fins": {
        "vehicle": {"length_m": 1.5, "diameter_m": 0.066},
        "geometry": {
            "nose": {"shape": "conical", "length_m": 0.25},
            "fins": [{"count": 6, "root_chord_m": 0.12, "tip_chord_m": 0.04, "span_m": 0.06, "sweep_m": 0.08,
                      "position_m": 1.38, "thickness_m": 0.003}],
        },
    },
    "parabolic_flare_canards": {
        "vehicle": {"length_m": 2.6, "diameter_m": 0.12},
        "geometry": {
            "nose": {"shape": "parabolic", "length_m": 0.45},
            "tail": {"length_m": 0.12, "aft_diameter_m": 0.15, "position_m": 2.48},
            "fins": [
                {"count": 4, "root_chord_m": 0.08, "tip_chord_m": 0.04, "span_m": 0.05, "sweep_m": 0.03,
                 "position_m": 0.6, "thickness_m": 0.002},
                {"count": 4, "root_chord_m": 0.2, "tip_chord_m": 0.1, "span_m": 0.12, "sweep_m": 0.1,
                 "position_m": 2.28, "thickness_m": 0.004},
            ],
        },
    },
}

_KIND = {"conical": "conical", "tangent_ogive": "tangent", "von_karman": "von karman", "parabolic": "parabolic",
         "elliptical": "elliptical", "power_series": "powerseries", "lv_haack": "lvhaack"}


def rocketpy_figures(spec: dict) -> dict:
    """CN_alpha (1/rad, on the body cross-section) and CP (m from the nose tip) over MACH from RocketPy."""
    from rocketpy import Rocket

    veh, geo = spec["vehicle"], spec["geometry"]
    radius = veh["diameter_m"] / 2
    rocket = Rocket(radius=radius, mass=10.0, inertia=(5.0, 5.0, 0.05), power_off_drag=0.5, power_on_drag=0.5,
                    center_of_mass_without_motor=veh["length_m"] / 2, coordinate_system_orientation="nose_to_tail")
    nose = geo["nose"]
    rocket.add_nose(length=nose["length_m"], kind=_KIND[nose["shape"]], position=0.0,
                    power=nose.get("power"))
    if "tail" in geo:
        t = geo["tail"]
        rocket.add_tail(top_radius=radius, bottom_radius=t["aft_diameter_m"] / 2, length=t["length_m"],
                        position=t["position_m"])
    for f in geo["fins"]:
        rocket.add_trapezoidal_fins(n=f["count"], root_chord=f["root_chord_m"], tip_chord=f["tip_chord_m"],
                                    span=f["span_m"], position=f["position_m"], sweep_length=f["sweep_m"])
    return {"cn_alpha": [float(rocket.total_lift_coeff_der(m)) for m in MACH],
            "cp_from_nose_m": [float(rocket.cp_position(m)) for m in MACH]}


def main() -> int:
    import importlib.metadata

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", action="store_true", help=f"rewrite {OUT}")
    args = parser.parse_args()
    version = importlib.metadata.version("rocketpy")
    cases = {}
    for name, spec in GEOMETRIES.items():
        fig = rocketpy_figures(spec)
        cases[name] = {**spec, **fig}
        print(name)
        for m, cn, cp in zip(MACH, fig["cn_alpha"], fig["cp_from_nose_m"]):
            print(f"  M {m:4.2f}  CN_alpha {cn:7.3f} /rad  CP {cp:6.4f} m")
    if args.write:
        doc = {"source": f"RocketPy {version}: Rocket.total_lift_coeff_der(mach), Rocket.cp_position(mach) "
                         "(nose_to_tail, nose tip at 0); recomputed by tools/rocketpy_reference.py",
               "mach": MACH, "cases": cases}
        OUT.write_text(json.dumps(doc, indent=1) + "\n")
        print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
