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
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from estimator import ekf as E
from estimator import fastpath as FP
from estimator import state as S
from estimator.align import (LiftoffDetector, StaticAccumulator, coarse_alignment, euler_to_quat, flight_alignment,
                             is_static_sample)
from estimator.decode import Decoder, GpsFix, SensorTick, TruthSample, UtcTime
from estimator.earth import LocalFrame
from estimator.spec import FilterModel, filter_model
from estimator.fusion import Innovation, chi2_gate
from estimator.fusion.baro import BaroFusion, BaroParams, pressure_altitude_m
from estimator.fusion.gps import GpsFusion, GpsParams
from estimator.fusion.mag import MagFusion, MagParams
from estimator.fusion.rail import RailFusion, RailParams
from estimator.stream import OK, RESTART, StreamTracker
from estimator.summary import TABLE_COLS, SummaryAccumulator


def wmm_field(lat_deg: float, lon_deg: float, alt_m: float, utc_unix_us: int | None
              ) -> tuple[float, np.ndarray | None]:
    """(declination deg east positive, field NED (3,) uT) from the World Magnetic Model (pygeomag) at the
    given place, on the stream's date (SYSTEM_TIME) or today; (0, None) if the model cannot answer."""
    try:
        import datetime as _dt

        from pygeomag import GeoMag
    except ImportError:
        return 0.0, None
    when = (_dt.datetime.fromtimestamp(utc_unix_us * 1e-6, _dt.timezone.utc) if utc_unix_us
            else _dt.datetime.now(_dt.timezone.utc))
    start = _dt.datetime(when.year, 1, 1, tzinfo=_dt.timezone.utc)
    days = (_dt.datetime(when.year + 1, 1, 1, tzinfo=_dt.timezone.utc) - start).days
    year = when.year + (when - start).days / days
    try:
        r = GeoMag().calculate(lat_deg, lon_deg, alt_m / 1000.0, year, allow_date_outside_lifespan=True)
        return float(r.d), np.array([r.x, r.y, r.z]) * 1e-3  # nT -> uT
    except Exception:
        return 0.0, None


def wmm_declination_deg(lat_deg: float, lon_deg: float, alt_m: float, utc_unix_us: int | None) -> float:
    """Magnetic declination (deg, east positive) from the World Magnetic Model (see `wmm_field`)."""
    return wmm_field(lat_deg, lon_deg, alt_m, utc_unix_us)[0]


#: before initialisation: this many IMU samples in a row that do not look static (50 ms at 1 kHz), or this
#: many GPS fixes in a row faster than 2 m/s, mean the vehicle moves (no static alignment; align in flight)
MOVING_IMU_SAMPLES = 50
MOVING_GPS_FIXES = 3
#: datagrams framed and checked at once by `Estimator.feed_many`
FEED_MANY_CHUNK = 4096


@dataclass
class NoiseParams:
    """Process noise (continuous white-noise densities and random walks), SI; mag in uT."""

    # Tuned on the default thesis flight (BMI088 + RM3100 + MS5611 + u-blox M9 presets) for consistency
    # (mean NEES at its expectation over seeded flights: `python tools/bench.py ekf --nees-runs 30`). The
    # white noises are 2.5-3 times the datasheet's (gyro 2.4e-4 rad/s/sqrt(Hz), accelerometer 1.7e-3
    # m/s^2/sqrt(Hz)) to cover what the state does not carry: the IMU's lever arm to the centre of mass
    # (the truth point) under the fin manoeuvre, the gyro's temperature-dependent scale factor, vibration.
    # With the accelerometer misalignment states in, the gyro noise came down from 3e-3 to 1.5e-3; with
    # the gyro misalignment and g-sensitivity states to 4e-4 (and the bias walk from 5e-5 to 2e-5), and
    # the accelerometer's from 1e-2 to 5e-3 (30 flights: mean NEES 8.65, 9.18 after lift-off; on the rail
    # it is about 0.5, as the simulated pad and launcher are exact, see README "Known limits").
    gyro_nd_radps_rthz: float = 4.0e-4
    accel_nd_mps2_rthz: float = 5.0e-3
    gyro_bias_rw: float = 2.0e-5  # rad/s/sqrt(s): the temperature drift of the bias (BMI088: 0.015 deg/s/K)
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
    accel_bias_mps2: float = 0.2  # BMI088: zero-g offset 20 mg typ. (uncalibrated)
    mag_earth_uT: float = 3.0
    mag_bias_uT: float = 2.0
    baro_bias_m: float = 5.0
    pad_pos_m: float = 0.05
    #: accelerometer cross-axis sensitivity, 1 sigma per term (BMI088 datasheet: 0.5 % typ.; the
    #: bench calibration PX4 does estimates offsets and scale only, not the cross-axis terms)
    accel_misalign: float = 0.005
    #: gyroscope cross-axis sensitivity, 1 sigma per term (BMI088: 0.5 % typ.)
    gyro_misalign: float = 0.005
    #: gyroscope g-sensitivity, 1 sigma per axis, (rad/s)/(m/s^2) (BMI088: 0.1 deg/s/g typ.)
    gyro_gsens: float = math.radians(0.1) / 9.80665
    #: surveyed launcher attitude (`EstimatorOptions.launcher_deg`): 1 sigma of the rail's pointing
    #: (elevation and azimuth: about the body y and z axes) and of the vehicle's roll on the rail (about
    #: body x, set by the rail buttons)
    launcher_pointing_rad: float = math.radians(0.1)
    launcher_roll_rad: float = math.radians(0.5)
    #: the Earth field from the World Magnetic Model at alignment: 1 sigma per axis (the model's own error
    #: is about 0.15 uT; local crustal anomalies are of the same order or larger)
    mag_earth_wmm_uT: float = 0.5
    #: gyro bias when aligning in flight (no rail data to measure it): the datasheet's zero-rate offset
    #: (BMI088: +-1 deg/s; the rail alignment measures the bias and starts from gyro_bias_radps instead)
    gyro_bias_flight_radps: float = 0.02


@dataclass
class EstimatorOptions:
    """Everything the estimator needs besides the stream.

    pad: surveyed launch-pad (lat deg, lon deg, ellipsoidal alt m) or None (origin = first GPS fix).
    declination_deg: magnetic declination for the initial heading (None: 0, heading found in flight).
    """

    pad: tuple[float, float, float] | None = None
    #: surveyed launcher attitude (elevation deg, azimuth deg from true north, roll deg of the vehicle on
    #: the rail: ZYX Euler angles of body x along the rail, as `[launch]` of the configuration gives
    #: them). None: level with the accelerometer and find the heading with the magnetometer.
    launcher_deg: tuple[float, float, float] | None = None
    #: 1 sigma of the surveyed pad position (north, east, down, m). None: `InitSigma.pad_pos_m` per axis.
    #: The survey is one measurement of the pad: it is the filter's position prior at the rail alignment
    #: (not a constraint repeated on the rail, which would count the same survey error again and again)
    pad_sigma_ned_m: tuple[float, float, float] | None = None
    #: 1 sigma of the surveyed launcher's elevation, azimuth and roll (deg), as errors of those ZYX Euler
    #: angles. None: `InitSigma.launcher_pointing_rad` about the body's y and z axes, `launcher_roll_rad`
    #: about x
    launcher_sigma_deg: tuple[float, float, float] | None = None
    #: the datasheet sensor specification (`emulator.sensors.config.SensorSuiteConfig`, from the run's
    #: `[sensors]` table: `estimator.spec.load_sensor_spec`). None: the built-in model of the default
    #: suite. The filter's noise model, limits and rates come from it (`estimator.spec.filter_model`)
    sensor_spec: Any = None
    #: where the specification came from (for the summary), e.g. the configuration file's path
    sensor_spec_source: str | None = None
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
    #: an IMU interval longer than this is a gap in the stream: the filter coasts across it on its
    #: prediction (sub-steps of the covariance period, IMU samples interpolated) and the gap is reported
    gap_s: float = 0.05
    #: a gap longer than this ends the run: the filter starts again (aligning in flight if need be)
    max_coast_s: float = 5.0
    #: 1-sigma error of the interpolated specific force and rate across a gap (thrust, drag and attitude
    #: change the signal non-linearly): added as white noise of density sigma^2 * gap over the gap, so the
    #: coasting covariance grows like a bias of that size held for the gap
    coast_accel_sigma_mps2: float = 0.2
    coast_gyro_sigma_radps: float = 0.005
    #: align in flight (GPS velocity + magnetometer) when the estimator starts after lift-off
    flight_align: bool = True
    flight_align_min_climb_mps: float = 10.0  # GPS vertical speed needed: nose-first flight before apogee


def apply_sensor_model(opt: EstimatorOptions) -> tuple[EstimatorOptions, FilterModel]:
    """The options with the filter's sensor model taken from `opt.sensor_spec` (a copy; `opt` is not
    changed), and that model. Without a specification: `opt` itself and the built-in model it already
    carries (the default suite's)."""
    if opt.sensor_spec is None:
        return opt, FilterModel.builtin()
    m = filter_model(opt.sensor_spec, opt.imu_instance, opt.sensor_spec_source or "specification")
    noise = replace(opt.noise, gyro_nd_radps_rthz=m.gyro_nd_radps_rthz, accel_nd_mps2_rthz=m.accel_nd_mps2_rthz,
                    gyro_bias_rw=m.gyro_bias_rw, accel_bias_rw=m.accel_bias_rw, baro_bias_rw_m=m.baro_bias_rw_m,
                    gps_gm_sigma_h_m=m.gps_sigma_h_m, gps_gm_sigma_v_m=m.gps_sigma_v_m, gps_gm_tau_s=m.gps_tau_s)
    init = replace(opt.init, gyro_bias_radps=m.gyro_turn_on_radps, gyro_bias_flight_radps=m.gyro_turn_on_flight_radps,
                   accel_bias_mps2=m.accel_turn_on_mps2, accel_misalign=m.accel_misalign,
                   gyro_misalign=m.gyro_misalign, gyro_gsens=m.gyro_gsens)
    out = replace(opt, noise=noise, init=init, accel_range_mps2=m.accel_range_mps2,
                  mag=replace(opt.mag, noise_uT=m.mag_noise_uT), baro=replace(opt.baro, noise_m=m.baro_noise_m),
                  gps=replace(opt.gps, vel_noise_mps=m.gps_vel_sigma_mps, pos_white_m=m.gps_pos_white_m),
                  mag_rate_hz=min(opt.mag_rate_hz, m.mag_rate_hz), baro_rate_hz=min(opt.baro_rate_hz, m.baro_rate_hz))
    return out, m


class Estimator:
    """One estimator run (re-initialised on a sender restart). See the module docstring."""

    def __init__(self, options: EstimatorOptions | None = None, sinks: list | None = None):
        self.opt, self.model = apply_sensor_model(options or EstimatorOptions())
        #: the GPS antenna relative to the navigation point (the primary IMU), body axes, m (None: at it)
        lever = np.array(self.model.lever_gps_m(), dtype=np.float64)
        self._lever_gps = lever if lever.any() else None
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
        self.gaps: list[dict] = []  # gaps in the IMU stream: start_s, end_s, duration_s, action
        self.last_temp_degc: float | None = None  # the temperature HIL_SENSOR reported with the latest sample
        self._warm = False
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
        fp[FP.F_ALIGN_S] = self.opt.align_s
        self._fp_fusion = False  # the fusion constants of fp: set at the first batch with a filter
        self._fp_log = (np.zeros(64, dtype=np.int64), np.zeros((64, S.NX)), np.zeros((64, S.NE, S.NE)))
        self._fp_rec = np.zeros((128, FP.R_LEN))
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
                self.feed(datagrams[i])
                i += 1
                continue
            chunk = datagrams[i:i + FEED_MANY_CHUNK]
            d = self.decoder
            sender = (d._want_sys, d._want_comp)
            b = FP.scan(chunk, self.opt.imu_instance, *sender)
            j = 0
            while j < len(chunk):
                if b.plain[j] and self._batch_ready():
                    k = self._advance_batch(b, j)
                    if k > j:
                        if self._fp_ip[FP.I_TAIL_LEFT]:  # the other messages after the HIL_SENSOR frames it took
                            t = int(b.rows[k - 1, FP.B_T])
                            tail = int(b.rows[k - 1, FP.B_TAIL])
                            self._process(self.decoder.decode(chunk[k - 1][tail:]), t, [t])
                        j = k
                        continue
                self.feed(chunk[j])
                j += 1
                if not self._batch_ready() or (d._want_sys, d._want_comp) != sender:  # (a new sender: scan again)
                    break
            i += j

    def _batch_ready(self) -> bool:
        """Whether the compiled loops may take samples now: an unsigned stream from a known sender, a
        learned time grid with no candidate timeline pending; and a running filter (`fastpath.advance`)
        or, before it starts, a vehicle on the pad that is not yet seen moving (`fastpath.advance_static`)."""
        st = self.stream
        if not (self.decoder.key is None and not self.decoder.vetting and st.grid.tol_us is not None
                and st.nominal_step_us is not None and not st.cand and self.t_us is not None
                and self.t_us == st.last_t_us and self.prev_imu is not None):
            return False
        if self.filt is not None:
            return self.rail_f is not None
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
        k = FP.advance(j0, b.rows, ip, fp, f.x, f.P, f.acc, f.hist, f.consts, f.qparams, log_t, log_x, log_p,
                       recs, self._fp_truth)
        if k == j0:
            return k
        self.last_mag_t_us = int(ip[FP.I_LAST_MAG])
        self.last_baro_t_us = int(ip[FP.I_LAST_BARO])
        if ip[FP.I_RAIL_LAST] >= 0:
            self.rail_f.last_t_us = int(ip[FP.I_RAIL_LAST])
        self._taken(b, j0, k)
        n_log = int(ip[FP.I_N_LOG])
        if n_log:
            self.prev_log_t_us = int(ip[FP.I_PREV_LOG])
        groups = self._innovation_records(int(ip[FP.I_N_REC]))
        for s in self.sinks:
            for g in groups:
                s.innovations(g)
            if n_log:
                s.estimate_block(log_t[:n_log], log_x[:n_log], log_p[:n_log])
        n_truth = int(ip[FP.I_N_TRUTH])
        if n_truth:
            self._truth_rows(n_truth)
        return k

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
        return k

    def _taken(self, b: FP.Batch, j0: int, k: int) -> None:
        """The bookkeeping of feed / _sensor for the samples j0 .. k-1 that a compiled loop took (counters,
        stream, lift-off count, last readings, raw channels to the sinks)."""
        ip = self._fp_ip
        st = self.stream
        r = b.rows[j0:k]
        m = k - j0
        frames = int(r[:, FP.B_FRAMES].sum())
        c = self.decoder.c
        left = int(ip[FP.I_TAIL_LEFT])  # the last datagram's tail is decoded (and counted) by the caller
        own = r[:m - left]
        c.datagrams += m - left
        self.decoder._trusted_dg = c.datagrams
        c.foreign_sender += int(own[:, FP.B_FOREIGN].sum())
        c.messages += frames
        c.by_type["HIL_SENSOR"] = c.by_type.get("HIL_SENSOR", 0) + frames
        n_sim = int(own[:, FP.B_SIM].sum())  # SIM_STATEs the loop took (compared or not due): counted as decoded
        if n_sim:
            c.messages += n_sim
            c.by_type["SIM_STATE"] = c.by_type.get("SIM_STATE", 0) + n_sim
        t_us = r[:, FP.B_T].astype(np.int64)
        times = t_us.tolist()
        t_last = times[-1]
        st.received += m
        st.last_t_us = t_last
        st.remember_many(times)
        self.liftoff.count = int(ip[FP.I_LIFTOFF_COUNT])
        self.t_us = t_last
        has_baro = r[:, FP.B_HAS_BARO] != 0.0
        has_mag = r[:, FP.B_HAS_MAG] != 0.0
        hb = np.flatnonzero(has_baro)
        if hb.size:
            self.last_baro = (times[hb[-1]], float(r[hb[-1], FP.B_P]))
        hm = np.flatnonzero(has_mag)
        if hm.size:
            self.last_mag = (times[hm[-1]], r[hm[-1], FP.B_MAG:FP.B_MAG + 3].copy())
        self.prev_imu = (t_last, r[-1, FP.B_GYRO:FP.B_GYRO + 3].copy(), r[-1, FP.B_ACCEL:FP.B_ACCEL + 3].copy())
        self.sensor_ticks_in_last_datagram = [t_last]
        for s in self.sinks:
            s.raw_imu_block(t_us, r[:, FP.B_GYRO:FP.B_GYRO + 3], r[:, FP.B_ACCEL:FP.B_ACCEL + 3],
                            r[:, FP.B_MAG:FP.B_MAG + 3], has_mag, r[:, FP.B_P], has_baro)

    def _truth_rows(self, n: int) -> None:
        """The first n truth comparisons of `fastpath.advance` into the summary and the sinks (the rest of
        `_truth` for a SIM_STATE)."""
        self.summary.truth_source = "SIM_STATE"
        flying = self.liftoff.flying
        for o in self._fp_truth[:n]:
            t = int(o[FP.T_T])
            rec = self.summary.add_row(o[FP.T_ROW:FP.T_ROW + TABLE_COLS].copy(), o[FP.T_X:FP.T_X + S.NX].copy(), flying)
            for s in self.sinks:
                s.truth(t, o[FP.T_P:FP.T_P + 3].copy(), o[FP.T_V:FP.T_V + 3].copy(),
                        tuple(o[FP.T_QT:FP.T_QT + 4].tolist()), o[FP.T_QE:FP.T_QE + 4].copy(), rec)
        self.last_truth_t_us = t

    def _innovation_records(self, n: int) -> list[list[Innovation]]:
        """The first n records of `fastpath.advance` counted and turned into Innovations, grouped by sample."""
        groups: list[list[Innovation]] = []
        t_prev = None
        sensors = {FP.SENSOR_MAG: ("mag", 3, self.mag_f.count), FP.SENSOR_BARO: ("baro", 1, self.baro_f.count),
                   FP.SENSOR_RAIL_VEL: ("rail_vel", 3, self.rail_f.vel), FP.SENSOR_PAD_POS: ("pad_pos", 3, self.rail_f.pos)}
        for row in self._fp_rec[:n]:
            name, m, counter = sensors[float(row[FP.R_SENSOR])]
            ok = bool(row[FP.R_OK])
            nis = float(row[FP.R_NIS])
            counter.count(ok, nis, m)
            t = int(row[FP.R_T])
            rec = Innovation(name, t, row[FP.R_Z:FP.R_Z + m].copy(), row[FP.R_R:FP.R_R + m].copy(),
                             row[FP.R_VAR:FP.R_VAR + m].copy(), nis, float(row[FP.R_TR]), ok)
            if t == t_prev:
                groups[-1].append(rec)
            else:
                groups.append([rec])
                t_prev = t
        return groups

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
        link = self.decoder.counters()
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
        res = self.summary.result(link)
        res["alignment"] = self.alignment
        res.update(self.told())
        res["launcher_check"] = self.launcher_check
        res["gps_integrity"] = None if self.gps_f is None else self.gps_f.integrity.as_dict()
        res["gaps"] = {"count": len(self.gaps), "max_s": max((g["duration_s"] for g in self.gaps), default=0.0),
                       "list": self.gaps[:100]}
        return res

    # ------------------------------------------------------------------ internals
    def _flush_run(self) -> None:
        for s in self.sinks:
            s.flush()

    def _sensor(self, tk: SensorTick) -> None:
        t = tk.t_us
        t_prev = self.t_us
        dt = 0.0 if t_prev is None else (t - t_prev) * 1e-6
        self.t_us = t
        if tk.pressure_pa is not None:
            self.last_baro = (t, tk.pressure_pa)
        # the temperature of this sample (the one that starts the filter: always this path, not the batch's)
        self.last_temp_degc = tk.temperature_degc
        if tk.mag_uT is not None:
            self.last_mag = (t, np.array(tk.mag_uT))
        if tk.gyro_radps is None or tk.accel_mps2 is None:
            return
        gyro = np.array(tk.gyro_radps)
        accel = np.array(tk.accel_mps2)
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

    def _try_init(self, t: int) -> None:
        """Static alignment on the rail once `align_s` of rest data and a position (pad or GPS) are in."""
        o = self.opt
        have_pos = o.pad is not None or self.last_gps is not None
        if self.static.span_s(t) < o.align_s or self.static.n_imu < 10 or not have_pos:
            return
        frame = self._frame()
        decl_deg = o.declination_deg
        if decl_deg is None:
            lat, lon, alt = frame.n0_to_geodetic(np.zeros(3))
            decl_deg = wmm_declination_deg(lat, lon, alt, self.utc_unix_us)
        self.declination_used_deg = decl_deg
        decl = math.radians(decl_deg)
        m_mean = self.static.m_mean if o.use_mag else None
        i = o.init
        q_launcher = None
        if o.launcher_deg is not None:
            # the surveyed launcher: body x along the rail (n0 is the local NED frame at the pad)
            el, az, roll = (math.radians(v) for v in o.launcher_deg)
            q_launcher = euler_to_quat(roll, el, az)
            # check it against the accelerometer: the launcher's down in body axes against the measured
            # -f direction. They may differ by the accelerometer bias (prior i.accel_bias_mps2: 1.2 deg
            # for 20 mg) and the survey; beyond 3 sigma of both (3.5 deg) the launcher given is not this
            # one (another rail, a typo, a stale configuration) and is not used
            down_b = E.qdcm(q_launcher).T @ np.array([0.0, 0.0, 1.0])
            f = self.static.f_mean
            cos_a = float(-f @ down_b) / max(float(np.linalg.norm(f)), 1e-9)
            diff = math.degrees(math.acos(max(-1.0, min(1.0, cos_a))))
            p_theta = self._launcher_cov(q_launcher)
            # the largest tilt sigma of the survey (the horizontal block of its covariance)
            tilt_sig = math.sqrt(max(float(np.linalg.eigvalsh(p_theta[0:2, 0:2])[-1]), 0.0))
            limit = math.degrees(3.0 * math.hypot(i.accel_bias_mps2 / 9.80665, tilt_sig))
            self.launcher_check = {"tilt_difference_deg": round(diff, 3), "limit_deg": round(limit, 3),
                                   "used": diff <= limit}
            if diff > limit:
                q_launcher = None
        if q_launcher is not None:
            q = q_launcher
            c = E.qdcm(q)
            m_n = None if m_mean is None else c @ m_mean
            how = "launcher"
        else:
            q, m_n = coarse_alignment(self.static.f_mean, m_mean, decl)
            p_theta = np.diag([i.tilt_rad**2, i.tilt_rad**2, i.heading_rad**2])
            how = "static"
        sig_mn = i.mag_earth_uT
        if m_mean is not None:
            # the Earth field from the World Magnetic Model at the reference point (n0 = NED there):
            # with it, the magnetometer bias is told apart from the field and the heading
            _decl, m_wmm = wmm_field(*frame.n0_to_geodetic(np.zeros(3)), self.utc_unix_us)
            if m_wmm is not None:
                m_n, sig_mn = m_wmm, i.mag_earth_wmm_uT
        bg = self.static.w_mean - E.qdcm(q).T @ frame.omega_ie_n0
        self._start_filter(t, frame, q, m_n, bg, p_theta, None, how, sig_mn)

    def _launcher_cov(self, q_launcher: np.ndarray) -> np.ndarray:
        """Covariance (3, 3) of the attitude error (global small angle, n0) of the surveyed launcher.

        With `launcher_sigma_deg` (elevation, azimuth, roll errors of the ZYX Euler angles, q = Rz(az)
        Ry(el) Rx(roll)): dtheta = e_z d_az + Rz(az) e_y d_el + Rz(az) Ry(el) e_x d_roll (the Euler-angle
        rates mapped to the angular velocity; Titterton & Weston eq. 3.47), P = J diag(sigma^2) J^T.
        Without: `InitSigma`'s pointing sigma about the body y and z axes and roll sigma about x."""
        o, i = self.opt, self.opt.init
        if o.launcher_sigma_deg is None:
            c = E.qdcm(q_launcher)
            return c @ np.diag([i.launcher_roll_rad**2, i.launcher_pointing_rad**2,
                                i.launcher_pointing_rad**2]) @ c.T
        el, az, _roll = (math.radians(v) for v in o.launcher_deg)
        s_el, s_az, s_roll = (math.radians(v) for v in o.launcher_sigma_deg)
        ca, sa, ce, se = math.cos(az), math.sin(az), math.cos(el), math.sin(el)
        rz = np.array([[ca, -sa, 0.0], [sa, ca, 0.0], [0.0, 0.0, 1.0]])
        ry = np.array([[ce, 0.0, se], [0.0, 1.0, 0.0], [-se, 0.0, ce]])
        J = np.column_stack((rz @ np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0]),
                             rz @ ry @ np.array([1.0, 0.0, 0.0])))
        return J @ np.diag([s_el**2, s_az**2, s_roll**2]) @ J.T

    def _try_init_in_flight(self, t: int, accel: np.ndarray) -> None:
        """In-flight alignment (`estimator.align.flight_alignment`): once a fresh 3D GPS fix shows the
        vehicle climbing nose first and a magnetometer sample is in. Position and velocity come from the
        fix (propagated over its latency), attitude from the velocity direction and the field."""
        o = self.opt
        g = self.last_gps
        if g is None or g.v_ned_mps is None or g.fix_type < 3 or self.last_mag is None:
            return
        if not (0 <= t - g.t_us <= 500_000 and 0 <= t - self.last_mag[0] <= 100_000):
            return
        v_ned = np.asarray(g.v_ned_mps, dtype=np.float64)
        if -v_ned[2] < o.flight_align_min_climb_mps:
            return
        frame = self._frame()
        c_ned_n0 = frame.c_ned_n0(g.lat_deg, g.lon_deg)
        decl_deg, m_ned = wmm_field(g.lat_deg, g.lon_deg, g.alt_m, self.utc_unix_us)
        if m_ned is None:
            return
        self.declination_used_deg = decl_deg
        v_n0 = c_ned_n0.T @ v_ned
        try:
            q = flight_alignment(v_n0, self.last_mag[1], c_ned_n0.T @ m_ned)
        except ValueError:
            return
        # the velocity direction misses the body axis by the angle of attack plus the wind's share:
        # a few degrees, more at low speed (8 m/s of unknown air-relative crossflow at this speed)
        speed = float(np.linalg.norm(v_ned))
        sig = math.hypot(math.radians(2.0), math.atan2(8.0, speed))
        # propagate the fix over its latency with the measured specific force (gravity included)
        lag_s = (t - g.t_us) * 1e-6
        p_fix = frame.geodetic_to_n0(g.lat_deg, g.lon_deg, g.alt_m)
        a_n0 = E.qdcm(q) @ accel + E.gravity_n0(p_fix, frame.consts())
        v0 = v_n0 + a_n0 * lag_s
        p0 = p_fix + v_n0 * lag_s + 0.5 * a_n0 * lag_s**2
        sv = max(g.sacc_mps or o.gps.vel_noise_mps, o.gps.vel_noise_floor_mps)
        # velocity sigma: the fix's, its propagation with an attitude off by `sig`, and 0.2 m/s for the
        # change of the (unmeasured) acceleration over the latency
        vel = (v0, math.hypot(sv, float(np.linalg.norm(accel)) * lag_s * sig, 0.2), p0)
        if self.liftoff.t_liftoff_us is None:
            self.liftoff.t_liftoff_us = t  # flying (the lift-off itself was not seen)
        self._start_filter(t, frame, q, c_ned_n0.T @ m_ned if o.use_mag else None, np.zeros(3),
                           np.eye(3) * sig**2, vel, "in_flight", o.init.mag_earth_wmm_uT)

    def _frame(self) -> LocalFrame:
        o = self.opt
        if o.pad is not None:
            return LocalFrame(*o.pad)
        g = self.last_gps
        return LocalFrame(g.lat_deg, g.lon_deg, g.alt_m)

    def _start_filter(self, t: int, frame: LocalFrame, q: np.ndarray, m_n: np.ndarray | None, bg: np.ndarray,
                      p_theta: np.ndarray, moving: tuple | None, how: str, sig_mag_earth_uT: float) -> None:
        """Build the filter at time t: attitude q (body to n0) with its error covariance p_theta (3, 3)
        (global small angle, n0), Earth field m_n (uT, n0) with 1 sigma sig_mag_earth_uT, gyro bias bg;
        moving = None on the pad (velocity 0; position the pad, or the last GPS fix), else
        (v_n0 (3,), velocity sigma, p_n0 (3,)) with the position tied to the GPS error as for a fix."""
        o = self.opt
        self.frame = frame
        self.alignment = how
        x = S.initial_nominal()
        x[S.NOMINAL["q"].idx] = q
        x[S.NOMINAL["gyro_bias"].idx] = bg
        if m_n is not None:
            x[S.NOMINAL["mag_earth"].idx] = m_n
        n = o.noise
        sh = n.gps_gm_sigma_h_m or (self.last_gps.eph_m if self.last_gps and self.last_gps.eph_m else 1.6)
        sv = n.gps_gm_sigma_v_m or (self.last_gps.epv_m if self.last_gps and self.last_gps.epv_m else 3.0)
        i = o.init
        P = np.zeros((S.NE, S.NE))
        d = np.zeros(S.NE)
        d[S.EV:S.EV + 3] = (i.vel_mps if moving is None else moving[1]) ** 2
        d[S.EBG:S.EBG + 3] = (i.gyro_bias_radps if moving is None else i.gyro_bias_flight_radps) ** 2
        d[S.EBA:S.EBA + 3] = i.accel_bias_mps2**2
        d[S.EMN:S.EMN + 3] = sig_mag_earth_uT**2
        d[S.EMB:S.EMB + 3] = i.mag_bias_uT**2
        d[S.EBB] = i.baro_bias_m**2
        gb = np.array([sh, sh, sv]) ** 2
        d[S.EGB:S.EGB + 3] = gb
        d[S.EMA:S.EMA + 6] = i.accel_misalign**2
        d[S.EMG:S.EMG + 6] = i.gyro_misalign**2
        d[S.EKG:S.EKG + 3] = i.gyro_gsens**2
        sa, sg = self._scale_sigmas()
        d[S.ESA:S.ESA + 3] = sa**2
        d[S.ESG:S.ESG + 3] = sg**2
        P[np.diag_indices(S.NE)] = d
        P[S.ETH:S.ETH + 3, S.ETH:S.ETH + 3] = p_theta
        if moving is None and o.pad is not None:
            # the surveyed pad: its survey is the position prior (n0 is the NED frame at the pad)
            P[S.EP:S.EP + 3, S.EP:S.EP + 3] = np.diag(np.asarray(self._pad_sigma(), dtype=np.float64) ** 2)
        else:
            # p = z_gps - b_gps: position and GPS error perfectly anticorrelated at the fix
            if moving is None:
                g = self.last_gps
                x[S.NOMINAL["pos"].idx] = frame.geodetic_to_n0(g.lat_deg, g.lon_deg, g.alt_m)
            else:
                x[S.NOMINAL["vel"].idx] = moving[0]
                x[S.NOMINAL["pos"].idx] = moving[2]
            wn = o.gps.pos_white_m**2 + (0.0 if moving is None else (0.1 * moving[1]) ** 2)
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
        # the pad survey is fused once, as the position prior above; the rail adds zero velocity only
        pad_n0 = None
        self.gps_f = GpsFusion(frame, o.gps)
        self.baro_f = BaroFusion(frame, o.baro)
        self.mag_f = MagFusion(o.mag)
        self.rail_f = RailFusion(pad_n0, o.rail)
        self.summary.init_t_us = t
        self.summary.frame = frame
        for s in self.sinks:
            s.initialised(frame, t)

    def _scale_sigmas(self) -> tuple[float, float]:
        """1 sigma of the accelerometer and gyroscope scale-factor errors at the start: the datasheet's
        tolerance and its temperature coefficient times the sensor's distance from 25 degC (the temperature
        reported with the sample that starts the filter; 30 K when it has none), `estimator.spec`."""
        m = self.model
        t = self.last_temp_degc
        dt_k = 30.0 if t is None else abs(t - 25.0)
        return (math.hypot(m.accel_scale_sigma, m.accel_scale_tc_per_k * dt_k),
                math.hypot(m.gyro_scale_sigma, m.gyro_scale_tc_per_k * dt_k))

    def _pad_sigma(self) -> tuple[float, float, float]:
        o = self.opt
        return tuple(o.pad_sigma_ned_m) if o.pad_sigma_ned_m is not None else (o.init.pad_pos_m,) * 3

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
