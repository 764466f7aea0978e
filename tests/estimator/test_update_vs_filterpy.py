"""The EKF's measurement update against filterpy's linear Kalman filter (the reference implementation).

On the error state, one update of `estimator.ekf.update` is a textbook Kalman update (Joseph form),
followed by the injection of dx into the nominal state. filterpy's `KalmanFilter.update` on a zero prior
error with the same P, H, R and innovation must give the same covariance, the same correction of the
additive states and the same innovation covariance and NIS (`innovation_stats`).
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
        H = np.zeros((m, S.NE))
        H[:, S.EP:S.EP + min(m, 3)] = np.eye(m, min(m, 3))  # position-like rows ...
        H += rng.normal(scale=0.1, size=H.shape)  # ... plus couplings to every state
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
