"""The EKF's measurement update against filterpy's linear Kalman filter (the reference implementation).

On the error state, one update of `estimator.ekf.update` is a textbook Kalman update (Joseph form),
followed by the injection of dx into the nominal state. filterpy's `KalmanFilter.update` on a zero prior
error with the same P, H, R and innovation must give the same covariance, the same correction of the
additive states and the same innovation covariance and NIS (`innovation_stats`), when the consider states
(`state.CONSIDER_START` on) are uncorrelated with the others and unseen (the Schmidt update is then the
optimal one). With correlations, the update is the Schmidt-Kalman filter's: the textbook gain with the
consider rows zeroed, in the Joseph form (Simon, Optimal State Estimation, 2006, sec. 7.5).
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import KalmanFilter

from estimator import ekf as E
from estimator import state as S


def _random_spd(rng, n):
    a = rng.normal(size=(n, n))
    return a @ a.T / n + np.eye(n) * 0.1


def test_update_matches_filterpy_joseph_form():
    rng = np.random.default_rng(7)
    for m in (1, 3, 6):
        P = _random_spd(rng, S.NE) * 0.01
        c = S.CONSIDER_START
        P[:c, c:] = 0.0
        P[c:, :c] = 0.0
        H = np.zeros((m, S.NE))
        H[:, S.EP:S.EP + min(m, 3)] = np.eye(m, min(m, 3))  # position-like rows ...
        H += rng.normal(scale=0.1, size=H.shape)  # ... plus couplings to every estimated state
        H[:, c:] = 0.0
        R = _random_spd(rng, m) * 0.05
        r = rng.normal(scale=0.2, size=m)

        kf = KalmanFilter(dim_x=S.NE, dim_z=m)
        kf.x = np.zeros(S.NE)
        kf.P = P.copy()
        kf.H, kf.R = H.copy(), R.copy()
        kf.update(r)  # prediction z - H x with x = 0: the innovation itself

        x = S.initial_nominal()
        x0 = x.copy()
        P_ours = P.copy()
        nis, S_ours = E.innovation_stats(P_ours, H, r, R)
        E.update(x, P_ours, H, r, R, np.zeros((E.HIST_LEN, E.HIST_COLS)))

        assert np.allclose(S_ours, kf.S, rtol=1e-10, atol=1e-14)
        assert np.isclose(nis, float(kf.y @ kf.SI @ kf.y), rtol=1e-10)
        assert np.allclose(P_ours, kf.P, rtol=1e-9, atol=1e-14)
        # additive blocks are injected as they are: velocity, position, biases
        for blk, xb in (("vel", "vel"), ("pos", "pos"), ("gyro_bias", "gyro_bias"), ("accel_bias", "accel_bias")):
            dx = x[S.NOMINAL[xb].idx] - x0[S.NOMINAL[xb].idx]
            assert np.allclose(dx, kf.x[S.ERROR[blk].idx], rtol=1e-9, atol=1e-14), blk


def test_the_consider_states_are_never_updated_and_the_rest_is_the_schmidt_kalman_update():
    """GIVEN a covariance that correlates the consider states (the biases' temperature coefficients) with the
    others WHEN a measurement is fused THEN the consider block of P is unchanged, their cross-covariances and
    the estimated states follow the Schmidt-Kalman update (gain rows of the consider states zero, Joseph
    form), and that update differs from the optimal one (the test would catch a plain Kalman update)."""
    rng = np.random.default_rng(3)
    c = S.CONSIDER_START
    m = 3
    P = _random_spd(rng, S.NE) * 0.01
    H = np.zeros((m, S.NE))
    H[:, S.ETH:S.ETH + 3] = np.eye(3)
    H += rng.normal(scale=0.1, size=H.shape)
    H[:, c:] = 0.0
    R = _random_spd(rng, m) * 0.05
    r = rng.normal(scale=0.2, size=m)
    Sm = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(Sm)
    K_opt = K.copy()
    K[c:] = 0.0
    IKH = np.eye(S.NE) - K @ H
    P_ref = IKH @ P @ IKH.T + K @ R @ K.T
    IKH_o = np.eye(S.NE) - K_opt @ H
    P_opt = IKH_o @ P @ IKH_o.T + K_opt @ R @ K_opt.T
    x = S.initial_nominal()
    x0 = x.copy()
    P_ours = P.copy()
    E.update(x, P_ours, H, r, R, np.zeros((E.HIST_LEN, E.HIST_COLS)))
    np.testing.assert_allclose(P_ours, P_ref, rtol=1e-9, atol=1e-14)
    np.testing.assert_array_equal(P_ours[c:, c:], P[c:, c:])
    assert np.abs(P_opt[c:, c:] - P[c:, c:]).max() > 1e-4 * np.abs(P[c:, c:]).max()  # the optimal one moves it
    dx = (K @ r)
    np.testing.assert_allclose(x[S.NOMINAL["gyro_bias"].idx] - x0[S.NOMINAL["gyro_bias"].idx],
                               dx[S.ERROR["gyro_bias"].idx], rtol=1e-9, atol=1e-14)
    assert S.NX == S.NOMINAL["gyro_scale"].stop  # no nominal consider states
