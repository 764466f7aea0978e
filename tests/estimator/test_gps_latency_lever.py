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


def _reference_fuse(frame, filt, fix, t_now_us, lever, p=None):
    """The GNSS update written in plain numpy with the filter's Python entry points (`Ekf.history`,
    `Ekf.attitude_at`, `estimator.fusion.fuse`): what the compiled `fusion.gps.fuse_fix` must equal."""
    from estimator.fusion import Counter, chi2_gate, fuse
    from estimator.fusion.gps import GpsParams

    p = p or GpsParams()
    hist = filt.history(fix.t_us)
    delay_s = (t_now_us - fix.t_us) * 1e-6
    filt.propagate_covariance()
    z = frame.geodetic_to_n0(fix.lat_deg, fix.lon_deg, fix.alt_m)
    hz = hist[0:3] + filt.x[S.NOMINAL["gps_bias"].idx]
    H = np.zeros((3, S.NE))
    H[:, S.ERROR["pos"].idx] = np.eye(3)
    H[:, S.ERROR["vel"].idx] = -delay_s * np.eye(3)
    H[:, S.ERROR["gps_bias"].idx] = np.eye(3)
    c_b = E.qdcm(filt.attitude_at(hist[6:10]))
    omega_tv = hist[10:13]
    cr = c_b @ lever
    hz = hz + cr
    H[:, S.ERROR["theta"].idx] = -E.skew(cr)
    out = [fuse(filt, "gps_pos", fix.t_us, z, hz, H, np.eye(3) * p.pos_white_m**2, p.gate_prob, Counter())]
    b_gps = filt.x[S.NOMINAL["gps_bias"].idx].copy()
    zv = frame.c_ned_n0(fix.lat_deg, fix.lon_deg).T @ np.asarray(fix.v_ned_mps)
    hist = filt.history(fix.t_us)
    c_b = E.qdcm(filt.attitude_at(hist[6:10]))
    cwr = c_b @ np.cross(omega_tv, lever)
    Hv = np.zeros((3, S.NE))
    Hv[:, S.ERROR["vel"].idx] = np.eye(3)
    Hv[:, S.ERROR["theta"].idx] = -E.skew(cwr)
    Hv[:, S.ERROR["gyro_bias"].idx] = c_b @ E.skew(lever)
    sv = max(fix.sacc_mps or p.vel_noise_mps, p.vel_noise_floor_mps)
    out.append(fuse(filt, "gps_vel", fix.t_us, zv, hist[3:6] + cwr, Hv, np.eye(3) * sv**2, p.gate_prob, Counter()))
    return out, b_gps


def test_compiled_gnss_update_is_the_numpy_formulation_to_the_last_bit():
    """GIVEN a spinning filter with a covariance, fixes at random latencies, antenna positions and offsets
    WHEN `GpsFusion.fuse` (one compiled call) and the same update in plain numpy (`_reference_fuse`) run on
    copies of the filter THEN the state, covariance, history ring and innovation records are the same to
    the last bit (the batched and the per-datagram paths both fuse GNSS through it)."""
    import copy

    frame, f0, _gyro, _ = _spinning_filter(6.0, 400_000, 0)
    rng = np.random.default_rng(3)
    a = rng.normal(size=(S.NE, S.NE)) * (0.1 / np.sqrt(S.NE))  # variances about 0.01 whatever the state's size
    f0.P = a @ a.T + np.eye(S.NE) * 1e-4
    fused = 0
    for _ in range(12):
        lever = rng.normal(size=3) * 0.3
        t_v = 400_000 - int(rng.integers(0, 250)) * 1000
        row = (int(f0.acc[E.ACC_HIST_I]) - 1 - (400_000 - t_v) // 1000) % E.HIST_LEN
        lat, lon, alt = frame.n0_to_geodetic(f0.hist[row, E.HIST_P:E.HIST_P + 3] + rng.normal(size=3) * 0.05)
        v = tuple(f0.hist[row, E.HIST_V:E.HIST_V + 3] + rng.normal(size=3) * 0.05)
        fix = GpsFix(t_us=t_v, fix_type=3, lat_deg=lat, lon_deg=lon, alt_m=alt, v_ned_mps=v, eph_m=1.0, epv_m=1.0,
                     sacc_mps=float(rng.uniform(0.0, 0.3)), source="GPS_INPUT")
        f1, f2 = copy.deepcopy(f0), copy.deepcopy(f0)
        g = GpsFusion(frame)
        g.last_fused_t_us = g.last_usable_t_us = t_v - 100_000  # no outage: gated
        got = g.fuse(f1, fix, 400_000, lever)
        want, b_gps = _reference_fuse(frame, f2, fix, 400_000, lever)
        assert [i.sensor for i in got] == ["gps_pos", "gps_vel"]
        for gi, wi in zip(got, want):
            assert (gi.fused, gi.nis, gi.test_ratio) == (wi.fused, wi.nis, wi.test_ratio)
            assert gi.innovation.tobytes() == wi.innovation.tobytes() and gi.variance.tobytes() == wi.variance.tobytes()
            fused += gi.fused
        assert f1.x.tobytes() == f2.x.tobytes() and f1.P.tobytes() == f2.P.tobytes()
        assert f1.hist.tobytes() == f2.hist.tobytes()
        assert g.integrity.recent[-1] == min(got[0].nis, g.integrity.clip)
    assert fused >= 6  # updates pass the gate (the test covers the update, not only the gate)
