"""Aerodynamics from geometry (sim.aero) and the all-angle force model of the kernel.

Reference data: tests/data/rocketpy_barrowman.json (RocketPy's Barrowman, recomputed by
tools/rocketpy_reference.py) and tests/data/calisto_drag.json (RocketPy's published Calisto drag curve).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from rockethil.config import Section, load_config
from rockethil.errors import ConfigError
from sim.aero import read_geometry
from sim.aero.barrowman import normal_force, pitch_damping, roll_damping, single_fin_cn_alpha
from sim.aero.drag import cd0
from sim.config import load_sim_config
from sim.simulation import simulate

DATA = Path(__file__).resolve().parents[1] / "data"
CONFIGS = Path(__file__).resolve().parents[2] / "rockethil" / "configs"


def _geometry(case: dict):
    v = case["vehicle"]
    return read_geometry(Section(case["geometry"], "geometry"), v["length_m"], v["diameter_m"])


def test_cn_alpha_and_cp_match_rocketpy_barrowman_within_2_percent():
    ref = json.loads((DATA / "rocketpy_barrowman.json").read_text())
    assert len(ref["cases"]) >= 3
    checked = 0
    for name, case in ref["cases"].items():
        g = _geometry(case)
        for m, cn_ref, cp_ref in zip(ref["mach"], case["cn_alpha"], case["cp_from_nose_m"]):
            if m > 0.7:  # RocketPy applies the subsonic fin formula with sqrt(M^2 - 1) above Mach 1.1
                continue
            cn, cp = normal_force(g, m)
            assert cn == pytest.approx(cn_ref, rel=0.02), (name, m)
            assert cp == pytest.approx(cp_ref, rel=0.02), (name, m)
            checked += 1
    assert checked >= 12


def test_supersonic_fins_follow_linear_theory():
    case = json.loads((DATA / "rocketpy_barrowman.json").read_text())["cases"]["thesis"]
    g = _geometry(case)
    f = g.fins[0]
    sref = math.pi * g.radius_m ** 2
    for m in (2.0, 3.0, 4.0):
        beta = math.sqrt(m * m - 1)
        ar = 2 * f.span_m ** 2 / f.area_m2
        assert single_fin_cn_alpha(f, sref, m) == pytest.approx(4 / beta * (1 - 1 / (2 * beta * ar)) * f.area_m2 / sref)
    # continuous through the transonic blend
    ms = np.linspace(0.7, 1.4, 141)
    vals = np.array([single_fin_cn_alpha(f, sref, m) for m in ms])
    assert np.abs(np.diff(vals)).max() < 0.05 * vals.max()


def test_drag_build_up_against_the_calisto_curve():
    ref = json.loads((DATA / "calisto_drag.json").read_text())
    g = _geometry(ref)
    errs = {m: cd0(g, m) / c - 1 for m, c in zip(ref["mach"], ref["cd"])}
    # subsonic cruise and supersonic: within 12 %; the drag rise starts earlier here (fin leading-edge
    # drag of Niskanen eq. 3.89 grows from Mach 0.7), so Mach 0.7-1.0 is allowed up to +55 %
    for m, e in errs.items():
        lim = 0.55 if 0.65 < m < 1.02 else 0.12 if m <= 1.5 else 0.20
        assert abs(e) <= lim, (m, e)
    assert max(cd0(g, m) for m in np.linspace(0.9, 1.3, 41)) == pytest.approx(max(ref["cd"]), rel=0.05)


def test_thesis_by_geometry_gives_its_hand_derived_coefficients():
    cfg = load_sim_config(load_config(CONFIGS / "thesis_geometry.toml"))
    g = cfg.geometry
    cn, cp = normal_force(g, 0.0)
    assert cn == pytest.approx(9.90, abs=0.01)  # thesis.toml: 2 + 7.90 (kept as 10)
    assert cp == pytest.approx(2.381, abs=0.001)  # thesis.toml: 2.381 (Table 3.1 keeps 2.39)
    assert pitch_damping(g, 0.0, 1.92) == pytest.approx(-1170.0, rel=0.02)  # about the manoeuvre CG
    assert roll_damping(g, 0.0) == pytest.approx(-47.0, rel=0.02)  # thesis: -47 with the 2-D slope 2 pi
    # the drag build-up the thesis comments derive by hand (totals at these Mach numbers)
    for m, hand in ((0.3, 0.38), (0.6, 0.43), (0.9, 0.57), (1.1, 0.70), (1.3, 0.57), (2.0, 0.43), (3.0, 0.34)):
        assert cd0(g, m) == pytest.approx(hand, rel=0.12), m
    a = cfg.aero
    assert a.model == "all_angles" and "cl_alpha" in a.derived
    assert a.reference_area_m2 == pytest.approx(math.pi * 0.15 ** 2 / 4)


def _write(tmp_path, text, name="r.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


GEOMETRY = """
[geometry.nose]
shape = "von_karman"
length_m = 0.5
[[geometry.fins]]
count = 3
root_chord_m = 0.2
tip_chord_m = 0.1
span_m = 0.12
sweep_m = 0.1
position_m = 2.75
"""


def test_base_thesis_with_geometry_derives_and_only_this_files_aero_overrides(tmp_path):
    p = _write(tmp_path, 'base = "thesis"\n[aero]\ncd = 0.5\n' + GEOMETRY)
    a = load_sim_config(load_config(p)).aero
    assert a.coefficients["cd"] == [0.5] * len(a.mach)  # written here: overrides
    assert "cd" not in a.derived
    assert a.coefficients["cl_alpha"][0] != 10.0 and "cl_alpha" in a.derived  # the thesis's 10 is not inherited
    assert a.coefficients["cm_q"][0] != -1170.0
    # a file based on the geometry file inherits the geometry and its [aero] override
    q = _write(tmp_path, f'base = "{p}"\n[motor]\nburn_time_s = 30.0\n', "child.toml")
    b = load_sim_config(load_config(q)).aero
    assert b.coefficients["cd"] == a.coefficients["cd"] and b.coefficients["cl_alpha"] == a.coefficients["cl_alpha"]
    # without [geometry], base merging is unchanged
    c = load_sim_config(load_config(_write(tmp_path, 'base = "thesis"\n', "plain.toml"))).aero
    assert c.coefficients["cl_alpha"][0] == 10.0 and c.model == "linear"


@pytest.mark.parametrize("text, words", [
    ('base = "thesis"\n[vehicle]\ndiameter_m = 0.0\n', ["vehicle.diameter_m = 0.0", "> 0"]),
    ('base = "thesis"\n[vehicle]\nlength_m = 0\n', ["vehicle.length_m = 0", "> 0"]),
    ('base = "thesis"\n' + GEOMETRY.replace("von_karman", "ogive"), ["geometry.nose.shape", "tangent_ogive"]),
    ('base = "thesis"\n' + GEOMETRY.replace("length_m = 0.5", "length_m = 3.5"), ["geometry.nose.length_m", "< 3"]),
    ('base = "thesis"\n' + GEOMETRY.replace("position_m = 2.75", "position_m = 2.9"),
     ["geometry.fins[0].position_m", "root_chord_m"]),
    ('base = "thesis"\n' + GEOMETRY.replace("count = 3", "count = 0"), ["geometry.fins[0].count", ">= 1"]),
    ('base = "thesis"\n' + GEOMETRY + "cant_deg = 30\n", ["geometry.fins[0].cant_deg", "<= 15"]),
    ('base = "thesis"\n' + GEOMETRY + 'profile = "sharp"\n', ["geometry.fins[0].profile", "'airfoil'"]),
    ('base = "thesis"\n' + GEOMETRY + "spam = 1\n", ["unknown key 'geometry.fins[0].spam'"]),
    ('base = "thesis"\n[geometry.tail]\nlength_m = 0.1\naft_diameter_m = 0.15\nposition_m = 2.9\n' + GEOMETRY,
     ["geometry.tail.aft_diameter_m", "boat-tail"]),
    ('base = "thesis"\n[aero]\nreference_area_m2 = 0.02\n' + GEOMETRY, ["aero.reference_area_m2", "[geometry]"]),
    ('base = "thesis"\n[aero]\nmodel = "nonlinear"\n', ["aero.model", "'all_angles'"]),
])
def test_geometry_errors_name_the_field(tmp_path, text, words):
    with pytest.raises(ConfigError) as exc:
        load_sim_config(load_config(_write(tmp_path, text)))
    msg = str(exc.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, msg


def _all_angles_body(tmp_path, alpha_deg, speed=50.0):
    a = math.radians(alpha_deg)
    text = f"""
[vehicle]
mass_initial_kg = 2.0
inertia_final_kgm2 = [0.01, 1.0, 1.0]
cg_final_from_nose_m = 0.5
[aero]
model = "all_angles"
reference_area_m2 = 0.01
reference_length_m = 0.1
cd = 0.3
cl_alpha = 10.0
cp_from_nose_m = 0.7
cn_alpha_reverse = 8.0
cp_reverse_from_nose_m = 0.9
cn_crossflow = 20.0
cp_crossflow_from_nose_m = 0.55
[environment]
earth_model = "flat"
[initial]
lat_deg = 45.0
lon_deg = 10.0
alt_m = 1000.0
v_ned_mps = [{speed * math.cos(a)}, 0.0, {speed * math.sin(a)}]
[simulation]
t_end_s = 0.01
"""
    return load_sim_config(load_config(_write(tmp_path, text, f"a{alpha_deg}.toml")))


@pytest.mark.parametrize("alpha_deg", [2.0, 45.0, 90.0, 135.0, 178.0])
def test_all_angle_normal_and_axial_force(tmp_path, alpha_deg):
    tr = simulate(_all_angles_body(tmp_path, alpha_deg))
    a = math.radians(alpha_deg)
    qS = tr.qbar_pa[0] * 0.01
    k = 10.0 if math.cos(a) >= 0 else 8.0
    cn = k * math.sin(a) * abs(math.cos(a)) + 20.0 * math.sin(a) ** 2
    f = tr.f_body_mps2[0] * 2.0
    assert f[0] == pytest.approx(-qS * 0.3 * math.cos(a), rel=1e-9, abs=1e-9)
    assert f[2] == pytest.approx(-qS * cn, rel=1e-9)  # opposes the cross-flow (w > 0)
    assert abs(f[1]) < 1e-9
    # bounded: never more than the flow can give
    assert np.hypot(f[0], f[2]) <= qS * (0.3 + 0.5 * 10.0 + 20.0)


def test_apogee_flip_gives_no_load_spike(tmp_path):
    """Vertical flight: the all-angle model turns the rocket over in a few seconds at apogee with loads
    the flow can produce; the linear model (lift linear in alpha to 180 deg) does not."""
    geo = _write(tmp_path, f'base = "{CONFIGS / "thesis_geometry.toml"}"\n[launch]\nelevation_deg = 89.99\n'
                 "[fins]\nschedule = []\n", "vert_geo.toml")
    lin = _write(tmp_path, 'base = "thesis"\n[launch]\nelevation_deg = 89.99\n[fins]\nschedule = []\n', "vert_lin.toml")
    out = {}
    for name, path in (("geo", geo), ("lin", lin)):
        cfg = load_sim_config(load_config(path))
        tr = simulate(cfg, 100.0)
        t = tr.t_us * 1e-6
        ia = int(np.argmax(-tr.ned_m[:, 2]))
        win = (t > t[ia] - 10) & (t < t[ia] + 30)
        c = cfg.aero.coefficients
        cn_max = 0.5 * max(max(c["cl_alpha"]), max(c["cn_alpha_reverse"])) + max(c["cn_crossflow"])
        bound = tr.qbar_pa * cfg.aero.reference_area_m2 * math.hypot(max(c["cd"]), cn_max) / tr.mass_kg
        f = np.linalg.norm(tr.f_body_mps2, axis=1)
        aoa = np.degrees(np.arccos(np.clip(np.cos(tr.alpha_rad) * np.cos(tr.beta_rad), -1, 1)))
        # the turn-over: from the first time past 30 deg to the first time back below it
        i0 = int(np.argmax(win & (aoa > 30)))
        back = np.nonzero((t > t[i0]) & (aoa < 30))[0]
        flip = t[back[0]] - t[i0] if back.size else np.inf
        out[name] = (np.max((f - bound)[win]), flip, np.max(f[win]))
    excess, flip_s, fmax = out["geo"]
    assert excess <= 1e-6 and fmax < 1.5 * 9.80665
    assert 0.5 < flip_s < 6.0  # RocketPy flips the comparable rocket in about 3 s
    assert out["lin"][0] > 5 * 9.80665  # the linear model exceeds what the flow can produce
    assert out["lin"][1] > 10.0  # and falls tail-first for many seconds
