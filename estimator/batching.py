"""The hand-over of runs of plain IMU samples to the compiled loops (`estimator.fastpath`) and back:
the parameters in, the bookkeeping `feed` would have done for the samples taken out, and the rows to the
sinks (`Batching`, a part of `estimator.pipeline.Estimator`)."""

from __future__ import annotations

import numpy as np

from estimator import fastpath as FP
from estimator import state as S
from estimator.fusion import Innovation, chi2_gate
from estimator.initialise import MOVING_GPS_FIXES
from estimator.summary import TABLE_COLS

_NO_T, _NO_X = np.zeros(0, dtype=np.int64), np.zeros((0, S.NX))  # no estimates logged
#: the sensors of the compiled loop's innovation records: code -> (name, measurement dimension)
_SENSORS = {FP.SENSOR_MAG: ("mag", 3), FP.SENSOR_BARO: ("baro", 1), FP.SENSOR_RAIL_VEL: ("rail_vel", 3),
            FP.SENSOR_PAD_POS: ("pad_pos", 3)}


class Batching:
    """The compiled path of `estimator.pipeline.Estimator.feed_many` (its run state and the work arrays
    of `_new_run`)."""

    def _sink_split(self) -> tuple[list, list, bool]:
        """(`_free`, `_ordered`, whether a sink reads the logged covariances), worked out once per list of
        sinks (this runs for every compiled run)."""
        key = tuple(map(id, self.sinks))
        split = getattr(self, "_split", None)
        if split is None or split[0] != key:
            free = [s for s in self.sinks if getattr(s, "order_free", False) and hasattr(s, "add_blocks")]
            ordered = [s for s in self.sinks if not (getattr(s, "order_free", False) and hasattr(s, "add_blocks"))]
            split = self._split = (key, free, ordered, any(getattr(s, "uses_covariance", True) for s in self.sinks))
        return split[1], split[2], split[3]

    @property
    def _free(self) -> list:
        """The sinks that take the compiled runs' rows in hand-overs (`_hand_over`, `RerunSink.add_blocks`)."""
        return self._sink_split()[0]

    @property
    def _ordered(self) -> list:
        """The other sinks: run by run, in the order of the per-datagram hooks."""
        return self._sink_split()[1]

    def _batch_ready(self) -> bool:
        """Whether the compiled loops may take samples now: an unsigned stream from a known sender, a
        learned time grid with no candidate timeline pending; and a running filter (`fastpath.advance`)
        or, before it starts, a vehicle on the pad that is not yet seen moving (`fastpath.advance_static`)."""
        st = self.stream
        if not (self.decoder.key is None and not self.decoder.vetting and st.grid.tol_us is not None
                and st.nominal_step_us is not None and not st.cand and self.t_us is not None
                and self.t_us == st.last_t_us and self.prev_imu is not None):
            return False
        if self.filt is not None:  # not while the rail guides the vehicle (`RailFusion.fuse_guided`)
            return self.rail_f is not None and not (self.liftoff.flying and self.rail_f.guiding())
        return not self.liftoff.flying and self.gps_fast_run < MOVING_GPS_FIXES

    def _advance_batch(self, b: FP.Batch, j0: int) -> int:
        """`fastpath.advance` (or, before the filter starts, `advance_static`) from sample j0 of batch b,
        then the bookkeeping `feed` would have done for the samples it took. Returns the index of the first
        sample not taken."""
        st, f = self.stream, self.filt
        ip = self._fp_ip
        ip[FP.I_LAST_T] = st.last_t_us
        ip[FP.I_PERIOD] = st.grid.period_us
        ip[FP.I_TOL] = st.grid.tol_us
        ip[FP.I_BIG_STEP] = st.big_step_us
        ip[FP.I_NOMINAL] = st.nominal_step_us
        ip[FP.I_LIFTOFF_COUNT] = self.liftoff.count
        ip[FP.I_LAST_TRUTH] = self.last_truth_t_us
        fp = self._fp_fp
        if f is None:
            return self._advance_static(b, j0)
        ip[FP.I_FLYING] = self.liftoff.flying
        ip[FP.I_LAST_MAG] = self.last_mag_t_us
        ip[FP.I_LAST_BARO] = self.last_baro_t_us
        ip[FP.I_RAIL_LAST] = -1 if self.rail_f.last_t_us is None else self.rail_f.last_t_us
        ip[FP.I_PREV_LOG] = self.prev_log_t_us
        ip[FP.I_N_LOG] = 0
        ip[FP.I_N_REC] = 0
        ip[FP.I_N_TRUTH] = 0
        if not self._fp_fusion:  # the fusion constants, once the filter (and its fusion modules) exist
            self._fp_fusion = True
            fp[FP.F_RAIL_DUE] = 1.0 / self.rail_f.p.rate_hz - 1e-9
            fp[FP.F_MAG_VAR] = self.mag_f.p.noise_uT**2
            fp[FP.F_MAG_GATE] = chi2_gate(3, self.mag_f.p.gate_prob)
            fp[FP.F_MAG_GRAD:FP.F_MAG_GRAD + 9] = self.mag_f.grad_n0
            fp[FP.F_BARO_VAR] = self.baro_f.p.noise_m**2
            fp[FP.F_BARO_GATE] = chi2_gate(1, self.baro_f.p.gate_prob)
            rp = self.rail_f.p
            fp[FP.F_RAIL_VEL_VAR] = rp.vel_sigma_mps**2
            fp[FP.F_RAIL_POS_VAR] = rp.pos_sigma_m**2
            fp[FP.F_RAIL_GATE] = chi2_gate(3, rp.gate_prob)
            if self.rail_f.pad is not None:
                fp[FP.F_PAD:FP.F_PAD + 3] = self.rail_f.pad
            self._fp_ip[FP.I_HAS_PAD] = self.rail_f.pad is not None
        log_t, log_x, log_p = self._fp_log
        recs = self._fp_rec
        # the logged covariances are copied only for a sink that reads them (`Sink.estimate_block`)
        free, ordered, reads_cov = self._sink_split()
        ip[FP.I_LOG_P] = reads_cov
        k = FP.advance(j0, b.rows, ip, fp, f.x, f.P, f.acc, f.hist, f.consts, f.qparams, log_t, log_x, log_p,
                       recs, self._fp_truth)
        if k == j0:
            return k
        if self.accel_backup.active:  # the primary's own readings again: a backup run is over
            self.accel_backup.end_run()
        self.last_mag_t_us = int(ip[FP.I_LAST_MAG])
        self.last_baro_t_us = int(ip[FP.I_LAST_BARO])
        if ip[FP.I_RAIL_LAST] >= 0:
            self.rail_f.last_t_us = int(ip[FP.I_RAIL_LAST])
        self._taken(b, j0, k)
        n_log = int(ip[FP.I_N_LOG])
        if n_log:
            self.prev_log_t_us = int(ip[FP.I_PREV_LOG])
        n_rec = int(ip[FP.I_N_REC])
        recs = self._innovation_records(n_rec) if n_rec else None
        if n_log:
            for s in ordered:
                s.estimate_block(log_t[:n_log], log_x[:n_log], log_p[:n_log] if ip[FP.I_LOG_P] else None)
        n_truth = int(ip[FP.I_N_TRUTH])
        truth = self._truth_rows(n_truth) if n_truth else None
        if free:
            self._pending.append((b.rows[j0:k], log_t[:n_log].copy(), log_x[:n_log].copy(), recs, truth))
        return k

    def _hand_over(self) -> None:
        """Hand the rows of the compiled runs since the last hand-over to the order-free sinks (`add_blocks`)
        at once: before any datagram goes through `feed`, and at the end of each chunk of `feed_many`."""
        pend = self._pending
        if not pend:
            return
        self._pending = []
        raw = np.concatenate([p[0] for p in pend]) if len(pend) > 1 else pend[0][0]
        raw_ends = np.cumsum([len(p[0]) for p in pend])
        est_t = np.concatenate([p[1] for p in pend])
        est_x = np.concatenate([p[2] for p in pend])
        est_ends = np.cumsum([len(p[1]) for p in pend])
        recs = [p[3] for p in pend if p[3] is not None]
        innov = []
        if recs:
            recs = np.concatenate(recs)
            for code, (name, m) in _SENSORS.items():
                r = recs[recs[:, FP.R_SENSOR] == code]
                if len(r):
                    innov.append((name, r[:, FP.R_T].astype(np.int64), r[:, FP.R_R:FP.R_R + m],
                                  r[:, FP.R_VAR:FP.R_VAR + m], r[:, FP.R_TR]))
        truths = [p[4] for p in pend if p[4] is not None]
        truth = None
        if truths:
            tb = np.concatenate(truths)
            truth = (tb[:, FP.T_T].astype(np.int64), tb[:, FP.T_P:FP.T_P + 3], tb[:, FP.T_V:FP.T_V + 3],
                     tb[:, FP.T_QT:FP.T_QT + 4], tb[:, FP.T_QE:FP.T_QE + 4], tb[:, FP.T_ROW:FP.T_ROW + TABLE_COLS])
        t_us = raw[:, FP.B_T].astype(np.int64)
        raw_args = (t_us, raw[:, FP.B_GYRO:FP.B_GYRO + 3], raw[:, FP.B_ACCEL:FP.B_ACCEL + 3],
                    raw[:, FP.B_MAG:FP.B_MAG + 3], raw[:, FP.B_HAS_MAG] != 0.0, raw[:, FP.B_P],
                    raw[:, FP.B_HAS_BARO] != 0.0)
        for s in self._free:
            s.add_blocks(raw_args, raw_ends, est_t, est_x, est_ends, innov, truth)

    def _advance_static(self, b: FP.Batch, j0: int) -> int:
        """`_advance_batch` before the filter starts: `fastpath.advance_static`, then the bookkeeping of the
        rest accumulator (see `_sensor`)."""
        ip = self._fp_ip
        a = self.static
        ip[FP.I_T0] = -1 if a.t0_us is None else a.t0_us
        ip[FP.I_N_IMU] = a.n_imu
        ip[FP.I_N_MAG] = a.n_mag
        ip[FP.I_HAVE_POS] = self.opt.pad is not None or self.last_gps is not None
        sums = np.concatenate((a.f_sum, a.w_sum, a.m_sum))
        k = FP.advance_static(j0, b.rows, ip, self._fp_fp, sums)
        if k == j0:
            return k
        a.t0_us = int(ip[FP.I_T0])
        a.n_imu = int(ip[FP.I_N_IMU])
        a.n_mag = int(ip[FP.I_N_MAG])
        a.f_sum, a.w_sum, a.m_sum = sums[0:3], sums[3:6], sums[6:9]
        self.imu_moving_run = 0  # every sample taken looked static
        if ip[FP.I_LAST_TRUTH] != self.last_truth_t_us:  # `_truth` without a filter
            self.last_truth_t_us = int(ip[FP.I_LAST_TRUTH])
            self.summary.truth_source = "SIM_STATE"
        self._taken(b, j0, k)
        if self._free:
            self._pending.append((b.rows[j0:k], _NO_T, _NO_X, None, None))
        return k

    def _taken(self, b: FP.Batch, j0: int, k: int) -> None:
        """The bookkeeping of feed / _sensor for the samples j0 .. k-1 that a compiled loop took (counters,
        stream, lift-off count, last readings, raw channels to the sinks)."""
        ip = self._fp_ip
        st = self.stream
        r = b.rows[j0:k]
        m = k - j0
        left = int(ip[FP.I_TAIL_LEFT])  # the last datagram's tail is decoded (and counted) by the caller
        frames, foreign, n_sim, i_baro, i_mag = FP.taken_counts(r, left)
        c = self.decoder.c
        c.datagrams += m - (left != 0)
        self.decoder._trusted_dg = c.datagrams
        c.foreign_sender += foreign
        c.messages += frames
        c.by_type["HIL_SENSOR"] = c.by_type.get("HIL_SENSOR", 0) + frames
        if n_sim:  # SIM_STATEs the loop took (compared or not due): counted as decoded
            c.messages += n_sim
            c.by_type["SIM_STATE"] = c.by_type.get("SIM_STATE", 0) + n_sim
        t_us = r[:, FP.B_T].astype(np.int64)
        t_last = int(t_us[-1])
        st.received += m
        st.last_t_us = t_last
        st.remember_many(t_us)
        self.liftoff.count = int(ip[FP.I_LIFTOFF_COUNT])
        self.t_us = t_last
        if i_baro >= 0:
            self.last_baro = (int(t_us[i_baro]), float(r[i_baro, FP.B_P]))
        if i_mag >= 0:
            self.last_mag = (int(t_us[i_mag]), r[i_mag, FP.B_MAG:FP.B_MAG + 3].copy())
        last = r[-1]
        self.prev_imu = (t_last, last[FP.B_GYRO:FP.B_GYRO + 3].copy(), last[FP.B_ACCEL:FP.B_ACCEL + 3].copy())
        self.sensor_ticks_in_last_datagram = [t_last]
        if self._ordered:
            has_mag = r[:, FP.B_HAS_MAG] != 0.0
            has_baro = r[:, FP.B_HAS_BARO] != 0.0
            for s in self._ordered:
                s.raw_imu_block(t_us, r[:, FP.B_GYRO:FP.B_GYRO + 3], r[:, FP.B_ACCEL:FP.B_ACCEL + 3],
                                r[:, FP.B_MAG:FP.B_MAG + 3], has_mag, r[:, FP.B_P], has_baro)

    def _truth_rows(self, n: int) -> np.ndarray:
        """The first n truth comparisons of `fastpath.advance` into the summary and the sinks (the rest of
        `_truth` for a SIM_STATE): as columns to a sink with `truth_block` (`RerunSink`), else row by row
        (`Sink.truth`)."""
        self.summary.truth_source = "SIM_STATE"
        flying = self.liftoff.flying
        tb = self._fp_truth[:n]
        recs = [self.summary.add_row(o[FP.T_ROW:FP.T_ROW + TABLE_COLS].copy(), o[FP.T_X:FP.T_X + S.NX].copy(), flying)
                for o in tb]
        times = tb[:, FP.T_T].astype(np.int64)
        for s in self._ordered:
            block = getattr(s, "truth_block", None)
            if block is not None:
                block(times, tb[:, FP.T_P:FP.T_P + 3], tb[:, FP.T_V:FP.T_V + 3], tb[:, FP.T_QT:FP.T_QT + 4],
                      tb[:, FP.T_QE:FP.T_QE + 4], tb[:, FP.T_ROW:FP.T_ROW + TABLE_COLS])
                continue
            for i, o in enumerate(tb):
                s.truth(int(times[i]), o[FP.T_P:FP.T_P + 3].copy(), o[FP.T_V:FP.T_V + 3].copy(),
                        tuple(o[FP.T_QT:FP.T_QT + 4].tolist()), o[FP.T_QE:FP.T_QE + 4].copy(), recs[i])
        self.last_truth_t_us = int(times[-1])
        return tb.copy() if self._free else tb

    def _innovation_records(self, n: int) -> np.ndarray:
        """The first n records of `fastpath.advance` counted (in order, as the fusion modules count them) and
        handed to the sinks: as columns per sensor to a sink with `innovation_block` (`RerunSink`), else
        as `estimator.fusion.Innovation`s grouped by sample (`Sink.innovations`)."""
        recs = self._fp_rec[:n]
        sensors = self._fp_sensors
        if sensors is None or sensors[FP.SENSOR_MAG][2] is not self.mag_f.count:  # once per filter
            sensors = self._fp_sensors = {
                FP.SENSOR_MAG: ("mag", 3, self.mag_f.count), FP.SENSOR_BARO: ("baro", 1, self.baro_f.count),
                FP.SENSOR_RAIL_VEL: ("rail_vel", 3, self.rail_f.vel),
                FP.SENSOR_PAD_POS: ("pad_pos", 3, self.rail_f.pos)}
        present = []
        counts = self._fp_counts
        for k, (_name, _m, counter) in enumerate(sensors.values()):
            counts[k, 2] = counter.nis_sum
        FP.count_all_records(recs, counts)
        for k, (code, (_name, m, counter)) in enumerate(sensors.items()):  # `Counter.count` of each record, in order
            fused, rejected = int(counts[k, 0]), int(counts[k, 1])
            counter.nis_sum = float(counts[k, 2])
            if fused or rejected:
                present.append(code)
                counter.fused += fused
                counter.rejected += rejected
                if fused:
                    counter.dof = m
        groups: list[list[Innovation]] | None = None
        free, ordered, _log_p = self._sink_split()
        for s in ordered:
            block = getattr(s, "innovation_block", None)
            if block is not None:
                for code in present:
                    name, m, _counter = sensors[code]
                    r = recs[recs[:, FP.R_SENSOR] == code]
                    block(name, r[:, FP.R_T].astype(np.int64), r[:, FP.R_R:FP.R_R + m], r[:, FP.R_VAR:FP.R_VAR + m],
                          r[:, FP.R_TR])
                continue
            if groups is None:
                groups = []
                t_prev = None
                for row in recs:
                    name, m, _counter = sensors[float(row[FP.R_SENSOR])]
                    t = int(row[FP.R_T])
                    rec = Innovation(name, t, row[FP.R_Z:FP.R_Z + m].copy(), row[FP.R_R:FP.R_R + m].copy(),
                                     row[FP.R_VAR:FP.R_VAR + m].copy(), float(row[FP.R_NIS]), float(row[FP.R_TR]),
                                     bool(row[FP.R_OK]))
                    if t == t_prev:
                        groups[-1].append(rec)
                    else:
                        groups.append([rec])
                        t_prev = t
            for g in groups:
                s.innovations(g)
        return recs.copy() if free else recs
