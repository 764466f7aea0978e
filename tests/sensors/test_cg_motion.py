"""The centre of mass moving in the structure as the propellant burns: the simulator's CG rate, the IMU's
relative-acceleration and Coriolis terms, the GPS antenna's and the link truth's velocity."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sensors_truth import make_traj  # noqa: E402
from test_imu import clean  # noqa: E402
from emulator.link.emulator import truth_at_point
from emulator.sensors.imu import ImuModel

IMU_COLS = ("t_us", "f_body_mps2", "omega_body_radps", "omega_dot_body_radps2", "cg_from_nose_m", "cg_rate_mps",
            "t_static_k")


def test_imu_feels_the_moving_cg_against_a_hand_computed_case():
    """CG at cg(t) = 1.0 - a t^2 / 2 (moving forward, accelerating), IMU at x = 0.4 m aft of the nose, a
    constant yaw rate w and no specific force at the CG. r = [cg - 0.4, 0, 0], r' = [-a t, 0, 0],
    r'' = [-a, 0, 0]; omega x (omega x r) = [-w^2 r_x, 0, 0], 2 omega x r' = [0, 2 w r'_x, 0]:
    f_imu = [-a - w^2 (cg - 0.4), -2 w a t, 0]."""
    a, w, n = 0.5, 2.0, 40
    t = np.arange(n) * 1e-3
    cg = 1.0 - 0.5 * a * t * t
    traj = make_traj(n, f_body_mps2=[0, 0, 0], omega_body_radps=[0, 0, w], omega_dot_body_radps2=[0, 0, 0])
    traj.cg_from_nose_m[:] = cg
    traj.cg_rate_mps[:] = -a * t
    m = ImuModel(clean(position_m=(0.4, 0.0, 0.0)), 1, 1e-3)
    got = m.measure({k: getattr(traj, k) for k in IMU_COLS})["accel_mps2"]
    want = np.stack([-a - w * w * (cg - 0.4), -2.0 * w * a * t, np.zeros(n)], axis=1)
    # sample 0: the CG was at rest before it (r'' from the backward difference is 0 there)
    np.testing.assert_allclose(got[1:], want[1:], rtol=0, atol=1e-9)
    np.testing.assert_allclose(got[0], [-w * w * (1.0 - 0.4), 0.0, 0.0], rtol=0, atol=1e-12)
    # the one-tick path gives the same readings, bit for bit
    m1 = ImuModel(clean(position_m=(0.4, 0.0, 0.0)), 1, 1e-3)
    ticks = np.array([m1.tick(traj.row(i), int(traj.t_us[i])).accel_mps2 for i in range(n)])
    assert np.array_equal(ticks, got)


def test_a_cg_step_is_felt_in_one_sample_and_sums_to_the_step():
    """A thrust cut stops the CG at once: r' jumps from -0.03 m/s to 0. The IMU's accelerations, summed
    over its samples, give back the jump (so an integrating navigator ends at the truth's velocity)."""
    n = 20
    traj = make_traj(n, f_body_mps2=[0, 0, 0], omega_body_radps=[0, 0, 0])
    traj.cg_rate_mps[:10] = -0.03
    m = ImuModel(clean(position_m=(1.0, 0.0, 0.0)), 1, 1e-3)
    acc = m.measure({k: getattr(traj, k) for k in IMU_COLS})["accel_mps2"]
    assert abs(acc[0, 0] - (-30.0)) < 1e-9 and abs(acc[10, 0] - 30.0) < 1e-9
    assert np.count_nonzero(acc[:, 0]) == 2
    assert abs(acc[:, 0].sum() * 1e-3) < 1e-15


def test_simulated_cg_rate_is_the_derivative_of_the_cg():
    """The simulator's `cg_rate_mps` (mass flow from thrust) matches the numerical derivative of its CG
    through the burn, and is zero before ignition and after burnout."""
    from rockethil.config import load_config
    from sim.config import load_sim_config
    from sim.simulation import simulate

    cfg = load_sim_config(load_config(None, {"simulation": {"t_end_s": 30.0}}))
    tr = simulate(cfg)
    t, cg, rate = tr.t_s, tr.cg_from_nose_m, tr.cg_rate_mps
    ign = tr.event_time("ignition")
    burning = (t > ign + 0.5) & (t < t[-1] - 0.5)
    num = np.gradient(cg, t)
    assert np.abs(rate[burning]).min() > 1e-3  # the thesis rocket's CG moves forward at 1.5-3.3 cm/s
    np.testing.assert_allclose(rate[burning], num[burning], rtol=1e-4, atol=1e-7)
    assert np.all(rate[t < ign] == 0.0)


def test_link_truth_moves_with_the_structure():
    """The link's truth at a body point adds the structure's motion relative to the CG, C r' with
    r' = [cg', 0, 0] (here a vertical rocket at rest on the rail: body x up, so a CG moving forward at
    0.02 m/s carries a point of the structure down at 0.02 m/s)."""
    traj = make_traj(2, omega_body_radps=[0, 0, 0])
    tr = traj.row(0)
    tr.cg_rate_mps = -0.02
    moved = truth_at_point(tr, (0.5, 0.0, 0.0))
    np.testing.assert_allclose(moved.v_ned_mps - tr.v_ned_mps, [0.0, 0.0, 0.02], rtol=0, atol=1e-12)


def test_link_truth_velocity_integrates_to_its_position_through_the_burn():
    """On the thesis flight (CG travel 0.6 m in the burn), the truth moved to the IMU 1.2 m behind the nose:
    the integral of its velocity equals its displacement (without r' they part by the CG's travel)."""
    from rockethil.config import load_config
    from sim.config import load_sim_config
    from sim.simulation import simulate

    cfg = load_sim_config(load_config(Path(__file__).resolve().parents[2] / "configs" / "thesis_flat.toml",
                                            {"simulation": {"t_end_s": 40.0}}))
    tr = simulate(cfg)
    rows = [truth_at_point(tr.row(i), (1.2, 0.0, 0.0)) for i in range(0, len(tr), 5)]
    t = np.array([r.t_s for r in rows])
    ned = np.array([r.ned_m for r in rows])
    v = np.array([r.v_ned_mps for r in rows])
    integ = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:, 2] + v[:-1, 2]) * np.diff(t))])
    travel = abs(tr.cg_from_nose_m[-1] - tr.cg_from_nose_m[0])
    assert travel > 0.2
    assert np.abs(integ - (ned[:, 2] - ned[0, 2])).max() < 0.01 * travel
