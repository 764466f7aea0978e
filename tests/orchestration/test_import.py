"""`rockethil import`: OpenRocket designs written here in OpenRocket's own .ork format (a zip holding
rocket.ork, the element names and AxialMethod positions of OpenRocket's savers) read back into
geometry, mass properties computed by hand, motor choice and launch, and the errors for what does not map."""

from __future__ import annotations

import math
import tomllib
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import pytest

from rockethil.errors import UserError
from rockethil.openrocket import read_design

ENG = Path(__file__).resolve().parents[2] / "rockethil" / "configs" / "motors" / "rh600-40s.eng"

# the thesis rocket's shape (rockethil/configs/thesis.toml): 0.6 m tangent ogive, 2.4 m tube of 0.15 m
R = 0.075
TUBE_RHO, TUBE_T = 1850.0, 0.002  # fibreglass tube, 2 mm wall
FIN_RHO = 1850.0


def _el(parent, tag, text=None, **attrs):
    e = ET.SubElement(parent, tag, {k.rstrip("_"): str(v) for k, v in attrs.items()})
    if text is not None:
        e.text = str(text)
    return e


def _material(parent, density, kind="bulk", tag="material"):
    _el(parent, tag, "Test material", type=kind, density=density)


def design_xml(*, fins_kind="trapezoidfinset", stages=1, tail=False, override=None, motor=True, second_chute=False,
               nose_shape=("ogive", 1.0), mid_transition=False, sim=True) -> bytes:
    """An OpenRocket 1.10 document of a thesis-like rocket (options switch its parts)."""
    root = ET.Element("openrocket", version="1.10", creator="rockethil test")
    rocket = _el(root, "rocket")
    _el(rocket, "name", "Test rocket")
    _el(_el(rocket, "motorconfiguration", configid="cfg-a", default="true"), "stage", number="0", active="true")
    _el(rocket, "motorconfiguration", configid="cfg-b")
    subs = _el(rocket, "subcomponents")
    for si in range(stages):
        stage = _el(subs, "stage")
        _el(stage, "name", f"Stage {si}")
        ss = _el(stage, "subcomponents")
        if si == 0:
            nose = _el(ss, "nosecone")
            _el(nose, "name", "Nose")
            _el(nose, "finish", "smooth")
            _material(nose, 1250.0)
            _el(nose, "length", 0.6)
            _el(nose, "thickness", 0.003)
            _el(nose, "shape", nose_shape[0])
            _el(nose, "shapeparameter", nose_shape[1])
            _el(nose, "aftradius", f"auto {R}")
            _el(nose, "isflipped", "false")
        tube = _el(ss, "bodytube")
        _el(tube, "name", "Airframe")
        _el(tube, "finish", "smooth")
        _material(tube, TUBE_RHO)
        _el(tube, "length", 2.2 if tail else 2.4)
        _el(tube, "thickness", TUBE_T)
        _el(tube, "radius", "auto")
        ts = _el(tube, "subcomponents")
        fin = _el(ts, fins_kind)
        _el(fin, "name", "Fins")
        _el(fin, "instancecount", 4)
        _el(fin, "fincount", 4)
        _el(fin, "axialoffset", 0.0, method="bottom")
        _el(fin, "position", 0.0, type="bottom")
        _material(fin, FIN_RHO)
        _el(fin, "thickness", 0.003)
        _el(fin, "crosssection", "rounded")
        _el(fin, "cant", 0.5)
        _el(fin, "rootchord", 0.15)
        _el(fin, "tipchord", 0.075)
        _el(fin, "sweeplength", 0.075)
        _el(fin, "height", 0.15)
        if si == stages - 1:
            inner = _el(ts, "innertube")
            _el(inner, "name", "Motor mount")
            _el(inner, "axialoffset", 0.0, method="bottom")
            _material(inner, 0.0)  # massless: the hand sums below stay simple
            _el(inner, "length", 0.7)
            _el(inner, "outerradius", 0.0725)
            _el(inner, "thickness", 0.001)
            mm = _el(inner, "motormount")
            _el(mm, "overhang", 0.0)
            for cid, des in (("cfg-b", "K550W"), ("cfg-a", "RH600")) if motor else ():
                m = _el(mm, "motor", configid=cid)
                _el(m, "manufacturer", "rockethil")
                _el(m, "designation", des)
                _el(m, "diameter", 0.145)
                _el(m, "length", 0.7)
            mass = _el(ts, "masscomponent")
            _el(mass, "name", "Avionics")
            _el(mass, "axialoffset", 0.2, method="top")
            _el(mass, "packedlength", 0.1)
            _el(mass, "packedradius", 0.05)
            _el(mass, "mass", 2.0)
            if override:
                for k, v in override.items():
                    _el(mass, k, v)
            chute = _el(ts, "parachute")
            _el(chute, "name", "Main")
            _el(chute, "axialoffset", 0.4, method="top")
            _el(chute, "packedlength", 0.1)
            _el(chute, "packedradius", 0.05)
            _el(chute, "cd", 1.5)
            _material(chute, 0.05, "surface")
            _el(chute, "deployevent", "apogee")
            _el(chute, "deploydelay", 1.0)
            _el(chute, "diameter", 2.0)
            _el(chute, "linecount", 8)
            _el(chute, "linelength", 2.0)
            _material(chute, 0.002, "line", "linematerial")
            if second_chute:
                c2 = _el(ts, "parachute")
                _el(c2, "name", "Drogue")
                _el(c2, "diameter", 0.5)
                _el(c2, "deployevent", "altitude")
                _el(c2, "deployaltitude", 300)
        if mid_transition:
            tr = _el(ss, "transition")
            _el(tr, "name", "Step")
            _el(tr, "length", 0.1)
            _el(tr, "shape", "conical")
            _el(tr, "foreradius", R)
            _el(tr, "aftradius", 0.06)
            t2 = _el(ss, "bodytube")
            _el(t2, "name", "Aft tube")
            _el(t2, "length", 0.3)
            _el(t2, "radius", 0.06)
        if tail:
            tr = _el(ss, "transition")
            _el(tr, "name", "Boat tail")
            _el(tr, "finish", "smooth")
            _material(tr, 0.0)
            _el(tr, "length", 0.2)
            _el(tr, "shape", "conical")
            _el(tr, "foreradius", "auto")
            _el(tr, "aftradius", 0.05)
    if sim:
        s = _el(_el(root, "simulations"), "simulation")
        _el(s, "name", "Windy")
        c = _el(s, "conditions")
        for k, v in (("configid", "cfg-a"), ("launchrodlength", 6.0), ("launchrodangle", 5.0), ("launchroddirection", 90.0),
                     ("windaverage", 4.0), ("winddirection", math.pi / 2), ("launchaltitude", 120.0),
                     ("launchlatitude", 41.1), ("launchlongitude", 29.0)):
            _el(c, k, v)
    return ET.tostring(root, encoding="utf-8", xml_declaration=True)


def write_ork(path: Path, zipped: bool = True, **kw) -> Path:
    data = design_xml(**kw)
    if zipped:
        with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("rocket.ork", data)
    else:
        path.write_bytes(data)
    return path


def _tube_hand(length):
    ri = R - TUBE_T
    m = TUBE_RHO * math.pi * (R * R - ri * ri) * length
    return m, m * (R * R + ri * ri) / 2, m * ((R * R + ri * ri) / 4 + length * length / 12)


def _fins_hand():
    area = (0.15 + 0.075) / 2 * 0.15
    m = FIN_RHO * area * 0.003 * 4
    # centroid of the planform from the root leading edge: trapezoid LE (0,0), (0.15,0), (0.15,0.15), (0.075,0.15)
    xc = (0.15 ** 2 + 0.15 * 0.075 + 0.075 ** 2 + 0.075 * (0.15 + 2 * 0.075)) / (3 * 0.225)
    return m, 2.85 + xc


def test_geometry_and_launch_map_from_zip_and_plain_xml(tmp_path):
    for zipped in (True, False):
        d = read_design(write_ork(tmp_path / f"r{zipped}.ork", zipped=zipped))
        assert d.length_m == pytest.approx(3.0)
        assert d.diameter_m == pytest.approx(0.15)
        assert d.nose == {"shape": "tangent_ogive", "length_m": 0.6}
        assert d.tail is None
        (f,) = d.fins
        # fins placed by method="bottom" on the 0.6..3.0 m tube: root leading edge 3.0 - 0.15
        assert f["position_m"] == pytest.approx(2.85)
        assert (f["count"], f["root_chord_m"], f["tip_chord_m"], f["span_m"], f["sweep_m"]) == (4, 0.15, 0.075, 0.15, 0.075)
        assert f["cant_deg"] == 0.5 and f["profile"] == "rounded"
        assert d.roughness_m == pytest.approx(20e-6)  # "smooth" paint
        assert d.motor["designation"] == "RH600"  # the default configuration's, not cfg-b's K550W
        assert d.motor["aft_m"] == pytest.approx(3.0)
        assert d.launch["rail_length_m"] == 6.0 and d.launch["elevation_deg"] == pytest.approx(85.0)
        assert d.launch["azimuth_deg"] == 90.0 and d.launch["alt_m"] == 120.0
        # OpenRocket: direction pi/2 is an east wind (from the east): the air moves west
        assert d.wind_ned_mps == pytest.approx((0.0, -4.0, 0.0), abs=1e-9)
        assert d.recovery["cd"] == 1.5 and d.recovery["delay_s"] == 1.0


def test_dry_mass_cg_and_inertia_against_hand_sums(tmp_path):
    d = read_design(write_ork(tmp_path / "r.ork"))
    mt, ixx_t, iyy_t = _tube_hand(2.4)
    mf, xf = _fins_hand()
    chute = 0.05 * math.pi * 2.0 ** 2 / 4 + 8 * 2.0 * 0.002
    # the nose: a 3 mm shell of the tangent ogive, by its own numerical integral (checked against a cone below)
    nose = next(c for c in d.components if c[0] == "nosecone")
    parts = [(mt, 0.6 + 1.2), (mf, xf), (2.0, 0.6 + 0.2 + 0.05), (chute, 0.6 + 0.4 + 0.05), (nose[2], nose[3])]
    m = sum(p[0] for p in parts)
    x = sum(p[0] * p[1] for p in parts) / m
    assert d.dry.mass == pytest.approx(m, rel=1e-9)
    assert d.dry.x == pytest.approx(x, rel=1e-9)
    # the tube dominates the pitch inertia: hand value of the tube alone about the dry CG is a lower bound,
    # and all parts as point masses plus the tube's own inertia agree within the small parts' own inertia
    iyy_hand = iyy_t + sum(p[0] * (p[1] - x) ** 2 for p in parts)
    assert iyy_hand < d.dry.iyy < iyy_hand * 1.02
    assert d.dry.ixx > ixx_t
    # a 3 mm ogive shell of 1250 kg/m^3: between the conical shell of the same length and the cylinder
    cone_area = math.pi * R * math.hypot(0.6, R)
    assert 1250 * 0.003 * cone_area * 0.9 < nose[2] < 1250 * 0.003 * 2 * math.pi * R * 0.6
    # a conical shell has its CG at 2/3 L = 0.4 m; the ogive is fuller forward, so its shell CG lies ahead
    assert 0.3 < nose[3] < 0.4


def test_mass_and_cg_overrides(tmp_path):
    base = read_design(write_ork(tmp_path / "a.ork"))
    d = read_design(write_ork(tmp_path / "b.ork", override={"overridemass": 5.0, "overridesubcomponentsmass": "false",
                                                            "overridecg": 0.0, "overridesubcomponentscg": "false"}))
    assert d.dry.mass == pytest.approx(base.dry.mass + 3.0)
    # the 5 kg now sits at the component's top (0.6 + 0.2 = 0.8 m) instead of its middle (0.85 m)
    moment = base.dry.mass * base.dry.x + 3.0 * 0.85 - 5.0 * 0.05
    assert d.dry.x == pytest.approx(moment / d.dry.mass, rel=1e-9)


def test_boat_tail_maps_to_geometry_tail(tmp_path):
    d = read_design(write_ork(tmp_path / "t.ork", tail=True))
    assert d.length_m == pytest.approx(3.0)
    assert d.tail == pytest.approx({"length_m": 0.2, "aft_diameter_m": 0.1, "position_m": 2.8})
    # fins on the 2.2 m tube that ends at 2.8 m
    assert d.fins[0]["position_m"] == pytest.approx(2.65)


@pytest.mark.parametrize("kw, words", [
    (dict(fins_kind="ellipticalfinset"), ["ellipticalfinset 'Fins'", "trapezoidal"]),
    (dict(stages=2), ["stage 'Stage 1'", "2 stages"]),
    (dict(mid_transition=True), ["transition 'Step'", "diameter change"]),
    (dict(nose_shape=("ogive", 0.5)), ["nosecone 'Nose'", "'ogive'", "0.5"]),
])
def test_unmappable_components_name_themselves(tmp_path, kw, words):
    with pytest.raises(UserError) as exc:
        read_design(write_ork(tmp_path / "x.ork", **kw))
    msg = str(exc.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg


def test_nose_shapes_map(tmp_path):
    for (shape, k), want in ((("haack", 0.0), "von_karman"), (("conical", 0.0), "conical"),
                             (("ellipsoid", 0.0), "elliptical"), (("haack", 1 / 3), "lv_haack")):
        d = read_design(write_ork(tmp_path / f"{shape}{k}.ork", nose_shape=(shape, k)))
        assert d.nose["shape"] == want


def test_cli_writes_a_loadable_config(tmp_path, cli):
    ork = write_ork(tmp_path / "r.ork", second_chute=True)
    out = tmp_path / "rocket.toml"
    # a design with a motor needs its thrust curve
    r = cli("import", str(ork), "--out", str(out))
    assert r.returncode == 2 and "RH600" in r.stderr and "--motor" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()
    r = cli("import", str(ork), "--out", str(out), "--motor", str(ENG))
    assert r.returncode == 0, r.stderr
    assert "Drogue" in r.stdout  # the second parachute is reported, not flown
    cfg = tomllib.loads(out.read_text())
    d = read_design(ork)
    # vehicle masses: structure + the .eng header's 24 kg motor (18 kg propellant)
    assert cfg["vehicle"]["mass_initial_kg"] == pytest.approx(d.dry.mass + 24.0, rel=1e-5)
    assert cfg["vehicle"]["mass_final_kg"] == pytest.approx(d.dry.mass + 6.0, rel=1e-5)
    assert cfg["motor"]["kind"] == "eng" and Path(cfg["motor"]["eng_file"]).name == ENG.name
    assert cfg["motor"]["propellant_cg_from_nose_m"] == pytest.approx(2.65)
    assert cfg["geometry"]["nose"]["shape"] == "tangent_ogive"
    assert cfg["geometry"]["fins"][0]["position_m"] == pytest.approx(2.85)
    assert cfg["recovery"]["drag_area_m2"] == pytest.approx(1.5 * math.pi)
    assert cfg["launch"]["elevation_deg"] == pytest.approx(85.0)
    # an existing output is kept unless --force
    r = cli("import", str(ork), "--out", str(out), "--motor", str(ENG))
    assert r.returncode == 2 and "--force" in r.stderr


def test_bad_files_give_one_line_errors(tmp_path, cli):
    bad = tmp_path / "bad.ork"
    bad.write_bytes(b"PK\x03\x04 not a zip")
    r = cli("import", str(bad), "--out", str(tmp_path / "o.toml"))
    assert r.returncode == 2 and "zip" in r.stderr and "Traceback" not in r.stderr
    bad.write_text("<notopenrocket/>")
    r = cli("import", str(bad), "--out", str(tmp_path / "o.toml"))
    assert r.returncode == 2 and "<openrocket>" in r.stderr
    r = cli("import", str(tmp_path / "missing.ork"), "--out", str(tmp_path / "o.toml"))
    assert r.returncode == 2 and "no such file" in r.stderr


TEST_ENG = """; a test motor: 900 N for 3 s
T900 145 700 0 1.2 2.0 rockethil
0.05 900.0
2.95 900.0
3.0 0.0
"""


def test_imported_design_loads_and_flies(tmp_path):
    """The written configuration loads through the simulator's own reader ([geometry]-derived aerodynamics)
    and flies: rail exit, a stable boost (small angle of attack after the rail) and an apogee."""
    import numpy as np

    from rockethil.config import load_config
    from sim.config import load_sim_config
    from sim.simulation import simulate

    ork = write_ork(tmp_path / "r.ork", tail=True)
    eng = tmp_path / "t900.eng"
    eng.write_text(TEST_ENG)
    from rockethil.cli import main

    out = tmp_path / "rocket.toml"
    assert main(["import", str(ork), "--out", str(out), "--motor", str(eng)]) == 0
    cfg = load_sim_config(load_config(out))
    assert cfg.geometry is not None and "cm_q" in cfg.aero.derived
    tr = simulate(cfg, 10.0)
    assert tr.event_time("rail_exit") is not None and tr.event_time("apogee") is not None
    boost = (tr.t_s > tr.event_time("rail_exit") + 0.5) & (tr.t_s < 3.0)
    assert np.degrees(np.abs(tr.alpha_rad[boost])).max() < 10.0
    assert tr.alt_m.max() - cfg.launch.alt_m > 50.0
