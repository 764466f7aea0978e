"""Analytic checks of the 6-DOF kernel: parabola, energy, torque-free precession, specific force."""

from __future__ import annotations

import math

import numpy as np

from rockethil.config import load_config
from sim.config import load_sim_config
from sim.simulation import GM_M3PS2, OMEGA_EARTH_RADPS, Simulation, quat_to_dcm, simulate

G0 = 9.80665


def free_body(tmp_path, *, earth="flat", alt_m=5000.0, v_ned=(0.0, 0.0, 0.0), inertia=(1.0, 2.0, 3.0),
              omega_degps=(0.0, 0.0, 0.0), rel="inertial", t_end=10.0, extra=""):
    """A drag-free body (all aerodynamic coefficients 0) in free flight from [initial]."""
    text = f"""
[vehicle]
mass_initial_kg = 2.0
inertia_final_kgm2 = {[float(x) for x in inertia]}
[aero]
reference_area_m2 = 0.01
reference_length_m = 0.1
cd = 0.0
[environment]
earth_model = "{earth}"
ground_alt_m = -1000.0
[initial]
lat_deg = 45.0
lon_deg = 10.0
alt_m = {alt_m}
v_ned_mps = {[float(x) for x in v_ned]}
euler_deg = [10.0, 20.0, 30.0]
omega_body_degps = {[float(x) for x in omega_degps]}
omega_relative_to = "{rel}"
[simulation]
t_end_s = {t_end}
stop_at_impact = false
{extra}
"""
    path = tmp_path / "body.toml"
    path.write_text(text)
    return load_sim_config(load_config(path))


def test_drag_free_parabola_flat_earth(tmp_path):
    v0 = np.array([30.0, -40.0, -50.0])
    tr = simulate(free_body(tmp_path, v_ned=tuple(v0), t_end=8.0))
    t = tr.t_s[:, None]
    expected = v0 * t + 0.5 * np.array([0.0, 0.0, G0]) * t**2
    assert np.abs(tr.ned_m - expected).max() < 1e-9
    assert np.abs(tr.v_ned_mps - (v0 + np.array([0, 0, G0]) * t)).max() < 1e-10
    assert np.allclose(tr.alt_m, 5000.0 - expected[:, 2], atol=1e-9)


def test_specific_force_zero_in_free_fall(tmp_path):
    for earth in ("flat", "round", "wgs84"):
        tr = simulate(free_body(tmp_path, earth=earth, omega_degps=(5.0, -3.0, 2.0), t_end=3.0))
        assert np.abs(tr.f_body_mps2).max() < 1e-12, earth


def test_energy_conserved_round_earth_without_drag(tmp_path):
    # a 300 s ballistic arc at 2 km/s over the non-rotating sphere: v^2/2 - GM/r is constant
    tr = simulate(free_body(tmp_path, earth="round", alt_m=1000.0, v_ned=(1400.0, 0.0, -1400.0), t_end=300.0),
                  rate_hz=10.0)
    r = np.linalg.norm(tr.extra["r_inertial_m"], axis=1)
    v = np.linalg.norm(tr.extra["v_inertial_mps"], axis=1)
    energy = 0.5 * v**2 - GM_M3PS2 / r
    assert np.ptp(energy) / abs(energy[0]) < 1e-11
    # angular momentum r x v too (central force)
    h = np.cross(tr.extra["r_inertial_m"], tr.extra["v_inertial_mps"])
    assert np.abs(h - h[0]).max() / np.linalg.norm(h[0]) < 1e-12
    assert tr.alt_m.max() > 90e3  # it really flew an arc


def test_torque_free_precession_axisymmetric(tmp_path):
    ixx, it = 1.0, 4.0
    p0, q0 = 2.0, 0.5  # rad/s
    tr = simulate(free_body(tmp_path, inertia=(ixx, it, it), omega_degps=(math.degrees(p0), math.degrees(q0), 0.0),
                            t_end=20.0))
    t = tr.t_s
    lam = (it - ixx) / it * p0  # body-frame precession rate of the transverse rate (Euler's equations)
    w = tr.omega_body_radps
    assert np.abs(w[:, 0] - p0).max() < 1e-12
    assert np.abs(w[:, 1] - q0 * np.cos(lam * t)).max() < 1e-9
    assert np.abs(w[:, 2] + q0 * np.sin(lam * t)).max() < 1e-9
    # the angular momentum is fixed in the inertial (flat: NED) frame
    H = np.array([quat_to_dcm(q) @ (np.array([ixx, it, it]) * wi) for q, wi in zip(tr.q_body_to_ned, w)])
    assert np.abs(H - H[0]).max() < 1e-9


def test_gravity_up_at_rest_on_a_vertical_rail(tmp_path):
    path = tmp_path / "vertical.toml"
    path.write_text('base = "thesis"\n[launch]\nelevation_deg = 90.0\nlat_deg = 38.6\nlon_deg = 33.6\nalt_m = 930.0\n')
    sim = Simulation(load_sim_config(load_config(path)))
    rows = [sim.truth()] + [sim.step() for _ in range(500)]
    for tr in rows:
        assert tr.phase == 0
        g = np.linalg.norm(tr.g_ned_mps2)
        assert 9.79 < g < 9.81
        # +g along body x, nothing across; the gyro reads the Earth rate
        assert abs(tr.f_body_mps2[0] - g) < 1e-9 and np.abs(tr.f_body_mps2[1:]).max() < 1e-5
        assert abs(np.linalg.norm(tr.omega_body_radps) - OMEGA_EARTH_RADPS) < 1e-15
        assert np.abs(tr.v_ned_mps).max() < 1e-9 and np.abs(tr.ned_m).max() < 1e-6
    # flat Earth: exactly standard gravity
    path.write_text('base = "thesis"\n[environment]\nearth_model = "flat"\n[launch]\nelevation_deg = 90.0\n'
                    'lat_deg = 38.6\nlon_deg = 33.6\nalt_m = 930.0\n')
    sim = Simulation(load_sim_config(load_config(path)))
    tr = sim.step()
    assert np.allclose(tr.f_body_mps2, [G0, 0.0, 0.0], atol=1e-12)
    assert np.all(tr.omega_body_radps == 0.0)
