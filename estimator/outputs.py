"""Output sinks of the pipeline (Rerun recording, estimates CSV). Base class with no-op hooks.

Hooks are called by `estimator.pipeline.Estimator`; times are integer microseconds of simulation time,
positions/velocities in the launch frame n0 (metres, m/s) unless named otherwise.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from estimator import state as S


class Sink:
    def new_run(self) -> None: ...
    def initialised(self, frame, t_us: int) -> None: ...
    def raw_imu(self, t_us: int, gyro, accel, mag_uT, pressure_pa) -> None: ...

    def raw_imu_block(self, t_us: np.ndarray, gyro: np.ndarray, accel: np.ndarray, mag_uT: np.ndarray,
                      has_mag: np.ndarray, pressure_pa: np.ndarray, has_baro: np.ndarray) -> None:
        """Consecutive raw samples at once (`Estimator.feed_many`): rows of (k, 3) arrays, with has_mag and
        has_baro saying which rows carry a magnetometer / barometer reading. The same as `raw_imu` on
        each row in turn, which is what this default does when a sink overrides `raw_imu` only."""
        if type(self).raw_imu is Sink.raw_imu:
            return
        for i in range(len(t_us)):
            self.raw_imu(int(t_us[i]), tuple(gyro[i].tolist()), tuple(accel[i].tolist()),
                         tuple(mag_uT[i].tolist()) if has_mag[i] else None,
                         float(pressure_pa[i]) if has_baro[i] else None)

    def raw_gps(self, fix) -> None: ...
    def estimate(self, t_us: int, x: np.ndarray, P: np.ndarray) -> None: ...

    def estimate_block(self, t_us: np.ndarray, x: np.ndarray, P: np.ndarray) -> None:
        """Consecutive logged estimates at once (`Estimator.feed_many`): times (k,), states (k, NX) and
        covariances (k, NE, NE). The same as `estimate` on each row in turn (this default)."""
        if type(self).estimate is Sink.estimate:
            return
        for i in range(len(t_us)):
            self.estimate(int(t_us[i]), x[i], P[i])

    def innovations(self, records: list) -> None: ...
    def truth(self, t_us: int, p_true, v_true, q_true_ned, q_est_ned, rec: dict) -> None: ...
    def flush(self) -> None: ...
    def close(self) -> None: ...


CSV_COLUMNS = (
    ["t_s", "flying"]
    + [f"est_pos_{a}_m" for a in "ned"] + [f"true_pos_{a}_m" for a in "ned"]
    + [f"est_vel_{a}_mps" for a in "ned"] + [f"true_vel_{a}_mps" for a in "ned"]
    + ["est_roll_deg", "est_pitch_deg", "est_yaw_deg", "true_roll_deg", "true_pitch_deg", "true_yaw_deg"]
    + [f"err_pos_{a}_m" for a in "ned"] + [f"sig3_pos_{a}_m" for a in "ned"]
    + [f"err_vel_{a}_mps" for a in "ned"] + [f"sig3_vel_{a}_mps" for a in "ned"]
    + [f"err_att_{a}_deg" for a in "ned"] + [f"sig3_att_{a}_deg" for a in "ned"]
    + ["nees"]
)


class CsvSink(Sink):
    """Per truth sample: estimate, truth, error and 3-sigma (launch-frame n0 axes for positions,
    i.e. north/east/down at the pad; errors in local NED at the vehicle), for thesis-style figures."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.f = open(self.path, "w", newline="")
        self.w = csv.writer(self.f)
        self.w.writerow(CSV_COLUMNS)
        self.x = None
        self.flying = False
        self.n = 0

    def estimate(self, t_us, x, P):
        pass

    def truth(self, t_us, p_true, v_true, q_true_ned, q_est_ned, rec):
        from estimator.align import quat_to_euler

        rec_x = rec.get("x")
        e = [math.degrees(a) for a in quat_to_euler(np.asarray(q_est_ned))]
        tr = [math.degrees(a) for a in quat_to_euler(np.asarray(q_true_ned))]
        vt = [math.nan] * 3 if v_true is None else list(v_true)
        row = ([t_us * 1e-6, int(rec["flying"])] + list(rec_x[S.NOMINAL["pos"].idx]) + list(p_true)
               + list(rec_x[S.NOMINAL["vel"].idx]) + vt + e + tr
               + list(rec["err_pos_ned_m"]) + list(3 * rec["sig_pos_ned_m"])
               + list(rec["err_vel_ned_mps"]) + list(3 * rec["sig_vel_ned_mps"])
               + list(np.degrees(rec["err_att_ned_rad"])) + list(np.degrees(3 * rec["sig_att_ned_rad"]))
               + [rec["nees"]])
        self.w.writerow([f"{v:.6g}" if isinstance(v, float) else v for v in row])
        self.n += 1
        if self.n % 500 == 0:
            self.f.flush()

    def flush(self):
        self.f.flush()

    def close(self):
        if not self.f.closed:
            self.f.close()
