"""SI readings and truth -> MAVLink 2 messages: the only place the link converts units.

Inputs are the sensor samples of `emulator.sensors.samples` and the simulator's `sim.truth.Truth`
(SI, body FRD / local NED). Outputs are pymavlink message objects in the units the MAVLink
definitions prescribe (common.xml), following the wire conventions of docs/ARCHITECTURE.md:

- integer fields never wrap: they saturate. For the int16 velocity/acceleration fields a value beyond
  the range is sent as exactly +-32767 ("clipped: do not fuse") and a value that merely rounds to the
  limit is sent as +-32766, so +-32767 always means clipped. `HIL_GPS.vel` (uint16) saturates at 65534
  (65535 = unknown). Every saturation is counted per field in `Saturation`.
- mag bits (0x1C0) only with a new magnetometer sample; baro bits (0x1A00) only with a new, valid
  barometer sample; the RESET bit (31) on the first HIL_SENSOR of a run (the caller says which).
"""

from __future__ import annotations

import math
import struct
from collections import Counter
from datetime import datetime, timezone

from earthmodel.atmosphere import pressure_altitude_geopotential_m
from earthmodel.geodesy import quat_to_euler321
from emulator.link.mav import (
    ACCEL_BITS,
    BARO_BITS,
    GYRO_BITS,
    MAG_BITS,
    MAV_AUTOPILOT_INVALID,
    MAV_STATE_ACTIVE,
    MAV_TYPE_ROCKET,
    RESET_BIT,
    mavlink,
)

G0_MPS2 = 9.80665  # standard gravity, for milli-g fields
T_TO_GAUSS = 1e4  # 1 gauss = 1e-4 T
PA_TO_HPA = 1e-2
INT16_CLIPPED = 32767  # "the value was beyond the range"
INT16_MAX_VALID = 32766  # largest magnitude of an in-range value
UINT16_UNKNOWN = 65535
UINT16_MAX_VALID = 65534
INT32_MAX = 2**31 - 1

# GPS time: GPS epoch 1980-01-06 in UNIX seconds, and GPS-UTC leap seconds (valid since 2017-01-01).
GPS_EPOCH_UNIX_S = 315964800
GPS_LEAP_S = 18
GPS_INPUT_IGNORE_HDOP_VDOP = 2 | 4
GPS_INPUT_IGNORE_ALL = 0xFF


class Saturation(Counter):
    """Counts of integer fields that saturated, keyed by ``MESSAGE.field``."""


def _finite(x: float, what: str) -> float:
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"{what} = {x}: expected a finite number")
    return x


def clip_int16(x: float, what: str, sat: Saturation) -> int:
    """Round `x` (already in wire units) to an int16 wire value that never wraps.

    |x| > 32767 -> +-32767 (clipped, counted); otherwise round(x) limited to +-32766.
    """
    x = _finite(x, what)
    if x > INT16_CLIPPED:
        sat[what] += 1
        return INT16_CLIPPED
    if x < -INT16_CLIPPED:
        sat[what] += 1
        return -INT16_CLIPPED
    r = int(round(x))
    return max(-INT16_MAX_VALID, min(INT16_MAX_VALID, r))


def clip_uint16(x: float, what: str, sat: Saturation, top: int = UINT16_MAX_VALID) -> int:
    """Round `x` >= 0 to a uint16 wire value saturating at `top` (65535 is reserved for unknown)."""
    x = _finite(x, what)
    r = int(round(x))
    if r > top:
        sat[what] += 1
        return top
    return max(0, r)


def clip_int32(x: float, what: str, sat: Saturation) -> int:
    x = _finite(x, what)
    r = int(round(x))
    if r > INT32_MAX or r < -INT32_MAX:
        sat[what] += 1
        return INT32_MAX if r > 0 else -INT32_MAX
    return r


# ------------------------------------------------------------------ standard atmosphere (for pressure_alt)
def pressure_altitude_m(p_pa: float) -> float:
    """Geopotential pressure altitude of static pressure `p_pa` in the US Standard Atmosphere 1976
    (`earthmodel.atmosphere.pressure_altitude_geopotential_m`; pressures below 1e-3 Pa read as 1e-3 Pa)."""
    return pressure_altitude_geopotential_m(max(float(p_pa), 1e-3))


# ------------------------------------------------------------------ attitude helpers
def quat_to_euler_rad(q) -> tuple[float, float, float]:
    """Hamilton [w, x, y, z] body->NED to ZYX Euler angles (roll, pitch, yaw) in rad."""
    w, x, y, z = (float(v) for v in q)
    return quat_to_euler321.py_func(w, x, y, z)


def utc_unix_us(start: datetime, t_us: int) -> int:
    """UNIX time in us of simulation time `t_us` for a run that starts at `start` (aware datetime)."""
    return int(round(start.timestamp() * 1e6)) + int(t_us)


# ------------------------------------------------------------------ messages
def hil_sensor_fields(imu, mag, baro, reset: bool) -> tuple:
    """The HIL_SENSOR field values of `hil_sensor`, in wire order (time_usec .. id), as a tuple."""
    ax, ay, az = imu.accel_mps2.tolist()  # tolist(): Python floats in one call (hot path, 1-2 kHz)
    gx, gy, gz = imu.gyro_radps.tolist()
    bits = ACCEL_BITS
    if imu.has_gyro and math.isfinite(gx) and math.isfinite(gy) and math.isfinite(gz):
        bits |= GYRO_BITS
    else:  # accelerometer-only part (e.g. a high-g ADXL375): no gyro on the wire
        gx = gy = gz = 0.0
    if mag is not None:
        bits |= MAG_BITS
        bx, by, bz = mag.field_T.tolist()
        bx *= T_TO_GAUSS
        by *= T_TO_GAUSS
        bz *= T_TO_GAUSS
    else:
        bx = by = bz = 0.0
    temperature = float(imu.temperature_degc)
    abs_hpa = 0.0
    p_alt = 0.0
    if baro is not None and baro.valid:
        bits |= BARO_BITS
        abs_hpa = float(baro.pressure_pa) * PA_TO_HPA
        p_alt = pressure_altitude_m(baro.pressure_pa)
        temperature = float(baro.temperature_degc)
    if reset:
        bits |= RESET_BIT
    return (int(imu.t_us), ax, ay, az, gx, gy, gz, bx, by, bz, abs_hpa, 0.0, p_alt, temperature, bits, int(imu.instance))


def hil_sensor(imu, mag, baro, *, reset: bool, sat: Saturation):
    """HIL_SENSOR (#107) from one `ImuSample` plus the tick's new `MagSample`/`BaroSample` (or None).

    Units on the wire: m/s^2 (specific force), rad/s, gauss, hPa, degC, m. `fields_updated` carries
    accel always, gyro unless the part has none (``has_gyro`` False, NaN readings), mag only with `mag`, baro (abs_pressure, pressure_alt, temperature) only with
    a valid `baro`, and bit 31 when `reset`. `id` is the IMU instance.
    """
    return mavlink.MAVLink_hil_sensor_message(*hil_sensor_fields(imu, mag, baro, reset))


def _gps_has_fix(gps) -> bool:
    return int(gps.fix_type) >= 2


def hil_gps_velocity_fits(gps) -> bool:
    """Whether the fix's NED velocity fits HIL_GPS's int16 cm/s fields without clipping (|v| <= 327.66 m/s
    per axis). A fix without a position (fix_type < 2) carries no velocity: it fits."""
    if not _gps_has_fix(gps):
        return True
    return all(abs(float(v)) * 100.0 < INT16_MAX_VALID + 0.5 for v in gps.v_ned_mps)


def hil_gps_fields(gps, *, sat: Saturation, time_usec: int | None = None) -> tuple:
    """HIL_GPS (#113) from a `GpsSample`: degE7, mm, cm/s (int16 saturating), eph/epv 1-sigma cm.

    `time_usec` is the fix's time of validity on the simulation timeline (the default), or the value
    given: PX4 stores this field as the fix's UTC time, so its link passes the UNIX time in us of the
    time of validity (`utc_unix_us`). Without a fix (fix_type < 2) the position, velocity and accuracy
    fields carry their 'unknown' values. The field values in the message's constructor order (`hil_gps`
    makes the message).
    """
    t_field = int(gps.t_us) if time_usec is None else int(time_usec)
    sats = int(gps.satellites) if 0 <= int(gps.satellites) < 255 else 255
    if not _gps_has_fix(gps):
        return (
            t_field, int(gps.fix_type), 0, 0, 0, UINT16_UNKNOWN, UINT16_UNKNOWN, UINT16_UNKNOWN,
            0, 0, 0, UINT16_UNKNOWN, sats, int(gps.instance), 0,
        )
    vn, ve, vd = (float(v) for v in gps.v_ned_mps)
    ground_mps = math.hypot(vn, ve)
    cog_cdeg = int(round(math.degrees(math.atan2(ve, vn)) * 100.0)) % 36000
    return (
        t_field,
        int(gps.fix_type),
        clip_int32(gps.lat_deg * 1e7, "HIL_GPS.lat", sat),
        clip_int32(gps.lon_deg * 1e7, "HIL_GPS.lon", sat),
        clip_int32(gps.alt_m * 1e3, "HIL_GPS.alt", sat),
        clip_uint16(gps.eph_m * 100.0, "HIL_GPS.eph", sat),
        clip_uint16(gps.epv_m * 100.0, "HIL_GPS.epv", sat),
        clip_uint16(ground_mps * 100.0, "HIL_GPS.vel", sat),
        clip_int16(vn * 100.0, "HIL_GPS.vn", sat),
        clip_int16(ve * 100.0, "HIL_GPS.ve", sat),
        clip_int16(vd * 100.0, "HIL_GPS.vd", sat),
        cog_cdeg,
        sats,
        int(gps.instance),
        0,
    )


def hil_gps(gps, *, sat: Saturation, time_usec: int | None = None):
    """HIL_GPS (#113) from a `GpsSample` (`hil_gps_fields`)."""
    return mavlink.MAVLink_hil_gps_message(*hil_gps_fields(gps, sat=sat, time_usec=time_usec))


def gps_input_fields(gps, utc_start: datetime, *, sat: Saturation) -> tuple:
    """GPS_INPUT (#232): the same fix with float m/s velocities (full range) and accuracies in m.

    `time_usec` is the time of validity (simulation time, as HIL_GPS); `time_week`/`time_week_ms` are
    GPS time of the fix for a run that starts at `utc_start`. hdop/vdop are not modelled (ignored).
    The field values in the message's constructor order (`gps_input` makes the message).
    """
    unix_us = utc_unix_us(utc_start, gps.t_us)
    gps_ms = (unix_us // 1000) - GPS_EPOCH_UNIX_S * 1000 + GPS_LEAP_S * 1000
    week, week_ms = divmod(gps_ms, 7 * 24 * 3600 * 1000)
    sats = int(gps.satellites) if 0 <= int(gps.satellites) < 255 else 255
    if not _gps_has_fix(gps):
        return (
            int(gps.t_us), int(gps.instance), GPS_INPUT_IGNORE_ALL, int(week_ms), int(week), int(gps.fix_type),
            0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, sats, 0,
        )
    vn, ve, vd = (float(v) for v in gps.v_ned_mps)
    return (
        int(gps.t_us),
        int(gps.instance),
        GPS_INPUT_IGNORE_HDOP_VDOP,
        int(week_ms),
        int(week),
        int(gps.fix_type),
        clip_int32(gps.lat_deg * 1e7, "GPS_INPUT.lat", sat),
        clip_int32(gps.lon_deg * 1e7, "GPS_INPUT.lon", sat),
        float(gps.alt_m),
        0.0,
        0.0,
        vn,
        ve,
        vd,
        float(gps.sacc_mps),
        float(gps.eph_m),
        float(gps.epv_m),
        sats,
        0,
    )


def gps_input(gps, utc_start: datetime, *, sat: Saturation):
    """GPS_INPUT (#232) from a `GpsSample` (`gps_input_fields`)."""
    return mavlink.MAVLink_gps_input_message(*gps_input_fields(gps, utc_start, sat=sat))


def sim_state_fields(truth) -> tuple:
    """The SIM_STATE field values of `sim_state`, in wire order (q1 .. lon_int), as a tuple."""
    q = truth.q_body_to_ned.tolist()
    roll, pitch, yaw = quat_to_euler_rad(q)
    f0, f1, f2 = truth.f_body_mps2.tolist()
    w0, w1, w2 = truth.omega_body_radps.tolist()
    v0, v1, v2 = truth.v_ned_mps.tolist()
    lat_deg = math.degrees(float(truth.lat_rad))
    lon_deg = math.degrees(float(truth.lon_rad))
    return (q[0], q[1], q[2], q[3], roll, pitch, yaw, f0, f1, f2, w0, w1, w2, lat_deg, lon_deg, float(truth.alt_m),
            0.0, 0.0, v0, v1, v2, int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7)))


def sim_state(truth):
    """SIM_STATE (#108) truth in floats: attitude (quaternion and ZYX Euler, rad), specific force in
    body FRD (m/s^2), body rate (rad/s), lat/lon (deg, float32 on the wire, plus lat_int/lon_int degE7),
    alt (m, geodetic height), NED velocity (m/s). No time field: it rides after its tick's HIL_SENSOR.
    """
    return mavlink.MAVLink_sim_state_message(*sim_state_fields(truth))


def hil_state_quaternion(truth, *, sat: Saturation):
    """HIL_STATE_QUATERNION (#115) truth: quaternion, body rates rad/s, degE7, mm, NED velocity cm/s
    (int16, clipped at +-32767), airspeeds cm/s (uint16), body specific force in mG (int16, clipped).
    Only for consumers that ask for it; never for real hardware (it overwrites the autopilot's state).
    """
    q = truth.q_body_to_ned
    w = truth.omega_body_radps
    v = truth.v_ned_mps
    f = truth.f_body_mps2
    rho = float(truth.rho_kgpm3)
    tas = math.sqrt(2.0 * max(float(truth.qbar_pa), 0.0) / rho) if rho > 0 else 0.0  # qbar = rho V^2 / 2
    # indicated (equivalent) airspeed: EAS = TAS sqrt(rho / rho0), rho0 = 1.225 kg/m^3 at sea level
    eas = tas * math.sqrt(rho / 1.225) if rho > 0 else 0.0
    mg = 1000.0 / G0_MPS2
    return mavlink.MAVLink_hil_state_quaternion_message(
        int(truth.t_us),
        [float(q[0]), float(q[1]), float(q[2]), float(q[3])],
        float(w[0]), float(w[1]), float(w[2]),
        clip_int32(math.degrees(float(truth.lat_rad)) * 1e7, "HIL_STATE_QUATERNION.lat", sat),
        clip_int32(math.degrees(float(truth.lon_rad)) * 1e7, "HIL_STATE_QUATERNION.lon", sat),
        clip_int32(float(truth.alt_m) * 1e3, "HIL_STATE_QUATERNION.alt", sat),
        clip_int16(float(v[0]) * 100.0, "HIL_STATE_QUATERNION.vx", sat),
        clip_int16(float(v[1]) * 100.0, "HIL_STATE_QUATERNION.vy", sat),
        clip_int16(float(v[2]) * 100.0, "HIL_STATE_QUATERNION.vz", sat),
        clip_uint16(eas * 100.0, "HIL_STATE_QUATERNION.ind_airspeed", sat, top=65535),
        clip_uint16(tas * 100.0, "HIL_STATE_QUATERNION.true_airspeed", sat, top=65535),
        clip_int16(float(f[0]) * mg, "HIL_STATE_QUATERNION.xacc", sat),
        clip_int16(float(f[1]) * mg, "HIL_STATE_QUATERNION.yacc", sat),
        clip_int16(float(f[2]) * mg, "HIL_STATE_QUATERNION.zacc", sat),
    )


#: HEARTBEAT field values: a rocket (MAV_TYPE_ROCKET) without an autopilot (MAV_AUTOPILOT_INVALID), active
HEARTBEAT_FIELDS = (MAV_TYPE_ROCKET, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE, 3)


def heartbeat():
    """HEARTBEAT (#0): a rocket (MAV_TYPE_ROCKET) without an autopilot (MAV_AUTOPILOT_INVALID), active."""
    return mavlink.MAVLink_heartbeat_message(*HEARTBEAT_FIELDS)


def system_time_fields(utc_start: datetime, t_us: int) -> tuple:
    """SYSTEM_TIME field values of `system_time`."""
    return (utc_unix_us(utc_start, t_us), int(t_us) // 1000)


def system_time(utc_start: datetime, t_us: int):
    """SYSTEM_TIME (#2): UTC of simulation time `t_us` (us) and time since boot (ms)."""
    return mavlink.MAVLink_system_time_message(*system_time_fields(utc_start, t_us))


def command_ack(command: int, result: int, target_system: int, target_component: int):
    return mavlink.MAVLink_command_ack_message(command, result, 0, 0, target_system, target_component)


def parse_utc(text: str) -> datetime:
    """An ISO date or date-time string as an aware UTC datetime (a bare date means 12:00 UTC)."""
    if len(text) == 10:
        text = text + "T12:00:00"
    dt = datetime.fromisoformat(text)
    return dt if dt.tzinfo else dt.replace(tzinfo=timezone.utc)


_MCRF4XX = getattr(mavlink, "mcrf4xx", None)  # fastcrc's CRC-16/MCRF4XX (pymavlink uses it when installed)
_HEADER_V2 = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


def _direct_ok(cls) -> bool:
    """Whether `cls` packs its constructor arguments in wire order with scalar fields only."""
    return list(cls.fieldnames) == list(cls.ordered_fieldnames) and not any(cls.array_lengths)


HIL_SENSOR = mavlink.MAVLink_hil_sensor_message
SIM_STATE = mavlink.MAVLink_sim_state_message
HIL_GPS = mavlink.MAVLink_hil_gps_message
GPS_INPUT = mavlink.MAVLink_gps_input_message
HEARTBEAT = mavlink.MAVLink_heartbeat_message
SYSTEM_TIME = mavlink.MAVLink_system_time_message

_WIRE_INDEX: dict = {}


def payload(cls, fields: tuple) -> bytes:
    """The (untruncated) MAVLink payload of message class `cls` with field values `fields` in its
    constructor order: the bytes pymavlink's ``cls(*fields).pack`` puts between header and CRC before
    MAVLink 2 truncation. Scalar fields only (no arrays)."""
    idx = _WIRE_INDEX.get(cls)
    if idx is None:
        if any(cls.array_lengths):
            raise ValueError(f"{cls.msgname}: array fields; pack it with pymavlink")
        names = list(cls.fieldnames)
        idx = _WIRE_INDEX[cls] = tuple(names.index(n) for n in cls.ordered_fieldnames)
    return cls.unpacker.pack(*[fields[i] for i in idx])


class Packer:
    """Packs messages with one MAVLink 2 sender identity (sequence numbers, optional signing) and
    counts what it packed per message type.

    `pack(msg)` packs a pymavlink message object. `pack_fields(cls, fields)` packs the field values of
    a message class directly (the hot path: HIL_SENSOR and SIM_STATE at 1 kHz / 50 Hz), byte for byte
    the frame `pack(cls(*fields))` gives, without building the message object (unsigned links with
    fastcrc; otherwise it falls back to `pack`).
    """

    def __init__(self, mav):
        self.mav = mav
        self.counts: Counter = Counter()
        self.bytes: Counter = Counter()  # bytes packed per message type (frames with header, CRC, signature)
        self._direct: dict = {}

    def pack(self, msg) -> bytes:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        name = msg.get_type()
        self.counts[name] += 1
        self.bytes[name] += len(buf)
        return buf

    def pack_fields(self, cls, fields: tuple) -> bytes:
        mav = self.mav
        ok = self._direct.get(cls)
        if ok is None:
            ok = self._direct[cls] = _MCRF4XX is not None and _direct_ok(cls)
        if not ok or mav.signing.sign_outgoing:
            return self.pack(cls(*fields))
        payload = cls.unpacker.pack(*fields)
        plen = len(payload)
        while plen > 1 and payload[plen - 1] == 0:  # MAVLink 2 trailing-zero truncation
            plen -= 1
        msg_id = cls.id
        seq = mav.seq
        frame = _HEADER_V2.pack(253, plen, 0, 0, seq, mav.srcSystem, mav.srcComponent, msg_id & 0xFFFF, msg_id >> 16)
        frame += payload[:plen]
        crc = _MCRF4XX(frame[1:] + bytes((cls.crc_extra,)), 0xFFFF)
        mav.seq = (seq + 1) % 256
        self.counts[cls.msgname] += 1
        self.bytes[cls.msgname] += len(frame) + 2
        return frame + _CRC.pack(crc)
