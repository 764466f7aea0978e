"""NASA NESC atmospheric check-cases (NASA/TM-2015-218675) against the reference data of sim 05.

Cases 1, 2, 3 and 6 are compared with ../shared/reference/nesc/Atmos_NN_sim_05.csv over the whole
30 s: altitude within 0.05 ft, NED velocity within 0.01 ft/s, Euler angles within 0.01 deg, latitude
and longitude within 1e-7 deg. The other cases have no data here: they must run from their
configurations and satisfy what their definitions imply.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rockethil.config import load_config
from sim.config import load_sim_config
from sim.simulation import simulate

REPO = Path(__file__).resolve().parents[2]
NESC_DIR = REPO.parent / "shared" / "reference" / "nesc"
FT = 0.3048


def fly_case(n: int):
    cfg = load_sim_config(load_config(REPO / "configs" / "nesc" / f"case{n:02d}.toml"))
    return simulate(cfg)


def read_reference(n: int) -> tuple[np.ndarray, dict[str, int]]:
    path = NESC_DIR / f"Atmos_{n:02d}_sim_05.csv"
    if not path.exists():
        pytest.skip(f"NESC reference data not found at {path} (shared/ must sit beside the clone)")
    header = path.read_text().splitlines()[0].split(",")
    col: dict[str, int] = {}
    for i, name in enumerate(header):
        col.setdefault(name, i)  # the header ends with a duplicated name: keep the first
    return np.loadtxt(path, delimiter=",", skiprows=1), col


def wrap_deg(d):
    return (d + 180.0) % 360.0 - 180.0


@pytest.mark.parametrize("case", [1, 2, 3, 6])
def test_matches_reference(case):
    ref, col = read_reference(case)
    traj = fly_case(case)
    t_ref = ref[:, 0]
    assert traj.t_s[-1] >= t_ref[-1] - 1e-6

    def at(y):
        return np.interp(t_ref, traj.t_s, y)

    err_alt_ft = np.abs(at(traj.alt_m) / FT - ref[:, col["altitudeMsl_ft"]]).max()
    assert err_alt_ft < 0.05, err_alt_ft
    for k, axis in enumerate("XYZ"):
        err = np.abs(at(traj.v_ned_mps[:, k]) / FT - ref[:, col[f"feVelocity_ft_s_{axis}"]]).max()
        assert err < 0.01, (axis, err)
    euler = traj.extra["euler_rad"]
    for k, name in enumerate(("Roll", "Pitch", "Yaw")):
        unwrapped = np.degrees(np.unwrap(euler[:, k]))
        err = np.abs(wrap_deg(at(unwrapped) - ref[:, col[f"eulerAngle_deg_{name}"]])).max()
        assert err < 0.01, (name, err)
    assert np.abs(at(np.degrees(traj.lat_rad)) - ref[:, col["latitude_deg"]]).max() < 1e-7
    assert np.abs(at(np.degrees(traj.lon_rad)) - ref[:, col["longitude_deg"]]).max() < 1e-7
    # body rates relative to the inertial frame, and the J2 gravitation (localGravity, no centrifugal)
    for k, name in enumerate(("Roll", "Pitch", "Yaw")):
        err = np.abs(at(np.degrees(traj.omega_body_radps[:, k])) - ref[:, col[f"bodyAngularRateWrtEi_deg_s_{name}"]]).max()
        assert err < 1e-3, (name, err)
    assert np.abs(at(traj.extra["gravitation_mps2"]) / FT - ref[:, col["localGravity_ft_s2"]]).max() < 1e-6
    # atmosphere (US 1976) along the trajectory
    rho_ref = ref[:, col["airDensity_slug_ft3"]] * 14.593902937206364 / FT**3
    assert np.abs(at(traj.rho_kgpm3) / rho_ref - 1).max() < 2e-5


def test_case4_round_nonrotating():
    tr = fly_case(4)
    # no Earth rotation: the sphere falls straight down, longitude and latitude stay 0
    assert np.abs(tr.lat_rad).max() < 1e-12 and np.abs(tr.lon_rad).max() < 1e-12
    # a sphere with equal inertia and no moments keeps its inertial rates 10/20/30 deg/s
    assert np.allclose(np.degrees(tr.omega_body_radps), [10, 20, 30], atol=1e-9)
    # drag: slower than the drag-free fall, and still accelerating downwards
    assert 0 < tr.v_ned_mps[-1, 2] < 9.8 * 30
    assert tr.alt_m[-1] < tr.alt_m[0] - 1000


def test_case5_rotating_differs_from_case4_only_by_rotation():
    t4, t5 = fly_case(4), fly_case(5)
    assert np.allclose(np.degrees(t5.omega_body_radps), [10, 20, 30], atol=1e-9)
    # the Earth turns under the falling sphere: Coriolis deflects it east, by metres not kilometres
    assert 0 < t5.ned_m[-1, 1] < 100
    assert abs(t5.alt_m[-1] - t4.alt_m[-1]) < 20


@pytest.mark.parametrize("case", [7, 8])
def test_cases7_8_wind_from_the_west_pushes_east(case):
    tr = fly_case(case)
    t6 = fly_case(6)
    # at 30000 ft both winds blow towards the east (case 8: 0.003*30000 - 20 = 70 ft/s)
    assert tr.v_ned_mps[-1, 1] > 0.5 and tr.ned_m[-1, 1] > t6.ned_m[-1, 1] + 5
    # the sphere never moves faster east than the air around it
    h_ft = tr.alt_m / FT
    wind_e = np.full_like(h_ft, 20 * FT) if case == 7 else (0.003 * h_ft - 20) * FT
    assert np.all(tr.v_ned_mps[:, 1] <= wind_e + 1e-9)


@pytest.mark.parametrize("case,axis", [(9, 1), (10, 0)])
def test_cases9_10_launched_sphere(case, axis):
    tr = fly_case(case)
    v0 = 1000 * FT
    assert np.isclose(tr.v_ned_mps[0, axis], v0) and np.isclose(tr.v_ned_mps[0, 2], -v0)
    # climbs (no ground contact), loses horizontal speed to drag, moves along its launch direction
    assert tr.alt_m.max() > 3000 and tr.alt_m[-1] > 0
    assert tr.v_ned_mps[-1, axis] < 0.8 * v0
    assert tr.ned_m[-1, axis] > 5000 and abs(tr.ned_m[-1, 1 - axis]) < 0.02 * tr.ned_m[-1, axis]
    if case == 9:
        assert np.isclose(np.degrees(tr.extra["euler_rad"][0, 2]), 90.0)
