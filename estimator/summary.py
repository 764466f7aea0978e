"""Errors against truth, NEES, and the end-of-run summary dict.

Errors are truth minus estimate. Position/velocity errors are reported in the local NED frame at the
vehicle (N, E, D); attitude as the global small angle dtheta with q_true = Exp(dtheta) (x) q_est, split
into tilt (|dtheta_N, dtheta_E|) and heading (dtheta_D). NEES = e^T P^-1 e on the 9 error states
(attitude 3, velocity 3, position 3; the 3-dof attitude error, not 4 quaternion components);
its expectation is 9 for a consistent filter.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit

from estimator import state as S
from estimator.earth import ecef_to_ned_matrix, geodetic_to_ecef
from estimator.ekf import qlog, qmul

NEES_IDX = np.asarray(S.nees_indices(), dtype=np.int64)
NEES_DOF = len(NEES_IDX)
#: columns of a truth-comparison row (`truth_row`, `SummaryAccumulator.table`)
TABLE_COLS = 21


@njit(cache=True)
def dcm_to_quat(c: np.ndarray) -> np.ndarray:
    """Rotation matrix (v_b = C v_a) -> quaternion q_a_to_b [w, x, y, z], w >= 0 (Shepperd's method)."""
    tr = c[0, 0] + c[1, 1] + c[2, 2]
    q = np.empty(4)
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q[0], q[1], q[2], q[3] = 0.25 * s, (c[2, 1] - c[1, 2]) / s, (c[0, 2] - c[2, 0]) / s, (c[1, 0] - c[0, 1]) / s
    elif c[0, 0] > c[1, 1] and c[0, 0] > c[2, 2]:
        s = math.sqrt(1.0 + c[0, 0] - c[1, 1] - c[2, 2]) * 2
        q[0], q[1], q[2], q[3] = (c[2, 1] - c[1, 2]) / s, 0.25 * s, (c[0, 1] + c[1, 0]) / s, (c[0, 2] + c[2, 0]) / s
    elif c[1, 1] > c[2, 2]:
        s = math.sqrt(1.0 + c[1, 1] - c[0, 0] - c[2, 2]) * 2
        q[0], q[1], q[2], q[3] = (c[0, 2] - c[2, 0]) / s, (c[0, 1] + c[1, 0]) / s, 0.25 * s, (c[1, 2] + c[2, 1]) / s
    else:
        s = math.sqrt(1.0 + c[2, 2] - c[0, 0] - c[1, 1]) * 2
        q[0], q[1], q[2], q[3] = (c[1, 0] - c[0, 1]) / s, (c[0, 2] + c[2, 0]) / s, (c[1, 2] + c[2, 1]) / s, 0.25 * s
    q /= math.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)
    return q if q[0] >= 0 else -q


@njit(cache=True)
def attitude_error(q_true_ned: np.ndarray, q_est_n0: np.ndarray, c_ned_n0: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(dtheta in local NED (3,) rad, q_est as body-to-local-NED (4,)) for truth q_body_to_ned."""
    q_ned_n0 = dcm_to_quat(c_ned_n0)  # rotates n0 vectors into local NED
    q_est_ned = qmul(q_ned_n0, q_est_n0)
    qi = q_est_ned * np.array([1.0, -1.0, -1.0, -1.0])
    dq = qmul(q_true_ned, qi)
    return qlog(dq), q_est_ned


@njit(cache=True)
def nees(err9: np.ndarray, P: np.ndarray) -> float:
    """e^T P_sub^-1 e for the 9-dof error (theta, vel, pos) and the full covariance P (NE, NE)."""
    n = NEES_IDX.shape[0]
    Ps = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            Ps[i, j] = P[NEES_IDX[i], NEES_IDX[j]]
    return float(err9 @ np.linalg.solve(Ps, err9))


@njit(cache=True)
def _sigmas_ned(P: np.ndarray, i0: int, c: np.ndarray) -> np.ndarray:
    """1 sigma per local-NED axis of the (3, 3) block of P at i0 (n0 axes): sqrt(diag(C P C^T))."""
    out = np.empty(3)
    for r in range(3):
        v = 0.0
        for a in range(3):
            for b in range(3):
                v += c[r, a] * P[i0 + a, i0 + b] * c[r, b]
        out[r] = math.sqrt(max(v, 0.0))
    return out


@njit(cache=True)
def truth_row(t_s: float, flying: bool, x: np.ndarray, P: np.ndarray, consts: np.ndarray, lat_rad: float,
              lon_rad: float, alt_m: float, v_ned: np.ndarray, has_v: bool, q_true_ned: np.ndarray):
    """One comparison with truth (position geodetic, velocity NED or none, attitude body-to-NED).

    Returns (row (TABLE_COLS,) as `SummaryAccumulator.table`, p_true n0 (3,), v_true n0 (3,), q_est body-to-NED
    (4,)); consts as `LocalFrame.consts`."""
    c0 = consts[3:12].reshape((3, 3))  # C_n0_e
    r = geodetic_to_ecef(lat_rad, lon_rad, alt_m) - consts[0:3]
    p_true = c0 @ r
    c_ned_n0 = ecef_to_ned_matrix(lat_rad, lon_rad) @ c0.T
    v_true = c_ned_n0.T @ v_ned if has_v else np.full(3, np.nan)
    dtheta_ned, q_est_ned = attitude_error(q_true_ned, x[S.XQ:S.XQ + 4].copy(), c_ned_n0)
    ep = p_true - x[S.XP:S.XP + 3]
    ev = v_true - x[S.XV:S.XV + 3]
    err9 = np.concatenate((c_ned_n0.T @ dtheta_ned, ev, ep))
    nv = nees(err9, P) if has_v else math.nan
    row = np.empty(TABLE_COLS)
    row[0] = t_s
    row[1] = 1.0 if flying else 0.0
    row[2:5] = c_ned_n0 @ ep
    row[5:8] = c_ned_n0 @ ev
    row[8:11] = dtheta_ned
    row[11] = nv
    row[12:15] = _sigmas_ned(P, S.EP, c_ned_n0)
    row[15:18] = _sigmas_ned(P, S.EV, c_ned_n0)
    row[18:21] = _sigmas_ned(P, S.ETH, c_ned_n0)
    return row, p_true, v_true, q_est_ned


@functools.lru_cache(maxsize=256)
def nees_band(dof: int, n: int, p: float = 0.95) -> tuple[float, float]:
    """Two-sided band of the mean of n independent chi-square(dof) draws (Bar-Shalom, Li, Kirubarajan 2001,
    sec. 5.4.2): [chi2inv((1 - p)/2, n dof), chi2inv((1 + p)/2, n dof)] / n."""
    from scipy.stats import chi2

    k = dof * n
    return float(chi2.ppf((1 - p) / 2, k) / n), float(chi2.ppf((1 + p) / 2, k) / n)


class SummaryAccumulator:
    """Collects per-truth-sample errors of the current run (a restart starts a new run; the summary
    reports the last run, plus the number of runs)."""

    def __init__(self) -> None:
        self.runs = 0
        self.truth_source: str | None = None
        self.counters: dict = {}
        self.new_run()
        self.runs = 0  # the pipeline starts each run (including the first) with new_run()

    def new_run(self) -> None:
        self.runs += 1
        self.rows: list[np.ndarray] = []
        self.init_t_us: int | None = None
        self.liftoff_t_us: int | None = None
        self.frame = None

    def add(self, t_us: int, x: np.ndarray, P: np.ndarray, consts: np.ndarray, lat_deg: float, lon_deg: float,
            alt_m: float, v_ned_mps, q_true_ned, flying: bool) -> tuple[dict, np.ndarray, np.ndarray | None, np.ndarray]:
        """Record one truth comparison (`truth_row`); returns (the record: errors NED, sigmas NED, nees;
        p_true n0, v_true n0 or None, q_est body-to-NED)."""
        has_v = v_ned_mps is not None
        row, p_true, v_true, q_est_ned = truth_row(
            t_us * 1e-6, flying, x, P, consts, math.radians(lat_deg), math.radians(lon_deg), alt_m,
            np.asarray(v_ned_mps, dtype=np.float64) if has_v else np.zeros(3), has_v,
            np.asarray(q_true_ned, dtype=np.float64))
        return self.add_row(row, x.copy(), flying), p_true, (v_true if has_v else None), q_est_ned

    def add_row(self, row: np.ndarray, x: np.ndarray, flying: bool) -> dict:
        """Record one `truth_row` (kept, not copied) of the state x; returns its record (see `add`)."""
        self.rows.append(row)
        return {"x": x, "flying": flying, "err_pos_ned_m": row[2:5], "err_vel_ned_mps": row[5:8],
                "err_att_ned_rad": row[8:11], "sig_pos_ned_m": row[12:15], "sig_vel_ned_mps": row[15:18],
                "sig_att_ned_rad": row[18:21], "nees": float(row[11])}

    def table(self) -> np.ndarray:
        """(n, TABLE_COLS) array: t_s, flying, err_pos NED(3), err_vel NED(3), dtheta NED(3), nees, sig_pos(3),
        sig_vel(3), sig_att(3)."""
        return np.array(self.rows) if self.rows else np.zeros((0, TABLE_COLS))

    @staticmethod
    def _stats(a: np.ndarray, prefix: str) -> dict:
        out = {}
        if len(a) == 0:
            return out
        ep, ev, eth, nv = a[:, 2:5], a[:, 5:8], a[:, 8:11], a[:, 11]
        p3 = np.linalg.norm(ep, axis=1)
        out[f"{prefix}position_rms_m"] = float(np.sqrt(np.mean(p3**2)))
        out[f"{prefix}position_max_m"] = float(np.max(p3))
        for k, ax in enumerate("ned"):
            out[f"{prefix}position_{ax}_rms_m"] = float(np.sqrt(np.mean(ep[:, k] ** 2)))
            out[f"{prefix}position_{ax}_max_m"] = float(np.max(np.abs(ep[:, k])))
        good = np.all(np.isfinite(ev), axis=1)
        v3 = np.linalg.norm(ev[good], axis=1)
        out[f"{prefix}velocity_rms_mps"] = float(np.sqrt(np.mean(v3**2))) if good.any() else math.nan
        out[f"{prefix}velocity_max_mps"] = float(np.max(v3)) if good.any() else math.nan
        tilt = np.degrees(np.linalg.norm(eth[:, 0:2], axis=1))
        head = np.degrees(np.abs(eth[:, 2]))
        out[f"{prefix}tilt_rms_deg"] = float(np.sqrt(np.mean(tilt**2)))
        out[f"{prefix}tilt_max_deg"] = float(np.max(tilt))
        out[f"{prefix}heading_rms_deg"] = float(np.sqrt(np.mean(head**2)))
        out[f"{prefix}heading_max_deg"] = float(np.max(head))
        fin = np.isfinite(nv)
        out[f"{prefix}nees_mean"] = float(np.mean(nv[fin])) if fin.any() else math.nan
        # share of samples outside +-3 sigma, per axis (N, E, D): position, velocity, attitude
        for name, e_col, s_col in (("position", 2, 12), ("velocity", 5, 15), ("attitude", 8, 18)):
            e, sg = a[:, e_col:e_col + 3], a[:, s_col:s_col + 3]
            ok = np.all(np.isfinite(e), axis=1)
            out[f"{prefix}{name}_outside_3sigma"] = (
                [float(np.mean(np.abs(e[ok, k]) > 3.0 * sg[ok, k])) for k in range(3)] if ok.any() else None)
        out[f"{prefix}samples"] = int(len(a))
        return out

    def consistency(self, stats: dict, prefix: str = "") -> dict:
        """The consistency tests of a run: the mean NEES against its 95 % band (chi-square with NEES_DOF
        degrees of freedom: a run's samples are correlated in time, so one run counts as one independent
        draw of the time-averaged NEES; the bench pools seeds: band of chi2(dof n) / n for n runs), the
        share of samples outside +-3 sigma per axis (expected 0.27 % for a Gaussian error), and the mean
        NIS per sensor with its own 95 % band over the sensor's fused samples."""
        lo, hi = nees_band(NEES_DOF, 1)
        m = stats.get(f"{prefix}nees_mean", math.nan)
        out = {"nees_mean": m, "nees_band_95": [lo, hi], "nees_in_band": bool(lo <= m <= hi) if m == m else None}
        worst = 0.0
        for name in ("position", "velocity", "attitude"):
            v = stats.get(f"{prefix}{name}_outside_3sigma")
            out[f"{name}_outside_3sigma"] = v
            if v:
                worst = max(worst, max(v))
        out["max_outside_3sigma"] = worst
        nis = {}
        for sensor, c in (self.counters or {}).items():
            if c.get("fused") and c.get("dof") and c.get("nis_mean") is not None:
                n = int(c["fused"])
                lo_s, hi_s = nees_band(int(c["dof"]), n)
                nis[sensor] = {"nis_mean": c["nis_mean"], "dof": c["dof"], "band_95": [lo_s, hi_s],
                               "in_band": bool(lo_s <= c["nis_mean"] <= hi_s)}
        out["nis"] = nis
        return out

    def result(self, link: dict) -> dict:
        a = self.table()
        out = {"runs": self.runs, "truth_source": self.truth_source, "nees_dof": NEES_DOF}
        keys = ("position_rms_m", "position_max_m", "velocity_rms_mps", "tilt_rms_deg", "heading_rms_deg",
                "nees_mean")
        for k in keys:
            out[k] = math.nan
        out.update(self._stats(a, ""))
        if len(a):
            out.update(self._stats(a[a[:, 1] > 0.5], "flight_"))
        out["initialised_s"] = None if self.init_t_us is None else self.init_t_us * 1e-6
        out["liftoff_s"] = None if self.liftoff_t_us is None else self.liftoff_t_us * 1e-6
        out["sensors"] = self.counters
        out["consistency"] = self.consistency(out)
        if "flight_nees_mean" in out:
            out["flight_consistency"] = self.consistency(out, "flight_")
        out["link"] = link
        return out
