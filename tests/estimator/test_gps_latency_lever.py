"""The GNSS antenna's lever arm at the fix's time of validity (`estimator.fusion.gps`, `Ekf.attitude_at`).

A spinning rocket turns a lot over a receiver's latency: at 6 rad/s and 0.1 s, 0.6 rad. The antenna's
velocity about the axis (omega x r, 0.45 m/s for a patch 0.075 m off the axis) must be taken with the
attitude and rate of the time the fix is valid for, not those of the moment it arrives.
"""

from __future__ import annotations

import math

import numpy as np

from estimator import ekf as E
from estimator import state as S
from estimator.decode import GpsFix
from estimator.earth import LocalFrame
from estimator.fusion.gps import GpsFusion

PAD = (67.8933, 21.1067, 355.0)


def _spinning_filter(spin_radps: float, t_end_us: int, t_v_us: int):
    """A filter whose nominal state spins about body x (nose up) for t_end_us at 1 kHz; returns it and
    the nominal (p, v, q) it had at the sample t_v_us."""
    frame = LocalFrame(*PAD)
    from estimator.align import euler_to_quat

    x = S.initial_nominal()
    x[S.NOMINAL["q"].idx] = euler_to_quat(0.0, math.radians(80.0), math.radians(30.0))
    P = np.eye(S.NE) * 1e-4
    qp = np.zeros(E.Q_LEN)
    qp[E.Q_GPS_SIG_H] = qp[E.Q_GPS_SIG_V] = 1.0
    qp[E.Q_GPS_TAU] = 100.0
    f = E.Ekf(frame.consts(), qp, x, P)
    gyro = np.array([spin_radps, 0.0, 0.0])
    accel = np.zeros(3)
    at_tv = None
    for k in range(0, t_end_us // 1000 + 1):
        t = k * 1000
        f.imu(t, gyro, accel, 0.0 if k == 0 else 1e-3)
        if t == t_v_us:
            at_tv = (f.x[S.XP:S.XP + 3].copy(), f.x[S.XV:S.XV + 3].copy(), f.x[S.XQ:S.XQ + 4].copy())
    f.propagate_covariance()
    return frame, f, gyro, at_tv


def test_spinning_antenna_is_predicted_with_the_attitude_and_rate_of_the_time_of_validity():
    """GIVEN a rocket spinning at 6 rad/s, its antenna 0.075 m off the axis (and 0.1 m ahead of the IMU),
    and a fix valid 0.1 s before it arrives (the u-blox preset's latency) WHEN the fix carries exactly the
    antenna's position and velocity at its time of validity THEN the innovations are zero, while the
    attitude of the arrival time would put the velocity about 0.26 m/s off (2 sin(0.3) x 0.45 m/s)."""
    spin, t_end, t_v = 6.0, 300_000, 200_000
    frame, f, gyro, (p_v, v_v, q_v) = _spinning_filter(spin, t_end, t_v)
    lever = np.array([0.1, 0.0, -0.075])
    c_v = E.qdcm(q_v)
    p_ant = p_v + c_v @ lever
    v_ant = v_v + c_v @ np.cross(gyro, lever)
    lat, lon, alt = frame.n0_to_geodetic(p_ant)
    fix = GpsFix(t_us=t_v, lat_deg=lat, lon_deg=lon, alt_m=alt, fix_type=3, eph_m=1.0, epv_m=1.0,
                 v_ned_mps=tuple(frame.c_ned_n0(lat, lon) @ v_ant), sacc_mps=0.05, source="GPS_INPUT")
    out = GpsFusion(frame).fuse(f, fix, t_end, lever, gyro)
    np.testing.assert_allclose(out[0].innovation, 0.0, atol=2e-4)
    np.testing.assert_allclose(out[1].innovation, 0.0, atol=2e-4)
    assert out[1].fused
    # the same prediction with the arrival time's attitude is far off
    c_now = E.qdcm(f.x[S.XQ:S.XQ + 4].copy())
    v_wrong = v_v + c_now @ np.cross(gyro, lever)
    assert np.linalg.norm(v_wrong - v_ant) > 0.2


def test_attitude_at_carries_a_correction_made_after_the_row():
    """GIVEN the history of a spinning filter WHEN an update turns the nominal attitude by a small global
    angle THEN the attitude it gives for a past row is that row's turned by the same angle."""
    _frame, f, _gyro, (_p, _v, q_v) = _spinning_filter(6.0, 100_000, 50_000)
    h = f.history(50_000)
    np.testing.assert_allclose(h[6:10], q_v, atol=1e-12)
    dth = np.array([1e-3, -2e-3, 0.5e-3])
    dx = np.zeros(S.NE)
    dx[S.ETH:S.ETH + 3] = dth
    E.inject(f.x, dx)
    q = f.attitude_at(h[6:10])
    expect = E.qmul(E.qexp(dth), q_v)
    np.testing.assert_allclose(abs(float(q @ expect)), 1.0, atol=1e-12)
