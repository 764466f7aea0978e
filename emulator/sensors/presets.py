"""Sensor presets from datasheets, selectable by name (``preset = "bmi088"`` in ``[sensors]``).

Conventions: SI units; noise densities one-sided (see `emulator.sensors.imu`); a datasheet "typical"
offset is taken as the 1-sigma of the turn-on draw, and its typical cross-axis sensitivity, offset and
sensitivity temperature coefficients and g-sensitivity as the 1-sigma part-to-part spread of the unit's
own values (`*_spread*`: each run draws another unit). Figures that a datasheet does not give (bias
instability and random walk of most MEMS parts) are typical Allan-analysis values and marked "est.".
Where a part has several ranges/modes the preset uses the one a rocket would: widest accelerometer range,
+-2000 deg/s gyro, highest oversampling of barometers.
"""

from __future__ import annotations

import math

from emulator.sensors._util import DEG, G0_MPS2
from emulator.sensors.barometer import BaroConfig
from emulator.sensors.gps import GpsConfig
from emulator.sensors.imu import GM_SIGMA_PER_BI, ImuConfig, InertialParams
from emulator.sensors.magnetometer import MagConfig

UG = 1e-6 * G0_MPS2  # micro-g in m/s^2
MG = 1e-3 * G0_MPS2
DPS = DEG  # deg/s in rad/s
DPH = DEG / 3600.0  # deg/h in rad/s
GAUSS = 1e-4  # tesla
HPA = 100.0  # Pa


def _v(x: float) -> tuple:
    return (x, x, x)


def _xaxis(pct: float) -> tuple:
    """Cross-axis matrix (%) with `pct` on every off-diagonal term (as a spread: each term drawn on its own)."""
    return ((0.0, pct, pct), (pct, 0.0, pct), (pct, pct, 0.0))


# ---------------------------------------------------------------- IMUs
IMU_PRESETS: dict[str, ImuConfig] = {
    # Bosch BMI088 (datasheet BST-BMI088-DS001): accel +-24 g, 16 bit -> 1365 LSB/g; noise density
    # 175 ug/sqrt(Hz) (x, y); zero-g offset 20 mg typ; offset TCO 0.2 mg/K; cross-axis 0.5 %;
    # gyro +-2000 deg/s, 16.384 LSB/(deg/s); noise density 0.014 deg/s/sqrt(Hz); zero-rate offset 1 deg/s;
    # offset TCO 0.015 deg/s/K; g-sensitivity 0.1 deg/s/g; sensitivity TCO 0.03 %/K; bias stability 2 deg/h.
    "bmi088": ImuConfig(
        preset="bmi088",
        accel=InertialParams(
            measurement_range=24 * G0_MPS2, resolution=G0_MPS2 / 1365.0, turn_on_bias=_v(20 * MG),
            misalignment_spread_pct=_xaxis(0.5), noise_density=175 * UG,
            bias_instability=40 * UG, bias_instability_tau_s=300.0,  # est.
            random_walk=1.4e-5,  # est.: m/s^2/sqrt(s), Allan curve rising after ~1000 s
            temperature_bias_spread=_v(0.2 * MG), temperature_scale_factor_spread_pct=_v(0.002),
        ),
        gyro=InertialParams(
            measurement_range=2000 * DPS, resolution=DPS / 16.384, turn_on_bias=_v(1.0 * DPS),
            misalignment_spread_pct=_xaxis(0.5), noise_density=0.014 * DPS, bias_instability=2 * DPH,
            bias_instability_tau_s=300.0, random_walk=3.5e-7,  # est.
            temperature_bias_spread=_v(0.015 * DPS), temperature_scale_factor_spread_pct=_v(0.03),
            g_sensitivity_spread=_v(0.1 * DPS / G0_MPS2),
        ),
        temperature_resolution_degc=0.125,
    ),
    # TDK ICM-42688-P (DS-000347): accel +-16 g, 2048 LSB/g, 70 ug/sqrt(Hz), offset +-20 mg, offset TC
    # +-0.15 mg/degC, cross-axis +-1 %; gyro +-2000 deg/s, 16.4 LSB/(deg/s), 0.0028 deg/s/sqrt(Hz),
    # offset +-0.5 deg/s, offset TC +-0.005 deg/s/degC, sensitivity TC +-0.005 %/degC (approx.).
    "icm42688": ImuConfig(
        preset="icm42688",
        accel=InertialParams(
            measurement_range=16 * G0_MPS2, resolution=G0_MPS2 / 2048.0, turn_on_bias=_v(20 * MG),
            misalignment_spread_pct=_xaxis(1.0), noise_density=70 * UG, bias_instability=30 * UG,  # est.
            bias_instability_tau_s=300.0, random_walk=1.0e-5,  # est.
            temperature_bias_spread=_v(0.15 * MG), temperature_scale_factor_spread_pct=_v(0.005),
        ),
        gyro=InertialParams(
            measurement_range=2000 * DPS, resolution=DPS / 16.4, turn_on_bias=_v(0.5 * DPS),
            misalignment_spread_pct=_xaxis(1.0), noise_density=0.0028 * DPS, bias_instability=3 * DPH,  # est.
            bias_instability_tau_s=300.0, random_walk=4e-7,  # est.
            temperature_bias_spread=_v(0.005 * DPS), temperature_scale_factor_spread_pct=_v(0.005),
            g_sensitivity_spread=_v(0.05 * DPS / G0_MPS2),  # est.
        ),
        temperature_resolution_degc=1.0 / 132.48,
    ),
    # Analog Devices ADXL375 (rev. B): +-200 g, 49 mg/LSB (20.5 LSB/g), noise 5 mg/sqrt(Hz),
    # 0 g offset 400 mg typ, offset TC +-10 mg/degC (approx.). Accelerometer only.
    "adxl375": ImuConfig(
        preset="adxl375",
        accel=InertialParams(
            measurement_range=200 * G0_MPS2, resolution=49 * MG, turn_on_bias=_v(400 * MG),
            misalignment_spread_pct=_xaxis(2.0), noise_density=5 * MG, temperature_bias_spread=_v(10 * MG),
        ),
        gyro=None,
        temperature_resolution_degc=0.0,  # no temperature sensor: the model's value is reported unrounded
    ),
    # Analog Devices ADIS16470 (rev. C): gyro +-2000 deg/s, ARW 0.34 deg/sqrt(h) (ND = ARW/60),
    # in-run bias stability 8 deg/h; accel +-40 g, VRW 0.037 m/s/sqrt(h), bias stability 13 ug;
    # 32-bit output (16-bit LSB 0.1 deg/s and 1.25 mg, divided by 2^16); misalignment 0.05 deg ~ 0.09 %.
    "adis16470": ImuConfig(
        preset="adis16470",
        accel=InertialParams(
            measurement_range=40 * G0_MPS2, resolution=1.25 * MG / 65536.0, turn_on_bias=_v(2 * MG),  # est.
            misalignment_spread_pct=_xaxis(0.09), noise_density=0.037 / 60.0, bias_instability=13 * UG,
            bias_instability_tau_s=100.0, random_walk=2e-6,  # est.
        ),
        gyro=InertialParams(
            measurement_range=2000 * DPS, resolution=0.1 * DPS / 65536.0, turn_on_bias=_v(0.2 * DPS),  # est.
            misalignment_spread_pct=_xaxis(0.09), noise_density=0.34 / 60.0 * DPS, bias_instability=8 * DPH,
            bias_instability_tau_s=100.0, random_walk=1e-6,  # est.
            g_sensitivity_spread=_v(0.009 * DPS / G0_MPS2),
        ),
        temperature_resolution_degc=0.1,
    ),
    # PX4 Gazebo-classic IMU plugin values (reference/sensors.md): 250 Hz, gyro 8.7e-4 rad/s/sqrt(Hz),
    # accel 6.4e-3 m/s^2/sqrt(Hz), bias correlation times 1000 s (gyro) / 300 s (accel); float output.
    # Gazebo's bias is a Gauss-Markov process driven by its "random walk" (gyro 3.8785e-5 rad/s^2/sqrt(Hz),
    # accel 6e-3 m/s^3/sqrt(Hz), plugin defaults): stationary sigma = rw sqrt(tau / 2), expressed here as B.
    "px4-gazebo": ImuConfig(
        preset="px4-gazebo",
        accel=InertialParams(measurement_range=16 * G0_MPS2, noise_density=6.4e-3,
                             bias_instability=6e-3 * math.sqrt(300.0 / 2.0) / GM_SIGMA_PER_BI, bias_instability_tau_s=300.0),
        gyro=InertialParams(measurement_range=2000 * DPS, noise_density=8.7e-4,
                            bias_instability=3.8785e-5 * math.sqrt(1000.0 / 2.0) / GM_SIGMA_PER_BI, bias_instability_tau_s=1000.0),
        rate_hz=250.0,
        temperature_resolution_degc=0.0,
    ),
}

# ---------------------------------------------------------------- magnetometers
MAG_PRESETS: dict[str, MagConfig] = {
    # PNI RM3100 (datasheet r11): +-800 uT, cycle count 200: 75 LSB/uT (13.3 nT), noise 15 nT rms.
    "rm3100": MagConfig(preset="rm3100", range_T=800e-6, resolution_T=1e-6 / 75.0, noise_rms_T=15e-9,
                        turn_on_offset_T=0.2e-6),  # offset est. (residual after calibration)
    # ST LIS3MDL (DocID024204): +-4 gauss, 6842 LSB/gauss, rms noise 3.2 mgauss (x, y, UHP mode);
    # zero-gauss offset up to +-1 gauss before calibration: 1 uT residual after calibration assumed.
    "lis3mdl": MagConfig(preset="lis3mdl", range_T=4 * GAUSS, resolution_T=GAUSS / 6842.0,
                         noise_rms_T=3.2e-3 * GAUSS, turn_on_offset_T=1e-6),
    # PX4 Gazebo: 4e-4 gauss/sqrt(Hz) at 100 Hz -> 4e-3 gauss rms per sample.
    "px4-gazebo": MagConfig(preset="px4-gazebo", range_T=16 * GAUSS, noise_rms_T=4e-4 * GAUSS * math.sqrt(100.0)),
}

# ---------------------------------------------------------------- barometers
BARO_PRESETS: dict[str, BaroConfig] = {
    # TE MS5611-01BA03: 10..1200 mbar, output 0.01 mbar (1 Pa), rms noise 0.012 mbar at OSR 4096,
    # absolute accuracy +-1.5 mbar (taken as 3 sigma); drift est. 0.05 Pa/sqrt(s).
    "ms5611": BaroConfig(preset="ms5611", p_min_pa=10 * HPA, p_max_pa=1200 * HPA, resolution_pa=1.0,
                         noise_rms_pa=1.2, turn_on_offset_pa=50.0, drift_rw_pa_per_sqrt_s=0.05),
    # Bosch BMP388 (BST-BMP388-DS001): 300..1250 hPa, resolution 0.016 Pa, noise ~0.03 Pa (highest
    # oversampling with IIR, reference/sensors.md), absolute accuracy +-0.5 hPa (3 sigma); drift est.
    "bmp388": BaroConfig(preset="bmp388", p_min_pa=300 * HPA, p_max_pa=1250 * HPA, resolution_pa=0.016,
                         noise_rms_pa=0.03, turn_on_offset_pa=17.0, drift_rw_pa_per_sqrt_s=0.05),
    # PX4 Gazebo barometer: 1 Pa rms, 50 Hz.
    "px4-gazebo": BaroConfig(preset="px4-gazebo", p_min_pa=1.0, p_max_pa=2000 * HPA, noise_rms_pa=1.0),
}

# ---------------------------------------------------------------- GNSS receivers
GPS_PRESETS: dict[str, GpsConfig] = {
    # u-blox NEO-M9N (datasheet UBX-19014285): 1.5 m CEP -> sigma per axis 1.5/1.1774 = 1.27 m,
    # vertical ~2x; velocity 0.05 m/s; up to 25 Hz; reacquisition 1 s. Dynamic model "airborne <4g"
    # (integration manual, "Dynamic platform model details"): 4 g, max horizontal velocity 500 m/s,
    # max vertical 20000 m/s, max altitude 80 km. Export limit 515 m/s AND 18 km. Latency est. 100 ms.
    "ublox-m9": GpsConfig(
        preset="ublox-m9", horizontal_accuracy_m=1.27, vertical_accuracy_m=2.5, velocity_accuracy_mps=0.05,
        correlation_time_s=100.0, rate_hz=10.0, latency_s=0.1, satellites=18,
        max_accel_mps2=4 * G0_MPS2, max_horizontal_speed_mps=500.0, max_vertical_speed_mps=20000.0,
        max_altitude_m=80000.0, reacquisition_s=1.0,
    ),
    # MATLAB gpsSensor defaults (the thesis setup): 1 Hz, 1.6 m / 3 m, 0.1 m/s, DecayFactor 0.999,
    # no latency, no dynamic or export limits (MATLAB models none).
    "matlab-gpssensor": GpsConfig(
        preset="matlab-gpssensor", horizontal_accuracy_m=1.6, vertical_accuracy_m=3.0, velocity_accuracy_mps=0.1,
        decay_factor=0.999, rate_hz=1.0, latency_s=0.0, export_limit=False, reacquisition_s=0.0,
    ),
    # PX4 Gazebo GPS plugin: 5 Hz, 120 ms delay, eph = epv = 1 m.
    "px4-gazebo": GpsConfig(
        preset="px4-gazebo", horizontal_accuracy_m=1.0, vertical_accuracy_m=1.0, velocity_accuracy_mps=0.1,
        correlation_time_s=60.0, rate_hz=5.0, latency_s=0.12, satellites=10, export_limit=False,
    ),
}

PRESETS = {"imu": IMU_PRESETS, "mag": MAG_PRESETS, "baro": BARO_PRESETS, "gps": GPS_PRESETS}

#: Avionics bay of the thesis rocket (3 m long; CG 2.11 m aft of the nose at lift-off, 1.5 m at burnout):
#: just aft of the nose cone, on the axis, [m aft of the nose tip, right, down].
AVIONICS_BAY_M = (1.2, 0.0, 0.0)

#: The thesis rocket's default suite (used when the configuration has no [sensors] table).
DEFAULT_SUITE = {
    "imu": [("bmi088", {"rate_hz": 1000.0, "position_m": AVIONICS_BAY_M}),
            ("adxl375", {"rate_hz": 1000.0, "position_m": AVIONICS_BAY_M})],
    "mag": [("rm3100", {"rate_hz": 100.0})],
    "baro": [("ms5611", {"rate_hz": 50.0, "position_m": AVIONICS_BAY_M})],
    "gps": [("ublox-m9", {"rate_hz": 10.0, "position_m": AVIONICS_BAY_M})],  # patch antenna on the bay's lid
}
