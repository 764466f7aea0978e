"""The batched path of `Estimator.feed_many`: runs of plain IMU samples in one compiled loop.

Where it is used: `rockethil estimate --replay`, the in-process runs of `rockethil run`'s offline path and
Monte Carlo (`rockethil.offline.run_flight`) and `python tools/bench.py ekf`. The live UDP path feeds
datagram by datagram (`Estimator.feed`), as it must answer each lockstep step.

Most datagrams of a HIL stream carry nothing but HIL_SENSOR frames (the IMU at 1 kHz, the magnetometer
and barometer at their own rates inside them), and most of those samples only move the filter forward:
stream bookkeeping, nominal-state integration and, at its rate, the covariance propagation. Per datagram,
the Python path (`Estimator.feed`) spends far more time on interpreting than on the arithmetic. This
module does that work for whole runs of such datagrams:

1. `scan` frames and checks a batch of datagrams at once (MAVLink 2 framing, CRC with HIL_SENSOR's
   CRC_EXTRA, sender, the plausibility limits of `estimator.decode.LIMITS`) and marks the datagrams
   whose leading frames are HIL_SENSOR frames that pass every check: the *plain* ones. What follows them
   in the datagram (truth, GNSS, heartbeats: the *tail*) must be whole frames, none a HIL_SENSOR; the
   caller decodes it with `estimator.decode.Decoder` after the sample (as `feed` would, in wire order).
2. `advance` runs consecutive plain samples through the filter, in order, and stops *before* the first
   sample that needs anything else: lift-off, a gap, a step that does not
   continue the time grid, a saturated accelerometer, a secondary IMU that would be merged, a full
   buffer; and *after* a sample with a tail, unless the tail is a SIM_STATE (the scan applies
   `decode.sim_state`'s checks to it, and an implausible one stays a tail for the decoder to reject):
   `advance` then makes the truth comparison itself when it is due (`Estimator._truth`, with the compiled
   `summary.truth_row`) and only counts the message when not, as `feed` would. A SIM_STATE that leads a
   longer tail (the datagrams with a GNSS fix: SIM_STATE, HIL_GPS, GPS_INPUT, ...) is taken so too, and
   `advance` stops after it with the rest of the tail (`B_REST` on) for the caller's decoder: the fix is
   fused after the truth comparison, as in `feed`. The sample that stops a run, and every datagram that is
   not plain, goes through `Estimator.feed`.
3. `advance_static` does the same before the filter starts, for a vehicle at rest on the pad: the lift-off
   count and the rest accumulator of the static alignment. It stops before a sample that does not look
   static, a lift-off, and the sample with which the alignment can start (`Estimator._try_init`).

So the batched path never decides anything the per-datagram path would decide differently: it only does
the cases in which `feed` does nothing but bookkeeping, prediction, magnetometer, barometer and rail
fusion, truth comparison and logging, with the same compiled kernels in the same order, and `tests/estimator/test_feed_many.py` checks that both give the same results to the last bit.

The scan repeats the decoder's plausibility checks for HIL_SENSOR and SIM_STATE (`_sensor_tick_fields`,
`sim_state`) in numpy, from the same `LIMITS`: a check added there must be added here too (the equality
tests compare both paths on implausible frames).

numba caveat: `advance` compiles the kernels it calls (estimator.ekf, estimator.fusion, summary.truth_row)
and the constants it reads (align.is_static_sample's thresholds) into its own cache entry, and numba's
cache does not notice when those other files change. After editing them, delete estimator/__pycache__ (a
fresh clone has no cache); the equality tests above catch a stale one.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from estimator import ekf as E
from estimator.align import is_static_sample
from estimator import state as S
from estimator.fusion import baro as baro_f
from estimator.fusion import gate_update
from estimator.fusion import mag as mag_f
from estimator.decode import (BITS_ACCEL, BITS_BARO, BITS_GYRO, BITS_MAG, BIT_RESET, LIMITS, MSG_HIL_SENSOR, MSG_SIM_STATE,
                              mavlink)
from estimator.summary import TABLE_COLS, truth_row

#: HIL_SENSOR payload as MAVLink 2 lays it out (fields by size: time_usec, 13 floats, fields_updated, id)
HIL_SENSOR_DTYPE = np.dtype([("time_usec", "<u8"), ("f", "<f4", (13,)), ("fields_updated", "<u4"), ("id", "u1")])
HIL_SENSOR_LEN = mavlink.MAVLink_hil_sensor_message.unpacker.size
HIL_SENSOR_CRC_EXTRA = mavlink.MAVLink_hil_sensor_message.crc_extra
assert HIL_SENSOR_DTYPE.itemsize == HIL_SENSOR_LEN == 65
#: SIM_STATE payload (21 floats: q1..q4, roll, pitch, yaw, accelerations, rates, lat, lon, alt, std devs, vn,
#: ve, vd; then lat_int, lon_int)
SIM_STATE_DTYPE = np.dtype([("f", "<f4", (21,)), ("lat_int", "<i4"), ("lon_int", "<i4")])
SIM_STATE_LEN = mavlink.MAVLink_sim_state_message.unpacker.size
assert SIM_STATE_DTYPE.itemsize == SIM_STATE_LEN == 92
MAX_FRAMES = 2  # frames per plain datagram: the primary IMU and one secondary (e.g. a high-g accelerometer)
#: CRC_EXTRA by message id, -1 for a message the dialect does not know (as the decoder's table)
CRC_EXTRA = np.full(max(mavlink.mavlink_map) + 1, -1, dtype=np.int64)
for _id, _cls in mavlink.mavlink_map.items():
    CRC_EXTRA[_id] = _cls.crc_extra


@njit(cache=True)
def _crc_x25_bitwise(buf: np.ndarray, start: int, stop: int, extra: int) -> int:
    """CRC-16/MCRF4XX (MAVLink's X.25) of buf[start:stop] followed by the CRC_EXTRA byte, byte by byte as
    MAVLink's `crc_accumulate` writes it (the reference of `_crc_x25`)."""
    crc = 0xFFFF
    for i in range(start, stop + 1):
        b = buf[i] if i < stop else extra
        tmp = (b ^ (crc & 0xFF)) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


def _crc_tables() -> np.ndarray:
    """Slicing tables of the X.25 CRC, (8, 256): row 0 the byte table (`crc_accumulate` of one byte t on a zero
    CRC), row k the table that advances that by k more bytes. The CRC is 16 bits, so after two bytes nothing
    of the old CRC is left but what the table lookups carry: eight bytes at once are the first two through
    rows 7 and 6 (with the CRC) and each later byte through the row of the bytes still to come after it."""
    t = np.zeros((8, 256), dtype=np.int64)
    for b in range(256):
        tmp = (b ^ (b << 4)) & 0xFF
        t[0, b] = ((tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    for k in range(1, 8):
        t[k] = (t[k - 1] >> 8) ^ t[0][t[k - 1] & 0xFF]
    return t


_CRC_T = _crc_tables()
_CRC_T1, _CRC_T2 = _CRC_T[0].copy(), _CRC_T[1].copy()


@njit(cache=True)
def _crc_x25(buf: np.ndarray, start: int, stop: int, extra: int) -> int:
    """CRC-16/MCRF4XX (MAVLink's X.25) of buf[start:stop] followed by the CRC_EXTRA byte: eight bytes per step
    (`_crc_tables`; the same CRC as `_crc_x25_bitwise`, in a fraction of the time: the scan's cost is the CRC)."""
    t = _CRC_T
    crc = 0xFFFF
    i = start
    while i + 7 < stop:
        x = crc ^ (buf[i] | (buf[i + 1] << 8))
        crc = (t[7, x & 0xFF] ^ t[6, x >> 8] ^ t[5, buf[i + 2]] ^ t[4, buf[i + 3]] ^ t[3, buf[i + 4]]
               ^ t[2, buf[i + 5]] ^ t[1, buf[i + 6]] ^ t[0, buf[i + 7]])
        i += 8
    while i + 1 < stop:
        x = crc ^ (buf[i] | (buf[i + 1] << 8))
        crc = _CRC_T2[x & 0xFF] ^ _CRC_T1[x >> 8]
        i += 2
    if i < stop:
        crc = (crc >> 8) ^ _CRC_T1[(crc ^ buf[i]) & 0xFF]
    return (crc >> 8) ^ _CRC_T1[(crc ^ extra) & 0xFF]


@njit(cache=True)
def _frame(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray, want_sys: int, want_comp: int,
           payload: np.ndarray, dg_frames: np.ndarray, dg_tail: np.ndarray, dg_foreign: np.ndarray,
           sim_payload: np.ndarray, dg_sim: np.ndarray, dg_rest: np.ndarray) -> None:
    """Split each datagram d (buf[starts[d]:ends[d]]) into MAVLink 2 frames and copy the payloads of its
    leading HIL_SENSOR frames (zero-padded to 65 bytes) into payload[MAX_FRAMES d + k].

    dg_frames[d]: the number of leading frames that are unsigned HIL_SENSOR frames with a good CRC from
    the expected sender (0 = any), 1..MAX_FRAMES, or -1 if there are none or the rest of the datagram is
    not a sequence of whole frames none of which is a HIL_SENSOR. dg_tail[d]: the offset (in the datagram)
    of the rest, the *tail* that `Estimator.feed_many` decodes itself, or -1 if there is none or if it is
    made only of frames the decoder would count as from a foreign sender and drop (known messages, unsigned,
    good CRC: a recording's lockstep replies); dg_foreign[d]: the number of those. dg_sim[d] = 1 when the
    tail is one SIM_STATE of the expected sender (unsigned, good CRC; payload in sim_payload[d]) followed by
    such foreign frames only: `advance` may then skip it when its truth is not due. When other frames follow
    such a leading SIM_STATE (a GNSS fix, a heartbeat: the datagram's *rest*), dg_sim[d] = 1 too and
    dg_rest[d] is the offset of the rest (else -1): `advance` compares with the SIM_STATE and leaves the rest
    to the caller's decoder."""
    for d in range(starts.shape[0]):
        i = starts[d]
        n = ends[d]
        k = 0
        while i < n and k < MAX_FRAMES:  # the head: plain HIL_SENSOR frames
            if buf[i] != 0xFD or i + 12 > n:
                break
            plen = buf[i + 1]
            if buf[i + 2] != 0 or buf[i + 3] != 0:  # incompat (signed) / compat flags
                break
            if i + 12 + plen > n:
                break
            msgid = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
            if msgid != MSG_HIL_SENSOR:
                break
            crc = buf[i + 10 + plen] | (buf[i + 11 + plen] << 8)
            if _crc_x25(buf, i + 1, i + 10 + plen, HIL_SENSOR_CRC_EXTRA) != crc:
                break
            if (want_sys != 0 and buf[i + 5] != want_sys) or (want_comp != 0 and buf[i + 6] != want_comp):
                break
            row = MAX_FRAMES * d + k
            m = min(plen, HIL_SENSOR_LEN)
            for j in range(m):
                payload[row, j] = buf[i + 10 + j]
            for j in range(m, HIL_SENSOR_LEN):
                payload[row, j] = 0
            k += 1
            i += 12 + plen
        tail = i
        good = k > 0
        foreign = 0  # tail frames the decoder would only count as foreign (known, unsigned, good CRC)
        other = False  # a tail frame that is neither foreign nor the leading SIM_STATE
        sim = False
        sim_end = -1  # the end of the leading SIM_STATE frame
        first = True
        while good and i < n:  # the tail: whole frames (any), none a HIL_SENSOR
            if buf[i] != 0xFD or i + 12 > n:
                good = False
                break
            plen = buf[i + 1]
            ln = 12 + plen + (13 if buf[i + 2] & 1 else 0)
            msgid = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
            if i + ln > n or msgid == MSG_HIL_SENSOR:
                good = False
                break
            if not other:
                extra = CRC_EXTRA[msgid] if msgid < CRC_EXTRA.shape[0] else -1
                crc_ok = extra >= 0 and _crc_x25(buf, i + 1, i + 10 + plen, extra) == (
                    buf[i + 10 + plen] | (buf[i + 11 + plen] << 8))
                from_other = (want_sys != 0 and buf[i + 5] != want_sys) or (want_comp != 0 and buf[i + 6] != want_comp)
                if crc_ok and buf[i + 2] == 0 and from_other:
                    foreign += 1
                elif first and msgid == MSG_SIM_STATE and crc_ok and buf[i + 2] == 0:
                    sim = True
                    sim_end = i + ln
                    m = min(plen, SIM_STATE_LEN)
                    for j in range(m):
                        sim_payload[d, j] = buf[i + 10 + j]
                    for j in range(m, SIM_STATE_LEN):
                        sim_payload[d, j] = 0
                else:
                    other = True
            first = False
            i += ln
        dg_frames[d] = k if good else -1
        dg_sim[d] = 1 if (good and sim) else 0
        dg_rest[d] = sim_end - starts[d] if (good and sim and other) else -1
        if not good or other:  # the decoder takes the tail (foreign frames in it counted there)
            dg_tail[d] = tail - starts[d] if (good and tail < n) else -1
            dg_foreign[d] = 0
        else:  # no tail; or a SIM_STATE (`advance` may skip it) and frames the decoder would only count
            dg_tail[d] = tail - starts[d] if sim else -1
            dg_foreign[d] = foreign


# columns of the batch array (`Batch.rows`), one row per datagram, its primary IMU sample
B_PLAIN = 0  # 1.0 when the datagram is plain (see `scan`)
B_T = 1  # time_usec (exact in float64 below 2**53 us, the decoder's own limit)
B_RESET = 2  # the RESET flag
B_GYRO = 3  # (3) rad/s
B_ACCEL = 6  # (3) m/s^2
B_MAG = 9  # (3) uT
B_HAS_MAG = 12
B_P = 13  # static pressure, Pa
B_HAS_BARO = 14
#: a secondary frame that `Estimator._merge_secondary` could take something from (accelerometer,
#: magnetometer or barometer): `advance` leaves such a sample to the Python path when it matters
B_SEC_ANY = 15
B_SEC_MAG = 16
B_SEC_BARO = 17
B_FRAMES = 18  # HIL_SENSOR frames in the datagram
B_TAIL = 19  # offset of the other messages after them (`_frame`), or -1
B_FOREIGN = 20  # frames after them that the decoder would count as from a foreign sender (not in a tail)
B_SIM = 21  # 1.0 when the tail is a plausible SIM_STATE (+ foreign frames): `advance` compares with it or skips it
# that SIM_STATE as `estimator.decode.sim_state` gives it (B_SIM rows only)
B_TLAT = 22  # geodetic latitude, rad
B_TLON = 23  # longitude, rad
B_TALT = 24  # height, m
B_TV = 25  # (3) velocity NED, m/s
B_TQ = 28  # (4) attitude body to NED [w, x, y, z]
B_TEMP = 32  # the primary frame's temperature field, degC (the IMU's when B_HAS_BARO is 0: `SensorTick`)
#: offset of the frames after a B_SIM row's SIM_STATE that the decoder takes (a GNSS fix, ...; `_frame`), or -1
B_REST = 33
B_LEN = 34


class Batch:
    """The samples of a batch of datagrams (see `scan`): `rows` (n, B_LEN), one per datagram."""

    def __init__(self, n: int):
        self.rows = np.zeros((n, B_LEN))
        self.plain: list[bool] = []  # rows[:, B_PLAIN] as a list (read per datagram by the caller)


#: the decoder's plausibility limits (`estimator.decode.LIMITS`) as the compiled unpacking reads them
_LIM = np.array([LIMITS.accel_mps2, LIMITS.gyro_radps, LIMITS.mag_gauss, LIMITS.pressure_max_hpa,
                 LIMITS.temperature_min_degc, LIMITS.temperature_max_degc, LIMITS.alt_min_m, LIMITS.alt_max_m,
                 LIMITS.vel_mps])


@njit(cache=True, inline="always")
def _within3(f: np.ndarray, i: int, lim: float) -> bool:
    """-lim <= f[i + k] <= lim for k = 0, 1, 2 (False for NaN, as the decoder's chained comparison)."""
    return (-lim <= f[i] <= lim) and (-lim <= f[i + 1] <= lim) and (-lim <= f[i + 2] <= lim)


@njit(cache=True)
def _unpack(t_us: np.ndarray, f32: np.ndarray, fu32: np.ndarray, id8: np.ndarray, frames: np.ndarray,
            tails: np.ndarray, foreign: np.ndarray, sim: np.ndarray, rest: np.ndarray, sf32: np.ndarray,
            si32: np.ndarray, primary: int, lim: np.ndarray, time_max_us: np.uint64, r: np.ndarray) -> None:
    """The rows of `scan` from the framed payloads, read in place (`_frame` lays each HIL_SENSOR payload out
    in a row of PAYLOAD_STRIDE bytes, so its fields are aligned): time_usec t_us (n MAX_FRAMES, PAYLOAD_STRIDE / 8)
    column 0, the 13 floats f32 (n MAX_FRAMES, PAYLOAD_STRIDE / 4) columns 2..14 (float32, widened here as
    numpy's astype widens), fields_updated fu32 column 15, the id id8 (bytes) column 64; `_frame`'s frames,
    tails, foreign, sim and rest (n,); the SIM_STATE floats sf32 (n, 23) columns 0..20 and the integer positions
    si32 columns 21, 22. The checks of `Decoder.decode` and `_sensor_tick_fields` (`LIMITS` in lim, see
    `_LIM`; time_usec at most time_max_us) and of `decode.sim_state`."""
    n = frames.shape[0]
    a_lim, g_lim, m_lim, p_max, t_min, t_max, alt_min, alt_max, v_lim = (lim[0], lim[1], lim[2], lim[3], lim[4],
                                                                          lim[5], lim[6], lim[7], lim[8])
    fv = np.empty((MAX_FRAMES, 13))
    s = np.empty(21)
    for d in range(n):
        row = r[d]
        nf = frames[d]
        all_ok = True
        n_primary = 0
        k = -1
        sec_any = sec_mag = sec_baro = False
        for j in range(MAX_FRAMES):
            present = j < nf
            if not present:
                continue
            q = MAX_FRAMES * d + j
            v = fv[j]
            for i in range(13):
                v[i] = np.float64(f32[q, 2 + i])
            u = np.int64(fu32[q, 15])
            acc = (u & BITS_ACCEL) == BITS_ACCEL
            gyr = (u & BITS_GYRO) == BITS_GYRO
            mag = (u & BITS_MAG) == BITS_MAG
            baro = (u & BITS_BARO) == BITS_BARO
            ok = t_us[q, 0] <= time_max_us
            if acc and not _within3(v, 0, a_lim):
                ok = False
            if gyr and not _within3(v, 3, g_lim):
                ok = False
            if mag and not _within3(v, 6, m_lim):
                ok = False
            if baro and not (v[9] > 0.0 and v[9] <= p_max and v[12] >= t_min and v[12] <= t_max):
                ok = False
            if not ok:
                all_ok = False
            if np.int64(id8[q, 64]) == primary:
                n_primary += 1
                if k < 0:
                    k = j
            else:
                sec_any = True
                sec_mag = sec_mag or mag
                sec_baro = sec_baro or baro
        kk = 0 if k < 0 else k  # the primary's frame (the first frame when there is none)
        q = MAX_FRAMES * d + kk
        v = fv[kk]
        if kk >= nf:  # no frame there: the zeros `_frame` left in its row
            for i in range(13):
                v[i] = np.float64(f32[q, 2 + i])
        u = np.int64(fu32[q, 15])
        plain = (nf > 0 and all_ok and n_primary == 1 and (u & BITS_ACCEL) == BITS_ACCEL
                 and (u & BITS_GYRO) == BITS_GYRO)
        row[B_PLAIN] = 1.0 if plain else 0.0
        row[B_T] = np.float64(t_us[q, 0])
        row[B_RESET] = 1.0 if (u & BIT_RESET) != 0 else 0.0
        for i in range(3):
            row[B_GYRO + i] = v[3 + i]
            row[B_ACCEL + i] = v[i]
            row[B_MAG + i] = v[6 + i] * 100.0  # GAUSS_TO_UT
        row[B_HAS_MAG] = 1.0 if (u & BITS_MAG) == BITS_MAG else 0.0
        row[B_P] = v[9] * 100.0  # HPA_TO_PA
        row[B_HAS_BARO] = 1.0 if (u & BITS_BARO) == BITS_BARO else 0.0
        row[B_TEMP] = v[12]
        row[B_SEC_ANY] = 1.0 if sec_any else 0.0
        row[B_SEC_MAG] = 1.0 if sec_mag else 0.0
        row[B_SEC_BARO] = 1.0 if sec_baro else 0.0
        row[B_FRAMES] = nf if plain else 0
        row[B_TAIL] = tails[d]
        row[B_FOREIGN] = foreign[d]
        row[B_REST] = rest[d]
        # the SIM_STATE as `decode.sim_state` reads it: integer 1e-7 deg positions when either is non-zero,
        # else the float ones; degrees to radians as `SummaryAccumulator.add`
        for i in range(21):
            s[i] = np.float64(sf32[d, i])
        li = np.int64(si32[d, 21])
        lo = np.int64(si32[d, 22])
        ints = li != 0 or lo != 0
        if ints:
            pos_ok = -900_000_000 <= li <= 900_000_000 and -1_800_000_000 <= lo <= 1_800_000_000
            row[B_TLAT] = np.radians(li * 1e-7)
            row[B_TLON] = np.radians(lo * 1e-7)
        else:
            pos_ok = -90.0 <= s[13] <= 90.0 and -180.0 <= s[14] <= 180.0
            row[B_TLAT] = np.radians(s[13])
            row[B_TLON] = np.radians(s[14])
        n2 = s[0] * s[0] + s[1] * s[1] + s[2] * s[2] + s[3] * s[3]
        q_ok = (np.isfinite(s[0]) and np.isfinite(s[1]) and np.isfinite(s[2]) and np.isfinite(s[3])
                and 0.9 <= n2 <= 1.1)
        row[B_TALT] = s[15]
        for i in range(3):
            row[B_TV + i] = s[18 + i]
        for i in range(4):
            row[B_TQ + i] = s[i]
        sim_ok = pos_ok and q_ok and alt_min <= s[15] <= alt_max and _within3(s, 18, v_lim)
        row[B_SIM] = 1.0 if (sim[d] != 0 and sim_ok) else 0.0


#: bytes per payload row of `scan` (HIL_SENSOR's 65, padded to a multiple of 8 so its fields read in place)
PAYLOAD_STRIDE = 72


def scan(datagrams: list[bytes], primary: int, want_sys: int, want_comp: int) -> Batch:
    """Frame, check and unpack a batch of datagrams; `Batch.plain` marks the datagrams `advance` may take.

    The checks are those of `estimator.decode.Decoder.decode` and `_sensor_tick_fields` (same limits,
    same field groups), so a datagram marked plain decodes there to the same SensorTicks; everything
    else (other messages, signatures, implausible values, garbage) is left to the decoder itself.
    """
    n = len(datagrams)
    b = Batch(n)
    if not n:
        return b
    lens = np.fromiter(map(len, datagrams), dtype=np.int64, count=n)
    ends = np.cumsum(lens)
    starts = ends - lens
    buf = np.frombuffer(b"".join(datagrams), dtype=np.uint8)
    payload = np.zeros((MAX_FRAMES * n, PAYLOAD_STRIDE), dtype=np.uint8)
    frames = np.empty(n, dtype=np.int64)
    tails = np.empty(n, dtype=np.int64)
    foreign = np.zeros(n, dtype=np.int64)
    sim_payload = np.zeros((n, SIM_STATE_LEN), dtype=np.uint8)
    sim = np.zeros(n, dtype=np.int64)
    rest = np.empty(n, dtype=np.int64)
    _frame(buf, starts, ends, want_sys, want_comp, payload, frames, tails, foreign, sim_payload, sim, rest)
    # little-endian views of the payload rows (the wire's byte order; the scan's machines are little-endian)
    _unpack(payload.view("<u8"), payload.view("<f4"), payload.view("<u4"), payload, frames, tails, foreign, sim, rest,
            sim_payload.view("<f4"), sim_payload.view("<i4"), primary, _LIM, np.uint64(LIMITS.time_max_us), b.rows)
    b.plain = (b.rows[:, B_PLAIN] != 0.0).tolist()
    return b


# ------------------------------------------------------------------------------------------ advance
# integer parameters of `advance` (one int64 array, updated in place where marked)
I_LAST_T = 0  # stream: newest sample time used (updated)
I_PERIOD = 1  # stream: the grid's period, us
I_TOL = 2  # stream: the grid's tolerance, us
I_BIG_STEP = 3  # stream: a forward step longer than this needs confirmation
I_NOMINAL = 4  # stream: nominal step, us
I_LIFTOFF_COUNT = 5  # lift-off detector: samples in a row above the threshold (updated)
I_LIFTOFF_N = 6  # ... needed for lift-off
I_FLYING = 7  # 1 after lift-off
I_LAST_MAG = 8  # last magnetometer fusion time, us
I_LAST_BARO = 9
I_MAG_PERIOD = 10
I_BARO_PERIOD = 11
I_USE_MAG = 12
I_USE_BARO = 13
I_RAIL_LAST = 14  # last rail fusion time, us (-1: none yet)
I_PREV_LOG = 15  # time of the last logged estimate, us
I_LOG_PERIOD = 16
I_N_LOG = 17  # rows of the log buffers filled (updated)
I_N_REC = 18  # innovation records written (updated)
I_LAST_TRUTH = 19  # time of the last truth comparison, us
I_TRUTH_PERIOD = 20  # truth comparisons at most this often, us
#: 1 when the last sample taken has a tail for the caller, 2 when its tail began with a SIM_STATE that the loop
#: took and the rest (B_REST on) is for the caller (updated)
I_TAIL_LEFT = 21
I_N_TRUTH = 22  # truth comparisons written (updated)
# before the filter starts (`advance_static`): the rest accumulator, and whether a position is known
I_T0 = 23  # time of its first sample, us (-1: none yet; updated)
I_N_IMU = 24  # samples in it (updated)
I_N_MAG = 25  # magnetometer readings in it (updated)
I_HAVE_POS = 26  # 1 when a pad or a GPS fix is known (the alignment can start)
I_HAS_PAD = 27  # 1 when the rail updates include the surveyed pad position (`RailFusion.pad`)
I_LOG_P = 28  # 1 when the logged estimates carry the covariance (a sink reads it)
I_LEN = 29
# float parameters
F_GAP_S = 0  # an IMU interval longer than this is a gap
F_COV_PERIOD = 1  # covariance propagation period, s
F_G_REF = 2  # lift-off detector: rest |f|, m/s^2
F_LIFTOFF_THR = 3  # ... and the excess over it, m/s^2
F_RAIL_DUE = 4  # rail fusion due when (t - last) * 1e-6 >= this
F_ACCEL_RANGE = 5  # primary accelerometer saturation, m/s^2
F_MAG_VAR = 6  # magnetometer noise variance, uT^2
F_MAG_GATE = 7  # its chi-square gate (3 dof)
F_BARO_VAR = 8  # barometer noise variance, m^2
F_BARO_GATE = 9  # (1 dof)
F_ALIGN_S = 10  # rest data needed for the static alignment, s
F_RAIL_VEL_VAR = 11  # rail updates (`RailFusion.fuse`): zero-velocity variance, (m/s)^2
F_RAIL_POS_VAR = 12  # pad-position variance, m^2
F_RAIL_GATE = 13  # their chi-square gate (3 dof)
F_PAD = 14  # (3) the pad position, n0, m
F_MAG_GRAD = 17  # (9) the field model's gradient, row-major, uT/m (`MagFusion.grad_n0`)
F_GYRO_RANGE = 26  # primary gyroscope saturation, rad/s
F_LEN = 27
#: `align.is_static_sample`'s thresholds, as `Estimator._sensor` calls it (with its defaults)
STATIC_G_REF, STATIC_F_TOL, STATIC_W_MAX = is_static_sample.__defaults__

# columns of the innovation records `advance` writes (one per fused or rejected magnetometer/barometer
# sample; the caller turns them into `estimator.fusion.Innovation`s and counts them)
R_T = 0
R_SENSOR = 1  # SENSOR_MAG, SENSOR_BARO, SENSOR_RAIL_VEL or SENSOR_PAD_POS
R_Z = 2  # (3) observation (baro: first element)
R_R = 5  # (3) innovation
R_VAR = 8  # (3) innovation variance
R_NIS = 11
R_TR = 12  # test ratio
R_OK = 13  # fused
R_LEN = 14
SENSOR_MAG = 0.0
SENSOR_BARO = 1.0
SENSOR_RAIL_VEL = 2.0
SENSOR_PAD_POS = 3.0

# columns of the truth comparisons `advance` writes (one per SIM_STATE it compares with, as
# `Estimator._truth` does; the caller hands them to the summary and the sinks)
T_T = 0  # time, us
T_ROW = 1  # (TABLE_COLS) `summary.truth_row`'s row
T_P = T_ROW + TABLE_COLS  # (3) true position n0, m
T_V = T_P + 3  # (3) true velocity n0, m/s
T_QT = T_V + 3  # (4) true attitude body to NED
T_QE = T_QT + 4  # (4) estimated attitude body to NED
T_X = T_QE + 4  # (NX) the nominal state
T_LEN = T_X + S.NX


@njit(cache=True)
def _next_sample(b: np.ndarray, last: int, ip: np.ndarray, fp: np.ndarray) -> bool:
    """Whether batch row b is a plain sample that `feed` would take as the next one of the stream and
    integrate as it is: no RESET, the next step of the time grid (`StreamTracker.accept`: no loss, no
    step to confirm), no gap, an accelerometer in range, nothing for `Estimator._merge_secondary` to change."""
    if b[B_PLAIN] == 0.0 or b[B_RESET] != 0.0:
        return False
    step = np.int64(b[B_T]) - last
    if not (0 < step <= ip[I_BIG_STEP]):
        return False
    per = ip[I_PERIOD]
    tol = ip[I_TOL]
    nom = ip[I_NOMINAL]
    kk = (step + (per >> 1)) // per
    if not (kk > 0 and -tol <= step - kk * per <= tol) or step > nom + (nom >> 1):
        return False
    lim = fp[F_ACCEL_RANGE]  # a saturated primary: a backup's reading or a clipped one (`estimator.saturation`)
    if abs(b[B_ACCEL]) >= lim or abs(b[B_ACCEL + 1]) >= lim or abs(b[B_ACCEL + 2]) >= lim:
        return False
    lim = fp[F_GYRO_RANGE]
    if abs(b[B_GYRO]) >= lim or abs(b[B_GYRO + 1]) >= lim or abs(b[B_GYRO + 2]) >= lim:
        return False
    if b[B_SEC_ANY] != 0.0:  # mag/baro from the secondary
        if (b[B_SEC_MAG] != 0.0 and b[B_HAS_MAG] == 0.0) or (b[B_SEC_BARO] != 0.0 and b[B_HAS_BARO] == 0.0):
            return False
    return step * 1e-6 <= fp[F_GAP_S]


@njit(cache=True)
def _norm3(b: np.ndarray, i: int) -> float:
    """|(b[i], b[i + 1], b[i + 2])|, written as `LiftoffDetector.update` and `is_static_sample` write it."""
    return math.sqrt(b[i] ** 2 + b[i + 1] ** 2 + b[i + 2] ** 2)


@njit(cache=True)
def _liftoff_count(f_mps2: float, count: int, fp: np.ndarray) -> int:
    """`LiftoffDetector.update` before lift-off, for a sample of |f| = f_mps2: the count of samples in a row
    above the threshold."""
    if f_mps2 - fp[F_G_REF] > fp[F_LIFTOFF_THR]:
        return count + 1
    return 0


@njit(cache=True)
def advance_static(j0: int, B: np.ndarray, ip: np.ndarray, fp: np.ndarray, sums: np.ndarray) -> int:
    """Before the filter starts: run the plain samples j0, j0 + 1, ... of B through what
    `Estimator._sensor` does with a sample at rest, on the pad before lift-off: accept it, count it in the
    lift-off detector, add it to the rest accumulator (`align.StaticAccumulator`; sums = f_sum (3),
    w_sum (3), m_sum (3), updated in place with ip[I_T0], ip[I_N_IMU], ip[I_N_MAG]). Stops before a
    sample that does not look static (`align.is_static_sample`), that lifts off, or with which the static
    alignment can start (`Estimator._try_init`), and, as `advance`, before any other sample `feed` must
    see, and after a tail (a SIM_STATE tail: only its time is kept, in ip[I_LAST_TRUTH], as `_truth` does
    without a filter). Returns the index of the first sample not taken."""
    n = B.shape[0]
    j = j0
    last = ip[I_LAST_T]
    count = ip[I_LIFTOFF_COUNT]
    t0 = ip[I_T0]
    n_imu = ip[I_N_IMU]
    n_mag = ip[I_N_MAG]
    tail_left = 0
    while j < n:
        b = B[j]
        if not _next_sample(b, last, ip, fp):
            break
        t = np.int64(b[B_T])
        f = _norm3(b, B_ACCEL)
        c = _liftoff_count(f, count, fp)
        if c >= ip[I_LIFTOFF_N]:
            break
        w = _norm3(b, B_GYRO)
        if not (abs(f - STATIC_G_REF) < STATIC_F_TOL and w < STATIC_W_MAX):
            break
        t0_new = t if t0 < 0 else t0
        if ip[I_HAVE_POS] != 0 and (t - t0_new) * 1e-6 >= fp[F_ALIGN_S] and n_imu + 1 >= 10:
            break  # `_try_init` would start the filter with this sample
        count = c
        t0 = t0_new
        n_imu += 1
        for i in range(3):
            sums[i] += b[B_ACCEL + i]
            sums[3 + i] += b[B_GYRO + i]
        if b[B_HAS_MAG] != 0.0:
            n_mag += 1
            for i in range(3):
                sums[6 + i] += b[B_MAG + i]
        last = t
        j += 1
        if b[B_TAIL] >= 0.0:
            if b[B_SIM] != 0.0 and b[B_REST] < 0.0:
                if t - ip[I_LAST_TRUTH] >= ip[I_TRUTH_PERIOD]:
                    ip[I_LAST_TRUTH] = t
                continue
            tail_left = 1
            break
    ip[I_LAST_T] = last
    ip[I_LIFTOFF_COUNT] = count
    ip[I_T0] = t0
    ip[I_N_IMU] = n_imu
    ip[I_N_MAG] = n_mag
    ip[I_TAIL_LEFT] = tail_left
    return j


@njit(cache=True)
def advance(j0: int, B: np.ndarray, ip: np.ndarray, fp: np.ndarray, x: np.ndarray, P: np.ndarray, acc: np.ndarray,
            hist: np.ndarray, consts: np.ndarray, qp: np.ndarray, log_t: np.ndarray, log_x: np.ndarray,
            log_p: np.ndarray, rec: np.ndarray, tb: np.ndarray) -> int:
    """Run the plain samples j0, j0 + 1, ... of the batch array B (`Batch.rows`) through the filter;
    return the index of the first sample not taken (the caller hands it to `Estimator.feed`).

    A sample is taken only when `Estimator.feed` would do nothing with it but: accept it as the next
    sample of the stream's grid (`StreamTracker.accept`, no loss, no RESET, no candidates pending),
    count it in the lift-off detector without lifting off, integrate it (`Ekf.imu`), propagate the
    covariance when its period is full, fuse its magnetometer and barometer readings when their periods
    come (as `MagFusion.fuse` and `BaroFusion.fuse`, through the same compiled prediction and update;
    each leaves a record in rec, row ip[I_N_REC] on), make the rail updates before lift-off when they are
    due (`RailFusion.fuse`: zero velocity, then the pad position if ip[I_HAS_PAD]; records too), and log
    the estimate when its period comes (the state is then copied into log_t / log_x / log_p, row
    ip[I_N_LOG] on). The caller hands the records and the logged states to the counters and sinks.
    Anything else stops the run before the sample, and so does a full buffer.

    A sample whose tail is a plausible SIM_STATE (B_SIM) is compared with it when the truth period has
    passed (`Estimator._truth`: covariance brought up to date, `summary.truth_row`; a row of tb, row
    ip[I_N_TRUTH] on), and only counted when not; the run goes on after it. With tb full, the tail is
    left to the caller.
    """
    gwork = np.empty(3)
    awork = np.empty(3)
    n = B.shape[0]
    j = j0
    last = ip[I_LAST_T]
    flying = ip[I_FLYING] != 0
    count = ip[I_LIFTOFF_COUNT]
    lp = ip[I_LOG_PERIOD]
    prev_log = ip[I_PREV_LOG]
    n_log = ip[I_N_LOG]
    n_rec = ip[I_N_REC]
    n_truth = ip[I_N_TRUTH]
    tail_left = 0
    while j < n:
        b = B[j]
        if not _next_sample(b, last, ip, fp):
            break
        t = np.int64(b[B_T])
        has_mag = b[B_HAS_MAG] != 0.0
        has_baro = b[B_HAS_BARO] != 0.0
        dt = (t - last) * 1e-6
        c = count
        if not flying:
            c = _liftoff_count(_norm3(b, B_ACCEL), c, fp)
            if c >= ip[I_LIFTOFF_N]:
                break
        mag_due = has_mag and ip[I_USE_MAG] != 0 and t - ip[I_LAST_MAG] >= ip[I_MAG_PERIOD]
        baro_due = has_baro and ip[I_USE_BARO] != 0 and t - ip[I_LAST_BARO] >= ip[I_BARO_PERIOD]
        rail_due = not flying and (ip[I_RAIL_LAST] < 0 or (t - ip[I_RAIL_LAST]) * 1e-6 >= fp[F_RAIL_DUE])
        n_rail = (1 + (ip[I_HAS_PAD] != 0)) if rail_due else 0
        if n_rec + mag_due + baro_due + n_rail > rec.shape[0]:
            break
        log_due = t // lp != prev_log // lp
        if log_due and n_log >= log_t.shape[0]:
            break
        # taken: what Estimator._sensor does for it
        count = c
        for i in range(3):
            gwork[i] = b[B_GYRO + i]
            awork[i] = b[B_ACCEL + i]
        if not has_baro:  # the IMU's temperature (`Estimator._sensor`)
            E.set_temperature(acc, b[B_TEMP])
        E.imu_step(x, acc, hist, float(t), gwork, awork, dt, consts)
        if acc[E.ACC_DT] >= fp[F_COV_PERIOD] - 1e-7 and acc[E.ACC_DT] > 0.0:
            E.propagate_covariance(P, x, acc, consts, qp)
        if mag_due:  # MagFusion.fuse
            ip[I_LAST_MAG] = t
            if acc[E.ACC_DT] > 0.0:
                E.propagate_covariance(P, x, acc, consts, qp)
            hz, H = mag_f.predict(x, fp[F_MAG_GRAD:F_MAG_GRAD + 9])
            rr = b[B_MAG:B_MAG + 3] - hz
            nis, tr, ok, var = gate_update(x, P, hist, H, rr, np.eye(3) * fp[F_MAG_VAR], fp[F_MAG_GATE], False)
            _record(rec, n_rec, t, SENSOR_MAG, b[B_MAG:B_MAG + 3], rr, var, nis, tr, ok)
            n_rec += 1
        if baro_due:  # BaroFusion.fuse (a plain sample's pressure is positive and finite)
            ip[I_LAST_BARO] = t
            if acc[E.ACC_DT] > 0.0:
                E.propagate_covariance(P, x, acc, consts, qp)
            z, hz, H = baro_f.predict(x, consts, b[B_P])
            rr = z - hz
            R1 = np.empty((1, 1))
            R1[0, 0] = fp[F_BARO_VAR]
            nis, tr, ok, var = gate_update(x, P, hist, H, rr, R1, fp[F_BARO_GATE], False)
            _record(rec, n_rec, t, SENSOR_BARO, z, rr, var, nis, tr, ok)
            n_rec += 1
        if rail_due:  # RailFusion.fuse: zero velocity, then the pad position
            ip[I_RAIL_LAST] = t
            if acc[E.ACC_DT] > 0.0:
                E.propagate_covariance(P, x, acc, consts, qp)
            for k in range(n_rail):
                i0 = S.EV if k == 0 else S.EP
                x0 = S.XV if k == 0 else S.XP
                H = np.zeros((3, S.NE))
                z = np.empty(3)
                rr = np.empty(3)
                for i in range(3):
                    H[i, i0 + i] = 1.0
                    z[i] = 0.0 if k == 0 else fp[F_PAD + i]
                    rr[i] = z[i] - x[x0 + i]
                R3 = np.eye(3) * (fp[F_RAIL_VEL_VAR] if k == 0 else fp[F_RAIL_POS_VAR])
                nis, tr, ok, var = gate_update(x, P, hist, H, rr, R3, fp[F_RAIL_GATE], False)
                _record(rec, n_rec, t, SENSOR_RAIL_VEL if k == 0 else SENSOR_PAD_POS, z, rr, var, nis, tr, ok)
                n_rec += 1
        if log_due:
            prev_log = t
            log_t[n_log] = t
            log_x[n_log, :] = x
            if ip[I_LOG_P] != 0:
                log_p[n_log, :, :] = P
            n_log += 1
        last = t
        j += 1
        if b[B_TAIL] >= 0.0:  # the rest of the datagram: the caller decodes it before the next sample ...
            if b[B_SIM] != 0.0:  # ... but for a leading truth sample
                rest = b[B_REST] >= 0.0  # (and the frames after it, left to the caller: I_TAIL_LEFT 2)
                if t - ip[I_LAST_TRUTH] < ip[I_TRUTH_PERIOD]:
                    if rest:
                        tail_left = 2
                        break
                    continue  # not due: `feed` would only count it
                if n_truth < tb.shape[0]:  # Estimator._truth
                    ip[I_LAST_TRUTH] = t
                    if acc[E.ACC_DT] > 0.0:
                        E.propagate_covariance(P, x, acc, consts, qp)
                    row, p_true, v_true, q_est = truth_row(t * 1e-6, flying, x, P, consts, b[B_TLAT], b[B_TLON],
                                                           b[B_TALT], b[B_TV:B_TV + 3].copy(), True,
                                                           b[B_TQ:B_TQ + 4].copy())
                    o = tb[n_truth]
                    o[T_T] = t
                    o[T_ROW:T_ROW + TABLE_COLS] = row
                    o[T_P:T_P + 3] = p_true
                    o[T_V:T_V + 3] = v_true
                    o[T_QT:T_QT + 4] = b[B_TQ:B_TQ + 4]
                    o[T_QE:T_QE + 4] = q_est
                    o[T_X:T_X + S.NX] = x
                    n_truth += 1
                    if rest:
                        tail_left = 2
                        break
                    continue
            tail_left = 1
            break
    ip[I_LAST_T] = last
    ip[I_LIFTOFF_COUNT] = count
    ip[I_PREV_LOG] = prev_log
    ip[I_N_LOG] = n_log
    ip[I_N_REC] = n_rec
    ip[I_N_TRUTH] = n_truth
    ip[I_TAIL_LEFT] = tail_left
    return j


@njit(cache=True)
def count_all_records(rec: np.ndarray, counts: np.ndarray) -> None:
    """`estimator.fusion.Counter.count` over the records rec, in order, for the four sensors at once: row k of
    counts (4, 3) for the sensor code k (SENSOR_MAG, SENSOR_BARO, SENSOR_RAIL_VEL, SENSOR_PAD_POS) gets the
    fused and rejected counts and the NIS sum of the fused ones, continued from the value in counts[k, 2]."""
    for k in range(4):
        counts[k, 0] = 0.0
        counts[k, 1] = 0.0
    for i in range(rec.shape[0]):
        k = int(rec[i, R_SENSOR])
        if rec[i, R_OK] != 0.0:
            counts[k, 0] += 1.0
            counts[k, 2] += rec[i, R_NIS]
        else:
            counts[k, 1] += 1.0


@njit(cache=True)
def taken_counts(r: np.ndarray, left: int) -> tuple[int, int, int, int, int]:
    """The counts `Estimator._taken` keeps for the batch rows r that a compiled loop took (the tail of the
    last one left to the caller when left = 1, the rest after its SIM_STATE when left = 2): HIL_SENSOR
    frames, foreign frames and SIM_STATEs of the datagrams but the caller's (the SIM_STATE of the last one
    too when left = 2), and the indices of the last rows with a barometer and a magnetometer reading (-1:
    none)."""
    frames = foreign = n_sim = 0
    i_baro = i_mag = -1
    m = r.shape[0]
    m_tail = m - (1 if left != 0 else 0)
    m_sim = m - (1 if left == 1 else 0)
    for i in range(m):
        frames += int(r[i, B_FRAMES])
        if i < m_tail:
            foreign += int(r[i, B_FOREIGN])
        if i < m_sim:
            n_sim += int(r[i, B_SIM])
        if r[i, B_HAS_BARO] != 0.0:
            i_baro = i
        if r[i, B_HAS_MAG] != 0.0:
            i_mag = i
    return frames, foreign, n_sim, i_baro, i_mag


@njit(cache=True)
def _record(rec: np.ndarray, i: int, t: int, sensor: float, z: np.ndarray, r: np.ndarray, var: np.ndarray,
            nis: float, tr: float, ok: bool) -> None:
    row = rec[i]
    row[:] = 0.0
    row[R_T] = t
    row[R_SENSOR] = sensor
    m = r.shape[0]
    row[R_Z:R_Z + m] = z
    row[R_R:R_R + m] = r
    row[R_VAR:R_VAR + m] = var
    row[R_NIS] = nis
    row[R_TR] = tr
    row[R_OK] = 1.0 if ok else 0.0
