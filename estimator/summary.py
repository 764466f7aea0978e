"""Errors against truth, NEES, and the end-of-run summary dict.

Errors are truth minus estimate. Position/velocity errors are reported in the local NED frame at the
vehicle (N, E, D); attitude as the global small angle dtheta with q_true = Exp(dtheta) (x) q_est, split
into tilt (|dtheta_N, dtheta_E|) and heading (dtheta_D). NEES = e^T P^-1 e on the 9 error states
(attitude 3, velocity 3, position 3; the 3-dof attitude error, not 4 quaternion components, as
/work/shared/reference/sensors.md prescribes); its expectation is 9 for a consistent filter.
"""

from __future__ import annotations

import math

import numpy as np

from estimator import state as S
from estimator.ekf import qlog, qmul

NEES_IDX = S.nees_indices()
NEES_DOF = len(NEES_IDX)


def dcm_to_quat(c: np.ndarray) -> np.ndarray:
    """Rotation matrix (v_b = C v_a) -> quaternion q_a_to_b [w, x, y, z], w >= 0 (Shepperd's method)."""
    tr = c[0, 0] + c[1, 1] + c[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (c[2, 1] - c[1, 2]) / s, (c[0, 2] - c[2, 0]) / s, (c[1, 0] - c[0, 1]) / s]
    elif c[0, 0] > c[1, 1] and c[0, 0] > c[2, 2]:
        s = math.sqrt(1.0 + c[0, 0] - c[1, 1] - c[2, 2]) * 2
        q = [(c[2, 1] - c[1, 2]) / s, 0.25 * s, (c[0, 1] + c[1, 0]) / s, (c[0, 2] + c[2, 0]) / s]
    elif c[1, 1] > c[2, 2]:
        s = math.sqrt(1.0 + c[1, 1] - c[0, 0] - c[2, 2]) * 2
        q = [(c[0, 2] - c[2, 0]) / s, (c[0, 1] + c[1, 0]) / s, 0.25 * s, (c[1, 2] + c[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + c[2, 2] - c[0, 0] - c[1, 1]) * 2
        q = [(c[1, 0] - c[0, 1]) / s, (c[0, 2] + c[2, 0]) / s, (c[1, 2] + c[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def attitude_error(q_true_ned: np.ndarray, q_est_n0: np.ndarray, c_ned_n0: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(dtheta in local NED (3,) rad, q_est as body-to-local-NED (4,)) for truth q_body_to_ned."""
    q_ned_n0 = dcm_to_quat(c_ned_n0)  # rotates n0 vectors into local NED
    q_est_ned = qmul(q_ned_n0, np.ascontiguousarray(q_est_n0))
    qi = q_est_ned * np.array([1.0, -1.0, -1.0, -1.0])
    dq = qmul(np.ascontiguousarray(q_true_ned, dtype=np.float64), qi)
    return qlog(dq), q_est_ned


def nees(err9: np.ndarray, P: np.ndarray) -> float:
    """e^T P_sub^-1 e for the 9-dof error (theta, vel, pos) and the full covariance P (NE, NE)."""
    Ps = P[np.ix_(NEES_IDX, NEES_IDX)]
    return float(err9 @ np.linalg.solve(Ps, err9))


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

    def add(self, t_us: int, x: np.ndarray, P: np.ndarray, p_true: np.ndarray, v_true: np.ndarray | None,
            dtheta_ned: np.ndarray, c_ned_n0: np.ndarray, flying: bool) -> dict:
        """Record one truth comparison; returns the record (errors NED, sigmas NED, nees)."""
        ep = p_true - x[S.NOMINAL["pos"].idx]
        ev = np.full(3, np.nan) if v_true is None else v_true - x[S.NOMINAL["vel"].idx]
        eth_n0 = c_ned_n0.T @ dtheta_ned
        err9 = np.concatenate([eth_n0, ev, ep])
        nv = nees(err9, P) if v_true is not None else math.nan
        sig_p = np.sqrt(np.maximum(np.diag(c_ned_n0 @ P[S.EP:S.EP + 3, S.EP:S.EP + 3] @ c_ned_n0.T), 0))
        sig_v = np.sqrt(np.maximum(np.diag(c_ned_n0 @ P[S.EV:S.EV + 3, S.EV:S.EV + 3] @ c_ned_n0.T), 0))
        sig_th = np.sqrt(np.maximum(np.diag(c_ned_n0 @ P[S.ETH:S.ETH + 3, S.ETH:S.ETH + 3] @ c_ned_n0.T), 0))
        ep_ned = c_ned_n0 @ ep
        ev_ned = c_ned_n0 @ ev
        row = np.concatenate([[t_us * 1e-6, float(flying)], ep_ned, ev_ned, dtheta_ned, [nv], sig_p, sig_v, sig_th])
        self.rows.append(row)
        return {"x": x.copy(), "flying": flying, "err_pos_ned_m": ep_ned, "err_vel_ned_mps": ev_ned, "err_att_ned_rad": dtheta_ned,
                "sig_pos_ned_m": sig_p, "sig_vel_ned_mps": sig_v, "sig_att_ned_rad": sig_th, "nees": nv}

    def table(self) -> np.ndarray:
        """(n, 22) array: t_s, flying, err_pos NED(3), err_vel NED(3), dtheta NED(3), nees, sig_pos(3),
        sig_vel(3), sig_att(3)."""
        return np.array(self.rows) if self.rows else np.zeros((0, 22))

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
        out[f"{prefix}samples"] = int(len(a))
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
        out["link"] = link
        return out
