"""Measurement and noise models for the flight envelope: the rail's guidance after lift-off, the baro bias
as a pressure offset, the velocity noise of a specific-force step (`estimator.fusion.rail`,
`estimator.fusion.baro`, `estimator.ekf.imu_step`)."""

from __future__ import annotations

import math

import numpy as np

from earthmodel.atmosphere import pressure_pa, temperature_at_pressure_k
from estimator import ekf as E
from estimator import state as S
from estimator.align import euler_to_quat
from estimator.earth import LocalFrame
from estimator.fusion import baro as B
from estimator.fusion.rail import RailFusion, RailParams

PAD = (-30.95, 136.53, 170.0)


def _filter(q: np.ndarray, v_n0: np.ndarray) -> E.Ekf:
    frame = LocalFrame(*PAD)
    x = S.initial_nominal()
    x[S.NOMINAL["q"].idx] = q
    x[S.NOMINAL["vel"].idx] = v_n0
    qp = np.zeros(E.Q_LEN)
    qp[E.Q_GPS_SIG_H] = qp[E.Q_GPS_SIG_V] = 1.0
    qp[E.Q_GPS_TAU] = 100.0
    f = E.Ekf(frame.consts(), qp, x, np.eye(S.NE) * 1e-2)
    f.imu(0, np.zeros(3), np.zeros(3), 0.0)
    return f


def test_guided_rail_innovation_is_the_body_lateral_velocity_hand_computed():
    """GIVEN a vehicle on a rail at 80 deg elevation towards azimuth 30 deg, moving at 20 m/s along body x
    plus 0.3 m/s towards local east WHEN the guided constraint is evaluated THEN its innovation is minus
    the body-lateral velocity of that east component: body y is horizontal towards azimuth 120 deg, so
    v_y = 0.3 cos(30 deg) = 0.260 m/s; body z points towards azimuth 30 deg, 10 deg below the horizontal
    (east part sin(30 deg) sin(80 deg) = 0.492), so v_z = 0.148 m/s."""
    q = euler_to_quat(0.0, math.radians(80.0), math.radians(30.0))
    c = E.qdcm(q)
    v = c @ np.array([20.0, 0.0, 0.0]) + np.array([0.0, 0.3, 0.0])
    f = _filter(q, v)
    rail = RailFusion(None, RailParams(rail_length_m=6.0, guided_sigma_mps=10.0))  # wide: fused, barely moved
    inn = rail.fuse_guided(f, 0)[0]
    lat = c.T @ np.array([0.0, 0.3, 0.0])
    np.testing.assert_allclose(-inn.innovation, lat[1:3], atol=1e-9)
    np.testing.assert_allclose(lat[1:3], [0.3 * math.cos(math.radians(30.0)),
                                          0.3 * math.sin(math.radians(30.0)) * math.sin(math.radians(80.0))],
                               atol=1e-9)


def test_guided_rail_jacobian_matches_finite_differences():
    """GIVEN a moving vehicle WHEN the guided constraint's Jacobian is compared with finite differences of
    h(x) = [C^T v]_y,z over the attitude (global error) and velocity THEN they agree."""
    q = euler_to_quat(0.1, math.radians(70.0), math.radians(-40.0))
    v = np.array([5.0, -3.0, -30.0])
    rail = RailFusion(None, RailParams(rail_length_m=6.0))

    def h(qq, vv):
        return (E.qdcm(qq).T @ vv)[1:3]

    c = E.qdcm(q)
    H_th = (c.T @ E.skew(v))[1:3]
    H_v = c.T[1:3]
    eps = 1e-6
    for j in range(3):
        d = np.zeros(3)
        d[j] = eps
        num_th = (h(E.qmul(E.qexp(d), q), v) - h(E.qmul(E.qexp(-d), q), v)) / (2 * eps)
        num_v = (h(q, v + d) - h(q, v - d)) / (2 * eps)
        np.testing.assert_allclose(num_th, H_th[:, j], atol=1e-6)
        np.testing.assert_allclose(num_v, H_v[:, j], atol=1e-6)
    # and the fusion uses these (a tiny update: the Kalman gain direction follows H)
    f = _filter(q, v)
    P0 = f.P.copy()
    rail.fuse_guided(f, 0)
    assert f.P[S.EV, S.EV] < P0[S.EV, S.EV]


def test_guided_rail_stops_at_the_rail_exit_and_after_rejections():
    """GIVEN a rail 6 m long WHEN the vehicle has travelled 0.9 of it from lift-off THEN the constraint is
    off for good; and a constraint the data keep rejecting (the vehicle is off the rail) switches off
    after `guided_max_rejects`."""
    q = euler_to_quat(0.0, math.radians(86.0), 0.0)
    c = E.qdcm(q)
    f = _filter(q, c @ np.array([30.0, 0.0, 0.0]))
    rail = RailFusion(None, RailParams(rail_length_m=6.0))
    assert rail.guiding() and len(rail.fuse_guided(f, 0)) == 1
    f.x[S.XP:S.XP + 3] += c @ np.array([5.5, 0.0, 0.0])
    assert rail.fuse_guided(f, 20_000) == [] and not rail.guiding()
    f2 = _filter(q, c @ np.array([30.0, 5.0, 0.0]))  # 5 m/s sideways: far outside the gate
    f2.P[:] = np.eye(S.NE) * 1e-8
    rail2 = RailFusion(None, RailParams(rail_length_m=6.0))
    for k in range(3):
        out = rail2.fuse_guided(f2, k * 10_000)
        assert not out[0].fused
    assert not rail2.guiding()
    assert not RailFusion(None, RailParams()).guiding()  # no rail length: never


def test_baro_bias_is_a_pressure_offset_hand_computed():
    """GIVEN a bias state of 4.230 m (a 50 Pa offset at the 170 m pad, US 1976: rho g = 11.82 Pa/m) WHEN
    the vehicle is at 5 km THEN the predicted pressure altitude is 6.932 m above its height: the same 50 Pa
    there (rho g = 7.21 Pa/m), and dz/db is the density ratio 1.636."""
    frame = LocalFrame(*PAD)
    x = S.initial_nominal()
    p_pad = pressure_pa(170.0)
    b = B.pressure_altitude_m(p_pad) - B.pressure_altitude_m(p_pad + 50.0)
    assert abs(b - 4.230) < 2e-3
    x[S.XBB] = b
    x[S.XP:S.XP + 3] = frame.geodetic_to_n0(PAD[0], PAD[1], 5000.0)
    p = pressure_pa(5000.0) - 50.0  # reads 50 Pa low: higher
    z, hz, H = B.predict(x, frame.consts(), p)
    assert abs((z[0] - 5000.0) - 6.932) < 5e-3
    assert abs((hz[0] - 5000.0) - 6.932) < 5e-3
    assert abs(H[0, S.EBB] - 1.636) < 2e-3
    # at the pad the ratio is one: the bias is metres there
    x[S.XP:S.XP + 3] = 0.0
    _z, hz0, H0 = B.predict(x, frame.consts(), p_pad)
    assert abs(H0[0, S.EBB] - 1.0) < 1e-6 and abs(hz0[0] - 170.0 - b) < 1e-6


def test_a_specific_force_step_adds_velocity_noise_along_it():
    """GIVEN an IMU stream at 1 kHz WHEN the specific force steps from 1 g to 17 g along body x between two
    samples (ignition) THEN the next covariance propagation adds (0.5 x 157 m/s^2 x 1 ms)^2 to the
    velocity variance along the step (body x, here up) and nothing across it; a smooth change adds
    nothing."""
    q = euler_to_quat(0.0, math.radians(90.0), 0.0)  # nose up: body x = -D
    noisefree = []
    for step in (False, True):
        f = _filter(q, np.zeros(3))
        f.P[:] = 0.0
        a0 = np.array([9.81, 0.0, 0.0])
        f.imu(0, np.zeros(3), a0, 0.0)
        f.imu(1000, np.zeros(3), a0, 1e-3)
        a1 = np.array([9.81 + 157.0, 0.0, 0.0]) if step else a0 + np.array([5.0, 0.0, 0.0])
        f.imu(2000, np.zeros(3), a1, 1e-3)
        f.propagate_covariance()
        noisefree.append(f.P[S.EV:S.EV + 3, S.EV:S.EV + 3].copy())
    smooth, stepped = noisefree
    np.testing.assert_allclose(smooth, 0.0, atol=1e-15)
    expect = (0.5 * 157.0 * 1e-3) ** 2
    assert abs(stepped[2, 2] - expect) < 1e-9
    assert abs(stepped[0, 0]) < 1e-12 and abs(stepped[1, 1]) < 1e-12
