"""The Rerun recording a person reads: entity paths, series names and styles, the stored layout, PX4's
source added after a flight -- all read back from real .rrd files with `rerun.chunk.RrdReader`.

The sink is fed a synthetic flight through its hooks (the estimator's own outputs are checked in
test_replay / test_feed_many); the assertions are about what the viewer will show: every legend entry of
a view names one line (or the two bounds of one axis), bounds share their axis' colour, the plots show the
whole recording, and the final layout has the phase tabs and a camera that sees the whole trajectory.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from estimator import rerun_log as RL
from estimator import state as S
from estimator.fusion import Innovation

ROOT = Path(__file__).resolve().parents[2]


class _Frame:
    """The launch frame's one method the sink uses (GPS fixes to n0): lat/lon/alt taken as metres."""

    def geodetic_to_n0(self, lat, lon, alt):
        return np.array([lat, lon, -alt])


class _Fix:
    def __init__(self, t_us, p):
        self.t_us, self.fix_type = t_us, 3
        self.lat_deg, self.lon_deg, self.alt_m = p[0], p[1], -p[2]
        self.v_ned_mps = (1.0, 0.0, -2.0)


def _flight(t_s):
    """A synthetic ballistic flight: (p n0 (n,3), v (n,3)); lift-off at 5 s, apogee near 35 s."""
    tf = np.clip(t_s - 5.0, 0.0, None)
    up = np.where(tf > 0, 300.0 * tf - 0.5 * 9.81 * tf ** 2, 0.0)
    vz = np.where(tf > 0, 300.0 - 9.81 * tf, 0.0)
    p = np.stack([20.0 * tf, 5.0 * tf, -np.maximum(up, 0.0)], axis=1)
    v = np.stack([np.where(tf > 0, 20.0, 0.0), np.where(tf > 0, 5.0, 0.0), -vz], axis=1)
    return p, v


def _write(path: Path, duration_s: float = 70.0) -> RL.RerunSink:
    sink = RL.RerunSink(str(path))
    sink.initialised(_Frame(), 0)
    t_us = np.arange(0, int(duration_s * 1e6), 10_000, dtype=np.int64)  # estimates at 100 Hz
    p, v = _flight(t_us * 1e-6)
    x = np.zeros((len(t_us), S.NX))
    x[:, S.XQ] = 1.0
    x[:, S.XP:S.XP + 3] = p + 0.3
    x[:, S.XV:S.XV + 3] = v + 0.05
    n = len(t_us)
    g = np.tile([0.01, -0.02, 0.03], (n, 1))
    a = np.tile([0.0, 0.0, -9.81], (n, 1))
    mag = np.tile([20.0, 1.0, 40.0], (n, 1))
    for i0 in range(0, n, 500):  # in blocks, as the batched path hands them
        sl = slice(i0, i0 + 500)
        sink.raw_imu_block(t_us[sl], g[sl], a[sl], mag[sl], np.ones(len(t_us[sl]), bool), np.full(len(t_us[sl]), 9e4),
                           np.ones(len(t_us[sl]), bool))
        sink.estimate_block(t_us[sl], x[sl], np.zeros((len(t_us[sl]), S.NE, S.NE)))
        for j in range(i0, min(i0 + 500, n), 4):  # truth at 25 Hz
            rec = {"err_pos_ned_m": np.array([0.3, 0.3, 0.3]), "sig_pos_ned_m": np.array([0.5, 0.6, 0.7]),
                   "err_vel_ned_mps": np.array([0.05, 0.05, 0.05]), "sig_vel_ned_mps": np.array([0.1, 0.1, 0.2]),
                   "err_att_ned_rad": np.array([0.001, 0.002, 0.01]), "sig_att_ned_rad": np.array([0.002, 0.002, 0.02]),
                   "nees": 8.0, "flying": t_us[j] > 5e6}
            sink.truth(int(t_us[j]), p[j], v[j], (1.0, 0.0, 0.0, 0.0), None, rec)
        for j in range(i0, min(i0 + 500, n), 10):  # GPS at 10 Hz, baro innovations
            sink.raw_gps(_Fix(int(t_us[j]), p[j]))
            sink.innovations([Innovation("gps_pos", int(t_us[j]), p[j], np.array([0.1, -0.1, 0.2]),
                                         np.array([1.0, 1.0, 4.0]), 1.0, 0.2, True),
                              Innovation("gps_vel", int(t_us[j]), v[j], np.array([0.01, 0.0, 0.02]),
                                         np.array([0.01, 0.01, 0.04]), 1.0, 0.1, True)])
            sink.innovations([Innovation("baro", int(t_us[j]), np.array([1.0]), np.array([0.5]), np.array([0.25]),
                                         1.0, 1.5, False)])
    sink.close()
    return sink


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("rrd") / "flight.rrd"
    _write(path)
    return path


def _series(path: Path) -> dict[str, dict]:
    """{entity: {"names", "colors", "widths"}} of the static SeriesLines in a recording."""
    from rerun.chunk import RrdReader

    out: dict[str, dict] = {}
    for ch in RrdReader(str(path)).stream().filter(is_static=True).to_chunks():
        rb = ch.to_record_batch()
        cols = {n.rsplit(":", 1)[-1]: n for n in rb.schema.names if n.startswith("SeriesLines:")}
        if "names" not in cols:
            continue
        out[ch.entity_path] = {k: rb.column(c).to_pylist()[-1] for k, c in cols.items()}
    return out


def _scalars(path: Path, entity: str) -> tuple[np.ndarray, np.ndarray]:
    """(sim_time ns (n,), values (n, k)) of a Scalars entity, in time order."""
    from rerun.chunk import RrdReader

    ts, vs = [], []
    for ch in RrdReader(str(path)).stream().filter(is_static=False).to_chunks():
        if ch.entity_path != entity:
            continue
        rb = ch.to_record_batch()
        ts.append(rb.column("sim_time").cast("int64").to_numpy())
        vs += rb.column([n for n in rb.schema.names if n.endswith("scalars")][0]).to_pylist()
    t = np.concatenate(ts)
    order = np.argsort(t, kind="stable")
    return t[order], np.array(vs, dtype=float)[order]


def _temporal(path: Path) -> dict[str, int]:
    from rerun.chunk import RrdReader

    rows: dict[str, int] = defaultdict(int)
    for ch in RrdReader(str(path)).stream().filter(is_static=False).to_chunks():
        rows[ch.entity_path] += ch.num_rows
    return dict(rows)


def _blueprints(path: Path) -> list[dict]:
    """Each stored layout (in order of writing) as {"views": {name: {origin, query, class, view_range}},
    "tabs": [tab names], "active": tab name, "eye": (position, target) or None}."""
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    out = []
    for st in reader.blueprints():
        ents: dict[str, dict] = defaultdict(dict)
        seqs: dict[tuple, int] = {}
        for ch in reader.stream(store=st).to_chunks():
            rb = ch.to_record_batch()
            # several layouts in one store (sent one after another, on the "blueprint" sequence): the latest wins
            seq = rb.column("blueprint").to_pylist() if "blueprint" in rb.schema.names else [-1] * rb.num_rows
            for n in rb.schema.names:
                if ":" not in n:
                    continue
                vals = rb.column(n).to_pylist()
                for sq, val in zip(seq, vals):
                    key = (ch.entity_path, n)
                    if val is not None and (sq if sq is not None else -1) >= seqs.get(key, -2):
                        seqs[key] = sq if sq is not None else -1
                        ents[ch.entity_path][n] = val
        views, names = {}, {}
        for e, comps in ents.items():
            if e.count("/") == 2 and e.startswith("/view/"):
                vid = e[len("/view/"):]
                name = (comps.get("ViewBlueprint:display_name") or [None])[0]
                names[vid] = name
                views[vid] = {"name": name, "class": comps["ViewBlueprint:class_identifier"][0],
                               "origin": comps["ViewBlueprint:space_origin"][0],
                               "query": ents.get(e + "/ViewContents", {}).get("ViewContents:query"),
                               "view_range": (ents.get(e + "/TimeAxis", {}).get("TimeAxis:view_range") or [None])[0],
                               "eye": ents.get(e + "/EyeControls3D", {})}
        root = None
        for e, comps in ents.items():
            if e == "/viewport":
                root = bytes(comps["ViewportBlueprint:root_container"][0]).hex()
        tabs, active = [], None
        for e, comps in ents.items():
            if e.startswith("/container/") and comps.get("ContainerBlueprint:active_tab"):
                cid = e[len("/container/"):].replace("-", "")
                if root and cid != root:
                    continue
                tabs = [c for c in comps["ContainerBlueprint:contents"]]
                active = comps["ContainerBlueprint:active_tab"][0]
        tab_names = []
        for c in tabs:
            if c.startswith("container/"):
                tab_names.append((ents["/" + c].get("ContainerBlueprint:display_name") or [None])[0])
            else:
                tab_names.append(names.get(c[len("view/"):]))
        out.append({"views": views, "tabs": tab_names, "active": active})
    return out


def test_every_legend_entry_names_one_line_of_one_source(recording):
    series = _series(recording)
    for q in RL.QUANTITIES:
        for src in (RL.TRUTH, RL.ESTIMATE):
            assert series["/" + RL.state_path(q, src)]["names"] == RL.state_names(q, src)
        assert series["/" + RL.error_path(q, RL.ESTIMATE)]["names"] == RL.error_names(q, RL.ESTIMATE)
    assert series["/position/truth"]["names"] == ["truth N", "truth E", "truth D"]
    assert series["/position/estimate"]["names"] == ["estimate N", "estimate E", "estimate D"]
    assert series["/error/attitude/estimate"]["names"] == ["estimate error about N", "estimate error about E",
                                                          "estimate error about D"]
    # within the views' contents (a view shows an entity's subtree), a name is one line, or the two bounds of
    # one axis (same name, same colour: one legend entry)
    prefixes = ["/position/", "/velocity/", "/attitude/", "/error/position/", "/error/velocity/", "/error/attitude/",
                "/nees/", "/test_ratio/"] + [f"/innovation/{s}" for s in ("gps_pos", "gps_vel", "baro")] + list(
        "/" + k for k in RL.RAW)
    for pre in prefixes:
        seen: dict[str, tuple] = {}
        for ent, s in series.items():
            if not ent.startswith(pre):
                continue
            for i, name in enumerate(s["names"]):
                col = s["colors"][i] if s.get("colors") else None
                key = (ent, col)
                if name in seen:
                    assert seen[name][0] == ent and seen[name][1] == col, (pre, name, seen[name], key)
                    assert "±3σ" in name or "band" in name, (pre, name)
                seen[name] = key
        assert seen, pre


def test_axis_colours_are_fixed_and_bounds_are_lighter_shades_of_them(recording):
    series = _series(recording)
    est = series["/error/position/estimate"]
    bounds = series["/error/position/estimate/3sigma"]
    assert bounds["names"] == ["estimate ±3σ N", "estimate ±3σ N", "estimate ±3σ E", "estimate ±3σ E",
                               "estimate ±3σ D", "estimate ±3σ D"]
    argb = lambda c: ((c >> 24) & 255, (c >> 16) & 255, (c >> 8) & 255)  # noqa: E731 (rerun's packed RGBA)
    for i in range(3):
        line, b = np.array(argb(est["colors"][i])), np.array(argb(bounds["colors"][2 * i]))
        assert bounds["colors"][2 * i] == bounds["colors"][2 * i + 1]
        assert np.argmax(line) == np.argmax(b) == [0, 1, 2][i]  # N red, E green, D blue
        assert b.sum() > line.sum()  # lighter
        assert bounds["widths"][2 * i] < est["widths"][i]
    truth, estimate = series["/position/truth"], series["/position/estimate"]
    assert truth["widths"][0] > estimate["widths"][0]  # truth wide and light under the estimate
    assert np.array(argb(truth["colors"][0])).sum() > np.array(argb(estimate["colors"][0])).sum()


def test_entities_have_data_and_the_reference_lines_span_the_recording(recording):
    rows = _temporal(recording)
    for ent in ["/position/truth", "/position/estimate", "/velocity/estimate", "/attitude/truth",
                "/error/position/estimate", "/error/position/estimate/3sigma", "/error/attitude/estimate/3sigma",
                "/nees/estimate", "/nees/expected", "/nees/chi2_95", "/test_ratio/baro", "/test_ratio/gate",
                "/innovation/gps_pos", "/innovation/gps_pos/3sigma", "/innovation/baro/3sigma", "/raw/accel",
                "/raw/gyro", "/raw/mag", "/raw/baro_pa", "/raw/gps_pos", "/raw/gps_vel", "/world/estimate/rocket",
                "/world/truth/rocket", "/world/estimate/path", "/world/truth/path"]:
        assert rows.get(ent, 0) > 0, ent
    assert rows["/error/position/estimate"] == 70 * 25
    # the reference lines run from the first to the last row of their data, at their constant values
    t_truth, _ = _scalars(recording, "/error/position/estimate")
    t_ref, v_ref = _scalars(recording, "/nees/expected")
    assert t_ref[0] == t_truth[0] and t_ref[-1] == t_truth[-1] and np.all(v_ref == 9.0)
    t_band, v_band = _scalars(recording, "/nees/chi2_95")
    assert np.allclose(v_band, [2.700, 19.023], atol=1e-3) and len(t_band) == len(t_ref)
    t_tr, _ = _scalars(recording, "/test_ratio/baro")
    t_gate, v_gate = _scalars(recording, "/test_ratio/gate")
    assert t_gate[0] == t_tr[0] and t_gate[-1] == t_tr[-1] and np.all(v_gate == 1.0)


def test_the_final_layout_shows_the_whole_flight_with_phase_tabs_and_px4(recording):
    bps = _blueprints(recording)
    assert bps, "no layout stored"
    last = max(bps, key=lambda b: len(b["tabs"]))  # the final layout (the file also holds the first one)
    assert last["tabs"][:4] == ["flight", "errors", "sensors", "innovations"]
    assert last["tabs"][4:] == ["lift-off", "ascent", "apogee", "descent"]
    ts = {n: x for n, x in last["views"].items() if x["class"] == "TimeSeries"}
    whole = [x for x in ts.values() if x["view_range"] == {"start": None, "end": None}]
    assert len(whole) == 3 + 5 + 6 + 6  # every plot of the first four tabs: the whole recording
    spans = sorted(tuple(x["view_range"].values()) for x in ts.values() if x not in whole)
    assert len(spans) == 4 * 6 and all(a < b for a, b in spans)  # the phase tabs: their own spans
    # the views take every source's subtree: PX4's entities show as soon as they are there
    assert any(x["query"] == ["/position/**"] for x in ts.values())
    assert any(x["query"] == ["/error/attitude/**"] for x in ts.values())
    layout = RL.read_layout_property(recording)
    ph = layout["phases"]
    assert abs(ph["lift-off"][0] - 3.0) < 0.5 and abs(ph["ascent"][1] - (5.0 + 300 / 9.81)) < 0.5
    pos, target = (np.array(e) for e in layout["eye"])
    p, _ = _flight(np.arange(0, 70, 0.1))
    d = np.linalg.norm(pos - target)
    # every point of the trajectory within 30 deg of the line of sight: the whole arc in the frame
    rays = p - pos
    cosang = rays @ (target - pos) / (np.linalg.norm(rays, axis=1) * d)
    assert np.degrees(np.arccos(np.clip(cosang, -1, 1))).max() < 30.0


def test_px4_source_is_added_to_a_finished_recording(tmp_path):
    path = tmp_path / "flight.rrd"
    _write(path, duration_s=12.0)
    before = _temporal(path)
    t = np.arange(0, 12_000_000, 20_000, dtype=np.int64)
    n = len(t)
    p, v = _flight(t * 1e-6)
    q = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    RL.append_source(path, RL.PX4, t, p_n0_m=p, v_ned_mps=v, q_body_to_ned=q,
                     err_pos_ned_m=np.full((n, 3), 0.5), err_vel_ned_mps=np.full((n, 3), 0.1),
                     err_att_ned_rad=np.full((n, 3), 0.01), sig_pos_ned_m=np.ones((n, 3)))
    after = _temporal(path)
    assert {k: after[k] for k in before} == before  # the estimator's recording kept as it was
    for q_ in RL.QUANTITIES:
        assert after["/" + RL.state_path(q_, RL.PX4)] == n
        assert after["/" + RL.error_path(q_, RL.PX4)] == n
    assert after["/error/position/px4/3sigma"] == n and "/error/velocity/px4/3sigma" not in after
    assert after["/world/px4/rocket"] == n and after["/world/px4/path"] >= 12
    series = _series(path)
    assert series["/position/px4"]["names"] == ["px4 N", "px4 E", "px4 D"]
    assert series["/error/position/px4"]["names"] == ["px4 error N", "px4 error E", "px4 error D"]
    from rerun.chunk import RrdReader

    r = RrdReader(str(path))
    assert len(r.recordings()) == 1  # merged into the same recording, not a second one
    # the layouts kept: the final one has the phases this flight has had (still climbing at its end)
    assert max((b["tabs"] for b in _blueprints(path)), key=len) == ["flight", "errors", "sensors", "innovations",
                                                                     "lift-off", "ascent"]


def test_append_source_refuses_a_file_that_is_not_a_recording(tmp_path):
    bad = tmp_path / "x.rrd"
    bad.write_bytes(b"not a recording")
    with pytest.raises(OSError, match="not a Rerun recording"):
        RL.append_source(bad, RL.PX4, np.array([0]), p_n0_m=np.zeros((1, 3)))


def test_render_tool_refuses_bad_arguments(tmp_path, recording):
    tool = [sys.executable, str(ROOT / "tools" / "render_rrd.py")]
    r = subprocess.run(tool + [str(tmp_path / "none.rrd"), "--out", str(tmp_path)], capture_output=True, text=True)
    assert r.returncode == 2 and "no such recording" in r.stderr and "Traceback" not in r.stderr
    r = subprocess.run(tool + [str(recording), "--out", str(tmp_path), "--tabs", "nope"], capture_output=True,
                       text=True)
    assert r.returncode == 2 and "no tab 'nope'" in r.stderr and "lift-off" in r.stderr


def test_render_tool_skips_with_a_reason_when_the_display_tools_are_missing(tmp_path, recording):
    import os

    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    env["PATH"] = str(Path(sys.executable).parent)  # no Xvfb, ImageMagick or xdotool on this PATH
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "render_rrd.py"), str(recording), "--out",
                        str(tmp_path / "png")], capture_output=True, text=True, env=env)
    assert r.returncode == 77 and "render_rrd: skipped:" in r.stderr and "apt-get install" in r.stderr, r.stderr
    assert not (tmp_path / "png").exists() or not list((tmp_path / "png").iterdir())


def _can_render() -> bool:
    import glob
    import shutil

    return all(shutil.which(t) for t in ("Xvfb", "import", "compare", "convert")) and bool(
        glob.glob("/usr/share/vulkan/icd.d/*.json"))


@pytest.mark.slow
@pytest.mark.skipif(not _can_render(), reason="needs Xvfb, ImageMagick and a Vulkan driver")
def test_render_tool_draws_a_tab_in_the_real_viewer(tmp_path, recording):
    import os

    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}  # its own Xvfb
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "render_rrd.py"), str(recording), "--out",
                        str(tmp_path), "--tabs", "errors", "--size", "1200x800"], capture_output=True, text=True,
                       env=env, timeout=1200)
    assert r.returncode == 0, r.stderr
    png = tmp_path / "errors.png"
    out = subprocess.run(["identify", "-format", "%w %h %k", str(png)], capture_output=True, text=True).stdout.split()
    assert out[:2] == ["1200", "800"] and int(out[2]) > 50  # the viewer's picture, not a blank frame
