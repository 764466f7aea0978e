"""The filter's sensor model from the sensors' datasheets (the `[sensors]` table of a run's configuration).

The estimator is told what hardware flies through the same `[sensors]` presets and overrides the emulator
reads (`emulator.sensors.config.load_sensor_config`, imported only when a configuration is given, so the
estimator alone never loads the emulator). It takes datasheet figures only: noise densities, bias
instability, random walks, ranges, rates, GNSS accuracy and error correlation, latency, mounting position.
Never the run's random draws (turn-on biases of one run, the seed) and never any truth.

`filter_model(spec)` maps a `SensorSuiteConfig` to a `FilterModel` (the numbers the filter uses, with
where each came from); `FilterModel.builtin()` is the model without a specification (the default suite:
BMI088, RM3100, MS5611, u-blox M9-class receiver, the filter's tuning of reference).

The mapping (each figure: the datasheet term plus the model error the state does not carry, added in
quadrature; the model-error terms are the same for every part, so a better part gives a tighter filter):

* white noise of the strapdown prediction, per axis: q = N^2 + res^2 / (12 rate) + N_model^2, N the
  one-sided noise density (IEEE Std 952 angle/velocity random walk), the quantization step as white noise,
  N_model `GYRO_MODEL_ND` / `ACCEL_MODEL_ND` a model-error term for what the error states leave (none: the
  error states carry every error term of the emulated parts, and the profile suite's mean NEES over 30
  seeds is lowest, i.e. the filter most cautious, with any such term; a real installation's vibration
  would be one, configured as the part's `noise_density`);
* bias random walk: K^2 + 2 sigma_gm^2 / tau (the Gauss-Markov bias instability as the random walk that
  gives the same variance growth over its correlation time; sigma_gm = 0.664 B / 0.6183, as the emulator's
  model, `emulator.sensors.imu`) + (temperature coefficient x `THERMAL_RATE_K_RTS`)^2 (the sensor's
  temperature wandering in flight) + a model floor;
* bias temperature coefficient (the datasheet's offset TCO, per axis, the largest axis's): the 1 sigma of
  the filter's consider states k_T (`estimator.state`: b(T) = b + k_T (T - T_ref), T the sensor's reported
  temperature). The datasheet figure is a typical magnitude of either sign, so it is the prior's sigma about
  zero, never an estimate. While the IMU reports a usable temperature the bias random walk loses its
  temperature part (`thermal_rw`: the consider states carry it); without one it keeps it;
* accelerometer saturation: 0.995 of the range of the primary IMU's accelerometer;
* initial bias 1-sigma: the datasheet's turn-on (zero-g / zero-rate) offset; cross-axis sensitivity and
  g-sensitivity priors from the datasheet's figures;
* magnetometer: white noise sqrt(noise_rms^2 + resolution^2 / 12 + `MAG_MODEL_UT`^2 + (s B)^2), the model
  term what the field state and its gradient leave (`estimator.fusion.mag`), s the largest element of the
  configured soft-iron matrix minus the identity (an error the filter does not estimate) and B
  `MAG_FIELD_NOMINAL_UT`; bias prior: the turn-on offset and the configured hard iron in quadrature (at least
  `MAG_BIAS_FLOOR_UT`);
* barometer: noise_rms and resolution converted to metres at the pad (dp/dh = rho g), plus `BARO_MODEL_M`
  (the US 1976 model against the day's atmosphere); bias random walk from the drift;
* GNSS: the stationary 1-sigma position error (horizontal, vertical) and its correlation time (or the
  MATLAB decay factor turned into one) for the Gauss-Markov state; velocity accuracy; latency; rate; a white
  position part `GPS_POS_WHITE_M` about the correlated error.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

G0 = 9.80665
#: model-error white-noise terms added in quadrature to the datasheet densities (see the module docstring)
GYRO_MODEL_ND = 0.0  # rad/s/sqrt(Hz)
ACCEL_MODEL_ND = 0.0  # m/s^2/sqrt(Hz)
#: the sensor temperature's wander in flight, K/sqrt(s), times the datasheet's temperature coefficient of
#: the bias gives the bias's temperature walk
THERMAL_RATE_K_RTS = 0.077
GYRO_BIAS_RW_FLOOR = 1.0e-6  # rad/s/sqrt(s)
ACCEL_BIAS_RW_FLOOR = 1.0e-4  # m/s^2/sqrt(s)
#: what the field state and the model's gradient do not carry (`estimator.fusion.mag`): the linear field
#: model's residual (under 5 nT within 20 km of the origin) and the local anomaly's change along the path
MAG_MODEL_UT = 0.005  # uT
#: the field magnitude a soft-iron error scales (mid-latitudes: 45-55 uT)
MAG_FIELD_NOMINAL_UT = 50.0
MAG_BIAS_FLOOR_UT = 0.05
BARO_MODEL_M = 1.0  # m
#: white part of the GNSS position error (1 sigma per axis): the fix's noise about its slowly varying error,
#: which the Gauss-Markov state carries (carrier-smoothed code: centimetres; the report's 1e-7 deg
#: resolution is 1 cm); not a datasheet figure
GPS_POS_WHITE_M = 0.05
#: air density times gravity at the pad, Pa/m (sea level, US 1976): converts pressure noise to metres
RHO_G_PA_PER_M = 1.225 * G0


@dataclass
class FilterModel:
    """The sensor numbers the filter runs on (SI; magnetometer in uT)."""

    source: str  # "configuration FILE", "specification", or "built-in defaults"
    imu_preset: str = "bmi088"
    gyro_nd_radps_rthz: float = 2.445e-4  # the default suite's BMI088 through `filter_model`
    accel_nd_mps2_rthz: float = 1.717e-3
    gyro_bias_rw: float = 2.0e-5
    accel_bias_rw: float = 1.85e-4
    gyro_turn_on_radps: float = 2.0e-3  # rail start (the rest data measure the bias)
    gyro_turn_on_flight_radps: float = 0.02  # in-flight start: the datasheet's zero-rate offset
    accel_turn_on_mps2: float = 0.2
    accel_misalign: float = 0.005
    gyro_misalign: float = 0.005
    gyro_gsens: float = math.radians(0.1) / G0
    #: scale-factor error priors: the tolerance (fraction, 1 sigma) and the temperature coefficient (per K)
    accel_scale_sigma: float = 0.001
    gyro_scale_sigma: float = 0.001
    accel_scale_tc_per_k: float = 0.002e-2
    gyro_scale_tc_per_k: float = 0.03e-2
    #: bias temperature coefficients, 1 sigma (the datasheet's offset TCO; BMI088: 0.015 deg/s/K, 0.2 mg/K)
    gyro_temp_bias_radps_per_k: float = math.radians(0.015)
    accel_temp_bias_mps2_per_k: float = 0.2e-3 * G0
    accel_range_mps2: float = 0.995 * 24 * G0
    gyro_range_radps: float = 0.995 * math.radians(2000.0)  # primary gyro saturation (`estimator.saturation`)
    #: the high-g backup accelerometer that stands in while the primary saturates (`estimator.saturation`),
    #: 1 sigma: zero-g offset, its temperature coefficient, scale, cross-axis term, white noise density with
    #: quantization; the built-in figures are the default suite's ADXL375
    backup_accel_preset: str | None = "adxl375"
    backup_accel_offset_mps2: float = 0.4 * G0
    backup_accel_temp_offset_mps2_per_k: float = 0.01 * G0
    backup_accel_scale: float = 0.001
    backup_accel_cross: float = 0.02
    backup_accel_white_mps2_rthz: float = 0.0492
    imu_rate_hz: float = 1000.0
    #: IMU position [m aft of the nose tip, right, down] (None: not given: the filter's point is the IMU's)
    imu_position_m: tuple[float, float, float] | None = None
    #: mountings turned from the body axes ([roll, pitch, yaw] deg, body -> sensor, `estimator.mounting`):
    #: per IMU instance, and of the magnetometer
    imu_orientations_deg: dict = field(default_factory=dict)
    mag_orientation_deg: tuple[float, float, float] | None = None
    mag_preset: str = "rm3100"
    mag_noise_uT: float = 0.0163  # the default suite's RM3100: sqrt(0.015^2 + 0.0133^2 / 12 + MAG_MODEL_UT^2)
    mag_rate_hz: float = 100.0
    mag_bias_uT: float = 2.0  # prior 1 sigma of the magnetometer bias (without a specification: uncalibrated)
    #: the local field's 1 sigma about the World Magnetic Model (north, east, down, uT); None: the model's
    #: published error model at the site (`estimator.initialise.wmm_error_sigma_uT`)
    mag_field_sigma_ned_uT: tuple[float, float, float] | None = None
    baro_preset: str = "ms5611"
    baro_noise_m: float = 1.0
    baro_bias_rw_m: float = 0.3
    baro_rate_hz: float = 50.0
    baro_position_m: tuple[float, float, float] | None = None
    gps_preset: str = "ublox-m9"
    gps_sigma_h_m: float | None = None  # None: from the fixes' eph/epv
    gps_sigma_v_m: float | None = None
    gps_tau_s: float = 100.0
    gps_vel_sigma_mps: float = 0.1
    gps_pos_white_m: float = GPS_POS_WHITE_M
    gps_latency_s: float = 0.1
    gps_rate_hz: float = 10.0
    gps_max_accel_mps2: float = math.inf
    #: GPS antenna position [m aft of the nose tip, right, down] (None: at the IMU)
    gps_position_m: tuple[float, float, float] | None = None
    notes: list[str] = field(default_factory=list)

    @classmethod
    def builtin(cls) -> "FilterModel":
        return cls(source="built-in defaults")

    def thermal_rw(self) -> tuple[float, float]:
        """The temperature parts of the gyro and accelerometer bias random walks, (rad/s)/sqrt(s) and
        (m/s^2)/sqrt(s): the temperature coefficient times `THERMAL_RATE_K_RTS`."""
        return (self.gyro_temp_bias_radps_per_k * THERMAL_RATE_K_RTS,
                self.accel_temp_bias_mps2_per_k * THERMAL_RATE_K_RTS)

    def lever_gps_m(self) -> tuple[float, float, float]:
        """GPS antenna relative to the IMU in body axes (x forward, y right, z down), m."""
        return _lever(self.imu_position_m, self.gps_position_m)

    def lever_baro_m(self) -> tuple[float, float, float]:
        return _lever(self.imu_position_m, self.baro_position_m)

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for k, v in list(d.items()):
            if isinstance(v, float) and not math.isfinite(v):
                d[k] = None
        d["lever_gps_m"] = list(self.lever_gps_m())
        return d


def _lever(imu, other) -> tuple[float, float, float]:
    """Body-axis vector from the IMU to another sensor; positions are [aft of nose, right, down]."""
    if imu is None or other is None:
        return (0.0, 0.0, 0.0)
    return (-(other[0] - imu[0]), other[1] - imu[1], other[2] - imu[2])


def load_sensor_spec(path: str):
    """The `[sensors]` specification of configuration file `path` (`SensorSuiteConfig`), read with the
    emulator's own loader (presets, overrides, checks: a mistake is a one-line ConfigError)."""
    from emulator.sensors.config import load_sensor_config
    from rockethil.config import load_config

    return load_sensor_config(load_config(path))


def _vmax(v, spread=None) -> float:
    """The largest axis's 1 sigma of a per-axis figure: its fixed value (a unit's value the filter is not
    told: a magnitude of either sign) and its part-to-part spread, in quadrature."""
    s = spread if spread is not None else (0.0,) * len(v)
    return max(math.hypot(float(x), float(y)) for x, y in zip(v, s))


def _misalign_sigma(m, spread=None) -> float:
    """1-sigma per cross-axis term (fraction) from the datasheet's cross-axis matrix (%) and spread."""
    vals = [math.hypot(float(m[i][j]), float(spread[i][j]) if spread is not None else 0.0)
            for i in range(3) for j in range(3) if i != j]
    return max(vals) / 100.0 if vals else 0.0


def _bias_rw(p, model_floor: float) -> float:
    """Bias random walk (unit/sqrt(s)) of one triad's datasheet figures (module docstring)."""
    gm_sigma = p.bias_instability * math.sqrt(2.0 * math.log(2.0) / math.pi) / 0.6183
    q = p.random_walk**2 + 2.0 * gm_sigma**2 / max(p.bias_instability_tau_s, 1e-9)
    q += (_vmax(p.temperature_bias, p.temperature_bias_spread) * THERMAL_RATE_K_RTS) ** 2 + model_floor**2
    return math.sqrt(q)


def filter_model(spec, imu_instance: int = 0, source: str = "specification") -> FilterModel:
    """The filter's sensor model from a `SensorSuiteConfig` (see the module docstring)."""
    m = FilterModel(source=source)
    imus = {c.instance: c for c in spec.imu}
    imu = imus.get(imu_instance)
    if imu is None or imu.gyro is None:
        raise ValueError(f"sensor specification: no IMU instance {imu_instance} with a gyroscope")
    a, g = imu.accel, imu.gyro
    m.imu_preset = imu.preset
    q_g = g.resolution**2 / 12.0 / imu.rate_hz  # quantization as white noise, (unit)^2/Hz
    q_a = a.resolution**2 / 12.0 / imu.rate_hz
    m.gyro_nd_radps_rthz = math.sqrt(g.noise_density**2 + q_g + GYRO_MODEL_ND**2)
    m.accel_nd_mps2_rthz = math.sqrt(a.noise_density**2 + q_a + ACCEL_MODEL_ND**2)
    m.gyro_bias_rw = _bias_rw(g, GYRO_BIAS_RW_FLOOR)
    m.accel_bias_rw = _bias_rw(a, ACCEL_BIAS_RW_FLOOR)
    m.gyro_turn_on_flight_radps = max(_vmax(g.turn_on_bias), 1e-4)
    m.gyro_turn_on_radps = min(2.0e-3, m.gyro_turn_on_flight_radps)  # after the rail's bias measurement
    m.accel_turn_on_mps2 = max(_vmax(a.turn_on_bias), 0.01)
    m.accel_misalign = max(_misalign_sigma(a.misalignment_pct, a.misalignment_spread_pct), 0.001)
    m.gyro_misalign = max(_misalign_sigma(g.misalignment_pct, g.misalignment_spread_pct), 0.001)
    m.gyro_gsens = max(_vmax(g.g_sensitivity, g.g_sensitivity_spread), 1e-5)
    # scale: the datasheet's scale tolerance (% per axis, at least 0.1 %: the parts' calibration residual)
    m.accel_scale_sigma = max(_vmax(a.scale_factor_pct, a.scale_factor_spread_pct) / 100.0, 0.001)
    m.gyro_scale_sigma = max(_vmax(g.scale_factor_pct, g.scale_factor_spread_pct) / 100.0, 0.001)
    m.accel_scale_tc_per_k = _vmax(a.temperature_scale_factor_pct, a.temperature_scale_factor_spread_pct) / 100.0
    m.gyro_scale_tc_per_k = _vmax(g.temperature_scale_factor_pct, g.temperature_scale_factor_spread_pct) / 100.0
    m.accel_temp_bias_mps2_per_k = _vmax(a.temperature_bias, a.temperature_bias_spread)
    m.gyro_temp_bias_radps_per_k = _vmax(g.temperature_bias, g.temperature_bias_spread)
    m.accel_range_mps2 = 0.995 * a.measurement_range
    m.gyro_range_radps = 0.995 * g.measurement_range
    m.imu_rate_hz = imu.rate_hz
    m.imu_position_m = tuple(float(v) for v in imu.position_m)
    backups = [c for c in spec.imu if c.instance != imu_instance and c.accel.measurement_range > a.measurement_range]
    m.backup_accel_preset = None
    if backups:
        backup = max(backups, key=lambda c: c.accel.measurement_range)
        b = backup.accel
        m.backup_accel_preset = backup.preset
        m.backup_accel_offset_mps2 = math.hypot(_vmax(b.turn_on_bias), _vmax(b.constant_bias))
        m.backup_accel_temp_offset_mps2_per_k = _vmax(b.temperature_bias, b.temperature_bias_spread)
        m.backup_accel_scale = max(_vmax(b.scale_factor_pct, b.scale_factor_spread_pct) / 100.0, 0.001)
        m.backup_accel_cross = max(_misalign_sigma(b.misalignment_pct, b.misalignment_spread_pct), 0.001)
        m.backup_accel_white_mps2_rthz = math.sqrt(b.noise_density**2 + b.resolution**2 / 12.0 / backup.rate_hz)
    m.imu_orientations_deg = {int(c.instance): tuple(float(v) for v in c.orientation_deg) for c in spec.imu
                              if any(float(v) != 0.0 for v in c.orientation_deg)}
    for inst, o in m.imu_orientations_deg.items():
        if any(float(v) % 90.0 != 0.0 for v in o):
            m.notes.append(f"imu {inst} orientation_deg {list(o)}: not in steps of 90 deg; its readings are turned "
                           "into body axes, but the filter's per-axis g-sensitivity and temperature terms are "
                           "body-axis terms, which a part turned by other angles does not have")
    if spec.mag:
        mg = spec.mag[0]
        if any(float(v) != 0.0 for v in mg.orientation_deg):
            m.mag_orientation_deg = tuple(float(v) for v in mg.orientation_deg)
        m.mag_preset = mg.preset
        soft = max(abs(float(mg.soft_iron[i][j]) - (1.0 if i == j else 0.0)) for i in range(3) for j in range(3))
        m.mag_noise_uT = math.sqrt((mg.noise_rms_T * 1e6) ** 2 + (mg.resolution_T * 1e6) ** 2 / 12.0
                                   + MAG_MODEL_UT**2 + (soft * MAG_FIELD_NOMINAL_UT) ** 2)
        m.mag_bias_uT = max(math.hypot(mg.turn_on_offset_T * 1e6, _vmax(mg.hard_iron_T) * 1e6), MAG_BIAS_FLOOR_UT)
        m.mag_rate_hz = mg.rate_hz
    if spec.field_anomaly_sigma_ned_uT is not None:
        m.mag_field_sigma_ned_uT = tuple(float(v) for v in spec.field_anomaly_sigma_ned_uT)
    if spec.baro:
        b = spec.baro[0]
        m.baro_preset = b.preset
        sig_pa = math.sqrt(b.noise_rms_pa**2 + b.resolution_pa**2 / 12.0)
        m.baro_noise_m = math.hypot(sig_pa / RHO_G_PA_PER_M, BARO_MODEL_M)
        m.baro_bias_rw_m = math.hypot(0.3, b.drift_rw_pa_per_sqrt_s / RHO_G_PA_PER_M)
        m.baro_rate_hz = b.rate_hz
        m.baro_position_m = tuple(float(v) for v in b.position_m)
    if spec.gps:
        gp = spec.gps[0]
        m.gps_preset = gp.preset
        m.gps_sigma_h_m = gp.horizontal_accuracy_m
        m.gps_sigma_v_m = gp.vertical_accuracy_m
        k = gp.k()
        m.gps_tau_s = -1.0 / (gp.rate_hz * math.log(k)) if 0.0 < k < 1.0 else (1e9 if k >= 1.0 else 1e-3)
        m.gps_vel_sigma_mps = gp.velocity_accuracy_mps
        m.gps_latency_s = gp.latency_s
        m.gps_rate_hz = gp.rate_hz
        m.gps_max_accel_mps2 = gp.max_accel_mps2
        pos = getattr(gp, "position_m", None)
        m.gps_position_m = None if pos is None else tuple(float(v) for v in pos)
        if m.gps_position_m is None:
            m.notes.append("gps position_m not given: the antenna is taken at the IMU")
    return m
