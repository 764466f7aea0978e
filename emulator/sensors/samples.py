"""Sensor readings: what the virtual sensors produce and the MAVLink encoders consume.

SI units, sensor frame (the sensor's own axes, which are the body FRD axes when it is mounted
without rotation). Times are integer microseconds of simulation time: `t_us` is when the quantity
was measured; a GPS fix is delivered `latency` later (`t_deliver_us`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(slots=True)
class ImuSample:
    t_us: int
    instance: int
    accel_mps2: np.ndarray  # (3,) specific force, sensor frame
    gyro_radps: np.ndarray  # (3,) angular rate relative to inertial, sensor frame
    temperature_degc: float
    accel_clipped: bool  # some axis hit the measurement range
    gyro_clipped: bool
    has_gyro: bool = True  # False for an accelerometer-only part (ADXL375): gyro_radps is NaN, send accel only


@dataclass(slots=True)
class MagSample:
    t_us: int
    instance: int
    field_T: np.ndarray  # (3,) magnetic flux density, tesla, sensor frame
    clipped: bool


@dataclass(slots=True)
class BaroSample:
    t_us: int
    instance: int
    pressure_pa: float  # static pressure (saturated at the range limit when invalid)
    temperature_degc: float
    valid: bool  # False outside the sensor's pressure range: never fuse it


@dataclass(slots=True)
class GpsSample:
    t_us: int  # measurement (time of validity)
    t_deliver_us: int  # when the receiver outputs it (t_us + latency)
    instance: int
    fix_type: int  # 0 no fix, 2 = 2D, 3 = 3D (MAVLink GPS_FIX_TYPE)
    lat_deg: float
    lon_deg: float
    alt_m: float  # height (no geoid model: ellipsoidal height, sent as MSL)
    v_ned_mps: np.ndarray  # (3,) velocity relative to the Earth, NED
    eph_m: float  # reported 1-sigma horizontal position accuracy
    epv_m: float  # reported 1-sigma vertical position accuracy
    sacc_mps: float  # reported 1-sigma speed accuracy
    satellites: int
