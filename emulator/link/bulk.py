"""Open-loop flights emulated in bulk: the datagrams of `Emulator.run`, byte for byte, chunk by chunk.

Without an autopilot in the loop nothing the emulator receives can change a tick: the fins follow the
configured schedule, the sensors' random streams are fixed by the seed, the message schedules by the
simulation time. So the whole stream can be made in bulk instead of one tick at a time: the simulator
flies `chunk_ticks` ticks in one call of its compiled kernel (the rows `Simulation.step` would return),
the sensor suite measures them in batch (`SensorSuite.measure_rows`: bit for bit the readings of its
tick mode), and the link's messages are encoded column-wise (HIL_SENSOR and SIM_STATE payloads as numpy
structured arrays) and framed by one compiled loop (MAVLink 2 header, trailing-zero truncation, X.25
CRC with the message's CRC_EXTRA). The messages that come a few times a second (HIL_GPS, GPS_INPUT,
HEARTBEAT, SYSTEM_TIME) take their field values from the very encoders of `emulator.link.encode`
(`hil_gps_fields`, ...; `encode.payload` packs them) into the same framing loop; HIL_STATE_QUATERNION
(only when configured) is framed by pymavlink with the sequence number it takes in the stream.

Contract (tests/link/test_bulk.py): for a configuration and seed, `BulkEmulator.chunks` yields the
datagrams `Emulator(raw, seed=seed, transport=CallbackTransport(...), speed=None).run()` sends, in the
same order, byte for byte, and the same per-tick truth (`sim.truth.Trajectory` rows). It covers the
link's "rockethil" peer profile without signing (what the in-process Monte Carlo runs); a closed loop
(commands, lockstep), the px4 profile and signed links stay with `Emulator`.

A flight that diverges ends, as in `Emulator.run`, before the first tick whose altitude is not finite
(`error` holds the message).
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
from numba import njit

from emulator.link import encode as enc
from emulator.link.config import LinkConfig, load_link_config
from emulator.link.mav import ACCEL_BITS, BARO_BITS, GYRO_BITS, MAG_BITS, RESET_BIT, new_mav

#: ticks per chunk: bounds the memory of hour-long flights (about 25 MB of rows and frames per chunk)
CHUNK_TICKS = 16384

HIL_SENSOR = enc.HIL_SENSOR
SIM_STATE = enc.SIM_STATE

_STRUCT_TO_NUMPY = {"Q": "<u8", "q": "<i8", "I": "<u4", "i": "<i4", "H": "<u2", "h": "<i2", "B": "u1", "b": "i1",
                    "f": "<f4", "d": "<f8"}


def payload_dtype(cls) -> np.dtype:
    """The packed numpy dtype of a pymavlink message class's payload (fields in wire order, f0, f1, ...)."""
    fmt = cls.unpacker.format
    if isinstance(fmt, bytes):
        fmt = fmt.decode()
    assert fmt[0] == "<", fmt
    out, count = [], ""
    for ch in fmt[1:]:
        if ch.isdigit():
            count += ch
            continue
        n = int(count) if count else 1
        count = ""
        out.append((f"f{len(out)}", _STRUCT_TO_NUMPY[ch]) if n == 1 else (f"f{len(out)}", _STRUCT_TO_NUMPY[ch], (n,)))
    dt = np.dtype(out)
    assert dt.itemsize == cls.unpacker.size, (cls.msgname, dt.itemsize, cls.unpacker.size)
    return dt


HIL_SENSOR_DTYPE = np.dtype([("t", "<u8"), ("v", "<f4", (13,)), ("bits", "<u4"), ("id", "u1")])
SIM_STATE_DTYPE = np.dtype([("v", "<f4", (21,)), ("ll", "<i4", (2,))])
assert HIL_SENSOR_DTYPE.itemsize == HIL_SENSOR.unpacker.size and SIM_STATE_DTYPE.itemsize == SIM_STATE.unpacker.size
assert payload_dtype(HIL_SENSOR).itemsize == 65 and HIL_SENSOR.fieldnames == HIL_SENSOR.ordered_fieldnames
assert SIM_STATE.fieldnames == SIM_STATE.ordered_fieldnames


# ---------------------------------------------------------------------------- compiled framing
@njit(cache=True)
def _payload_lengths(pay):
    """MAVLink 2 payload truncation: the length without trailing zero bytes, at least 1, per row."""
    n, w = pay.shape
    out = np.empty(n, np.int64)
    for i in range(n):
        k = w
        while k > 1 and pay[i, k - 1] == 0:
            k -= 1
        out[i] = k
    return out


def _x25_table() -> np.ndarray:
    """CRC-16/MCRF4XX (MAVLink's X.25 CRC) of every byte value from a zero register, for the
    byte-at-a-time table form crc = (crc >> 8) ^ T[(crc ^ b) & 0xFF] of pymavlink's `x25crc.accumulate`."""
    t = np.zeros(256, np.int64)
    for v in range(256):
        crc = 0
        tmp = (v ^ (crc & 0xFF)) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        t[v] = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return t


_X25 = _x25_table()


#: record kinds of `_write_frames`
K_HIL_SENSOR, K_SIM_STATE, K_PAYLOAD, K_FRAME = 0, 1, 2, 3


@njit(cache=True)
def _write_frames(out, starts, kind, row, seq, plen, msg_id, extra, pay0, pay1, flat, flat_start, sysid, compid,
                  table):
    """Frame every record m into `out` at starts[m]: a MAVLink 2 frame (header with seq[m], the payload
    truncated to plen[m] bytes, X.25 CRC over header[1:] + payload + CRC_EXTRA extra[m], as pymavlink's
    MAVLink_message._pack) whose payload is row row[m] of table pay0 (kind 0, HIL_SENSOR) or pay1
    (kind 1, SIM_STATE) or bytes flat[flat_start[r]:] (kind 2); kind 3 copies a ready frame
    flat[flat_start[r]:flat_start[r + 1]]."""
    n = kind.shape[0]
    for m in range(n):
        p = starts[m]
        r = row[m]
        k = kind[m]
        if k == 3:
            a = flat_start[r]
            for j in range(flat_start[r + 1] - a):
                out[p + j] = flat[a + j]
            continue
        pl = plen[m]
        mid = msg_id[m]
        out[p] = 253
        out[p + 1] = pl
        out[p + 2] = 0
        out[p + 3] = 0
        out[p + 4] = seq[m]
        out[p + 5] = sysid
        out[p + 6] = compid
        out[p + 7] = mid & 0xFF
        out[p + 8] = (mid >> 8) & 0xFF
        out[p + 9] = (mid >> 16) & 0xFF
        if k == 0:
            for j in range(pl):
                out[p + 10 + j] = pay0[r, j]
        elif k == 1:
            for j in range(pl):
                out[p + 10 + j] = pay1[r, j]
        else:
            a = flat_start[r]
            for j in range(pl):
                out[p + 10 + j] = flat[a + j]
    # the CRCs, four frames at a time: four independent dependency chains keep the core busy (one table
    # lookup per byte is latency-bound)
    idx = np.empty(4, np.int64)
    a4 = np.empty(4, np.int64)
    e4 = np.empty(4, np.int64)
    crc = np.empty(4, np.int64)
    g = 0
    while g < n:
        cnt = 0
        while g < n and cnt < 4:
            if kind[g] != 3:
                idx[cnt] = g
                cnt += 1
            g += 1
        shortest = 1 << 30
        for c in range(cnt):
            mm = idx[c]
            a4[c] = starts[mm] + 1
            e4[c] = starts[mm] + 10 + plen[mm]
            crc[c] = 0xFFFF
            if e4[c] - a4[c] < shortest:
                shortest = e4[c] - a4[c]
        if cnt == 4:
            a0, a1, a2, a3 = a4[0], a4[1], a4[2], a4[3]
            c0 = c1 = c2 = c3 = 0xFFFF
            for j in range(shortest):
                c0 = (c0 >> 8) ^ table[(c0 ^ out[a0 + j]) & 0xFF]
                c1 = (c1 >> 8) ^ table[(c1 ^ out[a1 + j]) & 0xFF]
                c2 = (c2 >> 8) ^ table[(c2 ^ out[a2 + j]) & 0xFF]
                c3 = (c3 >> 8) ^ table[(c3 ^ out[a3 + j]) & 0xFF]
            crc[0], crc[1], crc[2], crc[3] = c0, c1, c2, c3
            for c in range(4):
                a4[c] += shortest
        for c in range(cnt):
            cc = crc[c]
            for j in range(a4[c], e4[c]):
                cc = (cc >> 8) ^ table[(cc ^ out[j]) & 0xFF]
            cc = (cc >> 8) ^ table[(cc ^ extra[idx[c]]) & 0xFF]
            out[e4[c]] = cc & 0xFF
            out[e4[c] + 1] = cc >> 8


@njit(cache=True)
def _due_scan(t, period, next_us):
    """`emulator.link.emulator._Every.due` over candidate times `t` (in order): the mask of due ones and
    the schedule's next time after them (-1: not started)."""
    mask = np.zeros(t.shape[0], np.bool_)
    if period <= 0:
        return mask, next_us
    for i in range(t.shape[0]):
        if next_us < 0 or t[i] >= next_us:
            next_us = (t[i] // period + 1) * period
            mask[i] = True
    return mask, next_us


def _due(every, t: np.ndarray) -> np.ndarray:
    """Advance an `_Every` schedule over candidate times `t`; return which were due."""
    mask, nxt = _due_scan(np.asarray(t, np.int64), int(every.period_us),
                          -1 if every.next_us is None else int(every.next_us))
    every.next_us = None if nxt < 0 else int(nxt)
    return mask


# ---------------------------------------------------------------------------- truth and messages in columns
def truth_at_point_rows(traj, rows: np.ndarray, position_m) -> dict[str, np.ndarray]:
    """`emulator.link.emulator.truth_at_point` for the rows `rows` of a trajectory, with the same arithmetic
    (its matrix products through numpy's matmul, its transcendental functions through `math`, per row),
    so every value equals the one-tick function's bit for bit. Returns lat_rad, lon_rad, alt_m (N,),
    v_ned_mps, ned_m (N, 3)."""
    lat = np.asarray(traj.lat_rad)[rows]
    lon = np.asarray(traj.lon_rad)[rows]
    h = np.asarray(traj.alt_m)[rows]
    v = np.asarray(traj.v_ned_mps)[rows]
    ned = np.asarray(traj.ned_m)[rows]
    out = {"lat_rad": lat, "lon_rad": lon, "alt_m": h, "v_ned_mps": v, "ned_m": ned}
    if position_m is None or len(rows) == 0:
        return out
    n = len(rows)
    r = np.empty((n, 3))
    r[:, 0] = np.asarray(traj.cg_from_nose_m)[rows] - position_m[0]
    r[:, 1] = position_m[1]
    r[:, 2] = position_m[2]
    cg_rate = np.asarray(traj.cg_rate_mps)[rows]
    moved = r.any(axis=1) | (cg_rate != 0)  # `truth_at_point` returns the truth itself for neither
    if not moved.any():
        return out
    q = np.asarray(traj.q_body_to_ned)[rows]
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    c = np.empty((n, 3, 3))
    c[:, 0, 0] = 1 - 2 * (y * y + z * z)
    c[:, 0, 1] = 2 * (x * y - w * z)
    c[:, 0, 2] = 2 * (x * z + w * y)
    c[:, 1, 0] = 2 * (x * y + w * z)
    c[:, 1, 1] = 1 - 2 * (x * x + z * z)
    c[:, 1, 2] = 2 * (y * z - w * x)
    c[:, 2, 0] = 2 * (x * z - w * y)
    c[:, 2, 1] = 2 * (y * z + w * x)
    c[:, 2, 2] = 1 - 2 * (x * x + y * y)
    d = np.matmul(c, r[:, :, None])[:, :, 0]  # one gemv per row, as `c @ r`
    om = np.asarray(traj.omega_body_radps)[rows]
    wxr = np.empty((n, 3))  # np.cross(omega, r)
    wxr[:, 0] = om[:, 1] * r[:, 2] - om[:, 2] * r[:, 1]
    wxr[:, 1] = om[:, 2] * r[:, 0] - om[:, 0] * r[:, 2]
    wxr[:, 2] = om[:, 0] * r[:, 1] - om[:, 1] * r[:, 0]
    wxr[:, 0] += cg_rate  # r' = [cg', 0, 0]: the structure moves relative to the centre of mass
    dv = np.matmul(c, wxr[:, :, None])[:, :, 0]
    a, e2 = 6378137.0, 6.69437999014e-3
    lat_l = lat.tolist()
    s2 = np.array([math.sin(v_) ** 2 for v_ in lat_l])
    n_rad = np.array([a / math.sqrt(1 - e2 * s) for s in s2.tolist()])
    m_rad = np.array([a * (1 - e2) / (1 - e2 * s) ** 1.5 for s in s2.tolist()])
    cos_lat = np.array([math.cos(v_) for v_ in lat_l])
    lat2 = lat + d[:, 0] / (m_rad + h)
    lon2 = lon + d[:, 1] / ((n_rad + h) * cos_lat)
    h2 = h - d[:, 2]
    v2 = v + dv
    ned2 = ned + d
    keep = ~moved
    if keep.any():  # a zero lever: the truth itself
        lat2[keep], lon2[keep], h2[keep], v2[keep], ned2[keep] = lat[keep], lon[keep], h[keep], v[keep], ned[keep]
    return {"lat_rad": lat2, "lon_rad": lon2, "alt_m": h2, "v_ned_mps": v2, "ned_m": ned2}


_RAD2DEG = 180.0 / math.pi  # math.degrees(x) is x * (180 / pi)


def sim_state_payloads(traj, rows: np.ndarray, position_m) -> np.ndarray:
    """SIM_STATE payloads (`encode.sim_state_fields` of `truth_at_point`) of trajectory rows `rows`, as
    a (N, 92) uint8 array."""
    p = truth_at_point_rows(traj, rows, position_m)
    q = np.asarray(traj.q_body_to_ned)[rows]
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    roll = [math.atan2(a, b) for a, b in zip((2.0 * (w * x + y * z)).tolist(), (1.0 - 2.0 * (x * x + y * y)).tolist())]
    pitch = [math.asin(max(-1.0, min(1.0, s))) for s in (2.0 * (w * y - z * x)).tolist()]
    yaw = [math.atan2(a, b) for a, b in zip((2.0 * (w * z + x * y)).tolist(), (1.0 - 2.0 * (y * y + z * z)).tolist())]
    n = len(rows)
    vals = np.zeros((n, 21))
    vals[:, 0:4] = q
    vals[:, 4] = roll
    vals[:, 5] = pitch
    vals[:, 6] = yaw
    vals[:, 7:10] = np.asarray(traj.f_body_mps2)[rows]
    vals[:, 10:13] = np.asarray(traj.omega_body_radps)[rows]
    lat_deg = p["lat_rad"] * _RAD2DEG
    lon_deg = p["lon_rad"] * _RAD2DEG
    vals[:, 13] = lat_deg
    vals[:, 14] = lon_deg
    vals[:, 15] = p["alt_m"]
    vals[:, 18:21] = p["v_ned_mps"]
    arr = np.empty(n, SIM_STATE_DTYPE)
    arr["v"] = vals
    arr["ll"][:, 0] = np.rint(lat_deg * 1e7)  # int(round(x)): round half to even, as np.rint
    arr["ll"][:, 1] = np.rint(lon_deg * 1e7)
    return arr.view(np.uint8).reshape(n, SIM_STATE_DTYPE.itemsize)


class _Pending:
    """GPS fixes measured but not yet delivered, in measurement order (columns of `GpsModel.measure`)."""

    def __init__(self):
        self.cols: dict[str, np.ndarray] | None = None


def _gps_sample(cols: dict, i: int, instance: int):
    from emulator.sensors.samples import GpsSample

    return GpsSample(
        t_us=int(cols["t_us"][i]), t_deliver_us=int(cols["t_deliver_us"][i]), instance=instance,
        fix_type=int(cols["fix_type"][i]), lat_deg=float(cols["lat_deg"][i]), lon_deg=float(cols["lon_deg"][i]),
        alt_m=float(cols["alt_m"][i]), v_ned_mps=np.array(cols["v_ned_mps"][i], dtype=float),
        eph_m=float(cols["eph_m"][i]), epv_m=float(cols["epv_m"][i]), sacc_mps=float(cols["sacc_mps"][i]),
        satellites=int(cols["satellites"][i]))


# ---------------------------------------------------------------------------- the emulator in bulk
class BulkEmulator:
    """The open-loop emulator of one flight in bulk (see the module docstring).

    raw: `rockethil.config.RawConfig`; seed: sensor noise seed. `chunks()` yields (datagrams, rows) per
    chunk of ticks: the list of datagrams (bytes) `Emulator` sends for those ticks, and their truth as a
    `sim.truth.Trajectory`. Afterwards `events` (the simulator's), `ticks`, `datagrams_sent`,
    `bytes_sent`, `counts` (messages per type), `saturated` and `error` (a diverged flight) are set.
    """

    def __init__(self, raw, *, seed: int = 0, chunk_ticks: int = CHUNK_TICKS, link_config: LinkConfig | None = None):
        from emulator.link.emulator import Emulator
        from emulator.sensors.config import load_sensor_config
        from emulator.sensors.suite import SensorSuite
        from sim.config import load_sim_config
        from sim.simulation import Simulation

        self.cfg = link_config if link_config is not None else load_link_config(raw)
        self.sim = Simulation(load_sim_config(raw))
        self.dt_us = int(self.sim.dt_us)
        scfg = load_sensor_config(raw)
        self.sensors = SensorSuite(scfg, seed, self.sim.meta, self.dt_us)
        imus = sorted(scfg.imu, key=lambda c: c.instance)
        self.truth_point_m = tuple(imus[0].position_m) if imus else None
        self.chunk_ticks = int(chunk_ticks)
        if self.chunk_ticks < 1:
            raise ValueError(f"chunk_ticks = {chunk_ticks}: expected >= 1")
        self.mav = new_mav(self.cfg.system_id, self.cfg.component_id)
        self.utc_start = Emulator._utc_start(self)  # the emulator's rule (configured, else the flight date)
        from emulator.link.emulator import _Every

        cfg = self.cfg
        self.truth_every = _Every(cfg.truth_rate_hz)
        self.hsq_every = _Every(cfg.state_quaternion_rate_hz)
        self.heartbeat_every = _Every(cfg.heartbeat_rate_hz)
        self.systime_every = _Every(cfg.system_time_rate_hz)
        self.sat = enc.Saturation()
        self.counts: Counter = Counter()
        self.events: list = []
        self.ticks = 0
        self.datagrams_sent = 0
        self.bytes_sent = 0
        self.error: str | None = None
        self._seq = self.mav.seq
        self._reset_sent: set[int] = set()
        # sensors by kind, in the suite's order: (name, model)
        self._imus = sorted(((name, model) for name, kind, model, _ in self.sensors.sensors if kind == "imu"),
                            key=lambda nm: nm[1].cfg.instance)
        self._mags = [(name, model) for name, kind, model, _ in self.sensors.sensors if kind == "mag"]
        self._baros = [(name, model) for name, kind, model, _ in self.sensors.sensors if kind == "baro"]
        self._gpss = [(name, model) for name, kind, model, _ in self.sensors.sensors if kind == "gps"]
        self._pending = [_Pending() for _ in self._gpss]

    # ------------------------------------------------------------------ simulation in chunks
    def _fly(self):
        """Yield the trajectory of each chunk of ticks (the rows `Simulation.step` returns, in order)."""
        from sim import kernel
        from sim import layout as L
        from sim.simulation import SimulationDiverged, events_from_bits, trajectory_from_rows

        sim = self.sim
        S, PT, n_p, P, EV = sim._S, sim._PT, sim._np, sim.P, sim.EV
        dt = self.dt_us
        stop_at_impact = sim._stop_at_impact
        n = 0
        while True:
            rows = np.empty((self.chunk_ticks, L.N_OUT))
            bits = np.zeros(self.chunk_ticks, dtype=np.int64)
            ran, k = kernel.run_packed(n, self.chunk_ticks, 1, S, PT, n_p, True, rows, 0, bits, True)
            rows = rows[:k]
            alt = rows[:, L.O_ALT]
            bad = np.flatnonzero(~np.isfinite(alt))
            end = ran if bad.size == 0 else int(bad[0])
            for i in np.flatnonzero(bits[:end]).tolist():
                self.events.extend(events_from_bits(int(bits[i]), n + i, EV, P))
            done = False
            if end:
                last = int(bits[end - 1])
                done = bool(last & L.EV_END) or bool(last & L.EV_IMPACT and stop_at_impact)
            t_us = np.arange(n + 1, n + end + 1, dtype=np.int64) * dt
            if end:
                yield trajectory_from_rows(t_us, rows[:end], [], sim.meta)
            if bad.size:
                self.error = str(SimulationDiverged((n + end + 1) * dt * 1e-6))
                return
            n += ran
            if done or ran == 0:
                return

    def chunks(self):
        """Yield (datagrams, trajectory) per chunk of ticks; see the class docstring."""
        for traj in self._fly():
            dgs = self._encode_chunk(traj)
            self.ticks += len(traj.t_us)
            self.datagrams_sent += len(dgs)
            self.bytes_sent += self._chunk_bytes
            yield dgs, traj

    # ------------------------------------------------------------------ one chunk's stream
    def _encode_chunk(self, traj) -> list[bytes]:
        t_all = np.asarray(traj.t_us, dtype=np.int64)
        n = len(t_all)
        t0 = int(t_all[0])
        dt = self.dt_us
        read = self.sensors.measure_rows(traj)

        def local(t):  # tick index in this chunk of sample times t_us
            return (np.asarray(t, np.int64) - t0) // dt

        # which IMU instances sample at each tick, and the rows of each sensor per tick
        imu_rows = []  # per IMU (instance order): (ticks, reading columns)
        imu_at = {}  # instance -> bool (n,)
        for name, model in self._imus:
            rec = read[name]
            ti = local(rec["t_us"]) if rec else np.zeros(0, np.int64)
            imu_rows.append((ti, rec, model))
            at = np.zeros(n, bool)
            at[ti] = True
            imu_at[model.cfg.instance] = at
        any_imu = np.zeros(n, bool)
        first_imu = np.full(n, -1, np.int64)  # instance of the tick's first HIL_SENSOR
        for ti, rec, model in reversed(imu_rows):
            any_imu[ti] = True
            first_imu[ti] = model.cfg.instance

        def attach(sensors):
            """Per IMU k: (sensor index, row) of the mag/baro riding with each of its samples (-1: none):
            the sample of the IMU's instance, else for the tick's first HIL_SENSOR the first sample (suite
            order) of an instance without an IMU sample at that tick (`Emulator._encode`)."""
            at_rows = []
            lone_src = np.full(n, -1, np.int64)
            lone_row = np.full(n, -1, np.int64)
            for s, (name, model) in enumerate(sensors):
                rec = read[name]
                ti = local(rec["t_us"]) if rec else np.zeros(0, np.int64)
                row_at = np.full(n, -1, np.int64)
                row_at[ti] = np.arange(len(ti))
                at_rows.append(row_at)
                inst = model.cfg.instance
                own = imu_at.get(inst)
                cand = row_at >= 0
                if own is not None:
                    cand &= ~own
                cand &= lone_src < 0
                lone_src[cand] = s
                lone_row[cand] = row_at[cand]
            out = []
            inst_of = {model.cfg.instance: s for s, (name, model) in enumerate(sensors)}
            for ti, rec, model in imu_rows:
                inst = model.cfg.instance
                src = np.full(len(ti), -1, np.int64)
                row = np.full(len(ti), -1, np.int64)
                s_own = inst_of.get(inst)
                if s_own is not None:
                    r_own = at_rows[s_own][ti]
                    has = r_own >= 0
                    src[has] = s_own
                    row[has] = r_own[has]
                else:
                    has = np.zeros(len(ti), bool)
                first = (first_imu[ti] == inst) & ~has & (lone_src[ti] >= 0)
                src[first] = lone_src[ti][first]
                row[first] = lone_row[ti][first]
                out.append((src, row))
            return out

        mag_att = attach(self._mags) if self._mags else [None] * len(imu_rows)
        baro_att = attach(self._baros) if self._baros else [None] * len(imu_rows)
        baro_alt = []  # pressure altitude of each baro sample (per-sample math, as encode.hil_sensor_fields)
        for name, _model in self._baros:
            rec = read[name]
            baro_alt.append(np.array([enc.pressure_altitude_m(p) for p in rec["pressure_pa"].tolist()])
                            if rec else np.zeros(0))

        # --- HIL_SENSOR payloads, per IMU in instance order
        hs_parts, hs_tick, hs_inst = [], [], []
        for k, (ti, rec, model) in enumerate(imu_rows):
            m = len(ti)
            if m == 0:
                continue
            inst = model.cfg.instance
            vals = np.zeros((m, 13))
            vals[:, 0:3] = rec["accel_mps2"]
            gyr = rec["gyro_radps"]
            gyro_ok = np.isfinite(gyr).all(axis=1) if model.gyro is not None else np.zeros(m, bool)
            vals[:, 3:6] = np.where(gyro_ok[:, None], gyr, 0.0)
            bits = np.full(m, ACCEL_BITS, np.int64)
            bits[gyro_ok] |= GYRO_BITS
            temp = np.array(rec["temperature_degc"], dtype=float)
            if mag_att[k] is not None:
                src, row = mag_att[k]
                for s, (name, _model) in enumerate(self._mags):
                    sel = src == s
                    if sel.any():
                        vals[sel, 6:9] = read[name]["field_T"][row[sel]] * enc.T_TO_GAUSS
                        bits[sel] |= MAG_BITS
            if baro_att[k] is not None:
                src, row = baro_att[k]
                for s, (name, _model) in enumerate(self._baros):
                    sel = src == s
                    if not sel.any():
                        continue
                    rb = read[name]
                    idx = np.flatnonzero(sel)
                    r_ = row[idx]
                    ok = rb["valid"][r_]
                    idx, r_ = idx[ok], r_[ok]
                    vals[idx, 9] = rb["pressure_pa"][r_] * enc.PA_TO_HPA
                    vals[idx, 11] = baro_alt[s][r_]
                    temp[idx] = rb["temperature_degc"][r_]
                    bits[idx] |= BARO_BITS
            vals[:, 12] = temp
            if inst not in self._reset_sent:
                bits[0] |= RESET_BIT
                self._reset_sent.add(inst)
            arr = np.empty(m, HIL_SENSOR_DTYPE)
            arr["t"] = rec["t_us"]
            arr["v"] = vals
            arr["bits"] = bits
            arr["id"] = inst
            hs_parts.append(arr)
            hs_tick.append(ti)
            hs_inst.append(np.full(m, inst, np.int64))
        if hs_parts:
            hs = np.concatenate(hs_parts).view(np.uint8).reshape(-1, HIL_SENSOR_DTYPE.itemsize)
            hs_tick_a = np.concatenate(hs_tick)
            hs_sub = np.concatenate(hs_inst)
        else:
            hs = np.zeros((0, HIL_SENSOR_DTYPE.itemsize), np.uint8)
            hs_tick_a = hs_sub = np.zeros(0, np.int64)

        # --- SIM_STATE: at the due ticks among those with a HIL_SENSOR
        imu_ticks = np.flatnonzero(any_imu)
        ss_ticks = imu_ticks[_due(self.truth_every, t_all[imu_ticks])] if imu_ticks.size else imu_ticks
        ss = (sim_state_payloads(traj, ss_ticks, self.truth_point_m) if ss_ticks.size
              else np.zeros((0, SIM_STATE_DTYPE.itemsize), np.uint8))

        # --- the rare messages: (tick, slot, sub, message class, field values) (field values None: a
        # pymavlink message object in the class's place, framed by pymavlink)
        rare: list[tuple] = []
        if self.hsq_every.period_us > 0:
            from emulator.link.emulator import truth_at_point

            for i in np.flatnonzero(_due(self.hsq_every, t_all)).tolist():
                rare.append((i, 2, 0, enc.hil_state_quaternion(truth_at_point(traj.row(i), self.truth_point_m),
                                                               sat=self.sat), None))
        self._deliver_gps(read, t_all, local, rare)
        for i in np.flatnonzero(_due(self.heartbeat_every, t_all)).tolist():
            rare.append((i, 4, 0, enc.HEARTBEAT, enc.HEARTBEAT_FIELDS))
        for i in np.flatnonzero(_due(self.systime_every, t_all)).tolist():
            rare.append((i, 5, 0, enc.SYSTEM_TIME, enc.system_time_fields(self.utc_start, int(t_all[i]))))

        # --- the stream: records in tick order, then slot (HIL_SENSOR, SIM_STATE, HIL_STATE_QUATERNION,
        # GPS, HEARTBEAT, SYSTEM_TIME, as `Emulator._encode`), then sub-order
        n_hs, n_ss, n_r = len(hs_tick_a), len(ss_ticks), len(rare)
        r_tick = np.array([r[0] for r in rare], np.int64)
        r_slot = np.array([r[1] for r in rare], np.int64)
        r_sub = np.array([r[2] for r in rare], np.int64)
        r_ready = np.array([r[4] is None for r in rare], bool)
        tick = np.concatenate([hs_tick_a, ss_ticks, r_tick])
        slot = np.concatenate([np.zeros(n_hs, np.int64), np.ones(n_ss, np.int64), r_slot])
        sub = np.concatenate([hs_sub, np.zeros(n_ss, np.int64), r_sub])
        kind = np.concatenate([np.full(n_hs, K_HIL_SENSOR, np.int64), np.full(n_ss, K_SIM_STATE, np.int64),
                               np.where(r_ready, K_FRAME, K_PAYLOAD).astype(np.int64)])
        src = np.concatenate([np.arange(n_hs), np.arange(n_ss), np.arange(n_r)])
        order = np.argsort(tick * 8 + slot, kind="stable")  # within a slot: HIL_SENSORs by instance, GPS in order
        if n_r and not (np.diff(sub[order][slot[order] == 3]) >= 0).all():  # (the order rare was built in)
            order = np.lexsort((sub, slot, tick))
        tick, kind, src = tick[order], kind[order], src[order]
        m_total = len(order)
        if m_total == 0:
            self._chunk_bytes = 0
            return []
        seq = (self._seq + np.arange(m_total, dtype=np.int64)) % 256
        self._seq = (self._seq + m_total) % 256
        # the rare messages' payloads (`encode.payload`), or frames by pymavlink with their sequence number
        blobs: list[bytes] = [b""] * n_r
        r_plen = np.zeros(n_r, np.int64)
        r_id = np.zeros(n_r, np.int64)
        r_extra = np.zeros(n_r, np.int64)
        r_pos = np.empty(n_r, np.int64)
        r_pos[src[kind >= K_PAYLOAD]] = np.flatnonzero(kind >= K_PAYLOAD)
        mav = self.mav
        for j, (_t, _s, _u, cls, fields) in enumerate(rare):
            if fields is None:  # a message object
                mav.seq = int(seq[r_pos[j]])
                blobs[j] = cls.pack(mav)
                self.counts[cls.get_type()] += 1
                continue
            pay = enc.payload(cls, fields)
            k = len(pay)
            while k > 1 and pay[k - 1] == 0:  # MAVLink 2 trailing-zero truncation
                k -= 1
            blobs[j] = pay
            r_plen[j], r_id[j], r_extra[j] = k, cls.id, cls.crc_extra
            self.counts[cls.msgname] += 1
        mav.seq = self._seq
        if n_hs:
            self.counts["HIL_SENSOR"] += n_hs
        if n_ss:
            self.counts["SIM_STATE"] += n_ss
        flat_start = np.zeros(n_r + 1, np.int64)
        np.cumsum([len(b_) for b_ in blobs], out=flat_start[1:])
        flat = np.frombuffer(b"".join(blobs), np.uint8) if n_r else np.zeros(0, np.uint8)
        len0 = _payload_lengths(hs)
        len1 = _payload_lengths(ss)
        plen = np.empty(m_total, np.int64)
        msg_id = np.empty(m_total, np.int64)
        extra = np.empty(m_total, np.int64)
        for k_, lens, mid, ex in ((K_HIL_SENSOR, len0, HIL_SENSOR.id, HIL_SENSOR.crc_extra),
                                  (K_SIM_STATE, len1, SIM_STATE.id, SIM_STATE.crc_extra),
                                  (K_PAYLOAD, r_plen, r_id, r_extra), (K_FRAME, r_plen, r_id, r_extra)):
            sel = kind == k_
            if not sel.any():
                continue
            s_ = src[sel]
            plen[sel] = lens[s_]
            msg_id[sel] = mid if np.ndim(mid) == 0 else mid[s_]
            extra[sel] = ex if np.ndim(ex) == 0 else ex[s_]
        flen = plen + 12
        ready = kind == K_FRAME
        if ready.any():
            flen[ready] = np.diff(flat_start)[src[ready]]
        starts = np.zeros(m_total + 1, np.int64)
        np.cumsum(flen, out=starts[1:])
        out = np.empty(int(starts[-1]), np.uint8)
        _write_frames(out, starts, kind, src, seq, plen, msg_id, extra, hs, ss, flat, flat_start,
                      self.cfg.system_id, self.cfg.component_id, _X25)
        # one datagram per tick with messages: the frames of its records
        cut = np.flatnonzero(np.diff(tick)) + 1
        bounds = starts[np.concatenate([[0], cut, [m_total]])].tolist()
        blob = out.tobytes()
        self._chunk_bytes = len(blob)
        return [blob[a:b] for a, b in zip(bounds[:-1], bounds[1:])]

    def _deliver_gps(self, read, t_all, local, rare) -> None:
        """HIL_GPS + GPS_INPUT of the fixes delivered in this chunk (`SensorSuite.step`'s delivery: at
        the tick t_deliver_us, in measurement order, receivers in suite order)."""
        t_last = int(t_all[-1])
        delivered = []  # (t_deliver, t_us, receiver, cols, row)
        for s, (name, model) in enumerate(self._gpss):
            rec = read[name]
            pend = self._pending[s]
            if rec:
                cols = rec if pend.cols is None else {k: np.concatenate([pend.cols[k], rec[k]]) for k in rec}
            else:
                cols = pend.cols
            if cols is None or len(cols["t_us"]) == 0:
                pend.cols = None
                continue
            now = cols["t_deliver_us"] <= t_last
            k_now = int(np.count_nonzero(now))
            if not now[:k_now].all():  # deliveries out of measurement order (constant latency: never)
                raise RuntimeError("GPS fixes delivered out of measurement order")
            for i in range(k_now):
                delivered.append((int(cols["t_deliver_us"][i]), int(cols["t_us"][i]), s, cols, i))
            pend.cols = {k: v[k_now:] for k, v in cols.items()} if k_now < len(now) else None
        delivered.sort(key=lambda d: (d[0], d[1], d[2]))
        cfg = self.cfg
        for order, (t_del, _t, s, cols, i) in enumerate(delivered):
            g = _gps_sample(cols, i, self._gpss[s][1].cfg.instance)
            tick = int(local(t_del))
            if cfg.hil_gps:
                rare.append((tick, 3, 2 * order, enc.HIL_GPS, enc.hil_gps_fields(g, sat=self.sat)))
            if cfg.gps_input:
                rare.append((tick, 3, 2 * order + 1, enc.GPS_INPUT, enc.gps_input_fields(g, self.utc_start, sat=self.sat)))
