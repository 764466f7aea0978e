"""NASA NESC atmospheric check-cases (NASA/TM-2015-218675) against the reference data of sim 05.

Cases 1, 2, 3 and 6 are compared with the reference data Atmos_NN_sim_05.csv (NASA NESC, sim 05; a
gzipped copy is committed in tests/data/nesc/, so CI checks them on a bare clone) over the whole 30 s: altitude within 0.05 ft, NED velocity within 0.01 ft/s, Euler angles within 0.01 deg, latitude
and longitude within 1e-7 deg. The other cases have no data here: they must run from their
configurations and satisfy what their definitions imply.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest


REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tools"))
import nesc_check  # noqa: E402  (tools/ is a folder of scripts: the comparison lives there, printed by it)

FT = nesc_check.FT
fly_case = nesc_check.fly_case


@pytest.mark.parametrize("case", nesc_check.CASES_WITH_DATA)
def test_matches_reference(case):
    e = nesc_check.max_errors(case)
    assert e["altitude_ft"] < 0.05, e
    assert e["velocity_ned_ft_s"] < 0.01, e
    assert e["euler_deg"] < 0.01, e
    assert e["lat_lon_deg"] < 1e-7, e
    # body rates relative to the inertial frame, and the J2 gravitation (localGravity, no centrifugal)
    assert e["body_rate_deg_s"] < 1e-3, e
    assert e["gravitation_ft_s2"] < 1e-6, e
    # atmosphere (US 1976) along the trajectory
    assert e["density_rel"] < 2e-5, e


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
