"""The simulator as a whole: stepping equals the offline path, events and phases, the thesis
rocket's flight, rail exit against an independent integration, motor files, parachute, the CLI."""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from rockethil.config import load_config
from sim.config import load_sim_config, read_eng
from sim.io import CSV_COLUMNS
from sim.simulation import Simulation, simulate
from sim.truth import FlightPhase, Trajectory

REPO = Path(__file__).resolve().parents[2]
G0 = 9.80665


def thesis(tmp_path=None, text: str = "", name: str = "cfg.toml"):
    if not text:
        return load_sim_config(load_config(None))
    path = tmp_path / name
    path.write_text('base = "thesis"\n' + text)
    return load_sim_config(load_config(path))


@pytest.fixture(scope="module")
def thesis_flight() -> Trajectory:
    return simulate(load_sim_config(load_config(None)))


@pytest.mark.parametrize("text, n_rows, last_event", [
    ("[simulation]\nt_end_s = 36.0\n", 36001, "end"),  # wait, ignition, rail exit, fin manoeuvre
    ("", None, "impact"),  # the whole default flight: burnout, apogee, impact (some 133,000 ticks)
    ("[recovery]\nenabled = true\n[simulation]\nt_end_s = 150.0\n", 150001, "end"),  # parachute
], ids=["36s", "to-impact", "parachute"])
def test_step_equals_simulate_bit_for_bit(tmp_path, text, n_rows, last_event):
    cfg = thesis(tmp_path, text or "[simulation]\n")
    traj = simulate(cfg)
    sim = Simulation(cfg)
    rows = [sim.truth()]
    while not sim.done:
        rows.append(sim.step())
    stepped = Trajectory.from_truths(rows, sim.events, sim.meta)
    assert len(stepped) == len(traj) == (n_rows or len(traj)) > 36000
    assert traj.events[-1].name == last_event
    for name in Trajectory.column_names():
        a, b = getattr(traj, name), getattr(stepped, name)
        assert np.array_equal(a, b), name
    assert [(e.name, e.t_s) for e in traj.events] == [(e.name, e.t_s) for e in sim.events]
    # decimated output is the same rows
    dec = simulate(cfg, rate_hz=50.0)
    idx = sorted(set(range(0, len(traj), 20)) | {len(traj) - 1})  # and the last tick (impact, end)
    assert np.array_equal(dec.t_us, traj.t_us[idx]) and np.array_equal(dec.ned_m, traj.ned_m[idx])


def test_simulate_output_spread_over_buffers_is_the_same(tmp_path, monkeypatch):
    """A run longer than one output buffer (and than one kernel call) continues in further buffers."""
    import sim.simulation as simulation

    cfg = thesis(tmp_path, "[simulation]\nt_end_s = 12.0\n")
    whole = simulate(cfg)
    monkeypatch.setattr(simulation, "_MAX_BUFFER_ROWS", 2500)
    for rate, chunk in ((None, 1000), (None, 3333), (50.0, 700)):
        parts = simulate(cfg, rate_hz=rate, chunk_ticks=chunk)
        every = 1 if rate is None else 20
        assert len(parts) == 12000 // every + 1
        for name in Trajectory.column_names():
            assert np.array_equal(getattr(parts, name), getattr(whole, name)[::every]), (rate, chunk, name)


def test_commanded_fins_equal_schedule(tmp_path):
    # fins commanded by the caller (as the emulator does) give the schedule's trajectory when they
    # carry the same deflection
    cfg = thesis(tmp_path, "[simulation]\nt_end_s = 34.0\n")
    a, b = Simulation(cfg), Simulation(cfg)
    for _ in range(34000):
        ta = a.step()
        t = b.t_us * 1e-6
        cmd = np.array([0.0, 0.4 if 30.0 <= t < 32.5 else 0.0, 0.0])
        tb = b.step(cmd)
    assert np.array_equal(ta.ned_m, tb.ned_m) and np.array_equal(ta.fin_rad, tb.fin_rad)
    assert ta.fin_rad[1] == 0.0


def test_thesis_flight_events_and_phases(thesis_flight):
    tr = thesis_flight
    names = [e.name for e in tr.events]
    assert names == ["ignition", "rail_exit", "burnout", "apogee", "impact"]
    times = [e.t_s for e in tr.events]
    assert times == sorted(times)
    assert tr.event_time("ignition") == 10.0 and tr.event_time("burnout") == 50.0
    assert np.all(np.diff(tr.phase) >= 0)
    assert set(tr.phase.tolist()) == {int(p) for p in FlightPhase}
    # apogee in the thesis's 10-15 km, supersonic, lands near the ground height
    apogee = tr.events[3].detail["alt_m"] - 930.0
    assert 10e3 < apogee < 15e3
    assert abs(tr.alt_m.max() - tr.events[3].detail["alt_m"]) < 0.01
    assert 1.0 < tr.mach.max() < 1.5
    assert tr.phase[-1] == FlightPhase.LANDED and abs(tr.alt_m[-1] - 930.0) < 1.0
    # mass: 33 kg to 15 kg linearly over the burn
    t = tr.t_s
    burning = (t > 10.0) & (t < 50.0)
    assert np.allclose(tr.mass_kg[burning], 33.0 - 18.0 * (t[burning] - 10.0) / 40.0, atol=1e-9)
    assert tr.mass_kg[0] == 33.0 and tr.mass_kg[-1] == 15.0


def test_thesis_rocket_statically_stable_and_manoeuvre_to_the_north(thesis_flight):
    tr = thesis_flight
    assert tr.cg_from_nose_m.max() < 2.39 - 0.15  # at least one calibre of static margin
    # the pitch manoeuvre (t = 30-32.5 s) turns the flight north; nothing commands east
    i30, i40 = np.searchsorted(tr.t_s, [30.0, 40.0])
    assert tr.v_ned_mps[i40, 0] - tr.v_ned_mps[i30, 0] > 10.0
    assert tr.ned_m[-1, 0] > 5000.0
    # the only eastward motion is the Coriolis drift of the rotating Earth (a few % of the north)
    assert abs(tr.ned_m[-1, 1]) < 0.05 * tr.ned_m[-1, 0]
    # damping: the angle of attack excited by the manoeuvre dies out
    win1 = (tr.t_s > 30.0) & (tr.t_s < 33.0)
    win2 = (tr.t_s > 36.0) & (tr.t_s < 40.0)
    assert np.abs(tr.alpha_rad[win2]).max() < 0.1 * np.abs(tr.alpha_rad[win1]).max()


def test_flat_thesis_has_no_east_displacement():
    cfg = load_sim_config(load_config(REPO / "configs" / "thesis_flat.toml"))
    tr = simulate(cfg, rate_hz=100.0)
    assert cfg.environment.earth_model == "flat"
    assert np.abs(tr.ned_m[:, 1]).max() < 1e-9 and tr.ned_m[-1, 0] > 5000.0
    assert np.allclose(tr.g_ned_mps2, [0.0, 0.0, G0])


def test_weathercocks_into_the_wind(tmp_path):
    # wind from the east (air moving west): a stable rocket turns its nose into it, towards the east
    cfg = thesis(tmp_path, "[environment]\nearth_model = 'flat'\nwind_ned_mps = [0.0, -8.0, 0.0]\n"
                           "[launch]\nelevation_deg = 90.0\nlat_deg = 38.6\nlon_deg = 33.6\nalt_m = 930.0\n"
                           "[simulation]\nt_end_s = 25.0\n")
    tr = simulate(cfg)
    i = np.searchsorted(tr.t_s, 20.0)
    nose_ned = np.array([quat_to_x(q) for q in tr.q_body_to_ned[i:i + 1]])[0]
    assert nose_ned[1] > 0.01
    assert tr.v_ned_mps[i, 1] > 0.0  # flies upwind


def quat_to_x(q):
    w, x, y, z = q
    return np.array([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)])


def test_rail_exit_matches_independent_integration(tmp_path):
    # flat Earth, no drag, 80 deg rail: s'' = F/m(t) - g sin(el), m(t) linear
    cfg = thesis(tmp_path, "[aero]\nmach = [0.0]\ncd = 0.0\n[environment]\nearth_model = 'flat'\n"
                           "[launch]\nelevation_deg = 80.0\nlat_deg = 38.6\nlon_deg = 33.6\nalt_m = 930.0\n"
                           "[simulation]\nt_end_s = 14.0\n")
    tr = simulate(cfg)
    g_along = G0 * math.sin(math.radians(80.0))

    def rhs(t, y):
        m = 33.0 - 18.0 * t / 40.0
        return [y[1], 600.0 / m - g_along]

    def leaves(t, y):
        return y[0] - 12.0
    leaves.terminal = True
    sol = solve_ivp(rhs, (0, 10), [0.0, 0.0], events=leaves, rtol=1e-12, atol=1e-12)
    t_exit, v_exit = 10.0 + sol.t_events[0][0], sol.y_events[0][0][1]
    ev = [e for e in tr.events if e.name == "rail_exit"][0]
    assert abs(ev.t_s - t_exit) < 1e-6 and abs(ev.detail["speed_mps"] - v_exit) < 1e-6
    # before ignition it sits still; on the rail it moves only along the rail
    rail = tr.phase == FlightPhase.RAIL
    u = np.array([math.cos(math.radians(80.0)), 0.0, -math.sin(math.radians(80.0))])
    assert np.abs(np.cross(tr.ned_m[rail], u)).max() < 1e-9
    assert np.abs(tr.ned_m[tr.phase == FlightPhase.RAIL_WAIT]).max() == 0.0
    # specific force on the rail: thrust/m along body x plus the rail's normal reaction
    i = np.flatnonzero(rail)[100]
    m = tr.mass_kg[i]
    acc = 600.0 / m - g_along
    assert abs(tr.f_body_mps2[i, 0] - (acc + g_along)) < 1e-9
    assert abs(tr.f_body_mps2[i, 2] + G0 * math.cos(math.radians(80.0))) < 1e-9


def test_eng_motor_file(tmp_path):
    eng = REPO / "rockethil" / "configs" / "motors" / "rh600-40s.eng"
    name, prop, ts, fs = read_eng(eng)
    assert name == "RH600" and prop == 18.0 and ts == [0.0, 0.2, 39.5, 40.0]
    cfg = thesis(tmp_path, f"[motor]\nkind = 'eng'\neng_file = '{eng}'\n[simulation]\nt_end_s = 60.0\n")
    tr = simulate(cfg)
    t = tr.t_s - 10.0
    thrust = tr.extra["thrust_n"]
    assert np.allclose(thrust[(t > 1) & (t < 39)], 600.0)
    assert np.allclose(np.interp(0.1, t, thrust), 300.0, atol=1e-6)
    # mass flow proportional to thrust: burnt fraction = impulse so far / total impulse
    total = 600.0 * (40.0 - 0.35)
    i = np.searchsorted(t, 20.0)
    impulse = 600.0 * 0.1 + 600.0 * (20.0 - 0.2)
    assert abs(tr.mass_kg[i] - (33.0 - 18.0 * impulse / total)) < 1e-9
    assert tr.mass_kg[np.searchsorted(t, 40.0) + 1] == 15.0


def test_parachute_descent(tmp_path):
    cfg = thesis(tmp_path, "[recovery]\nenabled = true\ndrag_area_m2 = 0.5\ndeploy_delay_s = 2.0\n"
                           "[simulation]\nt_end_s = 1200.0\n")
    tr = simulate(cfg, rate_hz=10.0)
    names = [e.name for e in tr.events]
    assert names == ["ignition", "rail_exit", "burnout", "apogee", "parachute", "impact"]
    assert math.isclose(tr.event_time("parachute"), tr.event_time("apogee") + 2.0)
    # terminal descent rate near the ground: m g = rho v^2 CdA / 2
    i = np.flatnonzero(tr.phase == FlightPhase.DESCENT)[-5]
    v_term = math.sqrt(2 * 15.0 * 9.8 / (tr.rho_kgpm3[i] * 0.5))
    assert abs(tr.v_ned_mps[i, 2] - v_term) < 0.03 * v_term


def test_parachute_inflates_over_its_inflation_time(tmp_path):
    """The drag area grows linearly over inflation_s: no step in the load at deployment, the same
    descent once inflated. A parachute run lasts to the ground by default (t_end_s 3600 s)."""
    text = "[recovery]\nenabled = true\ndrag_area_m2 = 2.0\ndeploy_delay_s = 2.0\ninflation_s = {}\n"
    runs = {}
    for infl in (0.0, 2.0):
        cfg = thesis(tmp_path, text.format(infl) + "[simulation]\nt_end_s = 120.0\n", f"c{infl}.toml")
        runs[infl] = simulate(cfg)
    a, b = runs[0.0], runs[2.0]
    t_c = a.event_time("parachute")
    assert t_c == b.event_time("parachute")
    t = a.t_s
    before = t < t_c
    assert np.array_equal(a.f_body_mps2[before], b.f_body_mps2[before])
    f_a, f_b = (np.linalg.norm(x.f_body_mps2, axis=1) for x in (a, b))
    # just after deployment: the full drag area at once, against a twentieth of it
    i = np.searchsorted(t, t_c + 0.1)
    assert f_a[i] > 5.0 * f_b[i]
    # the inflating drag grows about linearly at first (the speed hardly changes in 0.1 s)
    i1, i2 = np.searchsorted(t, t_c + 0.1), np.searchsorted(t, t_c + 0.2)
    assert abs(f_b[i2] / f_b[i1] - 2.0) < 0.2
    assert f_b[t > t_c].max() < f_a[t > t_c].max()  # a softer opening load
    late = t > 110.0  # both inflated long since: the same descent
    assert np.allclose(a.v_ned_mps[late, 2], b.v_ned_mps[late, 2], rtol=0.02)
    full = thesis(tmp_path, text.format(1.0), "full.toml")
    assert full.simulation.t_end_s == 3600.0 and full.recovery.inflation_s == 1.0


def test_mach_tables_are_interpolated(tmp_path):
    """Coefficients given as lists over `aero.mach` are interpolated linearly at the flight's Mach
    number: the drag seen in the coast equals the table's value there."""
    cfg = thesis(tmp_path, "[aero]\nmach = [0.0, 0.5, 0.7, 1.0]\ncd = [0.3, 0.4, 0.9, 0.5]\n"
                           "[environment]\nearth_model = 'flat'\n[simulation]\nt_end_s = 70.0\n")
    tr = simulate(cfg)
    i = np.flatnonzero((tr.t_s > 51.0) & (np.abs(tr.alpha_rad) < 1e-3) & (np.abs(tr.beta_rad) < 1e-3))
    assert i.size > 1000 and tr.mach[i].min() < 0.5 < 0.7 < tr.mach[i].max()  # coast, Mach 0.9 -> 0.3
    # coast along the body axis: the specific force is the drag alone, -qbar S Cd / m along body x
    area = cfg.aero.reference_area_m2
    cd_seen = -tr.f_body_mps2[i, 0] * tr.mass_kg[i] / (tr.qbar_pa[i] * area)
    cd_table = np.interp(tr.mach[i], [0.0, 0.5, 0.7, 1.0], [0.3, 0.4, 0.9, 0.5])
    assert np.abs(cd_seen - cd_table).max() < 1e-3 * cd_table.max()
    assert np.ptp(cd_table) > 0.3  # the flight crosses several table points


def test_cli_writes_csv_and_summary(tmp_path):
    out = tmp_path / "flight.csv"
    res = subprocess.run([sys.executable, "-m", "rockethil.cli", "simulate", "--out", str(out), "--rate", "10"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    for word in ("rail exit", "burnout", "apogee", "maximum speed", "Mach", "impact"):
        assert word in res.stdout
    header = out.read_text().splitlines()[0].split(",")
    assert header == list(CSV_COLUMNS)
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert np.allclose(np.diff(data[:, 0])[:-1], 0.1)
    col = {n: i for i, n in enumerate(header)}
    assert data[:, col["alt_m"]].max() > 10e3 and data[0, col["mass_kg"]] == 33.0
    assert abs(data[0, col["pitch_deg"]] - 89.0) < 1e-9 and abs(data[0, col["ax_mps2"]] - 9.797) < 0.01


def test_truth_contract_and_meta():
    sim = Simulation(load_sim_config(load_config(None)))
    assert sim.dt_us == 1000 and sim.t_us == 0 and not sim.done and sim.events == []
    for key in ("launch_lat_deg", "launch_lon_deg", "launch_alt_m", "earth_model", "date", "dt_us"):
        assert key in sim.meta
    assert sim.meta["earth_model"] == "wgs84" and sim.meta["date"] == "2026-08-25"
    tr = sim.step()
    assert sim.t_us == 1000 and tr.t_us == 1000 and isinstance(tr.t_us, int) and isinstance(tr.phase, int)
    assert tr.q_body_to_ned.shape == (4,) and tr.r_ecef_m.shape == (3,) and isinstance(tr.mass_kg, float)
    # a returned Truth is a snapshot: stepping on does not change it
    before = tr.ned_m.copy()
    for _ in range(20000):
        sim.step()
    assert np.array_equal(tr.ned_m, before) and sim.truth().t_us == 20001000
    assert [e.name for e in sim.events] == ["ignition", "rail_exit"]


def test_omega_dot_is_the_derivative_of_omega(thesis_flight):
    tr = thesis_flight
    i = np.flatnonzero((tr.t_s > 29.0) & (tr.t_s < 36.0))
    w, wd, t = tr.omega_body_radps, tr.omega_dot_body_radps2, tr.t_s
    fd = (w[i + 1] - w[i - 1]) / (t[i + 1] - t[i - 1])[:, None]
    smooth = (np.abs(t[i] - 30.0) > 0.002) & (np.abs(t[i] - 32.5) > 0.002)  # fin steps are discontinuities
    scale = np.abs(wd[i][smooth]).max()
    assert scale > 0.1
    assert np.abs(fd[smooth] - wd[i][smooth]).max() < 1e-3 * scale


def test_csv_writer_works_on_stepped_truths(tmp_path):
    from sim.io import write_trajectory_csv

    sim = Simulation(load_sim_config(load_config(None)))
    rows = [sim.truth()] + [sim.step() for _ in range(200)]
    traj = Trajectory.from_truths(rows, sim.events, sim.meta)
    out = tmp_path / "t.csv"
    write_trajectory_csv(traj, out)
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert data.shape == (201, len(CSV_COLUMNS))
    assert np.allclose(data[:, 0], np.arange(201) * 1e-3)


def test_stepping_a_diverging_flight_raises_at_the_first_bad_tick(tmp_path):
    """The emulator's path (`step`, `step_n`) stops on the tick the state stops being finite, as `simulate` does."""
    from sim.simulation import SimulationDiverged

    cfg = thesis(tmp_path, "[aero]\ncd = 1e12\n[simulation]\nt_end_s = 12.0\n")
    with pytest.raises(SimulationDiverged) as info:
        simulate(cfg)
    t_bad = float(re.search(r"not finite from t = (\d+\.\d+) s", str(info.value)).group(1))
    assert 10.0 < t_bad < 10.1  # ignition at 10 s: the first airspeed
    for rate in (10.0, 1.0):  # the tick, not the output row after it
        with pytest.raises(SimulationDiverged, match=f"t = {t_bad:.3f} s"):
            simulate(cfg, rate_hz=rate)
    for n in (1, 4):
        sim = Simulation(cfg)
        with pytest.raises(SimulationDiverged) as info:
            while True:
                sim.step() if n == 1 else sim.step_n(n)
        assert f"t = {t_bad:.3f} s" in str(info.value)
        assert sim.done
        with pytest.raises(SimulationDiverged, match=f"t = {t_bad:.3f} s"):  # the same error again
            sim.step()
