"""Variable-mass rotation: jet damping and the inertia change of a burning motor against the closed-form
solution, and damping coefficients moved with the CG against the component sum they stand for."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rockethil.config import load_config
from sim.config import load_sim_config
from sim.simulation import simulate

M_DRY, M_PROP = 10.0, 6.0
I_DRY = (0.05, 4.0, 4.0)
X_CG = 1.0  # dry CG = grain centre: the CG stays put while the grain burns
X_NOZZLE, R_EXIT = 1.8, 0.03
R_GRAIN, L_GRAIN = 0.06, 0.5
BURN_S = 4.0


def _burning_body(tmp_path, jet: bool, omega_degps=(30.0, 20.0, 0.0)):
    text = f"""
[vehicle]
length_m = 2.0
diameter_m = 0.15
mass_initial_kg = {M_DRY + M_PROP}
mass_final_kg = {M_DRY}
cg_final_from_nose_m = {X_CG}
inertia_final_kgm2 = {list(I_DRY)}
[motor]
kind = "constant"
thrust_n = 2000.0
burn_time_s = {BURN_S}
propellant_cg_from_nose_m = {X_CG}
grain_length_m = {L_GRAIN}
grain_radius_m = {R_GRAIN}
nozzle_from_nose_m = {X_NOZZLE}
nozzle_exit_radius_m = {R_EXIT}
jet_damping = {"true" if jet else "false"}
[aero]
cd = 0.0
[environment]
earth_model = "flat"
ground_alt_m = -1e5
[initial]
lat_deg = 45.0
lon_deg = 10.0
alt_m = 70000.0
omega_body_degps = {list(omega_degps)}
omega_relative_to = "inertial"
[simulation]
t_end_s = {BURN_S}
stop_at_impact = false
"""
    p = tmp_path / f"burn{jet}.toml"
    p.write_text(text)
    return load_sim_config(load_config(p))


def test_jet_damping_and_inertia_change_match_the_closed_form(tmp_path):
    """With the CG fixed, d(I w)/dt = -mdot A w and dI/dt = -mdot k^2 give w = w0 (I/I0)^(A/k^2 - 1)
    (pitch: A = l_e^2 + r_e^2/4, k^2 = (3 r^2 + l^2)/12; roll: A = r_e^2/2, k^2 = r^2/2)."""
    tr = simulate(_burning_body(tmp_path, jet=True))
    w0 = np.radians([30.0, 20.0, 0.0])
    k2_t = (3 * R_GRAIN**2 + L_GRAIN**2) / 12
    a_t = (X_NOZZLE - X_CG) ** 2 + R_EXIT**2 / 4
    k2_r, a_r = R_GRAIN**2 / 2, R_EXIT**2 / 2
    for i in (len(tr) // 2, len(tr) - 2):
        mp = M_PROP * (1 - tr.t_s[i] / BURN_S)
        iyy = I_DRY[1] + mp * k2_t
        ixx = I_DRY[0] + mp * k2_r
        q_exp = w0[1] * (iyy / (I_DRY[1] + M_PROP * k2_t)) ** (a_t / k2_t - 1)
        p_exp = w0[0] * (ixx / (I_DRY[0] + M_PROP * k2_r)) ** (a_r / k2_r - 1)
        # the transverse rate precesses (p != 0) while its magnitude decays
        assert np.hypot(*tr.omega_body_radps[i, 1:]) == pytest.approx(q_exp, rel=1e-6)
        assert tr.omega_body_radps[i, 0] == pytest.approx(p_exp, rel=1e-6)
    # the effect is large enough to matter: pitch rate damped by 1/3, roll rate (exhaust narrower than the
    # grain) spun up as the inertia falls
    assert np.hypot(*tr.omega_body_radps[-2, 1:]) < 0.7 * w0[1]
    assert tr.omega_body_radps[-2, 0] > 1.1 * w0[0]
    # without the variable-mass terms the rates would stay constant (I dw/dt = 0): the check above is not idle
    off = simulate(_burning_body(tmp_path, jet=False))
    assert np.hypot(*off.omega_body_radps[-2, 1:]) == pytest.approx(w0[1], rel=1e-9)
    assert off.omega_body_radps[-2, 0] == pytest.approx(w0[0], rel=1e-9)


def _aero_body(tmp_path, name, cm_q, damping_cg=None):
    text = f"""
[vehicle]
length_m = 2.0
diameter_m = 0.1
mass_initial_kg = 5.0
cg_final_from_nose_m = {X_CG}
inertia_final_kgm2 = [0.01, 1.5, 1.5]
[aero]
cd = 0.3
cl_alpha = {CNA_NOSE + CNA_FINS}
cp_from_nose_m = {X_CP}
cm_q = {cm_q}
cn_r = {cm_q}
{"" if damping_cg is None else f"damping_cg_from_nose_m = {damping_cg}"}
[environment]
earth_model = "flat"
ground_alt_m = -1e5
[initial]
lat_deg = 45.0
lon_deg = 10.0
alt_m = 3000.0
v_ned_mps = [200.0, 0.0, 0.0]
omega_body_degps = [0.0, 40.0, -25.0]
[simulation]
t_end_s = 1.5
stop_at_impact = false
"""
    p = tmp_path / f"{name}.toml"
    p.write_text(text)
    return load_sim_config(load_config(p))


CNA_NOSE, X_NOSE = 2.0, 0.3
CNA_FINS, X_FINS = 8.0, 1.85
X_CP = (CNA_NOSE * X_NOSE + CNA_FINS * X_FINS) / (CNA_NOSE + CNA_FINS)


def _cm_q(x_cg, d=0.1):
    """Barrowman pitch damping about x_cg, from the components."""
    return -2 * (CNA_NOSE * ((X_NOSE - x_cg) / d) ** 2 + CNA_FINS * ((X_FINS - x_cg) / d) ** 2)


def test_damping_given_about_another_cg_is_moved_to_the_current_one(tmp_path):
    x_ref = 1.4  # the coefficients were derived about this CG; the vehicle's is X_CG
    moved = simulate(_aero_body(tmp_path, "moved", _cm_q(x_ref), damping_cg=x_ref))
    direct = simulate(_aero_body(tmp_path, "direct", _cm_q(X_CG)))
    stale = simulate(_aero_body(tmp_path, "stale", _cm_q(x_ref)))
    assert np.abs(moved.omega_body_radps - direct.omega_body_radps).max() < 1e-9
    # the coefficient about the wrong CG would be 60 % weaker here: the flights differ visibly
    assert np.abs(stale.omega_body_radps - direct.omega_body_radps).max() > 1e-2


def _tool():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "tools" / "rocketpy_variable_mass.py"
    spec = importlib.util.spec_from_file_location("rocketpy_variable_mass", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_jet_damping_against_rocketpy_with_its_nozzle_term_mended():
    """tests/data/rocketpy_variable_mass.json (tools/rocketpy_variable_mass.py): the windy 85 deg flight
    with the grain at the dry CG. RocketPy 1.13 with its nozzle gyration mended (S_11 = r_n^2/4 + l^2, not
    l^2/4) and rockethil with jet damping agree to 0.3 % in drift and 0.2 % in apogee; without jet damping
    rockethil's apogee is 4.5 % off, so the comparison sees the term."""
    import json
    from pathlib import Path

    ref = json.loads((Path(__file__).resolve().parents[1] / "data" / "rocketpy_variable_mass.json").read_text())
    rp = ref["rocketpy"]["flights"]["dry_cg_rocketpy_mended"]
    ours = _tool().rockethil_flight("dry_cg", ref["rocketpy"]["coefficients"], "jet")
    assert ours["impact_east_m"] == pytest.approx(rp["impact_east_m"], rel=0.005)
    assert ours["apogee_m"] == pytest.approx(rp["apogee_m"], rel=0.003)
    assert ref["rockethil"]["given"]["dry_cg"]["apogee_m"] < 0.97 * rp["apogee_m"]
