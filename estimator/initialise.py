"""The filter's start: the static alignment on the rail (surveyed launcher or accelerometer levelling
and magnetic heading), the in-flight alignment, the initial state and covariance (`Initialisation`, a
part of `estimator.pipeline.Estimator`), and the World Magnetic Model they use."""

from __future__ import annotations

import math

import numpy as np

from earthmodel.atmosphere import G0_MPS2
from estimator import ekf as E
from estimator import state as S
from estimator.align import coarse_alignment, euler_to_quat, flight_alignment
from estimator.earth import LocalFrame
from estimator.fusion.baro import BaroFusion, pressure_altitude_m
from estimator.fusion.gps import GpsFusion
from estimator.fusion.mag import MagFusion
from estimator.fusion.rail import RailFusion
from estimator.spec import ACCEL_BIAS_RW_FLOOR, GYRO_BIAS_RW_FLOOR


def _wmm_result(lat_deg: float, lon_deg: float, alt_m: float, utc_unix_us: int | None):
    """pygeomag's `GeoMagResult` at the given place on the stream's date (SYSTEM_TIME) or today, from the
    coefficient set of that year (the newest set, outside its life span, for a year none covers); None if
    the model cannot answer (no pygeomag)."""
    import datetime as _dt

    from earthmodel import wmm

    when = (_dt.datetime.fromtimestamp(utc_unix_us * 1e-6, _dt.timezone.utc) if utc_unix_us
            else _dt.datetime.now(_dt.timezone.utc))
    start = _dt.datetime(when.year, 1, 1, tzinfo=_dt.timezone.utc)
    days = (_dt.datetime(when.year + 1, 1, 1, tzinfo=_dt.timezone.utc) - start).days
    year = when.year + (when - start).days / days
    try:
        try:
            gm = wmm.model(when.year)
        except ValueError:
            gm = wmm.model()
        return gm.calculate(lat_deg, lon_deg, alt_m / 1000.0, year, allow_date_outside_lifespan=True)
    except Exception:
        return None


def wmm_field(lat_deg: float, lon_deg: float, alt_m: float, utc_unix_us: int | None
              ) -> tuple[float, np.ndarray | None]:
    """(declination deg east positive, field NED (3,) uT) from the World Magnetic Model (pygeomag) at the
    given place, on the stream's date (SYSTEM_TIME) or today; (0, None) if the model cannot answer."""
    r = _wmm_result(lat_deg, lon_deg, alt_m, utc_unix_us)
    if r is None:
        return 0.0, None
    return float(r.d), np.array([r.x, r.y, r.z]) * 1e-3  # nT -> uT


def wmm_error_sigma_uT(lat_deg: float, lon_deg: float, alt_m: float, utc_unix_us: int | None) -> np.ndarray | None:
    """The World Magnetic Model's published 1-sigma error (north, east, down, uT) at the given place and
    date (pygeomag `calculate_uncertainty`: the crustal field and the model's own error); None if the model
    cannot answer."""
    r = _wmm_result(lat_deg, lon_deg, alt_m, utc_unix_us)
    try:
        u = r.calculate_uncertainty() if r is not None else None
    except ValueError:  # a date outside the error models' epochs
        return None
    return None if u is None else np.array([u.x, u.y, u.z]) * 1e-3  # nT -> uT


def wmm_declination_deg(lat_deg: float, lon_deg: float, alt_m: float, utc_unix_us: int | None) -> float:
    """Magnetic declination (deg, east positive) from the World Magnetic Model (see `wmm_field`)."""
    return wmm_field(lat_deg, lon_deg, alt_m, utc_unix_us)[0]


#: step of the central differences of the World Magnetic Model that give the field gradient (`field_gradient_n0`)
FIELD_GRADIENT_STEP_M = 1000.0


def field_gradient_n0(frame: LocalFrame, utc_unix_us: int | None) -> np.ndarray:
    """G = dm/dp (3, 3), uT/m: the gradient of the World Magnetic Model field expressed in n0 axes,
    m(p) = C_n0_ned(p) B_ned(p), with respect to the n0 position at the origin, by central differences
    over FIELD_GRADIENT_STEP_M along each n0 axis (`estimator.fusion.mag`). The turn of the local NED axes
    with the position is in it (the larger part horizontally: 1.6e-4 rad/km of the field's 48 uT). The
    model's second derivative (about 0.015 nT/km^2) leaves under 2 nT at 10 km. Zero when the model cannot
    answer (no pygeomag)."""
    G = np.zeros((3, 3))
    for k in range(3):
        col = []
        for sgn in (1.0, -1.0):
            p = np.zeros(3)
            p[k] = sgn * FIELD_GRADIENT_STEP_M
            lat, lon, h = frame.n0_to_geodetic(p)
            _d, b_ned = wmm_field(lat, lon, h, utc_unix_us)
            if b_ned is None:
                return np.zeros((3, 3))
            col.append(frame.c_ned_n0(lat, lon).T @ b_ned)
        G[:, k] = (col[0] - col[1]) / (2.0 * FIELD_GRADIENT_STEP_M)
    return G


#: the launcher check's gate in sigmas of the tilt difference: exp(-k^2 / 2) = 1e-6 (`_try_init`)
LAUNCHER_GATE_SIGMA = math.sqrt(2.0 * math.log(1e6))
#: before initialisation: this many IMU samples in a row that do not look static (50 ms at 1 kHz), or this
#: many GPS fixes in a row faster than 2 m/s, mean the vehicle moves (no static alignment; align in flight)
MOVING_IMU_SAMPLES = 50
MOVING_GPS_FIXES = 3


class Initialisation:
    """The alignment and the filter's initial state of `estimator.pipeline.Estimator` (its run state:
    `opt`, `model`, `static`, `last_gps`, `last_mag`, `last_baro`, ...)."""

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
            decl_deg = self._wmm(lat, lon, alt)[0]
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
            # -f direction. They differ by the accelerometer bias (prior i.accel_bias_mps2: 1.15 deg for
            # 20 mg) and the survey's tilt error: a two-axis Gaussian difference whose length is Rayleigh
            # distributed, P(r > k sigma) = exp(-k^2 / 2). Beyond LAUNCHER_GATE_SIGMA (a false refusal
            # once in 1e6 runs; 6.1 deg for 20 mg) the launcher given is not this one (another rail, a
            # typo, a stale configuration) and is not used (a 3-sigma gate would refuse one good survey in 90
            # and leave the filter with a levelling error of the bias's size)
            down_b = E.qdcm(q_launcher).T @ np.array([0.0, 0.0, 1.0])
            f = self.static.f_mean
            cos_a = float(-f @ down_b) / max(float(np.linalg.norm(f)), 1e-9)
            diff = math.degrees(math.acos(max(-1.0, min(1.0, cos_a))))
            p_theta = self._launcher_cov(q_launcher)
            # the largest tilt sigma of the survey (the horizontal block of its covariance)
            tilt_sig = math.sqrt(max(float(np.linalg.eigvalsh(p_theta[0:2, 0:2])[-1]), 0.0))
            limit = math.degrees(LAUNCHER_GATE_SIGMA * math.hypot(i.accel_bias_mps2 / G0_MPS2, tilt_sig))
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
            # levelling reads the horizontal accelerometer bias as tilt (Groves 2013, sec. 5.6.2):
            # its error is at least the bias prior over g
            tilt = max(i.tilt_rad, i.accel_bias_mps2 / G0_MPS2)
            p_theta = np.diag([tilt**2, tilt**2, i.heading_rad**2])
            how = "static"
        sig_mn = i.mag_earth_uT
        if m_mean is not None:
            # the Earth field from the World Magnetic Model at the reference point (n0 = NED there):
            # with it, the magnetometer bias is told apart from the field and the heading
            _decl, m_wmm = self._wmm(*frame.n0_to_geodetic(np.zeros(3)))
            if m_wmm is not None:
                m_n, sig_mn = m_wmm, self._field_sigma_uT(frame)
        bg = self.static.w_mean - E.qdcm(q).T @ frame.omega_ie_n0
        self._start_filter(t, frame, q, m_n, bg, p_theta, None, how, sig_mn)

    def _wmm(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, np.ndarray | None]:
        """`wmm_field` at a point on the stream's date, the last answer kept: the static alignment asks for
        the declination and the field at the same point (the model costs milliseconds in Python)."""
        key = (lat_deg, lon_deg, alt_m, self.utc_unix_us)
        if self._wmm_last is None or self._wmm_last[0] != key:
            self._wmm_last = (key, wmm_field(lat_deg, lon_deg, alt_m, self.utc_unix_us))
        decl, field_ned = self._wmm_last[1]
        return decl, None if field_ned is None else field_ned.copy()

    def _field_sigma_uT(self, frame: LocalFrame) -> np.ndarray:
        """1 sigma (n0 axes = NED at the origin, uT) of the local field about the World Magnetic Model's:
        `InitSigma.mag_earth_wmm_uT` when set, else the sensor specification's `field_anomaly_sigma_ned_uT`,
        else the model's own published error model at the origin, else 0.5 uT."""
        v = self.opt.init.mag_earth_wmm_uT
        if v is None:
            v = self.model.mag_field_sigma_ned_uT
        if v is None:
            v = wmm_error_sigma_uT(*frame.n0_to_geodetic(np.zeros(3)), self.utc_unix_us)
        if v is None:
            v = 0.5
        return np.broadcast_to(np.asarray(v, dtype=np.float64), (3,)).copy()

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
        # the field sample fixes the roll about the velocity: no older than the vehicle takes to turn
        # half a degree (a rocket spinning at 36 rad/s turns 3.6 rad in the 100 ms the limit allows at rest)
        rate = 0.0 if self.prev_imu is None else float(np.linalg.norm(self.prev_imu[1]))
        max_mag_age_us = min(100_000, int(1e6 * math.radians(0.5) / rate)) if rate > 0.0 else 100_000
        if not (0 <= t - g.t_us <= 500_000 and 0 <= t - self.last_mag[0] <= max_mag_age_us):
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
                           np.eye(3) * sig**2, vel, "in_flight", self._field_sigma_uT(frame))

    def _frame(self) -> LocalFrame:
        o = self.opt
        if o.pad is not None:
            return LocalFrame(*o.pad)
        g = self.last_gps
        return LocalFrame(g.lat_deg, g.lon_deg, g.alt_m)

    def _start_filter(self, t: int, frame: LocalFrame, q: np.ndarray, m_n: np.ndarray | None, bg: np.ndarray,
                      p_theta: np.ndarray, moving: tuple | None, how: str, sig_mag_earth_uT) -> None:
        """Build the filter at time t: attitude q (body to n0) with its error covariance p_theta (3, 3)
        (global small angle, n0), Earth field m_n (uT, n0) with 1 sigma sig_mag_earth_uT (a number or per n0
        axis), gyro bias bg;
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
        # the biases' temperature coefficients: consider states, prior the datasheet's TCO (`estimator.spec`)
        m = self.model
        d[S.EGT:S.EGT + 3] = m.gyro_temp_bias_radps_per_k**2
        d[S.EAT:S.EAT + 3] = m.accel_temp_bias_mps2_per_k**2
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
        # the bias walks: their temperature part apart, counted only while there is no usable temperature
        # (`ekf.process_noise`); the rest at least the model floor
        rw_tg, rw_ta = m.thermal_rw()
        qp[E.Q_GYRO_BIAS] = max(n.gyro_bias_rw**2 - rw_tg**2, GYRO_BIAS_RW_FLOOR**2)
        qp[E.Q_ACCEL_BIAS] = max(n.accel_bias_rw**2 - rw_ta**2, ACCEL_BIAS_RW_FLOOR**2)
        qp[E.Q_GYRO_BIAS_T] = rw_tg**2
        qp[E.Q_ACCEL_BIAS_T] = rw_ta**2
        qp[E.Q_MAG_EARTH] = n.mag_earth_rw_uT**2
        qp[E.Q_MAG_BIAS] = n.mag_bias_rw_uT**2
        qp[E.Q_BARO_BIAS] = n.baro_bias_rw_m**2
        qp[E.Q_GPS_SIG_H] = sh
        qp[E.Q_GPS_SIG_V] = sv
        qp[E.Q_GPS_TAU] = n.gps_gm_tau_s
        # the field along the trajectory: the model's gradient about the n0 origin (`estimator.fusion.mag`),
        # with the field state the field at the origin (an in-flight start has it where it starts)
        grad = field_gradient_n0(frame, self.utc_unix_us) if m_n is not None else np.zeros((3, 3))
        if moving is not None and m_n is not None:
            x[S.NOMINAL["mag_earth"].idx] = m_n - grad @ moving[2]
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
        self.mag_f = MagFusion(o.mag, grad)
        self._fp_fusion = False  # the batched path copies this filter's fusion constants again
        self.rail_f = RailFusion(pad_n0, o.rail)
        if moving is not None:  # aligned in flight: off the rail
            self.rail_f.stop_guiding()
        self.summary.init_t_us = t
        self.summary.frame = frame
        for s in self.sinks:
            s.initialised(frame, t)

    def _scale_sigmas(self) -> tuple[float, float]:
        """1 sigma of the accelerometer and gyroscope scale-factor errors at the start: the datasheet's
        tolerance and its temperature coefficient times the sensor's distance from 25 degC (the temperature
        reported with the sample that starts the filter: the IMU's, or on a tick with a barometer sample the
        barometer's, the same air at rest; 30 K when it has none or an implausible one), `estimator.spec`."""
        m = self.model
        t = self.last_temp_degc
        usable = t is not None and t != 0.0 and E.TEMP_MIN_DEGC <= t <= E.TEMP_MAX_DEGC
        dt_k = abs(t - 25.0) if usable else 30.0
        return (math.hypot(m.accel_scale_sigma, m.accel_scale_tc_per_k * dt_k),
                math.hypot(m.gyro_scale_sigma, m.gyro_scale_tc_per_k * dt_k))

    def _pad_sigma(self) -> tuple[float, float, float]:
        o = self.opt
        return tuple(o.pad_sigma_ned_m) if o.pad_sigma_ned_m is not None else (o.init.pad_pos_m,) * 3
