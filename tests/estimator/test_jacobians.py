"""Jacobians of the error-state EKF against finite differences of the nominal models.

GIVEN a nominal state and a small error-state perturbation dx injected with `ekf.inject`,
WHEN the measurement / one propagation step is evaluated on the perturbed state,
THEN the change equals H dx (or Phi dx) to first order.
"""

import math

import numpy as np

from estimator import ekf as E
from estimator import state as S
from estimator.earth import LocalFrame
from estimator.fusion import mag as magf
from estimator.fusion import baro as barof


def _state(rng):
    x = S.initial_nominal()
    q = rng.normal(size=4)
    x[S.NOMINAL["q"].idx] = q / np.linalg.norm(q)
    x[S.NOMINAL["vel"].idx] = [120.0, -40.0, -300.0]
    x[S.NOMINAL["pos"].idx] = [2000.0, 500.0, -8000.0]
    x[S.NOMINAL["gyro_bias"].idx] = [1e-3, -2e-3, 5e-4]
    x[S.NOMINAL["accel_bias"].idx] = [0.05, 0.02, -0.03]
    x[S.NOMINAL["mag_earth"].idx] = [20.0, 2.0, 45.0]
    x[S.NOMINAL["mag_bias"].idx] = [1.0, -1.0, 0.5]
    return x


def _perturbed(x, dx):
    y = x.copy()
    E.inject(y, dx)
    return y


def test_mag_jacobian_matches_finite_differences():
    rng = np.random.default_rng(3)
    x = _state(rng)
    # a field gradient of the WMM's size and shape (uT/m; estimator.initialise.field_gradient_n0)
    grad = np.array([[-1.17e-5, 2e-7, 1.15e-5], [2e-7, -9.3e-6, 2.1e-6], [1.15e-5, 2.1e-6, 2.1e-5]]).ravel()
    hz, H = magf.predict(x, grad)
    assert np.abs(H[:, S.EP:S.EP + 3]).max() > 1e-6  # the position column is there
    eps = 1e-6
    for j in range(S.NE):
        dx = np.zeros(S.NE)
        dx[j] = eps
        hp, _ = magf.predict(_perturbed(x, dx), grad)
        dx[j] = -eps
        hm, _ = magf.predict(_perturbed(x, dx), grad)
        np.testing.assert_allclose((hp - hm) / (2 * eps), H[:, j], atol=1e-5, err_msg=S.error_names()[j])
    for j in range(S.EP, S.EP + 3):  # the field is linear in position: a 100 m step is exact, and resolves C^T G
        dx = np.zeros(S.NE)
        dx[j] = 100.0
        hp, _ = magf.predict(_perturbed(x, dx), grad)
        np.testing.assert_allclose((hp - hz) / 100.0, H[:, j], rtol=1e-9, atol=1e-14)


def test_baro_jacobian_matches_finite_differences():
    fr = LocalFrame(39.0, -104.0, 1500.0)
    consts = fr.consts()
    rng = np.random.default_rng(4)
    x = _state(rng)
    _z, hz, H = barof.predict(x, consts, 50000.0)
    # the height is the ellipsoidal one of LocalFrame, the slope its local vertical
    assert math.isclose(hz[0] - x[S.XBB], fr.n0_to_geodetic(x[S.NOMINAL["pos"].idx])[2], abs_tol=1e-6)
    np.testing.assert_allclose(H[0, S.EP:S.EP + 3], fr.up_n0(x[S.NOMINAL["pos"].idx]), atol=1e-12)
    for j in range(S.NE):
        dx = np.zeros(S.NE)
        dx[j] = 1e-2
        hp = barof.predict(_perturbed(x, dx), consts, 50000.0)[1][0]
        dx[j] = -1e-2
        hm = barof.predict(_perturbed(x, dx), consts, 50000.0)[1][0]
        assert math.isclose((hp - hm) / 2e-2, H[0, j], abs_tol=1e-6), S.error_names()[j]


def test_transition_matches_finite_differences_of_the_mechanisation():
    """Phi dx ~ prop(x + dx) - prop(x) over 10 ms of IMU samples (linearisation error O(dx^2, dt^2))."""
    fr = LocalFrame(39.0, -104.0, 1500.0)
    consts = fr.consts()
    rng = np.random.default_rng(5)
    x0 = _state(rng)
    gyro = np.array([1.0, -0.1, 0.05])
    accel = np.array([60.0, 1.0, -2.0])
    n, dt = 10, 1e-3

    def run(x):
        x = x.copy()
        acc = np.zeros(E.ACC_LEN)
        hist = np.zeros((E.HIST_LEN, E.HIST_COLS))
        for k in range(n + 1):
            E.imu_step(x, acc, hist, float(k * 1000), gyro, accel, dt if k else 0.0, consts)
        return x, acc

    xr, acc = run(x0)
    phi = E.transition(x0, acc[E.ACC_DV:E.ACC_DV + 3].copy(), acc[E.ACC_DT], consts, 1000.0,
                       acc[E.ACC_DTH:E.ACC_DTH + 3].copy())
    scales = np.ones(S.NE)
    scales[S.ETH:S.ETH + 3] = 1e-4
    scales[S.EBG:S.EBG + 3] = 1e-4
    scales[S.EBA:S.EBA + 3] = 1e-3
    scales[S.EMA:S.EMA + 6] = 1e-4  # accelerometer cross-axis terms (dimensionless)
    scales[S.EMG:S.EMG + 6] = 1e-4  # gyroscope cross-axis terms
    scales[S.EKG:S.EKG + 3] = 1e-5  # gyroscope g-sensitivity, (rad/s)/(m/s^2)
    scales[S.ESA:S.ESG + 3] = 1e-4  # accelerometer and gyroscope scale-factor errors
    cols = list(range(S.ETH, S.ETH + 3)) + list(range(S.EV, S.EP + 3)) + list(range(S.EBG, S.EBA + 3))
    for j in cols + list(range(S.EMA, S.EMA + 6)) + list(range(S.EMG, S.ESG + 3)):
        dx = np.zeros(S.NE)
        dx[j] = scales[j]
        xp, _ = run(_perturbed(x0, dx))
        # error state of the perturbed run relative to the reference run
        de = np.zeros(S.NE)
        qe = E.qmul(xp[S.NOMINAL["q"].idx].copy(), xr[S.NOMINAL["q"].idx] * np.array([1, -1, -1, -1.0]))
        de[S.ETH:S.ETH + 3] = E.qlog(qe)
        de[S.EV:S.EV + 3] = xp[S.NOMINAL["vel"].idx] - xr[S.NOMINAL["vel"].idx]
        de[S.EP:S.EP + 3] = xp[S.NOMINAL["pos"].idx] - xr[S.NOMINAL["pos"].idx]
        pred = phi[:, j] * scales[j]
        for blk in ("theta", "vel", "pos"):
            sl = S.ERROR[blk].idx
            tol = 0.03 * np.max(np.abs(pred[sl])) + 1e-9 + 1e-4 * scales[j]
            np.testing.assert_allclose(de[sl], pred[sl], atol=tol, err_msg=f"{S.error_names()[j]} -> {blk}")


def test_transition_moves_only_the_rows_the_sandwich_scans_and_the_sandwich_is_the_dense_product():
    """GIVEN random states and increments WHEN Phi is built THEN its rows outside `ekf.PHI_ROWS` are the
    identity's (`sparse_sandwich` reads only those rows), and the sparse Phi P Phi^T equals the dense one."""
    fr = LocalFrame(39.0, -104.0, 1500.0)
    rng = np.random.default_rng(11)
    other = np.setdiff1d(np.arange(S.NE), E.PHI_ROWS)
    for _ in range(20):
        x = _state(rng)
        phi = E.transition(x, rng.normal(size=3), 0.005, fr.consts(), 100.0, rng.normal(size=3) * 1e-3)
        assert np.array_equal(phi[other], np.eye(S.NE)[other])
        a = rng.normal(size=(S.NE, S.NE))
        P = a @ a.T
        Ps = P.copy()
        E.sparse_sandwich(phi, Ps, E.PHI_ROWS)
        np.testing.assert_allclose(Ps, phi @ P @ phi.T, rtol=1e-12, atol=1e-12 * np.abs(P).max())


def test_covariance_propagation_is_the_reference_product_to_the_last_bit():
    """GIVEN random states, increments and covariances WHEN `propagate_covariance` runs (Phi's rows written
    in place, the process noise added where it is not zero) THEN P is, bit for bit, the sandwich of the
    whole `transition` matrix plus the dense `process_noise` matrix plus the step noise of the interval."""
    fr = LocalFrame(39.0, -104.0, 1500.0)
    consts = fr.consts()
    rng = np.random.default_rng(23)
    qp = np.abs(rng.normal(size=E.Q_LEN)) * 1e-3 + 1e-6
    for _ in range(20):
        x = _state(rng)
        a = rng.normal(size=(S.NE, S.NE))
        P = a @ a.T
        acc = np.zeros(E.ACC_LEN)
        acc[E.ACC_DV:E.ACC_DV + 3] = rng.normal(size=3)
        acc[E.ACC_DTH:E.ACC_DTH + 3] = rng.normal(size=3) * 1e-3
        acc[E.ACC_QV:E.ACC_QV + 9] = np.abs(rng.normal(size=9)) * 1e-6
        acc[E.ACC_DT] = dt = 0.005
        acc[E.ACC_SDT] = rng.normal() * dt  # the sensor's temperature change times dt, K s
        acc[E.ACC_DT_NOTEMP] = dt_notemp = float(rng.choice([0.0, 0.002, dt]))
        ref = P.copy()
        phi = E.transition(x, acc[E.ACC_DV:E.ACC_DV + 3].copy(), dt, consts, qp[E.Q_GPS_TAU],
                           acc[E.ACC_DTH:E.ACC_DTH + 3].copy(), acc[E.ACC_SDT] / dt)
        E.sparse_sandwich(phi, ref, E.PHI_ROWS)
        ref += E.process_noise(dt, qp, dt_notemp)
        ref[S.EV:S.EV + 3, S.EV:S.EV + 3] += acc[E.ACC_QV:E.ACC_QV + 9].reshape(3, 3)
        E.propagate_covariance(P, x, acc, consts, qp)
        assert np.array_equal(P, ref)
        assert acc[E.ACC_DT] == 0.0 and not acc[E.ACC_DV:E.ACC_DV + 3].any()
