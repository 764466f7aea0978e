"""The in-process estimator: datagrams in, filter, outputs (Rerun, CSV), summary out.

`Estimator(options).feed(datagram, t_recv_s)` is exactly what the UDP and .tlog paths call (only the
transport differs), so the Monte Carlo engine can run it in process:

    est = Estimator(EstimatorOptions(pad=(lat, lon, alt)))
    for datagram in datagrams:
        est.feed(datagram)
    summary = est.finish()          # dict, see estimator.summary
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from estimator import ekf as E
from estimator import state as S
from estimator.align import LiftoffDetector, StaticAccumulator, coarse_alignment
from estimator.decode import Decoder, GpsFix, SensorTick, TruthSample, UtcTime
from estimator.earth import LocalFrame
from estimator.fusion import Innovation
from estimator.fusion.baro import BaroFusion, BaroParams, pressure_altitude_m
from estimator.fusion.gps import GpsFusion, GpsParams
from estimator.fusion.mag import MagFusion, MagParams
from estimator.fusion.rail import RailFusion, RailParams
from estimator.stream import OK, RESTART, StreamTracker
from estimator.summary import SummaryAccumulator, attitude_error


def wmm_declination_deg(lat_deg: float, lon_deg: float, alt_m: float, utc_unix_us: int | None) -> float:
    """Magnetic declination (deg, east positive) from the World Magnetic Model (pygeomag) at the given place,
    on the stream's date (SYSTEM_TIME) or today. 0 if pygeomag is missing or the date is outside the model."""
    try:
        import datetime as _dt

        from pygeomag import GeoMag
    except ImportError:
        return 0.0
    when = (_dt.datetime.fromtimestamp(utc_unix_us * 1e-6, _dt.timezone.utc) if utc_unix_us
            else _dt.datetime.now(_dt.timezone.utc))
    start = _dt.datetime(when.year, 1, 1, tzinfo=_dt.timezone.utc)
    days = (_dt.datetime(when.year + 1, 1, 1, tzinfo=_dt.timezone.utc) - start).days
    year = when.year + (when - start).days / days
    try:
        return float(GeoMag().calculate(lat_deg, lon_deg, alt_m / 1000.0, year, allow_date_outside_lifespan=True).d)
    except Exception:
        return 0.0


@dataclass
class NoiseParams:
    """Process noise (continuous white-noise densities and random walks), SI; mag in uT."""

    # Tuned on the default thesis flight (BMI088 + RM3100 + MS5611 + u-blox M9 presets). The gyro figures
    # are inflated over the datasheet's 2.4e-4 rad/s/sqrt(Hz) to cover unmodelled misalignment, scale-factor
    # and g-sensitivity errors; the mag noise covers the WMM field change along the trajectory.
    gyro_nd_radps_rthz: float = 3.0e-3
    accel_nd_mps2_rthz: float = 1.0e-2
    gyro_bias_rw: float = 1.0e-4  # rad/s/sqrt(s) (temperature drift, g-sensitivity)
    accel_bias_rw: float = 1.0e-3  # m/s^2/sqrt(s)
    mag_earth_rw_uT: float = 0.01  # uT/sqrt(s)
    mag_bias_rw_uT: float = 0.01
    baro_bias_rw_m: float = 0.3  # m/sqrt(s)
    gps_gm_sigma_h_m: float | None = None  # None: from the first fix's eph (else 1.6)
    gps_gm_sigma_v_m: float | None = None  # None: from epv (else 3.0)
    gps_gm_tau_s: float = 100.0  # u-blox M9 preset (the default suite); MATLAB's DecayFactor 0.999 at 1 Hz is 1000 s


@dataclass
class InitSigma:
    """1-sigma initial uncertainties."""

    tilt_rad: float = math.radians(1.0)
    heading_rad: float = math.radians(10.0)
    vel_mps: float = 0.1
    gyro_bias_radps: float = 2.0e-3
    accel_bias_mps2: float = 0.1
    mag_earth_uT: float = 3.0
    mag_bias_uT: float = 2.0
    baro_bias_m: float = 5.0
    pad_pos_m: float = 0.05
    #: accelerometer cross-axis sensitivity, 1 sigma per term (BMI088 datasheet: 0.5 % typ.; the
    #: bench calibration PX4 does estimates offsets and scale only, not the cross-axis terms)
    accel_misalign: float = 0.005


@dataclass
class EstimatorOptions:
    """Everything the estimator needs besides the stream.

    pad: surveyed launch-pad (lat deg, lon deg, ellipsoidal alt m) or None (origin = first GPS fix).
    declination_deg: magnetic declination for the initial heading (None: 0, heading found in flight).
    """

    pad: tuple[float, float, float] | None = None
    declination_deg: float | None = None
    align_s: float = 2.0
    cov_rate_hz: float = 200.0
    mag_rate_hz: float = 50.0  # fuse the magnetometer at most this often (the RM3100 preset streams 100 Hz)
    baro_rate_hz: float = 25.0  # and the barometer (MS5611 preset: 50 Hz)
    truth_rate_hz: float = 25.0  # compare with truth (summary, NEES, Rerun truth, CSV) at most this often
    log_rate_hz: float = 100.0
    restart_back_s: float = 1.0
    signing_key: bytes | None = None
    use_mag: bool = True
    use_baro: bool = True
    use_gps_vel: bool = True
    noise: NoiseParams = field(default_factory=NoiseParams)
    init: InitSigma = field(default_factory=InitSigma)
    gps: GpsParams = field(default_factory=GpsParams)
    baro: BaroParams = field(default_factory=BaroParams)
    mag: MagParams = field(default_factory=MagParams)
    rail: RailParams = field(default_factory=RailParams)
    imu_instance: int = 0  # the primary IMU (gyro + accel); others back up a saturated accelerometer
    accel_range_mps2: float = 0.995 * 24 * 9.80665  # primary accel saturation (BMI088 +-24 g)
    gps_outage: tuple[float, float] | None = None  # (start s, end s) after lift-off: ignore GPS (tests)


class Estimator:
    """One estimator run (re-initialised on a sender restart). See the module docstring."""

    def __init__(self, options: EstimatorOptions | None = None, sinks: list | None = None):
        self.opt = options or EstimatorOptions()
        self.decoder = Decoder(self.opt.signing_key)
        self.stream = StreamTracker(self.opt.restart_back_s)
        self.sinks = list(sinks or [])
        self.summary = SummaryAccumulator()
        self.gps_dup = 0
        self.truth_without_sensor = 0
        self.highg_used = 0
        self.utc_unix_us: int | None = None
        self.declination_used_deg: float | None = None
        self.sensor_ticks_in_last_datagram: list[int] = []
        self._warm = False
        self._new_run()

    # ------------------------------------------------------------------ run state
    def _new_run(self) -> None:
        self.filt: E.Ekf | None = None
        self.frame: LocalFrame | None = None
        self.static = StaticAccumulator()
        self.liftoff = LiftoffDetector()
        self.t_us: int | None = None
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
        self.summary.new_run()
        for s in self.sinks:
            s.new_run()

    # ------------------------------------------------------------------ entry points
    def feed(self, datagram: bytes, t_recv_s: float | None = None) -> int:
        """Process one datagram. Returns the number of HIL_SENSOR ticks used (for lockstep replies)."""
        items = self.decoder.decode(datagram)
        used: list[int] = []
        tick_t = None
        gps: dict[int, GpsFix] = {}
        # secondary IMU instances (e.g. a high-g accelerometer, id 1) of this datagram, by time
        extra: dict[int, list[SensorTick]] = {}
        primary = self.opt.imu_instance
        for it in items:
            if type(it) is SensorTick and it.instance != primary:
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
                    self._merge_secondary(it, extra.get(it.t_us))
                    self._sensor(it)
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
                self._gps(gps[t])
        self.sensor_ticks_in_last_datagram = used
        return len(used)

    def _merge_secondary(self, tk: SensorTick, others: list[SensorTick] | None) -> None:
        """Use a secondary instance's accelerometer while the primary one saturates (any axis at
        `accel_range_mps2`); take its mag/baro if the primary tick has none."""
        if not others:
            return
        lim = self.opt.accel_range_mps2
        a = tk.accel_mps2
        sat = a is not None and (abs(a[0]) >= lim or abs(a[1]) >= lim or abs(a[2]) >= lim)
        for o in others:
            if sat and o.accel_mps2 is not None and max(abs(a) for a in o.accel_mps2) > lim * 0.9:
                tk.accel_mps2 = o.accel_mps2
                self.highg_used += 1
                sat = False
            if tk.mag_uT is None and o.mag_uT is not None:
                tk.mag_uT = o.mag_uT
            if tk.pressure_pa is None and o.pressure_pa is not None:
                tk.pressure_pa = o.pressure_pa
                tk.temperature_degc = o.temperature_degc

    def finish(self) -> dict:
        """Flush outputs and return the summary dict (estimator.summary keys)."""
        self._flush_run()
        for s in self.sinks:
            s.close()
        return self.summary_dict()

    def summary_dict(self) -> dict:
        link = self.decoder.c.as_dict()
        link.update(self.stream.as_dict())
        link["gps_duplicates"] = self.gps_dup
        link["truth_without_sensor"] = self.truth_without_sensor
        link["highg_accel_used"] = self.highg_used
        link["declination_deg"] = self.declination_used_deg
        counters = {}
        if self.gps_f is not None:
            counters = {
                "gps_pos": self.gps_f.pos.as_dict(), "gps_vel": self.gps_f.vel.as_dict(),
                "baro": self.baro_f.count.as_dict(), "mag": self.mag_f.count.as_dict(),
                "rail_vel": self.rail_f.vel.as_dict(), "pad_pos": self.rail_f.pos.as_dict(),
            }
        self.summary.counters = counters
        return self.summary.result(link)

    # ------------------------------------------------------------------ internals
    def _flush_run(self) -> None:
        for s in self.sinks:
            s.flush()

    def _sensor(self, tk: SensorTick) -> None:
        t = tk.t_us
        dt = 0.0 if self.t_us is None else (t - self.t_us) * 1e-6
        self.t_us = t
        if tk.pressure_pa is not None:
            self.last_baro = (t, tk.pressure_pa)
        if tk.gyro_radps is None or tk.accel_mps2 is None:
            return
        gyro = np.array(tk.gyro_radps)
        accel = np.array(tk.accel_mps2)
        flying_before = self.liftoff.flying
        self.liftoff.update(t, tk.accel_mps2)
        for s in self.sinks:
            s.raw_imu(t, tk.gyro_radps, tk.accel_mps2, tk.mag_uT, tk.pressure_pa)
        f = self.filt
        if f is None:
            if not self.liftoff.flying:
                self.static.add_imu(t, gyro, accel)
                if tk.mag_uT is not None:
                    self.static.add_mag(np.array(tk.mag_uT))
            self._try_init(t)
            return
        if dt > 0.5:  # a long gap: restart the trapezoid, do not integrate across it
            f.acc[E.ACC_HAVE_PREV] = 0.0
            dt = 0.0
        f.imu(t, gyro, accel, dt)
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
        if self.liftoff.flying and not flying_before:
            self.summary.liftoff_t_us = t
        if innov:
            for s in self.sinks:
                s.innovations(innov)
        if t // self.log_period_us != self.prev_log_t_us // self.log_period_us:  # on multiples of the period
            self.prev_log_t_us = t
            for s in self.sinks:
                s.estimate(t, f.x, f.P)

    def _try_init(self, t: int) -> None:
        o = self.opt
        have_pos = o.pad is not None or self.last_gps is not None
        if self.static.span_s(t) < o.align_s or self.static.n_imu < 10 or not have_pos:
            return
        if o.pad is not None:
            frame = LocalFrame(*o.pad)
        else:
            g = self.last_gps
            frame = LocalFrame(g.lat_deg, g.lon_deg, g.alt_m)
        self.frame = frame
        decl_deg = o.declination_deg
        if decl_deg is None:
            lat, lon, alt = frame.n0_to_geodetic(np.zeros(3))
            decl_deg = wmm_declination_deg(lat, lon, alt, self.utc_unix_us)
        self.declination_used_deg = decl_deg
        decl = math.radians(decl_deg)
        m_mean = self.static.m_mean if o.use_mag else None
        q, m_n = coarse_alignment(self.static.f_mean, m_mean, decl)
        x = S.initial_nominal()
        x[S.NOMINAL["q"].idx] = q
        c = E.qdcm(q)
        x[S.NOMINAL["gyro_bias"].idx] = self.static.w_mean - c.T @ frame.omega_ie_n0
        if m_n is not None:
            x[S.NOMINAL["mag_earth"].idx] = m_n
        n = o.noise
        sh = n.gps_gm_sigma_h_m or (self.last_gps.eph_m if self.last_gps and self.last_gps.eph_m else 1.6)
        sv = n.gps_gm_sigma_v_m or (self.last_gps.epv_m if self.last_gps and self.last_gps.epv_m else 3.0)
        i = o.init
        P = np.zeros((S.NE, S.NE))
        d = np.zeros(S.NE)
        d[S.ETH:S.ETH + 2] = i.tilt_rad**2
        d[S.ETH + 2] = i.heading_rad**2
        d[S.EV:S.EV + 3] = i.vel_mps**2
        d[S.EBG:S.EBG + 3] = i.gyro_bias_radps**2
        d[S.EBA:S.EBA + 3] = i.accel_bias_mps2**2
        d[S.EMN:S.EMN + 3] = i.mag_earth_uT**2
        d[S.EMB:S.EMB + 3] = i.mag_bias_uT**2
        d[S.EBB] = i.baro_bias_m**2
        gb = np.array([sh, sh, sv]) ** 2
        d[S.EGB:S.EGB + 3] = gb
        d[S.EMA:S.EMA + 6] = i.accel_misalign**2
        P[np.diag_indices(S.NE)] = d
        if o.pad is not None:
            P[S.EP:S.EP + 3, S.EP:S.EP + 3] = np.eye(3) * i.pad_pos_m**2
        else:
            # p = z_gps - b_gps: position and GPS error perfectly anticorrelated at the first fix
            g = self.last_gps
            x[S.NOMINAL["pos"].idx] = frame.geodetic_to_n0(g.lat_deg, g.lon_deg, g.alt_m)
            wn = o.gps.pos_white_m**2
            for k in range(3):
                P[S.EP + k, S.EP + k] = gb[k] + wn
                P[S.EP + k, S.EGB + k] = -gb[k]
                P[S.EGB + k, S.EP + k] = -gb[k]
        if self.last_baro is not None:
            h = frame.n0_to_geodetic(x[S.NOMINAL["pos"].idx])[2]
            x[S.XBB] = pressure_altitude_m(self.last_baro[1]) - h
        qp = np.zeros(E.Q_LEN)
        qp[E.Q_GYRO] = n.gyro_nd_radps_rthz**2
        qp[E.Q_ACCEL] = n.accel_nd_mps2_rthz**2
        qp[E.Q_GYRO_BIAS] = n.gyro_bias_rw**2
        qp[E.Q_ACCEL_BIAS] = n.accel_bias_rw**2
        qp[E.Q_MAG_EARTH] = n.mag_earth_rw_uT**2
        qp[E.Q_MAG_BIAS] = n.mag_bias_rw_uT**2
        qp[E.Q_BARO_BIAS] = n.baro_bias_rw_m**2
        qp[E.Q_GPS_SIG_H] = sh
        qp[E.Q_GPS_SIG_V] = sv
        qp[E.Q_GPS_TAU] = n.gps_gm_tau_s
        self.filt = E.Ekf(frame.consts(), qp, x, P)
        if not self._warm:
            self.filt.warmup()
            self._warm = True
        self.filt.acc[E.ACC_HAVE_PREV] = 0.0
        self.filt.imu(t, np.zeros(3), np.zeros(3), 0.0)  # seed the history ring at t
        self.filt.acc[E.ACC_HAVE_PREV] = 0.0
        pad_n0 = np.zeros(3) if o.pad is not None else None
        self.gps_f = GpsFusion(frame, o.gps)
        self.baro_f = BaroFusion(frame, o.baro)
        self.mag_f = MagFusion(o.mag)
        self.rail_f = RailFusion(pad_n0, o.rail)
        self.summary.init_t_us = t
        self.summary.frame = frame
        for s in self.sinks:
            s.initialised(frame, t)

    def _gps(self, fix: GpsFix) -> None:
        if self.last_gps_t_us is not None and fix.t_us <= self.last_gps_t_us:
            self.gps_dup += 1
            return
        self.last_gps_t_us = fix.t_us
        if fix.fix_type >= 3:
            self.last_gps = fix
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
        if not o.use_gps_vel:
            fix.v_ned_mps = None
        innov = self.gps_f.fuse(f, fix, self.t_us)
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
        fr = self.frame
        p_true = fr.geodetic_to_n0(tr.lat_deg, tr.lon_deg, tr.alt_m)
        c_ned_n0 = fr.c_ned_n0(tr.lat_deg, tr.lon_deg)
        v_true = None if tr.v_ned_mps is None else c_ned_n0.T @ np.asarray(tr.v_ned_mps)
        q_est = f.x[S.NOMINAL["q"].idx]
        dtheta_ned, q_est_ned = attitude_error(np.asarray(tr.q_body_to_ned), q_est, c_ned_n0)
        rec = self.summary.add(tr.t_us, f.x, f.P, p_true, v_true, dtheta_ned, c_ned_n0, self.liftoff.flying)
        for s in self.sinks:
            s.truth(tr.t_us, p_true, v_true, tr.q_body_to_ned, q_est_ned, rec)
