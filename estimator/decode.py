"""MAVLink 2 -> SI: the only place in the estimator that knows wire units.

Parses one UDP datagram at a time with a parser whose buffer is reset per datagram (a truncated
datagram must not swallow the next good one, as it does when the buffer spans datagrams). Signature
checks are done here, on each frame's bytes, *before* trusting it: the signature first, then the
timestamp (pymavlink's own check records a forged packet's timestamp before comparing the signature).

Wire conventions (docs/ARCHITECTURE.md): int16 velocities sent as exactly +-32767 are clipped and not
fused; HIL_GPS.time_usec is the fix's time of validity; SIM_STATE takes the time_usec of the HIL_SENSOR
before it in the same datagram; baro bits only for valid samples; RESET is bit 31 of fields_updated.

Every frame of every datagram ends in exactly one counter of `LinkCounters`: handled (`messages`, per type
in `by_type`) or rejected -- `malformed` (bad CRC, truncated, garbage, undecodable), `unknown_msg` (a
message id outside the dialect: its CRC cannot even be checked), `unsigned_rejected` / `bad_signature` /
`replayed` (with a key), `foreign_sender` (not the expected system/component, see `Decoder`), or
`implausible` (well-formed, but a value no real sensor or vehicle can report: non-finite, or outside
`LIMITS`; counted per reason in `implausible_by_reason`). Nothing raises out of `Decoder.decode`.
Fields MAVLink marks as not present are not checked: HIL_SENSOR groups whose `fields_updated` bits are not
all set, GPS_INPUT fields with their ignore flag, HIL_GPS eph/epv at UINT16_MAX (unknown).
"""

from __future__ import annotations

import hashlib
import math
import os
import struct
import time
from collections import deque, namedtuple
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from rockethil.signing_rules import STALE_STREAM, check_timestamp, now_timestamp  # noqa: E402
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
# GPS_INPUT ignore flags (GPS_INPUT_IGNORE_FLAGS)
GPS_INPUT_IGNORE_ALT = 1
GPS_INPUT_IGNORE_HDOP = 2
GPS_INPUT_IGNORE_VDOP = 4
GPS_INPUT_IGNORE_VEL_HORIZ = 8
GPS_INPUT_IGNORE_VEL_VERT = 16
GPS_INPUT_IGNORE_SPEED_ACCURACY = 32
GPS_INPUT_IGNORE_HORIZ_ACCURACY = 64
GPS_INPUT_IGNORE_VERT_ACCURACY = 128
UINT16_UNKNOWN = 65535


@dataclass(frozen=True)
class Limits:
    """Plausibility limits of decoded values, the one place they are defined.

    A well-formed frame with a value outside them (or NaN/inf) is rejected as implausible and counted per
    reason; it never reaches the filter. They are deliberately wide: anything a real sounding rocket and
    real sensors can produce passes, including saturated readings; only what no sensor can report (and
    what would break the filter's arithmetic) is stopped. Sensor limits are per axis.
    """

    #: m/s^2: an ADXL375 high-g accelerometer saturates at +-200 g = 1961 m/s^2 (BMI088 +-24 g)
    accel_mps2: float = 2000.0
    #: rad/s: the widest MEMS gyros read +-4000 deg/s = 70 rad/s; 200 rad/s is a 32 rev/s spin
    gyro_radps: float = 200.0
    #: gauss (wire unit): the Earth's field is <= 0.66 G; RM3100 reads +-8 G, LIS3MDL +-16 G
    mag_gauss: float = 100.0
    #: hPa (wire unit), exclusive of 0: MS5611 reads 10..1200 mbar; 2000 hPa is 10 km below sea level
    pressure_max_hpa: float = 2000.0
    #: degC: sensor operating ranges are about -40..+125
    temperature_min_degc: float = -100.0
    temperature_max_degc: float = 200.0
    #: m: altitude (MSL for GNSS, the simulator's for truth): the Dead Sea shore is at -430 m; the highest
    #: sounding-rocket apogees are about 1,500 km (this also stops HIL_GPS.alt at the int32 extremes)
    alt_min_m: float = -2000.0
    alt_max_m: float = 2.0e6
    #: m/s per axis: beyond Earth's escape velocity (11.2 km/s)
    vel_mps: float = 12000.0
    #: m or m/s: GNSS accuracy estimates (u-blox reports about 4,300 km before its first fix)
    accuracy_max: float = 1.0e7
    #: unitless: GPS_INPUT hdop/vdop (UINT16_MAX = unknown)
    dop_max: float = 65535.0
    #: us: time_usec fields -- below 2^53 (exact as a float, 285 years; a UNIX-epoch clock is 2^50.6 now)
    time_max_us: int = 2**53 - 1
    #: us: SYSTEM_TIME.time_unix_usec, 0 = unknown, else 2000-01-01 .. 2200-01-01
    utc_min_us: int = 946_684_800_000_000
    utc_max_us: int = 7_258_118_400_000_000


LIMITS = Limits()


@dataclass(slots=True)
class SensorTick:
    """One HIL_SENSOR: SI, body FRD. mag/baro None when their bits are not all set.

    temperature_degc: the field `temperature` of a tick with a barometer (its bits set: the barometer's
    temperature), else None. imu_temperature_degc: the same field of a tick without one, unchecked (NaN
    and absurd values included: `estimator.ekf.set_temperature` judges it), else None: the emulator sends
    the IMU's temperature there when no barometer sample rides on the tick (`emulator.link.encode`), and
    the barometer's when one does (the MAVLink field is one for both).
    """

    t_us: int
    accel_mps2: tuple[float, float, float] | None
    gyro_radps: tuple[float, float, float] | None
    mag_uT: tuple[float, float, float] | None
    pressure_pa: float | None
    temperature_degc: float | None
    reset: bool
    instance: int
    imu_temperature_degc: float | None = None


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
    """Datagram/frame counters of the receive side: each frame lands in exactly one of the int counters
    after `datagrams` (see the module docstring)."""

    datagrams: int = 0
    messages: int = 0  # handled (per type in by_type)
    malformed: int = 0  # bad CRC, bad length, truncated, garbage, undecodable
    unknown_msg: int = 0  # a message id outside the dialect
    unsigned_rejected: int = 0
    bad_signature: int = 0
    replayed: int = 0
    foreign_sender: int = 0  # not from the expected (system, component)
    unproven_sender: int = 0  # held from a sender whose stream never proved itself (see `Decoder`)
    implausible: int = 0  # well-formed, values outside LIMITS (per reason in implausible_by_reason)
    by_type: dict = field(default_factory=dict)
    implausible_by_reason: dict = field(default_factory=dict)
    sender: tuple[int, int] | None = None  # the (system, component) data is taken from (0 = any)
    stale_stream: int = 0  # of `replayed`: a new signed stream more than a minute behind the local clock
    sender_switches: int = 0  # the trusted sender fell silent and another one proved itself

    def reject(self, reason: str) -> None:
        self.implausible += 1
        self.implausible_by_reason[reason] = self.implausible_by_reason.get(reason, 0) + 1

    def as_dict(self) -> dict:
        return {
            "datagrams": self.datagrams,
            "messages": self.messages,
            "malformed": self.malformed,
            "unknown_msg": self.unknown_msg,
            "unsigned_rejected": self.unsigned_rejected,
            "bad_signature": self.bad_signature,
            "replayed": self.replayed,
            "foreign_sender": self.foreign_sender,
            "unproven_sender": self.unproven_sender,
            "stale_stream": self.stale_stream,
            "sender_switches": self.sender_switches,
            "implausible": self.implausible,
            "implausible_by_reason": dict(sorted(self.implausible_by_reason.items())),
            "by_type": dict(sorted(self.by_type.items())),
            "sender": list(self.sender) if self.sender is not None else None,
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


#: take data from any sender (`Decoder(sender=ANY_SENDER)`)
ANY_SENDER = (0, 0)
#: the sender lock (`Decoder` without a pinned sender): a sender is trusted once this many HIL_SENSOR samples
#: of one IMU instance, each from its own datagram, followed each other on a time grid (each step after the
#: first 1..VET_MAX_MULTIPLE times the first, within VET_GRID_TOL of it, VET_MIN_STEP_US .. VET_MAX_STEP_US)
VET_SAMPLES = 16
VET_MIN_STEP_US = 50
VET_MAX_STEP_US = 200_000
VET_MAX_MULTIPLE = 8
VET_GRID_TOL = 0.2
#: datagrams held per sender while it proves itself (older ones dropped, counted as unproven_sender), and
#: senders vetted at once (frames of more are dropped at once, counted likewise)
VET_HOLD = 64
VET_SENDERS = 32
#: a trusted sender silent for this many datagrams (all from others) is replaced by one that proves itself
RELOCK_SILENCE = 500
_U64 = struct.Struct("<Q")
_HIL_SENSOR_ID_OFFSET = 64  # byte offset of the `id` extension field in the HIL_SENSOR payload


class _Vetting:
    """One sender's proof so far: per IMU instance [last time, first step, run length, datagram number];
    the datagrams held meanwhile (each: its decoded items and {message type: frames})."""

    __slots__ = ("chains", "held")

    def __init__(self):
        self.chains: dict[int, list[int]] = {}
        self.held: deque = deque()

    def sample(self, instance: int, t_us: int, dg: int) -> int:
        """Add one sample time (of datagram number dg); return the run of consistent samples it ends."""
        c = self.chains.get(instance)
        if c is None:
            self.chains[instance] = [t_us, 0, 1, dg]
            return 1
        last, base, run, last_dg = c
        step = t_us - last
        if step <= 0 or dg == last_dg:  # a copy, a late one or a second in one datagram: no proof either way
            return run
        ok = VET_MIN_STEP_US <= step <= VET_MAX_STEP_US
        if ok and base:
            k = round(step / base)
            ok = 1 <= k <= VET_MAX_MULTIPLE and abs(step - k * base) <= VET_GRID_TOL * base
        if ok:
            c[:] = [t_us, base or step, run + 1, dg]
        else:
            c[:] = [t_us, 0, 1, dg]
        return c[2]


class Decoder:
    """Datagram -> list of decoded SI objects (SensorTick, GpsFix, TruthSample, UtcTime), counting problems.

    With ``signing_key`` (32 bytes) every frame must be signed with it, by the timestamp rules of the
    signing specification (`rockethil.signing_rules`): newer than the last accepted one of its (link id,
    system, component) stream, and a new stream at most a minute behind the local timestamp (`clock_unix_s`:
    None = the system clock; a replay sets the recording's time); others are rejected and counted.

    Sender filtering (``sender``): frames not from the expected (system id, component id) are counted as
    `foreign_sender` and dropped, after the signature check (a correctly signed frame of another system is
    still not ours). ``sender=(sys, comp)`` pins it; 0 in either place means any (``ANY_SENDER = (0, 0)``:
    no filtering). ``sender=None`` (the default) trusts a sender only once its stream proves itself:
    VET_SAMPLES HIL_SENSOR samples of one instance, from as many datagrams, on a consistent time grid. Until
    then every sender's datagrams are held (`decode` returns nothing for them); when one proves itself, it
    is locked onto and its held datagrams are released in order (`take_released`: nothing of the real
    stream is lost), the others' counted as `foreign_sender`. A single well-formed datagram from another
    system before the stream therefore cannot take the estimator. Once locked, a sender silent for
    RELOCK_SILENCE datagrams while another one proves itself is replaced (`sender_switches`): a short
    burst of forged samples before the stream cannot hold the estimator either. Against a hostile sender
    that streams as well as the real one, pin the sender (`rockethil run` does) and sign the link.
    """

    def __init__(self, signing_key: bytes | None = None, sender: tuple[int, int] | None = None):
        self.mav = mavlink.MAVLink(None)
        self.mav.robust_parsing = True
        self.key = signing_key
        self.stream_ts: dict[tuple[int, int, int], int] = {}
        self.clock_unix_s: float | None = None
        self._sign_high = 0  # the newest signing timestamp accepted
        self.c = LinkCounters()
        self.released: list[list] = []
        self.held_ticks: list[tuple[int, int]] = []  # (instance, time_usec) of the HIL_SENSORs just held
        self.expect_sender(sender)

    def expect_sender(self, sender: tuple[int, int] | None) -> None:
        """Set the expected (system, component) (0 = any), or None to trust the first sender whose stream
        proves itself."""
        self._vets: dict[tuple[int, int], _Vetting] = {}
        self._trusted_dg = 0  # datagram count at the trusted sender's last HIL_SENSOR
        if sender is None:
            self.vetting = self._auto = True
            self._want_sys = self._want_comp = 0
            self.c.sender = None
        else:
            s, k = int(sender[0]), int(sender[1])
            if not (0 <= s <= 255 and 0 <= k <= 255):
                raise ValueError(f"sender {sender!r}: expected system and component ids in 0..255")
            self.vetting = self._auto = False
            self._want_sys, self._want_comp = s, k
            self.c.sender = (s, k)

    def _foreign(self, sysid: int, compid: int) -> bool:
        ws, wc = self._want_sys, self._want_comp
        if (ws and sysid != ws) or (wc and compid != wc):
            self.c.foreign_sender += 1
            return True
        return False

    def _locked_onto(self, sysid: int, compid: int) -> None:
        self.vetting = False
        self._want_sys, self._want_comp = sysid, compid
        self.c.sender = (sysid, compid)
        self._trusted_dg = self.c.datagrams

    # ---------------------------------------------------------------- the sender lock
    def take_released(self) -> list[list]:
        """The held datagrams (item lists, in arrival order) of the sender just trusted; then empty."""
        out, self.released = self.released, []
        return out

    def _uncount(self, counts: dict, into: str) -> None:
        """Move a held datagram's frames from the handled counters to `into` (foreign or unproven)."""
        c = self.c
        n = 0
        for name, k in counts.items():
            c.by_type[name] -= k
            if not c.by_type[name]:
                del c.by_type[name]
            n += k
        c.messages -= n
        setattr(c, into, getattr(c, into) + n)

    def _vet(self, grouped: dict) -> None:
        """The datagram's items by sender, {(sys, comp): (items, counts)}, while no sender is trusted: hold
        them, and lock onto a sender whose stream has proven itself."""
        dg = self.c.datagrams
        winner = None
        held = self.held_ticks = []  # the samples that move a sender's timeline forward
        for snd, (items, counts) in grouped.items():
            v = self._vets.get(snd)
            if v is None:
                if len(self._vets) >= VET_SENDERS:
                    self._uncount(counts, "unproven_sender")
                    continue
                v = self._vets[snd] = _Vetting()
            v.held.append((items, counts))
            if len(v.held) > VET_HOLD:
                self._uncount(v.held.popleft()[1], "unproven_sender")
            for it in items:
                if type(it) is SensorTick:
                    ch = v.chains.get(it.instance)
                    if ch is None or (it.t_us > ch[0] and ch[3] != dg):
                        held.append((it.instance, it.t_us))
                    if v.sample(it.instance, it.t_us, dg) >= VET_SAMPLES and winner is None:
                        winner = snd
        if winner is not None:
            for snd, v in self._vets.items():
                if snd == winner:
                    self.released.extend(items for items, _ in v.held)
                else:
                    for _items, counts in v.held:
                        self._uncount(counts, "foreign_sender")
            self._vets = {}
            self._locked_onto(*winner)

    def _vet_foreign(self, sysid: int, compid: int, payload: bytes) -> None:
        """A HIL_SENSOR frame of another sender while one is trusted (auto lock only): replace the trusted
        sender if it has been silent for RELOCK_SILENCE datagrams and this one proves itself."""
        dg = self.c.datagrams
        if dg - self._trusted_dg < RELOCK_SILENCE:
            if self._vets:
                self._vets = {}
            return
        snd = (sysid, compid)
        v = self._vets.get(snd)
        if v is None:
            if len(self._vets) >= VET_SENDERS:
                return
            v = self._vets[snd] = _Vetting()
        if len(payload) < 8:
            return
        t_us = _U64.unpack_from(payload)[0]
        inst = payload[_HIL_SENSOR_ID_OFFSET] if len(payload) > _HIL_SENSOR_ID_OFFSET else 0
        if v.sample(inst, t_us, dg) >= VET_SAMPLES:
            self._vets = {}
            self.c.sender_switches += 1
            self._locked_onto(sysid, compid)

    def counters(self) -> dict:
        """`LinkCounters.as_dict`, with the frames still held from unproven senders counted as such."""
        d = self.c.as_dict()
        held = [counts for v in self._vets.values() for _i, counts in v.held] if self.vetting else []
        for counts in held:
            for name, k in counts.items():
                d["by_type"][name] -= k
                d["messages"] -= k
                d["unproven_sender"] += k
        d["by_type"] = {k: v for k, v in d["by_type"].items() if v}
        return d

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
        return self._timestamp_ok((buf[-13], msg.get_srcSystem(), msg.get_srcComponent()), ts)

    def _timestamp_ok(self, stream: tuple[int, int, int], ts: int) -> bool:
        """The signing specification's timestamp rules (`rockethil.signing_rules`) for a correctly signed
        frame: newer than its stream's last, and a new stream at most a minute behind the local timestamp
        (the local clock -- the recording's, in a replay -- or the newest timestamp accepted, if later)."""
        local = max(now_timestamp(self.clock_unix_s), self._sign_high)
        why = check_timestamp(self.stream_ts, stream, ts, local)
        if why is not None:
            self.c.replayed += 1
            if why == STALE_STREAM:
                self.c.stale_stream += 1
            return False
        if ts > self._sign_high:
            self._sign_high = ts
        return True

    def messages(self, datagram: bytes) -> list:
        """Parse one datagram into pymavlink messages (bad data and rejected frames counted, dropped).

        The returned messages are not counted yet: the caller counts each as handled or implausible."""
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
            if mid == mavlink.MAVLINK_MSG_ID_UNKNOWN or isinstance(m, mavlink.MAVLink_unknown):
                self.c.unknown_msg += 1
                continue
            if mid < 0:  # MAVLink_bad_data
                self.c.malformed += 1
                continue
            if self.key is not None and not self._signature_ok(m):
                continue
            if self._foreign(m.get_srcSystem(), m.get_srcComponent()):
                if mid == MSG_HIL_SENSOR and self._auto:
                    self._vet_foreign(m.get_srcSystem(), m.get_srcComponent(), bytes(m.get_payload() or b""))
                continue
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
        return self._timestamp_ok((frame[-13], frame[5], frame[6]), int.from_bytes(frame[-12:-6], "little"))

    def _handled(self, name: str) -> None:
        c = self.c
        c.messages += 1
        c.by_type[name] = c.by_type.get(name, 0) + 1

    def decode(self, datagram: bytes) -> list:
        """Parse and convert one datagram -> list of SensorTick | GpsFix | TruthSample | UtcTime, in wire order.

        Fast path for MAVLink 2 frames: split by the header's length, check the CRC (with the message's
        CRC_EXTRA), the signature and the sender, unpack HIL_SENSOR directly with struct and hand other known
        messages to pymavlink's decoder. Anything else (MAVLink 1, garbage) goes through the reset pymavlink
        parser. A payload longer than the message's known fields is a newer dialect's extensions: the extra
        bytes are ignored (MAVLink 2 rule, as pymavlink does); a shorter one was zero-trimmed: padded.
        While no sender is trusted yet (see the class docstring) the items are held, not returned.
        """
        if _crc16 is None:
            return self._decode_slow(datagram)
        self.c.datagrams += 1
        vet = self.vetting
        grouped: dict | None = {} if vet else None
        out = []
        i, n = 0, len(datagram)
        c = self.c
        by_type = c.by_type
        want_sys, want_comp = self._want_sys, self._want_comp
        while i < n:
            if datagram[i] != 0xFD:
                out.extend(self._decode_slow(datagram[i:], count_datagram=False, grouped=grouped))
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
            if cls is None:
                c.unknown_msg += 1
                continue
            if incompat & ~1:  # an incompatibility flag we do not know: cannot be parsed safely
                c.malformed += 1
                continue
            crc = frame[10 + plen] | (frame[11 + plen] << 8)
            if _crc16(frame[1:10 + plen] + _CRC_EXTRA[msgid], 0xFFFF) != crc:
                c.malformed += 1
                continue
            if self.key is not None and not self._frame_signature_ok(frame, incompat):
                continue
            if (want_sys and frame[5] != want_sys) or (want_comp and frame[6] != want_comp):
                c.foreign_sender += 1
                if msgid == MSG_HIL_SENSOR and self._auto:
                    self._vet_foreign(frame[5], frame[6], frame[10:10 + plen])
                    want_sys, want_comp = self._want_sys, self._want_comp
                continue
            if msgid == MSG_HIL_SENSOR:
                if plen >= _HIL_SENSOR_LEN:
                    pl = frame[10:10 + _HIL_SENSOR_LEN]
                else:
                    pl = frame[10:10 + plen] + bytes(_HIL_SENSOR_LEN - plen)
                tk = _sensor_tick_fields(_HIL_SENSOR_UNPACK(pl))
                if type(tk) is str:
                    c.reject(tk)
                    continue
                c.messages += 1
                by_type["HIL_SENSOR"] = by_type.get("HIL_SENSOR", 0) + 1
                if vet:
                    _group(grouped, frame[5], frame[6], "HIL_SENSOR", tk)
                else:
                    self._trusted_dg = c.datagrams
                    out.append(tk)
                continue
            conv = _CONVERT.get(msgid)
            if conv is None:  # a message the estimator does not use (HEARTBEAT, commands, ...)
                self._handled(cls.msgname)
                if vet:
                    _group(grouped, frame[5], frame[6], cls.msgname, None)
                continue
            try:
                flat = _FLAT.get(msgid)
                if flat is not None:  # no array fields: unpacked straight into named fields
                    n_pl = flat[2]
                    pl = frame[10:10 + n_pl] if plen >= n_pl else frame[10:10 + plen] + bytes(n_pl - plen)
                    obj = conv(flat[1]._make(flat[0](pl)))
                else:
                    obj = conv(self.mav.decode(bytearray(frame)))
            except Exception:  # pymavlink refuses the payload
                c.malformed += 1
                continue
            if type(obj) is str:
                c.reject(obj)
                continue
            self._handled(cls.msgname)
            if vet:
                _group(grouped, frame[5], frame[6], cls.msgname, obj)
            else:
                out.append(obj)
        if vet:
            self._vet(grouped)
            return []
        return out

    def _decode_slow(self, datagram: bytes, count_datagram: bool = True, grouped: dict | None = None) -> list:
        """The pymavlink path (MAVLink 1, garbage, or no fastcrc). grouped: `decode`'s items by sender
        while vetting (None: the items are returned)."""
        if not count_datagram:
            self.c.datagrams -= 1
        top = grouped is None and self.vetting
        if top:
            grouped = {}
        out = []
        c = self.c
        for m in self.messages(datagram):
            mid = m.get_msgId()
            conv = _CONVERT_SLOW.get(mid)
            snd = (m.get_srcSystem(), m.get_srcComponent())
            if conv is None:
                self._handled(m.get_type())
                if grouped is not None:
                    _group(grouped, snd[0], snd[1], m.get_type(), None)
                continue
            try:
                obj = conv(m)
            except Exception:  # a field missing or of the wrong type
                c.malformed += 1
                continue
            if type(obj) is str:
                c.reject(obj)
                continue
            self._handled(m.get_type())
            if grouped is not None:
                _group(grouped, snd[0], snd[1], m.get_type(), obj)
            else:
                if mid == MSG_HIL_SENSOR:
                    self._trusted_dg = c.datagrams
                out.append(obj)
        if top:
            self._vet(grouped)
        return out


def _group(grouped: dict, sysid: int, compid: int, name: str, item) -> None:
    """Add one handled frame (its item, or None for a message the estimator does not use) to its sender's
    group of the datagram being vetted."""
    g = grouped.get((sysid, compid))
    if g is None:
        g = grouped[(sysid, compid)] = ([], {})
    if item is not None:
        g[0].append(item)
    g[1][name] = g[1].get(name, 0) + 1


# ------------------------------------------------------------------------------ conversion and checks
# Each converter returns the SI object, or a str naming why the frame is implausible ("MSG.field").
_L = LIMITS
_ACC = _L.accel_mps2
_GYR = _L.gyro_radps
_MAG = _L.mag_gauss
_PMAX = _L.pressure_max_hpa
_TMIN, _TMAX = _L.temperature_min_degc, _L.temperature_max_degc
_TIME_MAX = _L.time_max_us
_isfinite = math.isfinite


def _sensor_tick_fields(f: tuple, _A=_ACC, _G=_GYR, _M=_MAG, _P=_PMAX, _T0=_TMIN, _T1=_TMAX,
                        _TM=_TIME_MAX) -> SensorTick | str:
    """HIL_SENSOR fields in wire order (time_usec, xacc..zacc, xgyro..zgyro, xmag..zmag, abs_pressure,
    diff_pressure, pressure_alt, temperature, fields_updated, id) -> SensorTick (gauss -> uT, hPa -> Pa),
    or the reason it is implausible. Only the groups whose bits are all set are read and checked (a
    chained comparison is False for NaN, so `-A <= x <= A` also stops NaN and inf). The limits are bound
    as defaults: this runs for every sample."""
    if f[0] > _TM:
        return "HIL_SENSOR.time_usec"
    fu = f[14]
    acc = gyr = mag = p = t = ti = None
    if fu & 7 == 7:  # BITS_ACCEL
        acc = f[1:4]
        if not (-_A <= f[1] <= _A and -_A <= f[2] <= _A and -_A <= f[3] <= _A):
            return "HIL_SENSOR.accel"
    if fu & 0x38 == 0x38:  # BITS_GYRO
        gyr = f[4:7]
        if not (-_G <= f[4] <= _G and -_G <= f[5] <= _G and -_G <= f[6] <= _G):
            return "HIL_SENSOR.gyro"
    if fu & 0x1C0 == 0x1C0:  # BITS_MAG
        if not (-_M <= f[7] <= _M and -_M <= f[8] <= _M and -_M <= f[9] <= _M):
            return "HIL_SENSOR.mag"
        mag = (f[7] * 100.0, f[8] * 100.0, f[9] * 100.0)  # GAUSS_TO_UT
    if fu & 0x1A00 == 0x1A00:  # BITS_BARO
        if not 0.0 < f[10] <= _P:
            return "HIL_SENSOR.abs_pressure"
        if not _T0 <= f[13] <= _T1:
            return "HIL_SENSOR.temperature"
        p = f[10] * 100.0  # HPA_TO_PA
        t = f[13]
    else:
        ti = f[13]
    return SensorTick(f[0], acc, gyr, mag, p, t, bool(fu & 0x80000000), f[15], ti)


def sensor_tick(m) -> SensorTick | str:
    """HIL_SENSOR (pymavlink message) -> SensorTick (or the reason it is implausible)."""
    return _sensor_tick_fields(tuple(getattr(m, k, 0) for k in mavlink.MAVLink_hil_sensor_message.ordered_fieldnames))


def _clipped(*vals: int) -> bool:
    return any(abs(v) >= CLIP_INT16 for v in vals)


def _position_reason(msg: str, lat_e7: int, lon_e7: int) -> str | None:
    if not -900_000_000 <= lat_e7 <= 900_000_000:
        return f"{msg}.lat"
    if not -1_800_000_000 <= lon_e7 <= 1_800_000_000:
        return f"{msg}.lon"
    return None


def _alt_ok(alt_m: float) -> bool:
    return _L.alt_min_m <= alt_m <= _L.alt_max_m


def _int_position(msg: str, lat_e7: int, lon_e7: int, alt_mm: int) -> tuple[float, float, float] | str:
    """degE7 / degE7 / mm wire position -> (lat deg, lon deg, alt m), or the name of the implausible field."""
    r = _position_reason(msg, lat_e7, lon_e7)
    if r is not None:
        return r
    alt = alt_mm * 1e-3
    if not _alt_ok(alt):
        return f"{msg}.alt"
    return lat_e7 * 1e-7, lon_e7 * 1e-7, alt


def _vel_ok(*v: float) -> bool:
    lim = _L.vel_mps
    return all(-lim <= x <= lim for x in v)


_BAD = object()  # an implausible field value (see _accuracy)


def _accuracy(v: float):
    """A GNSS accuracy field (m or m/s): None if not reported (0), the value, or _BAD if implausible."""
    if v == 0:
        return None
    if not 0.0 < v <= _L.accuracy_max:  # negative, NaN, inf, absurd
        return _BAD
    return float(v)


def hil_gps(m) -> GpsFix | str:
    """HIL_GPS -> GpsFix (degE7 -> deg, mm -> m, cm/s -> m/s; eph/epv read as 1-sigma cm, PX4-style;
    UINT16_MAX = unknown, and 0 -- an impossible zero error -- is read as not reported too)."""
    if m.time_usec > _TIME_MAX:
        return "HIL_GPS.time_usec"
    pos = _int_position("HIL_GPS", m.lat, m.lon, m.alt)
    if type(pos) is str:
        return pos
    clipped = _clipped(m.vn, m.ve, m.vd)
    v = None if clipped else (m.vn * 0.01, m.ve * 0.01, m.vd * 0.01)
    eph = None if m.eph in (0, UINT16_UNKNOWN) else m.eph * 0.01
    epv = None if m.epv in (0, UINT16_UNKNOWN) else m.epv * 0.01
    return GpsFix(m.time_usec, m.fix_type, *pos, v, eph, epv, None, "HIL_GPS", clipped)


def gps_input(m) -> GpsFix | str:
    """GPS_INPUT -> GpsFix (float velocity, accuracies in m and m/s; 0 = not reported). Fields with their
    ignore flag set are neither read nor checked (an ignored accuracy is not reported)."""
    if m.time_usec > _TIME_MAX:
        return "GPS_INPUT.time_usec"
    ign = m.ignore_flags
    r = _position_reason("GPS_INPUT", m.lat, m.lon)
    if r is not None:
        return r
    alt = float(m.alt)
    if not ign & GPS_INPUT_IGNORE_ALT and not _alt_ok(alt):
        return "GPS_INPUT.alt"
    dmax = _L.dop_max
    if not ign & GPS_INPUT_IGNORE_HDOP and not 0.0 <= m.hdop <= dmax:
        return "GPS_INPUT.hdop"
    if not ign & GPS_INPUT_IGNORE_VDOP and not 0.0 <= m.vdop <= dmax:
        return "GPS_INPUT.vdop"
    v = None
    if not ign & (GPS_INPUT_IGNORE_VEL_HORIZ | GPS_INPUT_IGNORE_VEL_VERT):
        if not _vel_ok(m.vn, m.ve, m.vd):
            return "GPS_INPUT.vel"
        v = (float(m.vn), float(m.ve), float(m.vd))
    eph = epv = sacc = None
    if not ign & GPS_INPUT_IGNORE_HORIZ_ACCURACY:
        eph = _accuracy(m.horiz_accuracy)
        if eph is _BAD:
            return "GPS_INPUT.horiz_accuracy"
    if not ign & GPS_INPUT_IGNORE_VERT_ACCURACY:
        epv = _accuracy(m.vert_accuracy)
        if epv is _BAD:
            return "GPS_INPUT.vert_accuracy"
    if not ign & GPS_INPUT_IGNORE_SPEED_ACCURACY:
        sacc = _accuracy(m.speed_accuracy)
        if sacc is _BAD:
            return "GPS_INPUT.speed_accuracy"
    return GpsFix(m.time_usec, m.fix_type, m.lat * 1e-7, m.lon * 1e-7, alt, v, eph, epv, sacc, "GPS_INPUT")


def _quat_ok(q) -> bool:
    if not all(_isfinite(a) for a in q):
        return False
    n2 = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]
    return 0.9 <= n2 <= 1.1  # a unit quaternion (float32 on the wire)


def sim_state(m) -> TruthSample | str:
    """SIM_STATE -> TruthSample (t_us None: the caller stamps it with its datagram's HIL_SENSOR time)."""
    li = getattr(m, "lat_int", 0)
    lo = getattr(m, "lon_int", 0)
    if li or lo:
        r = _position_reason("SIM_STATE", li, lo)
        if r is not None:
            return r
        lat, lon = li * 1e-7, lo * 1e-7
    else:
        lat, lon = float(m.lat), float(m.lon)
        if not -90.0 <= lat <= 90.0:
            return "SIM_STATE.lat"
        if not -180.0 <= lon <= 180.0:
            return "SIM_STATE.lon"
    q = (m.q1, m.q2, m.q3, m.q4)
    if not _quat_ok(q):
        return "SIM_STATE.q"
    if not _alt_ok(m.alt):
        return "SIM_STATE.alt"
    if not _vel_ok(m.vn, m.ve, m.vd):
        return "SIM_STATE.vel"
    return TruthSample(None, q, lat, lon, float(m.alt), (m.vn, m.ve, m.vd), "SIM_STATE")


def hil_state_quaternion(m) -> TruthSample | str:
    """HIL_STATE_QUATERNION -> TruthSample (int16 cm/s velocity; clipped -> None)."""
    if m.time_usec > _TIME_MAX:
        return "HIL_STATE_QUATERNION.time_usec"
    q = tuple(float(a) for a in m.attitude_quaternion)
    if not _quat_ok(q):
        return "HIL_STATE_QUATERNION.q"
    pos = _int_position("HIL_STATE_QUATERNION", m.lat, m.lon, m.alt)
    if type(pos) is str:
        return pos
    v = None if _clipped(m.vx, m.vy, m.vz) else (m.vx * 0.01, m.vy * 0.01, m.vz * 0.01)
    return TruthSample(m.time_usec, q, *pos, v, "HIL_STATE_QUATERNION")


def system_time(m) -> UtcTime | str:
    """SYSTEM_TIME -> UtcTime (0 = unknown; otherwise a date the WMM and datetime can take)."""
    t = int(m.time_unix_usec)
    if t and not _L.utc_min_us <= t <= _L.utc_max_us:
        return "SYSTEM_TIME.time_unix_usec"
    return UtcTime(t)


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
#: message id -> converter, for the fast path (HIL_SENSOR is unpacked directly there)
_CONVERT = {
    MSG_HIL_GPS: hil_gps,
    MSG_GPS_INPUT: gps_input,
    MSG_SIM_STATE: sim_state,
    MSG_HIL_STATE_Q: hil_state_quaternion,
    MSG_SYSTEM_TIME: system_time,
}
_CONVERT_SLOW = {MSG_HIL_SENSOR: sensor_tick, **_CONVERT}


def _flat_message(cls):
    """(unpack, named-tuple type, payload length) of a message without array fields: its payload unpacked
    with pymavlink's own struct format into its wire-order field names, which is all the converters read
    (pymavlink's decode builds the same values into a message object, at several times the cost)."""
    if any(cls.array_lengths):
        return None
    return cls.unpacker.unpack, namedtuple(cls.msgname, cls.ordered_fieldnames), cls.unpacker.size


#: message id -> `_flat_message` of the converted messages that have no array fields
_FLAT = {k: f for k in _CONVERT if (f := _flat_message(_MAP[k])) is not None}
