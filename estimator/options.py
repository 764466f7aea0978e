"""The estimator's options: process noise, initial uncertainties, everything besides the stream
(`EstimatorOptions`), and the filter's sensor model taken from a datasheet specification
(`apply_sensor_model`). Re-exported by `estimator.pipeline`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

from estimator.fusion.baro import BaroParams
from estimator.fusion.gps import GpsParams
from estimator.fusion.mag import MagParams
from estimator.fusion.rail import RailParams
from estimator.spec import FilterModel, filter_model


@dataclass
class NoiseParams:
    """Process noise (continuous white-noise densities and random walks), SI; mag in uT."""

    # The default suite's (BMI088 + RM3100 + MS5611 + u-blox M9 presets) through `estimator.spec.filter_model`:
    # the datasheet's noise densities with the quantization as white noise; a sensor specification replaces
    # them with its own parts' figures.
    gyro_nd_radps_rthz: float = 2.445e-4
    accel_nd_mps2_rthz: float = 1.717e-3
    gyro_bias_rw: float = 2.0e-5  # rad/s/sqrt(s): the temperature drift of the bias (BMI088: 0.015 deg/s/K)
    accel_bias_rw: float = 1.85e-4  # m/s^2/sqrt(s)
    #: the local field about the model's (its anomaly) changes along the path: 10 nT over 100 s
    mag_earth_rw_uT: float = 0.001  # uT/sqrt(s)
    mag_bias_rw_uT: float = 0.001  # the magnetometer offset's drift (10 nT over 100 s)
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
    #: the Earth field from the World Magnetic Model at alignment: 1 sigma per axis of the local field about
    #: it, uT (a number or [north, east, down]); None: the sensor specification's
    #: `field_anomaly_sigma_ned_uT`, else the model's published error model at the site (WMM2025: 0.137,
    #: 0.089, 0.141 uT)
    mag_earth_wmm_uT: float | tuple[float, float, float] | None = None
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
                   gyro_misalign=m.gyro_misalign, gyro_gsens=m.gyro_gsens, mag_bias_uT=m.mag_bias_uT)
    out = replace(opt, noise=noise, init=init, accel_range_mps2=m.accel_range_mps2,
                  mag=replace(opt.mag, noise_uT=m.mag_noise_uT), baro=replace(opt.baro, noise_m=m.baro_noise_m),
                  gps=replace(opt.gps, vel_noise_mps=m.gps_vel_sigma_mps, pos_white_m=m.gps_pos_white_m),
                  mag_rate_hz=min(opt.mag_rate_hz, m.mag_rate_hz), baro_rate_hz=min(opt.baro_rate_hz, m.baro_rate_hz))
    return out, m
