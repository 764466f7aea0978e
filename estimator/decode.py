"""MAVLink 2 -> SI: the only place in the estimator that knows wire units.

Parses one UDP datagram at a time with a parser whose buffer is reset per datagram (a truncated
datagram must not swallow the next good one; see /work/shared/reference/mavlink-hil.md). Signature
checks are done here, on each frame's bytes, *before* trusting it: the signature first, then the
timestamp (pymavlink's own check records a forged packet's timestamp before comparing the signature).

Wire conventions (docs/ARCHITECTURE.md): int16 velocities sent as exactly +-32767 are clipped and not
fused; HIL_GPS.time_usec is the fix's time of validity; SIM_STATE takes the time_usec of the HIL_SENSOR
before it in the same datagram; baro bits only for valid samples; RESET is bit 31 of fields_updated.
"""

from __future__ import annotations

import hashlib
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from rockethil.errors import UserError  # noqa: E402

try:  # the CRC pymavlink itself uses when fastcrc is installed
    from fastcrc.crc16 import mcrf4xx as _crc16
except Exception:  # pragma: no cover - fastcrc is a dependency
    _crc16 = None

GAUSS_TO_UT = 100.0
HPA_TO_PA = 100.0
CLIP_INT16 = 32767
BITS_ACCEL = 0x7
BITS_GYRO = 0x38
BITS_MAG = 0x1C0
BITS_BARO = 0x1A00
BIT_RESET = 1 << 31

MSG_HIL_SENSOR = mavlink.MAVLINK_MSG_ID_HIL_SENSOR
MSG_HIL_GPS = mavlink.MAVLINK_MSG_ID_HIL_GPS
MSG_GPS_INPUT = mavlink.MAVLINK_MSG_ID_GPS_INPUT
MSG_SIM_STATE = mavlink.MAVLINK_MSG_ID_SIM_STATE
MSG_HIL_STATE_Q = mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
MSG_HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
MSG_SYSTEM_TIME = mavlink.MAVLINK_MSG_ID_SYSTEM_TIME
# GPS_INPUT ignore flags
GPS_INPUT_IGNORE_VEL_HORIZ = 8
GPS_INPUT_IGNORE_VEL_VERT = 16


@dataclass(slots=True)
class SensorTick:
    """One HIL_SENSOR: SI, body FRD. mag/baro None when their bits are not all set."""

    t_us: int
    accel_mps2: tuple[float, float, float] | None
    gyro_radps: tuple[float, float, float] | None
    mag_uT: tuple[float, float, float] | None
    pressure_pa: float | None
    temperature_degc: float | None
    reset: bool
    instance: int


@dataclass(slots=True)
class GpsFix:
    """One GNSS fix (HIL_GPS or GPS_INPUT). t_us = time of validity. v_ned_mps None if clipped/unknown."""

    t_us: int
    fix_type: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    v_ned_mps: tuple[float, float, float] | None
    eph_m: float | None
    epv_m: float | None
    sacc_mps: float | None
    source: str  # "HIL_GPS" or "GPS_INPUT"
    vel_clipped: bool = False


@dataclass(slots=True)
class TruthSample:
    """Simulator truth: q_body_to_ned [w,x,y,z] (local NED at the vehicle), geodetic position, NED velocity.

    t_us None for SIM_STATE (it takes the time of the HIL_SENSOR it travels with). v_ned_mps None when
    clipped (HIL_STATE_QUATERNION).
    """

    t_us: int | None
    q_body_to_ned: tuple[float, float, float, float]
    lat_deg: float
    lon_deg: float
    alt_m: float
    v_ned_mps: tuple[float, float, float] | None
    source: str


@dataclass(slots=True)
class UtcTime:
    """SYSTEM_TIME: UNIX time of the sender, us (0 = unknown)."""

    time_unix_us: int


@dataclass
class LinkCounters:
    """Datagram/message counters of the receive side."""

    datagrams: int = 0
    messages: int = 0
    malformed: int = 0  # bad CRC, bad length, garbage
    unsigned_rejected: int = 0
    bad_signature: int = 0
    replayed: int = 0
    by_type: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {
            "datagrams": self.datagrams,
            "messages": self.messages,
            "malformed": self.malformed,
            "unsigned_rejected": self.unsigned_rejected,
            "bad_signature": self.bad_signature,
            "replayed": self.replayed,
            "by_type": dict(sorted(self.by_type.items())),
        }


def load_signing_key(path: str | Path) -> bytes:
    """Signing key file -> 32-byte secret: exactly 32 raw bytes, or a text passphrase hashed with SHA-256.

    The same rule as the link side (emulator/link/signing.py, MAVProxy's derivation): a trailing newline
    is stripped from a passphrase. Raises UserError for a missing, empty or undecodable file.
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise UserError(f"--signing-key: cannot read {str(p)!r}: {exc.strerror}") from None
    if len(raw) == 32:
        return raw
    try:
        text = raw.decode("utf-8").rstrip("\r\n")
    except UnicodeDecodeError:
        raise UserError(f"--signing-key: {str(p)!r}: {len(raw)} bytes, expected 32 raw bytes or a UTF-8 passphrase") from None
    if not text:
        raise UserError(f"--signing-key: {str(p)!r} is empty: expected 32 raw bytes or a passphrase")
    return hashlib.sha256(text.encode("utf-8")).digest()


class Decoder:
    """Datagram -> list of decoded SI objects (SensorTick, GpsFix, TruthSample), counting problems.

    With ``signing_key`` (32 bytes) every frame must be signed with it and carry a timestamp newer than
    the last accepted one of its (link id, system, component) stream; others are rejected and counted.
    """

    def __init__(self, signing_key: bytes | None = None):
        self.mav = mavlink.MAVLink(None)
        self.mav.robust_parsing = True
        self.key = signing_key
        self.stream_ts: dict[tuple[int, int, int], int] = {}
        self.c = LinkCounters()

    def _reset_parser(self) -> None:
        m = self.mav
        m.buf = bytearray()
        m.buf_index = 0
        m.expected_length = mavlink.HEADER_LEN_V1 + 2
        m.have_prefix_error = False

    def _signature_ok(self, msg) -> bool:
        buf = msg.get_msgbuf()
        if not getattr(msg, "_signed", False) or len(buf) < 13 + 12:
            self.c.unsigned_rejected += 1
            return False
        digest = hashlib.sha256(self.key + bytes(buf[:-6])).digest()[:6]
        if digest != bytes(buf[-6:]):
            self.c.bad_signature += 1
            return False
        ts = int.from_bytes(bytes(buf[-12:-6]), "little")
        key = (buf[-13], msg.get_srcSystem(), msg.get_srcComponent())
        last = self.stream_ts.get(key)
        if last is not None and ts <= last:
            self.c.replayed += 1
            return False
        self.stream_ts[key] = ts
        return True

    def messages(self, datagram: bytes) -> list:
        """Parse one datagram into pymavlink messages (bad data and rejected frames counted, dropped)."""
        self.c.datagrams += 1
        self._reset_parser()
        try:
            msgs = self.mav.parse_buffer(datagram) or []
        except Exception:  # a bare parser can raise on garbage; never crash
            self.c.malformed += 1
            return []
        out = []
        for m in msgs:
            mid = m.get_msgId()
            if mid < 0:  # MAVLink_bad_data
                self.c.malformed += 1
                continue
            if self.key is not None and not self._signature_ok(m):
                continue
            self.c.messages += 1
            name = m.get_type()
            self.c.by_type[name] = self.c.by_type.get(name, 0) + 1
            out.append(m)
        if self.mav.buf_len() > 0:  # a truncated trailing frame
            self.c.malformed += 1
        return out

    def _frame_signature_ok(self, frame: bytes, incompat: int) -> bool:
        if not incompat & 1 or len(frame) < 25:
            self.c.unsigned_rejected += 1
            return False
        if hashlib.sha256(self.key + frame[:-6]).digest()[:6] != frame[-6:]:
            self.c.bad_signature += 1
            return False
        ts = int.from_bytes(frame[-12:-6], "little")
        k = (frame[-13], frame[5], frame[6])
        last = self.stream_ts.get(k)
        if last is not None and ts <= last:
            self.c.replayed += 1
            return False
        self.stream_ts[k] = ts
        return True

    def decode(self, datagram: bytes) -> list:
        """Parse and convert one datagram -> list of SensorTick | GpsFix | TruthSample, in wire order.

        Fast path for MAVLink 2 frames: split by the header's length, check the CRC (with the message's
        CRC_EXTRA) and the signature, unpack HIL_SENSOR directly with struct and hand other known messages to
        pymavlink's decoder. Anything else (MAVLink 1, garbage) goes through the reset pymavlink parser.
        """
        if _crc16 is None:
            return self._decode_slow(datagram)
        self.c.datagrams += 1
        out = []
        i, n = 0, len(datagram)
        c = self.c
        while i < n:
            if datagram[i] != 0xFD:
                out.extend(self._decode_slow(datagram[i:], count_datagram=False))
                break
            if i + 12 > n:
                c.malformed += 1
                break
            plen = datagram[i + 1]
            incompat = datagram[i + 2]
            ln = 12 + plen + (13 if incompat & 1 else 0)
            if i + ln > n:
                c.malformed += 1
                break
            frame = datagram[i:i + ln]
            i += ln
            msgid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
            cls = _MAP.get(msgid)
            if cls is None or incompat & ~1:
                c.malformed += cls is not None
                continue
            crc = frame[10 + plen] | (frame[11 + plen] << 8)
            if _crc16(frame[1:10 + plen] + _CRC_EXTRA[msgid], 0xFFFF) != crc:
                c.malformed += 1
                continue
            if self.key is not None and not self._frame_signature_ok(frame, incompat):
                continue
            c.messages += 1
            name = cls.msgname
            c.by_type[name] = c.by_type.get(name, 0) + 1
            if msgid == MSG_HIL_SENSOR:
                pl = frame[10:10 + plen]
                if plen < _HIL_SENSOR_LEN:
                    pl = pl + bytes(_HIL_SENSOR_LEN - plen)
                out.append(_sensor_tick_fields(_HIL_SENSOR_UNPACK(pl)))
                continue
            if msgid not in _CONVERT:
                continue
            try:
                m = self.mav.decode(bytearray(frame))
            except Exception:
                c.malformed += 1
                continue
            out.append(_CONVERT[msgid](m))
        return out

    def _decode_slow(self, datagram: bytes, count_datagram: bool = True) -> list:
        """The pymavlink path (MAVLink 1, garbage, or no fastcrc)."""
        if not count_datagram:
            self.c.datagrams -= 1
        out = []
        for m in self.messages(datagram):
            mid = m.get_msgId()
            if mid == MSG_HIL_SENSOR:
                out.append(sensor_tick(m))
            elif mid == MSG_HIL_GPS:
                out.append(hil_gps(m))
            elif mid == MSG_GPS_INPUT:
                out.append(gps_input(m))
            elif mid == MSG_SIM_STATE:
                out.append(sim_state(m))
            elif mid == MSG_HIL_STATE_Q:
                out.append(hil_state_quaternion(m))
            elif mid == MSG_SYSTEM_TIME:
                out.append(UtcTime(int(m.time_unix_usec)))
        return out


def _sensor_tick_fields(f: tuple) -> SensorTick:
    """HIL_SENSOR fields in wire order (time_usec, xacc..zacc, xgyro..zgyro, xmag..zmag, abs_pressure,
    diff_pressure, pressure_alt, temperature, fields_updated, id) -> SensorTick (gauss -> uT, hPa -> Pa)."""
    fu = f[14]
    acc = (f[1], f[2], f[3]) if fu & BITS_ACCEL == BITS_ACCEL else None
    gyr = (f[4], f[5], f[6]) if fu & BITS_GYRO == BITS_GYRO else None
    mag = None
    if fu & BITS_MAG == BITS_MAG:
        mag = (f[7] * GAUSS_TO_UT, f[8] * GAUSS_TO_UT, f[9] * GAUSS_TO_UT)
    p = t = None
    if fu & BITS_BARO == BITS_BARO:
        p = f[10] * HPA_TO_PA
        t = f[13]
    return SensorTick(f[0], acc, gyr, mag, p, t, bool(fu & BIT_RESET), f[15])


def sensor_tick(m) -> SensorTick:
    """HIL_SENSOR (pymavlink message) -> SensorTick."""
    return _sensor_tick_fields(tuple(getattr(m, k, 0) for k in mavlink.MAVLink_hil_sensor_message.fieldnames))


def _clipped(*vals: int) -> bool:
    return any(abs(v) >= CLIP_INT16 for v in vals)


def hil_gps(m) -> GpsFix:
    """HIL_GPS -> GpsFix (degE7 -> deg, mm -> m, cm/s -> m/s; eph/epv read as 1-sigma cm, PX4-style)."""
    clipped = _clipped(m.vn, m.ve, m.vd)
    v = None if clipped else (m.vn * 0.01, m.ve * 0.01, m.vd * 0.01)
    eph = None if m.eph == 65535 else m.eph * 0.01
    epv = None if m.epv == 65535 else m.epv * 0.01
    return GpsFix(m.time_usec, m.fix_type, m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3, v, eph, epv, None,
                  "HIL_GPS", clipped)


def gps_input(m) -> GpsFix:
    """GPS_INPUT -> GpsFix (float velocity, accuracies in m and m/s)."""
    ign = m.ignore_flags
    v = None
    if not ign & (GPS_INPUT_IGNORE_VEL_HORIZ | GPS_INPUT_IGNORE_VEL_VERT):
        v = (float(m.vn), float(m.ve), float(m.vd))
    eph = float(m.horiz_accuracy) if m.horiz_accuracy > 0 else None
    epv = float(m.vert_accuracy) if m.vert_accuracy > 0 else None
    sacc = float(m.speed_accuracy) if m.speed_accuracy > 0 else None
    return GpsFix(m.time_usec, m.fix_type, m.lat * 1e-7, m.lon * 1e-7, float(m.alt), v, eph, epv, sacc,
                  "GPS_INPUT")


def sim_state(m) -> TruthSample:
    """SIM_STATE -> TruthSample (t_us None: the caller stamps it with its datagram's HIL_SENSOR time)."""
    li = getattr(m, "lat_int", 0)
    lo = getattr(m, "lon_int", 0)
    lat = li * 1e-7 if (li or lo) else float(m.lat)
    lon = lo * 1e-7 if (li or lo) else float(m.lon)
    return TruthSample(None, (m.q1, m.q2, m.q3, m.q4), lat, lon, float(m.alt), (m.vn, m.ve, m.vd), "SIM_STATE")


def hil_state_quaternion(m) -> TruthSample:
    """HIL_STATE_QUATERNION -> TruthSample (int16 cm/s velocity; clipped -> None)."""
    q = tuple(float(a) for a in m.attitude_quaternion)
    v = None if _clipped(m.vx, m.vy, m.vz) else (m.vx * 0.01, m.vy * 0.01, m.vz * 0.01)
    return TruthSample(m.time_usec, q, m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3, v, "HIL_STATE_QUATERNION")


def actuator_reply(mav_out, t_us: int) -> bytes:
    """A disarmed HIL_ACTUATOR_CONTROLS (mode 0, flags 1 = lockstep) for time t_us, packed for sending."""
    msg = mavlink.MAVLink_hil_actuator_controls_message(int(t_us), [0.0] * 16, 0, 1)
    return msg.pack(mav_out)


def new_sender(system: int = 1, component: int = 191):
    """A MAVLink object for packing our replies (estimator as an onboard-computer-like component)."""
    return mavlink.MAVLink(None, srcSystem=system, srcComponent=component)


_MAP = mavlink.mavlink_map
_CRC_EXTRA = {k: bytes([v.crc_extra]) for k, v in _MAP.items()}
_HIL_SENSOR_UNPACK = mavlink.MAVLink_hil_sensor_message.unpacker.unpack
_HIL_SENSOR_LEN = mavlink.MAVLink_hil_sensor_message.unpacker.size
_CONVERT = {
    MSG_HIL_GPS: hil_gps,
    MSG_GPS_INPUT: gps_input,
    MSG_SIM_STATE: sim_state,
    MSG_HIL_STATE_Q: hil_state_quaternion,
    MSG_SYSTEM_TIME: lambda m: UtcTime(int(m.time_unix_usec)),
}
