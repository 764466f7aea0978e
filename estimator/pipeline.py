"""The in-process estimator: datagrams in, filter, outputs (Rerun, CSV), summary out.

`Estimator(options).feed(datagram, t_recv_s)` is exactly what the UDP and .tlog paths call (only the
transport differs), so the Monte Carlo engine can run it in process:

    est = Estimator(EstimatorOptions(pad=(lat, lon, alt)))
    for datagram in datagrams:
        est.feed(datagram)
    summary = est.finish()          # dict, see estimator.summary

Parts of the estimator in their own modules, re-exported here: the options (`estimator.options`), the
filter's initialisation and alignment (`estimator.initialise`), the hand-over to the compiled loops
(`estimator.batching`).
"""

from __future__ import annotations

import math

import numpy as np

from estimator import ekf as E
from estimator import mounting
from estimator import fastpath as FP
from estimator import state as S
from estimator.align import LiftoffDetector, StaticAccumulator, is_static_sample
from estimator.batching import Batching
from estimator.decode import Decoder, GpsFix, SensorTick, TruthSample, UtcTime
from estimator.earth import LocalFrame
from estimator.fusion import Innovation
from estimator.initialise import MOVING_GPS_FIXES, MOVING_IMU_SAMPLES, Initialisation, wmm_declination_deg, wmm_field
from estimator.options import EstimatorOptions, InitSigma, NoiseParams, apply_sensor_model
from estimator.saturation import BackupNoise, GyroClip, precompensate
from estimator.stream import OK, RESTART, StreamTracker
from estimator.summary import SummaryAccumulator

__all__ = ["Estimator", "EstimatorOptions", "NoiseParams", "InitSigma", "apply_sensor_model", "wmm_field",
           "wmm_declination_deg", "MOVING_IMU_SAMPLES", "MOVING_GPS_FIXES", "FEED_MANY_CHUNK"]

#: datagrams framed and checked at once by `Estimator.feed_many`
FEED_MANY_CHUNK = 4096


class Estimator(Batching, Initialisation):
    """One estimator run (re-initialised on a sender restart). See the module docstring."""

    def __init__(self, options: EstimatorOptions | None = None, sinks: list | None = None):
        self.opt, self.model = apply_sensor_model(options or EstimatorOptions())
        #: the GPS antenna relative to the navigation point (the primary IMU), body axes, m (None: at it)
        lever = np.array(self.model.lever_gps_m(), dtype=np.float64)
        self._lever_gps = lever if lever.any() else None
        self.decoder = Decoder(self.opt.signing_key)
        self.stream = StreamTracker(self.opt.restart_back_s)
        self.sinks = list(sinks or [])
        #: per compiled run since the last hand-over: (raw rows, estimate times, estimates, innovation records,
        #: truth comparisons)
        self._pending: list[tuple] = []
        self.summary = SummaryAccumulator()
        self.gps_dup = 0
        self.truth_without_sensor = 0
        self.highg_used = 0
        m = self.model
        #: the velocity covariance of readings the primary accelerometer cannot give (`estimator.saturation`)
        self.accel_backup = BackupNoise(m.backup_accel_offset_mps2, m.backup_accel_temp_offset_mps2_per_k,
                                        m.backup_accel_scale, m.backup_accel_cross, m.backup_accel_white_mps2_rthz,
                                        self.opt.noise.accel_nd_mps2_rthz, self.opt.accel_range_mps2,
                                        self.opt.init.gyro_gsens)
        self.gyro_clip = GyroClip(m.gyro_range_radps)
        #: body-from-sensor rotations of the parts mounted turned (`estimator.mounting`)
        self._c_imu = {i: mounting.body_from_sensor(o) for i, o in m.imu_orientations_deg.items()}
        self._c_mag = None if m.mag_orientation_deg is None else mounting.body_from_sensor(m.mag_orientation_deg)
        self.utc_unix_us: int | None = None
        self.declination_used_deg: float | None = None
        self.sensor_ticks_in_last_datagram: list[int] = []
        self.gaps: list[dict] = []  # gaps in the IMU stream: start_s, end_s, duration_s, action
        self.last_temp_degc: float | None = None  # the temperature HIL_SENSOR reported with the latest sample
        self._warm = False
        self._wmm_last: tuple | None = None
        self._new_run()

    # ------------------------------------------------------------------ run state
    def _new_run(self) -> None:
        self.filt: E.Ekf | None = None
        self.frame: LocalFrame | None = None
        self.static = StaticAccumulator()
        self.liftoff = LiftoffDetector()
        self.t_us: int | None = None
        self.prev_imu: tuple[int, np.ndarray, np.ndarray] | None = None  # last (t_us, gyro, accel) used
        self.imu_moving_run = 0  # IMU samples in a row that do not look static (before initialisation)
        self.gps_fast_run = 0  # GPS fixes in a row reporting more than 2 m/s
        self.alignment: str | None = None  # "launcher", "static" or "in_flight"
        #: the launcher's tilt against the accelerometer's at alignment, deg, and whether it was refused
        self.launcher_check: dict | None = None
        self.last_mag: tuple[int, np.ndarray] | None = None
        self.last_gps: GpsFix | None = None
        self.last_gps_t_us: int | None = None
        self.last_baro: tuple[int, float] | None = None
        self.gps_f = self.baro_f = self.mag_f = self.rail_f = None
        self.prev_log_t_us = -(10**18)
        self.cov_period_s = 1.0 / self.opt.cov_rate_hz
        # fusion-rate limits (a sample arriving sooner than the period after the last fused one is skipped)
        self.mag_period_us = int(1e6 / self.opt.mag_rate_hz) - 500
        self.baro_period_us = int(1e6 / self.opt.baro_rate_hz) - 500
        self.last_mag_t_us = self.last_baro_t_us = -(10**18)
        self.truth_period_us = int(1e6 / self.opt.truth_rate_hz) - 500
        self.last_truth_t_us = -(10**18)
        self.log_period_us = int(1e6 / self.opt.log_rate_hz)
        # work arrays of feed_many (estimator.fastpath.advance): parameters, and the estimates it logs
        ip = self._fp_ip = np.zeros(FP.I_LEN, dtype=np.int64)
        ip[FP.I_LIFTOFF_N] = self.liftoff.n  # the run's constants; `_advance_batch` sets the rest per call
        ip[FP.I_MAG_PERIOD] = self.mag_period_us
        ip[FP.I_BARO_PERIOD] = self.baro_period_us
        ip[FP.I_USE_MAG] = self.opt.use_mag
        ip[FP.I_USE_BARO] = self.opt.use_baro
        ip[FP.I_LOG_PERIOD] = self.log_period_us
        ip[FP.I_TRUTH_PERIOD] = self.truth_period_us
        fp = self._fp_fp = np.zeros(FP.F_LEN)
        fp[FP.F_GAP_S] = self.opt.gap_s
        fp[FP.F_COV_PERIOD] = self.cov_period_s
        fp[FP.F_G_REF] = self.liftoff.g_ref
        fp[FP.F_LIFTOFF_THR] = self.liftoff.threshold
        fp[FP.F_ACCEL_RANGE] = self.opt.accel_range_mps2
        fp[FP.F_GYRO_RANGE] = self.model.gyro_range_radps
        fp[FP.F_ALIGN_S] = self.opt.align_s
        self._fp_fusion = False  # the fusion constants of fp: set at the first batch with a filter
        self._fp_log = (np.zeros(64, dtype=np.int64), np.zeros((64, S.NX)), np.zeros((64, S.NE, S.NE)))
        self._fp_rec = np.zeros((128, FP.R_LEN))
        self._fp_counts = np.zeros((4, 3))  # `fastpath.count_all_records`: fused, rejected, NIS sum per sensor
        self._fp_sensors: dict | None = None  # the records' sensors and their counters (`_innovation_records`)
        self._fp_truth = np.zeros((64, FP.T_LEN))
        self.summary.new_run()
        for s in self.sinks:
            s.new_run()

    # ------------------------------------------------------------------ entry points
    def feed(self, datagram: bytes, t_recv_s: float | None = None) -> int:
        """Process one datagram. Returns the number of HIL_SENSOR ticks used (for lockstep replies).

        While the decoder vets the senders (`estimator.decode.Decoder`) their datagrams are held; those of
        the sender it comes to trust are processed, in order, when it does. A held datagram's HIL_SENSOR
        ticks count as used for the replies when it arrives (a lockstep sender waits for them), not again
        when it is released."""
        d = self.decoder
        if not d.vetting:
            return self._process(d.decode(datagram), None, [])
        d.decode(datagram)
        primary = self.opt.imu_instance
        held = [t for inst, t in d.held_ticks if inst == primary]
        for group in d.take_released():
            self._process(group, None, [])
        self.sensor_ticks_in_last_datagram = held
        return len(held)

    def _process(self, items: list, tick_t: int | None, used: list[int]) -> int:
        """The decoded items of one datagram, in wire order (`feed`); tick_t and used: the HIL_SENSOR time
        and the times used so far in this datagram (`feed_many` passes the tail of a datagram whose
        leading HIL_SENSOR frames it took itself)."""
        gps: dict[int, GpsFix] = {}
        # secondary IMU instances (e.g. a high-g accelerometer, id 1) of this datagram, by time
        extra: dict[int, list[SensorTick]] = {}
        primary = self.opt.imu_instance
        for it in items:
            if type(it) is SensorTick:
                self._to_body(it)
                if it.instance != primary:
                    extra.setdefault(it.t_us, []).append(it)
        for it in items:
            if type(it) is SensorTick:
                if it.instance != primary:
                    continue
                verdict = self.stream.accept(it.t_us, it.reset)
                if verdict == RESTART:
                    self._flush_run()
                    self._new_run()
                    verdict = OK
                if verdict == OK:
                    self._sensor(it, self._merge_secondary(it, extra.get(it.t_us)))
                    tick_t = it.t_us
                    used.append(it.t_us)
                else:
                    tick_t = None
            elif isinstance(it, TruthSample):
                if it.t_us is None:
                    if tick_t is None:
                        self.truth_without_sensor += 1
                        continue
                    it.t_us = tick_t
                    if tick_t - self.last_truth_t_us >= self.truth_period_us:
                        self._truth(it)
                elif (self.summary.truth_source in (None, it.source) and it.t_us == self.t_us
                      and it.t_us - self.last_truth_t_us >= self.truth_period_us):
                    self._truth(it)
            elif type(it) is UtcTime:
                if it.time_unix_us > 0:
                    self.utc_unix_us = it.time_unix_us
            elif isinstance(it, GpsFix):
                prev = gps.get(it.t_us)
                if prev is None or it.source == "GPS_INPUT":
                    if prev is not None and it.v_ned_mps is None:
                        it.v_ned_mps = prev.v_ned_mps
                    gps[it.t_us] = it
        if gps:
            for t in sorted(gps):
                if self.stream.gps_time_ok(t):  # a time of validity off the sensor timeline: counted, dropped
                    self._gps(gps[t])
        self.sensor_ticks_in_last_datagram = used
        return len(used)

    def feed_many(self, datagrams: list[bytes]) -> None:
        """Process datagrams in order, with the same result as `feed` on each of them in turn.

        Runs of plain IMU samples (datagrams that start with checked HIL_SENSOR frames, with nothing due
        that the compiled loop does not do) go through one compiled loop (`estimator.fastpath`), the
        messages after those frames through `_process`; every other datagram, and the sample that stops a
        run, through `feed`. For recordings and in-process runs, where the datagrams are at hand in batches.
        """
        i, n = 0, len(datagrams)
        while i < n:
            if not self._batch_ready():
                self._hand_over()
                self.feed(datagrams[i])
                i += 1
                continue
            chunk = datagrams[i:i + FEED_MANY_CHUNK]
            d = self.decoder
            sender = (d._want_sys, d._want_comp)
            b = FP.scan(chunk, self.opt.imu_instance, *sender)
            c = self._c_imu.get(self.opt.imu_instance)
            if c is not None:
                mounting.turn_columns(c, b.rows, FP.B_GYRO)
                mounting.turn_columns(c, b.rows, FP.B_ACCEL)
            if self._c_mag is not None:
                mounting.turn_columns(self._c_mag, b.rows, FP.B_MAG)
            j = 0
            while j < len(chunk):
                if b.plain[j] and self._batch_ready():
                    k = self._advance_batch(b, j)
                    if k > j:
                        left = self._fp_ip[FP.I_TAIL_LEFT]
                        if left:  # the other messages after the HIL_SENSOR frames it took (and the SIM_STATE)
                            t = int(b.rows[k - 1, FP.B_T])
                            tail = int(b.rows[k - 1, FP.B_TAIL if left == 1 else FP.B_REST])
                            self._process(self.decoder.decode(chunk[k - 1][tail:]), t, [t])
                        j = k
                        continue
                self._hand_over()
                self.feed(chunk[j])
                j += 1
                if not self._batch_ready() or (d._want_sys, d._want_comp) != sender:  # (a new sender: scan again)
                    break
            self._hand_over()
            i += j

    def _to_body(self, tk: SensorTick) -> None:
        """Turn a tick's readings from its parts' axes into body axes (`estimator.mounting`)."""
        c = self._c_imu.get(tk.instance)
        if c is not None:
            if tk.gyro_radps is not None:
                tk.gyro_radps = mounting.turn(c, tk.gyro_radps)
            if tk.accel_mps2 is not None:
                tk.accel_mps2 = mounting.turn(c, tk.accel_mps2)
        if self._c_mag is not None and tk.mag_uT is not None:
            tk.mag_uT = mounting.turn(self._c_mag, tk.mag_uT)

    def _merge_secondary(self, tk: SensorTick, others: list[SensorTick] | None) -> np.ndarray | bool | None:
        """Use a secondary instance's accelerometer while the primary one saturates (any axis at
        `accel_range_mps2`); take its mag/baro if the primary tick has none. Returns where the tick's
        accelerometer reading comes from (`estimator.saturation`): None the primary, True a backup, else
        the (3,) mask of the primary's clipped axes (saturated with no backup in range)."""
        lim = self.opt.accel_range_mps2
        a = tk.accel_mps2
        sat = a is not None and (abs(a[0]) >= lim or abs(a[1]) >= lim or abs(a[2]) >= lim)
        source = None
        for o in others or ():
            if sat and o.accel_mps2 is not None and max(abs(a) for a in o.accel_mps2) > lim * 0.9:
                tk.accel_mps2 = o.accel_mps2
                self.highg_used += 1
                sat = False
                source = True
            if tk.mag_uT is None and o.mag_uT is not None:
                tk.mag_uT = o.mag_uT
            if tk.pressure_pa is None and o.pressure_pa is not None:
                tk.pressure_pa = o.pressure_pa
                tk.temperature_degc = o.temperature_degc
        return np.abs(np.array(a)) >= lim if sat else source

    def finish(self) -> dict:
        """Flush outputs and return the summary dict (estimator.summary keys)."""
        self._flush_run()
        for s in self.sinks:
            s.close()
        return self.summary_dict()

    def summary_dict(self) -> dict:
        link = self.decoder.counters()
        link.update(self.stream.as_dict())
        link["gps_duplicates"] = self.gps_dup
        link["truth_without_sensor"] = self.truth_without_sensor
        link["highg_accel_used"] = self.highg_used
        link["accel_clipped"] = self.accel_backup.clipped
        link["gps_skipped_saturated"] = self.accel_backup.gps_skipped
        link["gyro_clipped"] = self.gyro_clip.clipped
        link["gyro_clip_restarts"] = self.gyro_clip.restarts
        link["declination_deg"] = self.declination_used_deg
        counters = {}
        if self.gps_f is not None:
            counters = {
                "gps_pos": self.gps_f.pos.as_dict(), "gps_vel": self.gps_f.vel.as_dict(),
                "baro": self.baro_f.count.as_dict(), "mag": self.mag_f.count.as_dict(),
                "rail_vel": self.rail_f.vel.as_dict(), "pad_pos": self.rail_f.pos.as_dict(),
                "rail_guided": self.rail_f.guided.as_dict(),
            }
        self.summary.counters = counters
        res = self.summary.result(link)
        res["alignment"] = self.alignment
        res.update(self.told())
        res["launcher_check"] = self.launcher_check
        res["imu_temperature"] = self._temperature_summary()
        res["gps_integrity"] = None if self.gps_f is None else self.gps_f.integrity.as_dict()
        res["gaps"] = {"count": len(self.gaps), "max_s": max((g["duration_s"] for g in self.gaps), default=0.0),
                       "list": self.gaps[:100]}
        return res

    # ------------------------------------------------------------------ internals
    def _flush_run(self) -> None:
        self._hand_over()
        for s in self.sinks:
            s.flush()

    def _sensor(self, tk: SensorTick, accel_source: np.ndarray | bool | None = None) -> None:
        """One primary IMU tick; accel_source: where its accelerometer reading comes from
        (`_merge_secondary`)."""
        t = tk.t_us
        t_prev = self.t_us
        dt = 0.0 if t_prev is None else (t - t_prev) * 1e-6
        self.t_us = t
        if tk.pressure_pa is not None:
            self.last_baro = (t, tk.pressure_pa)
        # the temperature of this sample (the one that starts the filter: always this path, not the batch's)
        self.last_temp_degc = tk.temperature_degc if tk.temperature_degc is not None else tk.imu_temperature_degc
        if tk.mag_uT is not None:
            self.last_mag = (t, np.array(tk.mag_uT))
        if tk.gyro_radps is None or tk.accel_mps2 is None:
            return
        gyro = np.array(tk.gyro_radps)
        accel = np.array(tk.accel_mps2)
        gyro_clipped = self.gyro_clip.is_clipped(gyro)
        var_th_gyro = None
        if gyro_clipped:  # an unknown excess rate (`estimator.saturation.GyroClip`)
            var_th_gyro = self.gyro_clip.add(t, gyro, dt)
            if var_th_gyro is None and self.filt is not None:  # the attitude is lost: the run ends here
                self.gyro_clip.restarts += 1
                self._flush_run()
                self._new_run()
                self.t_us = t
                self.prev_imu = (t, gyro, accel)
                return
        elif self.gyro_clip.in_row:
            self.gyro_clip.end_run()
        if dt > self.opt.gap_s:
            coast = self.filt is not None and self.prev_imu is not None and dt <= self.opt.max_coast_s
            restart = self.filt is not None and not coast
            self.gaps.append({"start_s": t_prev * 1e-6, "end_s": t * 1e-6, "duration_s": dt,
                              "action": "coasted" if coast else ("restarted" if restart else "none")})
            if coast:
                dt = (t - self._coast(self.prev_imu, t, gyro, accel)) * 1e-6
            elif restart:
                self._flush_run()
                self._new_run()
                self.t_us = t
                dt = 0.0
        self.prev_imu = (t, gyro, accel)
        flying_before = self.liftoff.flying
        self.liftoff.update(t, tk.accel_mps2)
        for s in self.sinks:
            s.raw_imu(t, tk.gyro_radps, tk.accel_mps2, tk.mag_uT, tk.pressure_pa)
        f = self.filt
        if f is None:
            if not self.gyro_clip.quiet(t):  # no alignment while the rate is at the gyro's range
                return
            # at rest or moving? One odd sample (a glitch, a forged frame) is only skipped; motion is
            # MOVING_IMU_SAMPLES in a row that do not look static, or MOVING_GPS_FIXES fixes in a row
            # reporting more than 2 m/s
            imu_moving = self.liftoff.flying or not is_static_sample(gyro, accel)
            self.imu_moving_run = self.imu_moving_run + 1 if imu_moving else 0
            moving = self.imu_moving_run >= MOVING_IMU_SAMPLES or self.gps_fast_run >= MOVING_GPS_FIXES
            if moving:
                if self.static.n_imu:
                    self.static = StaticAccumulator()  # not at rest: what was gathered is no alignment
                if self.opt.flight_align:
                    self._try_init_in_flight(t, accel)
            elif not imu_moving:
                self.static.add_imu(t, gyro, accel)
                if tk.mag_uT is not None:
                    self.static.add_mag(np.array(tk.mag_uT))
                self._try_init(t)
            return
        if tk.imu_temperature_degc is not None:  # the bias's temperature dependence (`ekf.set_temperature`)
            f.temperature(tk.imu_temperature_degc)
        if accel_source is None:
            if self.accel_backup.active:
                self.accel_backup.end_run()
            f.imu(t, gyro, accel, dt)
        else:  # a backup's reading or a clipped one: their errors go into the velocity covariance
            clipped = None if accel_source is True else accel_source
            var_v, var_th = self.accel_backup.add(t, accel, dt, clipped, self.last_temp_degc)
            f.imu(t, gyro, precompensate(f.x, accel) if clipped is None else accel, dt)
            self.accel_backup.to_filter(f, var_v, var_th)
        if var_th_gyro is not None and var_th_gyro.any():
            self.accel_backup.to_filter(f, np.zeros(3), var_th_gyro)
        if f.acc[E.ACC_DT] >= self.cov_period_s - 1e-7:
            f.propagate_covariance()
        innov: list[Innovation] = []
        if tk.mag_uT is not None and self.opt.use_mag and t - self.last_mag_t_us >= self.mag_period_us:
            self.last_mag_t_us = t
            innov.append(self.mag_f.fuse(f, t, tk.mag_uT))
        if tk.pressure_pa is not None and self.opt.use_baro and t - self.last_baro_t_us >= self.baro_period_us:
            self.last_baro_t_us = t
            i = self.baro_f.fuse(f, t, tk.pressure_pa)
            if i is not None:
                innov.append(i)
        if not self.liftoff.flying and self.rail_f.due(t):
            innov.extend(self.rail_f.fuse(f, t))
        elif self.liftoff.flying and self.rail_f.guiding():
            innov.extend(self.rail_f.fuse_guided(f, t))
        if self.liftoff.flying and not flying_before:
            self.summary.liftoff_t_us = t
        if innov:
            for s in self.sinks:
                s.innovations(innov)
        if t // self.log_period_us != self.prev_log_t_us // self.log_period_us:  # on multiples of the period
            self.prev_log_t_us = t
            for s in self.sinks:
                s.estimate(t, f.x, f.P)

    def _coast(self, prev: tuple[int, np.ndarray, np.ndarray], t_us: int, gyro: np.ndarray,
               accel: np.ndarray) -> int:
        """Predict across a gap in the IMU stream, from the last sample used to the one at t_us.

        The missing samples are interpolated linearly between the two real ones, in sub-steps of the
        covariance period, with the covariance propagated as usual: the filter dead-reckons on its
        prediction and its uncertainty grows with the process noise, so the first aiding measurement
        after the gap goes through the ordinary gate (no blind reset). The sample at t_us itself is
        then integrated by the caller over the last sub-interval, from the time returned.
        """
        f = self.filt
        t0, g0, a0 = prev
        span = t_us - t0
        n = max(1, int(math.ceil(span * 1e-6 / self.cov_period_s)))
        t_last = t0
        f.propagate_covariance()
        q_nominal = f.qparams.copy()
        f.qparams[E.Q_ACCEL] += self.opt.coast_accel_sigma_mps2**2 * span * 1e-6
        f.qparams[E.Q_GYRO] += self.opt.coast_gyro_sigma_radps**2 * span * 1e-6
        try:
            for k in range(1, n):
                w = k / n
                tk = t0 + int(round(w * span))
                f.imu(tk, g0 + w * (gyro - g0), a0 + w * (accel - a0), (tk - t_last) * 1e-6)
                t_last = tk
                if f.acc[E.ACC_DT] >= self.cov_period_s - 1e-7:
                    f.propagate_covariance()
            f.propagate_covariance()
        finally:
            f.qparams[:] = q_nominal
        return t_last

    def _temperature_summary(self) -> dict | None:
        """The IMU temperature the bias model ran on (`ekf.set_temperature`): the reference (degC, the first
        usable reading), the latest change from it (K), whether the latest reading was usable; None without
        a filter. Without any usable reading the bias walks kept their temperature part (`estimator.spec`)."""
        f = self.filt
        if f is None:
            return None
        a = f.acc
        have = bool(a[E.ACC_TEMP_HAVE_REF] > 0.5)
        return {"used": have, "reference_degc": float(a[E.ACC_TEMP_REF]) if have else None,
                "change_k": float(a[E.ACC_TEMP_D]) if have else None, "usable": bool(a[E.ACC_TEMP_OK] > 0.5)}

    def told(self) -> dict:
        """What the estimator was told: the survey (values, sigmas and whether they were given or the
        built-in ones), and the sensor model (its source and figures)."""
        o = self.opt
        survey = {
            "pad": None if o.pad is None else list(o.pad),
            "pad_sigma_ned_m": None if o.pad is None else list(self._pad_sigma()),
            "pad_sigma_given": o.pad_sigma_ned_m is not None,
            "launcher_deg": None if o.launcher_deg is None else list(o.launcher_deg),
            "launcher_sigma_deg": (None if o.launcher_deg is None else list(o.launcher_sigma_deg)
                                   if o.launcher_sigma_deg is not None else
                                   [math.degrees(o.init.launcher_pointing_rad)] * 2
                                   + [math.degrees(o.init.launcher_roll_rad)]),
            "launcher_sigma_given": o.launcher_sigma_deg is not None,
        }
        return {"survey": survey, "sensor_model": self.model.as_dict()}

    def _gps(self, fix: GpsFix) -> None:
        if self.last_gps_t_us is not None and fix.t_us <= self.last_gps_t_us:
            self.gps_dup += 1
            return
        self.last_gps_t_us = fix.t_us
        if fix.fix_type >= 3:
            self.last_gps = fix
            if fix.v_ned_mps is not None:
                fast = math.hypot(*fix.v_ned_mps) > 2.0
                self.gps_fast_run = self.gps_fast_run + 1 if fast else 0
        for s in self.sinks:
            s.raw_gps(fix)
        f = self.filt
        if f is None or self.t_us is None:
            return
        o = self.opt
        if o.gps_outage is not None and self.liftoff.flying:
            ts = (fix.t_us - self.liftoff.t_liftoff_us) * 1e-6
            if o.gps_outage[0] <= ts < o.gps_outage[1]:
                return
        if fix.t_us <= self.accel_backup.last_t_us:  # inside a saturated run (`estimator.saturation`)
            self.accel_backup.gps_skipped += 1
            return
        if not o.use_gps_vel:
            fix.v_ned_mps = None
        omega = None
        if self._lever_gps is not None and self.prev_imu is not None:
            omega = self.prev_imu[1] - f.x[S.NOMINAL["gyro_bias"].idx]
        innov = self.gps_f.fuse(f, fix, self.t_us, self._lever_gps, omega)
        if innov:
            for s in self.sinks:
                s.innovations(innov)

    def _truth(self, tr: TruthSample) -> None:
        self.last_truth_t_us = tr.t_us
        f = self.filt
        self.summary.truth_source = tr.source
        if f is None:
            return
        f.propagate_covariance()
        rec, p_true, v_true, q_est_ned = self.summary.add(tr.t_us, f.x, f.P, f.consts, tr.lat_deg, tr.lon_deg, tr.alt_m,
                                                          tr.v_ned_mps, tr.q_body_to_ned, self.liftoff.flying)
        for s in self.sinks:
            s.truth(tr.t_us, p_true, v_true, tr.q_body_to_ned, q_est_ned, rec)
