"""Accelerometer and gyroscope (IMU) error models.

Physics (what an ideal sensor at the mounting point measures, Titterton & Weston, Strapdown Inertial
Navigation Technology, 2nd ed., sec. 3.3 and 12.2):

    f_p = f_cg + omega_dot x r + omega x (omega x r) + 2 omega x r' + r''   (specific force at p, body axes)
    omega_p = omega                                         (a rigid body has one angular rate)

with `r` the IMU position relative to the centre of mass in body axes (x forward, y right, z down)
and omega the body rate relative to the inertial frame (the truth's `omega_body_radps`, which already
contains Earth rotation), then v_sensor = C_sensor_from_body v_body (mounting orientation). The centre
of mass moves in the structure as the propellant burns, so r = [cg - x, y, z] changes: r' = [cg', 0, 0]
with cg' the truth's `cg_rate_mps`, and r'' = [cg'', 0, 0] is its backward difference over the IMU's
own samples (cg'_k - cg'_{k-1}) / dt, so that the accelerations summed over the samples give back the
truth's cg' exactly, including across a thrust step (the Coriolis and relative-acceleration terms of a
point moving in a rotating frame, Titterton & Weston eq. 3.8 with the point's motion relative to the CG).

Error model (MATLAB accelparams/gyroparams semantics, SI units), applied in this fixed order
(MATLAB imuSensor / JSBSim FGSensor order, see reference/sensors.md). Scale factor, cross-axis terms,
temperature coefficients and g-sensitivity are the unit's own values: the fixed value given plus, per
term, the part-to-part spread (``*_spread*``, 1 sigma) times a normal drawn at each run start (a datasheet's
typical cross-axis sensitivity, offset TCO or g-sensitivity is a magnitude of either sign that differs from
part to part; the presets give their figures as spreads, so every seed flies another unit of the part):

1. misalignment and scale:  y = (I + diag(scale_factor_pct)/100 + misalignment_pct/100) x
2. biases:  y += constant_bias + turn_on_bias (drawn per run) + b_bi,k + b_rw,k
3. white noise:  y += sigma_w n_k
4. temperature:  y = (1 + temperature_scale_factor_pct * dT / 100) y + temperature_bias * dT,
   dT = T_sensor - 25 degC
5. g-sensitivity (gyro only):  y += g_sensitivity * f_sensor  (element-wise, (rad/s)/(m/s^2))
6. saturation at +-measurement_range (the sample's clipped flag is set)
7. quantization to the resolution grid.

Noise-density convention (one-sided, as Kalibr / gnss-ins-sim / RocketPy; NOT MATLAB's default
double-sided): the white-noise sigma per sample is ``noise_density * sqrt(rate_hz)``, so the Allan
deviation of the white part is noise_density / sqrt(tau): at tau = 1 s it equals noise_density
(IEEE Std 952-1997 annex C, angle / velocity random walk N). A MATLAB NoiseDensity (double-sided)
converts to this one as ND_here = ND_matlab / sqrt(2).

Bias instability B (IEEE Std 952 coefficient: the flat floor of the Allan deviation is
B * sqrt(2 ln 2 / pi) = 0.664 B) is realised as a first-order Gauss-Markov process with correlation
time `bias_instability_tau_s` and stationary sigma ``sigma_gm = 0.664 B / 0.6183``, whose Allan
deviation peaks at tau = 1.89 tau_c with the value 0.6183 sigma_gm = 0.664 B:
b_k = a b_{k-1} + sigma_gm sqrt(1 - a^2) w_k, a = exp(-dt / tau_c), b_0 ~ N(0, sigma_gm^2).

Random walk K (rate / acceleration random walk, unit (x)*sqrt(Hz) = (x)/sqrt(s)): b_k = b_{k-1} +
K sqrt(dt) w_k, b_0 = 0; its Allan deviation is K sqrt(tau / 3).

Sensor temperature: a first-order lag towards the ambient static temperature of the truth plus a
self-heating offset, T_k = a T_{k-1} + (1 - a)(T_amb,k + self_heating), a = exp(-dt / thermal_tau_s),
starting at T_amb,0 + self_heating (the avionics bay is insulated: a thermal time constant of tens of
minutes means the sensor cools by a few tenths of a degree over a flight). Reported with the
temperature sensor's resolution.

The bias processes (GM and RW) are stepped every `bias_update_divider` samples (default 10) with
dt = divider / rate and held in between; they vary on seconds-to-hours scales, so this changes nothing
at Allan taus above divider / rate and saves most of the random draws (the batch speed target).

Random numbers: four generators per IMU instance (turn-on draws; white noise, one row of 3 or 6
normals per sample; bias-process knots, one row of 6 or 12 per bias update; the unit's calibration
draws, `UNIT_DRAWS` normals per triad, accelerometer first, whatever the spreads), consumed sequentially,
so tick-by-tick and batch generation give bit-identical readings (one numba kernel serves both).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from numba import njit

from emulator.sensors._util import NormalStream, dcm_body_to_sensor, sensor_streams
from emulator.sensors.samples import ImuSample

T_REF_DEGC = 25.0  # reference temperature of the temperature coefficients
#: sigma_gm / B: the Gauss-Markov sigma giving an Allan-deviation peak of 0.664 B (see module docstring).
GM_SIGMA_PER_BI = math.sqrt(2.0 * math.log(2.0) / math.pi) / 0.6183


@dataclass(frozen=True)
class InertialParams:
    """Error parameters of one triad (accelerometer: m/s^2 units; gyroscope: rad/s units).

    Vector parameters are per sensor axis, shape (3,). `misalignment_pct` is (3, 3) with a zero
    diagonal (cross-axis coupling in %, MATLAB AxesMisalignment off-diagonal terms).
    """

    measurement_range: float  # saturation, +- (m/s^2 | rad/s)
    resolution: float = 0.0  # quantization step per LSB, 0 = none
    constant_bias: tuple = (0.0, 0.0, 0.0)
    turn_on_bias: tuple = (0.0, 0.0, 0.0)  # 1-sigma of the bias drawn at each run start
    scale_factor_pct: tuple = (0.0, 0.0, 0.0)
    misalignment_pct: tuple = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    noise_density: float = 0.0  # one-sided, (unit)/sqrt(Hz)
    bias_instability: float = 0.0  # IEEE-952 B coefficient, (unit)
    bias_instability_tau_s: float = 100.0  # Gauss-Markov correlation time
    random_walk: float = 0.0  # (unit)*sqrt(Hz)
    temperature_bias: tuple = (0.0, 0.0, 0.0)  # (unit)/degC
    temperature_scale_factor_pct: tuple = (0.0, 0.0, 0.0)  # %/degC
    g_sensitivity: tuple = (0.0, 0.0, 0.0)  # gyro only: (rad/s)/(m/s^2)
    #: part-to-part spread (1 sigma per term) of the unit's own value about the fixed one above, drawn at
    #: each run start (`unit_params`)
    scale_factor_spread_pct: tuple = (0.0, 0.0, 0.0)
    misalignment_spread_pct: tuple = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    temperature_bias_spread: tuple = (0.0, 0.0, 0.0)
    temperature_scale_factor_spread_pct: tuple = (0.0, 0.0, 0.0)
    g_sensitivity_spread: tuple = (0.0, 0.0, 0.0)

    def with_(self, **kw) -> "InertialParams":
        return replace(self, **kw)


#: normals drawn per triad for its unit's calibration (`unit_params`): scale (3), cross-axis terms (6,
#: row-major off-diagonal), temperature bias (3), temperature scale (3), g-sensitivity (3)
UNIT_DRAWS = 18
_OFF_DIAG = ((0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1))


def unit_params(p: InertialParams, rng_unit: np.random.Generator) -> InertialParams:
    """The parameters of one unit of the part: each calibration term the fixed value plus its spread
    times a standard normal (UNIT_DRAWS normals, always drawn, so the stream does not depend on which
    spreads are set); the spreads are zeroed in the result."""
    z = rng_unit.standard_normal(UNIT_DRAWS)

    def vec(fixed, spread, k0):
        return tuple(float(fixed[i]) + float(spread[i]) * float(z[k0 + i]) for i in range(3))

    mis = [list(map(float, r)) for r in p.misalignment_pct]
    for k, (i, j) in enumerate(_OFF_DIAG):
        mis[i][j] += float(p.misalignment_spread_pct[i][j]) * float(z[3 + k])
    zero3, zero33 = (0.0, 0.0, 0.0), ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    return replace(
        p,
        scale_factor_pct=vec(p.scale_factor_pct, p.scale_factor_spread_pct, 0),
        misalignment_pct=tuple(tuple(r) for r in mis),
        temperature_bias=vec(p.temperature_bias, p.temperature_bias_spread, 9),
        temperature_scale_factor_pct=vec(p.temperature_scale_factor_pct, p.temperature_scale_factor_spread_pct, 12),
        g_sensitivity=vec(p.g_sensitivity, p.g_sensitivity_spread, 15),
        scale_factor_spread_pct=zero3, misalignment_spread_pct=zero33, temperature_bias_spread=zero3,
        temperature_scale_factor_spread_pct=zero3, g_sensitivity_spread=zero3,
    )


@dataclass(frozen=True)
class ImuConfig:
    """One IMU instance: a part's error parameters, its rate and where it sits in the rocket.

    `position_m` = [metres aft of the nose tip along the body axis, y right, z down] (the truth gives
    the CG as `cg_from_nose_m`, so the lever arm is r = [cg - x, y, z] in body axes).
    `orientation_deg` = mounting [roll, pitch, yaw] body -> sensor (ZYX, see `dcm_body_to_sensor`).
    `gyro` is None for an accelerometer-only part (ADXL375): its samples carry NaN gyro readings.
    """

    preset: str
    accel: InertialParams
    gyro: InertialParams | None
    rate_hz: float = 1000.0
    instance: int = 0
    position_m: tuple = (0.0, 0.0, 0.0)
    orientation_deg: tuple = (0.0, 0.0, 0.0)
    self_heating_degc: float = 5.0
    thermal_tau_s: float = 1800.0
    temperature_resolution_degc: float = 0.125
    bias_update_divider: int = 10  # bias processes (GM, RW) are stepped every this many samples


@dataclass
class _Triad:
    """Run-time state of one triad."""

    p: InertialParams
    m: np.ndarray  # (3, 3) misalignment and scale matrix
    bias0: np.ndarray  # (3,) constant + turn-on bias
    sigma_w: float
    a_gm: float
    s_gm: float
    s_rw: float
    b_gm: np.ndarray
    b_rw: np.ndarray


def _make_triad(p: InertialParams, dt_s: float, rng_on: np.random.Generator, rng_unit: np.random.Generator) -> _Triad:
    p = unit_params(p, rng_unit)
    m = np.eye(3) + np.diag(np.asarray(p.scale_factor_pct, float)) / 100.0 + np.asarray(p.misalignment_pct, float) / 100.0
    # Turn-on draws, fixed order: turn-on bias (3), Gauss-Markov initial state (3).
    bias0 = np.asarray(p.constant_bias, float) + np.asarray(p.turn_on_bias, float) * rng_on.standard_normal(3)
    sigma_gm = GM_SIGMA_PER_BI * p.bias_instability
    a_gm = math.exp(-dt_s / p.bias_instability_tau_s)
    b_gm0 = sigma_gm * rng_on.standard_normal(3)
    return _Triad(
        p=p,
        m=m,
        bias0=bias0,
        sigma_w=p.noise_density * math.sqrt(1.0 / dt_s),
        a_gm=a_gm,
        s_gm=sigma_gm * math.sqrt(1.0 - a_gm * a_gm),
        s_rw=p.random_walk * math.sqrt(dt_s),
        b_gm=b_gm0,
        b_rw=np.zeros(3),
    )


@njit(cache=True)
def _imu_kernel(f, w, wd, cg, cgr, amb, noise, knots, k0, div, pos, c_sb, m, bias0, sig, tsf, tb, rng_, res, gsens, a_th,
                has_gyro, b_gm, b_rw, temp0, cgr0, inv_dt, acc, gyr, temp_out, clip):
    """Per-sample IMU kernel (the one implementation used by tick and batch mode; see module docstring).

    Inputs (N rows): f, w, wd (N, 3) truth at the CG, body axes; cg (N,) m aft of nose, cgr (N,) its rate,
    m/s; amb (N,) ambient
    + self-heating, degC; noise (N, 3 or 6) white normals [accel, gyro]; knots (K, 6 or 12) bias-process
    normals [accel GM, accel RW, gyro GM, gyro RW], one row per sample whose index k0 + i is a multiple of div. Parameters: pos (3,) mounting [aft of nose, y, z];
    c_sb (3, 3) body -> sensor; per triad k (0 accel, 1 gyro): m[k] (3, 3), bias0[k] (3,),
    sig[k] = [sigma_white, a_gm, s_gm, s_rw], tsf[k], tb[k] (3,), rng_[k], res[k]; gsens (3,).
    State (updated in place): b_gm, b_rw (2, 3), temp0 (1,) (NaN before the first sample), cgr0 (1,) the
    previous sample's cg rate (0 before the first: the CG is at rest before ignition); inv_dt = 1 / sample
    interval.
    Outputs (N, 3) acc, gyr; temp_out (N,); clip (N, 2) bool.
    """
    n = f.shape[0]
    ntri = 2 if has_gyro else 1
    tops = np.empty(2)
    for k in range(2):  # largest grid reading inside the range (the range itself when on the grid)
        tops[k] = rng_[k]
        if res[k] > 0.0:
            tp = res[k] * np.floor(rng_[k] / res[k] + 1e-9)
            if abs(tp - rng_[k]) > 1e-9 * rng_[k]:
                tops[k] = tp
    r = np.empty(3)
    fp = np.empty(3)
    x = np.empty((2, 3))
    kn = 0
    for i in range(n):
        upd = (k0 + i) % div == 0
        # lever arm from the CG (body axes), r = [cg - x_nose, y, z]
        r[0] = cg[i] - pos[0]
        r[1] = pos[1]
        r[2] = pos[2]
        wxr0 = w[i, 1] * r[2] - w[i, 2] * r[1]
        wxr1 = w[i, 2] * r[0] - w[i, 0] * r[2]
        wxr2 = w[i, 0] * r[1] - w[i, 1] * r[0]
        # f_p = f + omega_dot x r + omega x (omega x r) + 2 omega x r' + r'', r' = [cg', 0, 0]
        rd = cgr[i]
        rdd = (rd - cgr0[0]) * inv_dt
        cgr0[0] = rd
        fp[0] = f[i, 0] + (wd[i, 1] * r[2] - wd[i, 2] * r[1]) + (w[i, 1] * wxr2 - w[i, 2] * wxr1) + rdd
        fp[1] = f[i, 1] + (wd[i, 2] * r[0] - wd[i, 0] * r[2]) + (w[i, 2] * wxr0 - w[i, 0] * wxr2) + 2.0 * w[i, 2] * rd
        fp[2] = f[i, 2] + (wd[i, 0] * r[1] - wd[i, 1] * r[0]) + (w[i, 0] * wxr1 - w[i, 1] * wxr0) - 2.0 * w[i, 1] * rd
        for j in range(3):
            x[0, j] = c_sb[j, 0] * fp[0] + c_sb[j, 1] * fp[1] + c_sb[j, 2] * fp[2]
            x[1, j] = c_sb[j, 0] * w[i, 0] + c_sb[j, 1] * w[i, 1] + c_sb[j, 2] * w[i, 2]
        # sensor temperature: first-order lag towards ambient + self-heating
        if np.isnan(temp0[0]):
            temp0[0] = amb[i]
        temp0[0] = (1.0 - a_th) * amb[i] + a_th * temp0[0]
        temp_out[i] = temp0[0]
        d_t = temp0[0] - T_REF_DEGC
        for k in range(ntri):
            c = False
            for j in range(3):
                y = m[k, j, 0] * x[k, 0] + m[k, j, 1] * x[k, 1] + m[k, j, 2] * x[k, 2]  # 1. misalignment/scale
                if upd:  # bias processes, updated every div samples and held in between
                    b_gm[k, j] = sig[k, 1] * b_gm[k, j] + sig[k, 2] * knots[kn, 6 * k + j]
                    b_rw[k, j] = b_rw[k, j] + sig[k, 3] * knots[kn, 6 * k + 3 + j]
                y = y + bias0[k, j] + b_gm[k, j] + b_rw[k, j]  # 2. biases
                y = y + sig[k, 0] * noise[i, 3 * k + j]  # 3. white noise
                y = (1.0 + tsf[k, j] * d_t / 100.0) * y + tb[k, j] * d_t  # 4. temperature
                if k == 1:
                    y = y + gsens[j] * x[0, j]  # 5. g-sensitivity
                lim = rng_[k]
                top = tops[k]
                if y >= lim or y <= -lim:  # 6. saturation: the extreme reading of the output grid
                    c = True
                    y = top if y > 0 else -top
                elif res[k] > 0.0:  # 7. quantization (round half up), never beyond the range
                    y = res[k] * np.floor(y / res[k] + 0.5)
                    if y > top:
                        y = top
                    elif y < -top:
                        y = -top
                if k == 0:
                    acc[i, j] = y
                else:
                    gyr[i, j] = y
            clip[i, k] = c
        if not has_gyro:
            for j in range(3):
                gyr[i, j] = np.nan
        if upd:
            kn += 1


class ImuModel:
    """One IMU instance. `measure(cols)` turns N truth rows (in time order) into N readings.

    The model is stateful (biases, temperature); calling `measure` on consecutive slices gives the same
    readings as one call on their concatenation.
    """

    kind = "imu"

    def __init__(self, cfg: ImuConfig, seed: int, dt_s: float):
        self.cfg = cfg
        self.dt_s = dt_s
        rng_on, self.rng, self.rng_bias, rng_unit = sensor_streams(seed, "imu", cfg.instance, 4)
        self.c_s_b = dcm_body_to_sensor(cfg.orientation_deg)
        self.div = int(cfg.bias_update_divider)
        self.accel = _make_triad(cfg.accel, dt_s * self.div, rng_on, rng_unit)
        self.gyro = _make_triad(cfg.gyro, dt_s * self.div, rng_on, rng_unit) if cfg.gyro is not None else None
        self.accel.sigma_w = cfg.accel.noise_density * math.sqrt(1.0 / dt_s)
        if self.gyro is not None:
            self.gyro.sigma_w = cfg.gyro.noise_density * math.sqrt(1.0 / dt_s)
        #: white-noise columns per sample [accel xyz, gyro xyz]; bias knots take 2 x as many per knot
        self.columns = 3 if self.gyro is None else 6
        tri_p = [cfg.accel] + ([cfg.gyro] if cfg.gyro is not None else [])
        self.has_bias_process = any(p.bias_instability > 0 or p.random_walk > 0 for p in tri_p)
        self.count = 0  # samples produced so far
        self.noise = NormalStream(self.rng, self.columns)
        self.knots = NormalStream(self.rng_bias, 2 * self.columns, block=128)
        tri = [self.accel, self.gyro if self.gyro is not None else self.accel]
        self._par = (
            np.asarray(cfg.position_m, float), self.c_s_b,
            np.stack([t.m for t in tri]), np.stack([t.bias0 for t in tri]),
            np.array([[t.sigma_w, t.a_gm, t.s_gm, t.s_rw] for t in tri]),
            np.array([t.p.temperature_scale_factor_pct for t in tri], float),
            np.array([t.p.temperature_bias for t in tri], float),
            np.array([t.p.measurement_range for t in tri], float), np.array([t.p.resolution for t in tri], float),
            np.asarray(tri[1].p.g_sensitivity, float), math.exp(-dt_s / cfg.thermal_tau_s),
        )
        self._b_gm = np.stack([t.b_gm for t in tri])
        self._b_rw = np.stack([t.b_rw for t in tri])
        self._temp = np.array([np.nan])
        self._cgr0 = np.zeros(1)
        self._inv_dt = 1.0 / dt_s
        self._tick_setup()

    def _tick_setup(self) -> None:
        """Buffers of the one-row tick path (`tick`), allocated once."""
        f64 = np.float64
        self._t_cg = np.empty(1, f64)
        self._t_cgr = np.empty(1, f64)
        self._t_amb = np.empty(1, f64)
        self._t_temp = np.empty(1, f64)
        self._t_clip = np.zeros((1, 2), np.bool_)
        self._t_noknots = np.zeros((0, 2 * self.columns))
        self._t_zeroknot = np.zeros((1, 2 * self.columns))
        self._t_has_gyro = self.gyro is not None
        self._t_heat = float(self.cfg.self_heating_degc)
        self._t_res = float(self.cfg.temperature_resolution_degc)

    def tick(self, truth, t_us: int) -> ImuSample:
        """The reading of one truth tick (a `sim.truth.Truth`) as an `ImuSample`: the tick-mode fast path,
        bit for bit the row `measure` gives for the same tick (same kernel, same draws, no per-call dicts)."""
        f64 = np.float64
        self._t_cg[0] = truth.cg_from_nose_m
        self._t_cgr[0] = truth.cg_rate_mps
        self._t_amb[0] = (float(truth.t_static_k) - 273.15) + self._t_heat
        noise = self.noise.take(1)
        k0 = self.count
        if k0 % self.div == 0:
            knots = self.knots.take(1) if self.has_bias_process else self._t_zeroknot
        else:
            knots = self._t_noknots
        self.count = k0 + 1
        acc = np.empty((1, 3))
        gyr = np.empty((1, 3))
        clip = self._t_clip
        _imu_kernel(
            np.asarray(truth.f_body_mps2, f64)[None], np.asarray(truth.omega_body_radps, f64)[None],
            np.asarray(truth.omega_dot_body_radps2, f64)[None], self._t_cg, self._t_cgr,
            self._t_amb, noise, knots, k0, self.div, *self._par, self._t_has_gyro, self._b_gm, self._b_rw, self._temp,
            self._cgr0, self._inv_dt, acc, gyr, self._t_temp, clip)
        temp = float(self._t_temp[0])
        res = self._t_res
        if res > 0:
            v = temp / res + 0.5
            temp = math.floor(v) * res if math.isfinite(v) else v * res
        c = clip[0]
        return ImuSample(t_us, self.cfg.instance, acc[0], gyr[0], temp, bool(c[0]), bool(c[1]), self._t_has_gyro)

    def measure(self, cols: dict) -> dict:
        """Readings for N truth rows.

        cols: ``f_body_mps2`` (N, 3), ``omega_body_radps`` (N, 3), ``omega_dot_body_radps2`` (N, 3),
        ``cg_from_nose_m`` (N,), ``cg_rate_mps`` (N,; optional, zeros: a fixed CG), ``t_static_k`` (N,),
        ``t_us`` (N,).
        Returns columns ``t_us`` (N,), ``accel_mps2`` (N, 3) and ``gyro_radps`` (N, 3) in the sensor
        frame (NaN gyro for accel-only parts), ``temperature_degc`` (N,), ``accel_clipped``,
        ``gyro_clipped`` (N,) bool.
        """
        cfg = self.cfg
        n = len(cols["t_us"])
        f64 = np.float64
        amb = np.ascontiguousarray(cols["t_static_k"], f64) - 273.15 + cfg.self_heating_degc
        noise = self.noise.take(n)
        k0 = self.count
        n_knots = (k0 + n - 1) // self.div - (k0 - 1) // self.div if n else 0  # multiples of div in [k0, k0+n)
        knots = self.knots.take(n_knots) if self.has_bias_process else np.zeros((n_knots, 2 * self.columns))
        self.count += n
        acc = np.empty((n, 3))
        gyr = np.empty((n, 3))
        temp = np.empty(n)
        clip = np.zeros((n, 2), np.bool_)
        _imu_kernel(
            np.asarray(cols["f_body_mps2"], f64), np.asarray(cols["omega_body_radps"], f64),
            np.asarray(cols["omega_dot_body_radps2"], f64), np.asarray(cols["cg_from_nose_m"], f64),
            np.ascontiguousarray(cols["cg_rate_mps"], f64) if "cg_rate_mps" in cols else np.zeros(n),
            amb, noise, knots, k0, self.div, *self._par, self.gyro is not None, self._b_gm, self._b_rw, self._temp,
            self._cgr0, self._inv_dt, acc, gyr, temp, clip)
        res = cfg.temperature_resolution_degc
        temp_out = np.floor(temp / res + 0.5) * res if res > 0 else temp
        return {
            "t_us": np.asarray(cols["t_us"], dtype=np.int64),
            "accel_mps2": acc,
            "gyro_radps": gyr,
            "temperature_degc": temp_out,
            "accel_clipped": clip[:, 0].copy(),
            "gyro_clipped": clip[:, 1].copy(),
        }
