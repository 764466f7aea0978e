"""The sensor suite: every configured sensor sampled on the simulation tick grid, tick by tick or in batch.

Timing: a sensor with period P (a whole multiple of the tick dt_us) measures at the ticks whose
``t_us % P == 0``; GPS fixes are delivered ``latency`` later (rounded up to the tick grid), in the tick
with ``t_us == t_deliver_us``. Each sensor has its own random streams (``_util.sensor_streams``) and
consumes one fixed row of normals per sample, so `step` (tick by tick, the real-time link) and `batch`
(whole flights) give bit-identical readings for the same seed.

Batch output (`batch`, `batch_static`): ``{"imu0": {column: array}, "imu1": ..., "mag0": ..., "baro0": ...,
"gps0": ...}``, each with its own ``t_us`` column (GPS also ``t_deliver_us``; fixes delivered after the
last tick are dropped, as in tick mode), SI units, sensor frames; see each model's ``measure``.
"""

from __future__ import annotations

import math

import numpy as np

from emulator.sensors._util import sample_period_us
from emulator.sensors.barometer import BaroModel
from emulator.sensors.config import SensorSuiteConfig
from emulator.sensors.gps import GpsModel
from emulator.sensors.imu import ImuModel
from emulator.sensors.magnetometer import MagModel, WmmField
from emulator.sensors.samples import BaroSample, GpsSample, ImuSample, MagSample
from rockethil.errors import UserError

#: truth columns each kind of model reads
NEEDS = {
    "imu": ("t_us", "f_body_mps2", "omega_body_radps", "omega_dot_body_radps2", "cg_from_nose_m", "cg_rate_mps",
            "t_static_k"),
    "mag": ("t_us", "lat_rad", "lon_rad", "alt_m", "q_body_to_ned"),
    "baro": ("t_us", "p_static_pa", "t_static_k", "rho_kgpm3", "cg_from_nose_m", "q_body_to_ned"),
    "gps": ("t_us", "lat_rad", "lon_rad", "alt_m", "v_ned_mps", "f_body_mps2", "g_ned_mps2", "q_body_to_ned",
            "cg_from_nose_m", "cg_rate_mps", "omega_body_radps"),
}

#: the stream of the run's field-anomaly draw, ``SeedSequence([seed, FIELD_STREAM])`` (sensor streams use
#: 100..499, the launch survey 9000)
FIELD_STREAM = 9001
BATCH_CHUNK_ROWS = 1 << 18  # truth rows per batch chunk (bounds memory for hours-long static records)


def _meta(meta: dict, key: str):
    if key not in meta:
        raise UserError(f"trajectory meta: {key!r} missing: expected launch_lat_deg, launch_lon_deg, launch_alt_m, date")
    return meta[key]


class SensorSuite:
    """All sensors of a run.

    cfg: `SensorSuiteConfig`; seed: run seed (int); meta: the simulator's meta dict (launch_lat_deg,
    launch_lon_deg, launch_alt_m, date (ISO), ...); dt_us: simulation tick in integer microseconds.
    A rate that does not put samples on the tick grid raises `ConfigError`.
    """

    def __init__(self, cfg: SensorSuiteConfig, seed: int, meta: dict, dt_us: int | None = None):
        self.cfg = cfg
        self.seed = int(seed)
        self.meta = dict(meta)
        self.dt_us = int(dt_us if dt_us is not None else _meta(meta, "dt_us"))
        if self.dt_us <= 0:
            raise UserError(f"dt_us = {self.dt_us}: expected a positive tick in microseconds")
        self.wmm: WmmField | None = None
        #: the local field's departure from the World Magnetic Model for this run, NED tesla
        self.field_anomaly_ned_T = np.zeros(3)
        if cfg.mag:
            self.wmm = WmmField(_meta(meta, "date"), _meta(meta, "launch_lat_deg"), _meta(meta, "launch_lon_deg"),
                                _meta(meta, "launch_alt_m"))
            sigma = (np.asarray(cfg.field_anomaly_sigma_ned_uT, dtype=np.float64) * 1e-6
                     if cfg.field_anomaly_sigma_ned_uT is not None else self.wmm.error_sigma_ned_T())
            rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([self.seed & 0xFFFFFFFFFFFFFFFF, FIELD_STREAM])))
            self.field_anomaly_ned_T = sigma * rng.standard_normal(3)
        #: (name, kind, model, period_us)
        self.sensors: list[tuple[str, str, object, int]] = []
        for c in cfg.imu:
            p = sample_period_us(c.rate_hz, self.dt_us, f"sensors.imu[{c.instance}].rate_hz")
            self.sensors.append((f"imu{c.instance}", "imu", ImuModel(c, self.seed, p * 1e-6), p))
        for c in cfg.mag:
            p = sample_period_us(c.rate_hz, self.dt_us, f"sensors.mag[{c.instance}].rate_hz")
            self.sensors.append((f"mag{c.instance}", "mag", MagModel(c, self.seed, p * 1e-6, self.wmm, self.field_anomaly_ned_T), p))
        for c in cfg.baro:
            p = sample_period_us(c.rate_hz, self.dt_us, f"sensors.baro[{c.instance}].rate_hz")
            self.sensors.append((f"baro{c.instance}", "baro", BaroModel(c, self.seed, p * 1e-6), p))
        for c in cfg.gps:
            p = sample_period_us(c.rate_hz, self.dt_us, f"sensors.gps[{c.instance}].rate_hz")
            lat_us = int(math.ceil(round(c.latency_s * 1e6, 3) / self.dt_us)) * self.dt_us
            self.sensors.append((f"gps{c.instance}", "gps", GpsModel(c, self.seed, lat_us), p))
        self._pending: list[GpsSample] = []
        self._used = False
        #: tick mode: (period_us, model.tick, is_gps) per sensor, in `sensors` order
        self._tickers = [(period, model.tick, kind == "gps")
                         for name, kind, model, period in self.sensors]
        self._periods = [period for _, _, _, period in self.sensors]
        self._any_every = math.gcd(*self._periods) if self._periods else 0

    def warm_up(self, truth) -> None:
        """Compile (or load from numba's cache) every sensor model's kernels before a real-time run
        starts its clock: one tick of a throw-away copy of this suite at `truth` (this suite's random
        streams and state are not touched). On the first run after an install this takes seconds; a
        paced stream would otherwise stall for them at its first tick."""
        SensorSuite(self.cfg, self.seed, self.meta, self.dt_us).step(truth)

    # ------------------------------------------------------------ tick mode
    def step(self, truth) -> list:
        """Samples due at this tick (a `sim.truth.Truth`): IMU, mag, baro measured now; GPS fixes whose
        delivery time is now (measured `latency` earlier). Call once per simulation tick, in time order."""
        t = int(truth.t_us)
        out: list = []
        if self._any_every and t % self._any_every == 0:  # else no sensor is due: nothing to do
            for period, tick, is_gps in self._tickers:
                if t % period:
                    continue
                if is_gps:
                    self._pending.append(tick(truth, t))
                else:
                    out.append(tick(truth, t))
        if self._pending:
            pend = self._pending
            if pend[0].t_deliver_us <= t or any(g.t_deliver_us <= t for g in pend):
                out.extend(g for g in pend if g.t_deliver_us <= t)
                self._pending = [g for g in pend if g.t_deliver_us > t]
        return out

    def prefetch(self) -> None:
        """Draw the random numbers the next ticks need ahead, where a block of them is used up (see
        `_util.NormalStream.prefetch`; the samples do not change): for a caller with idle time."""
        streams = getattr(self, "_streams", None)
        if streams is None:
            from emulator.sensors._util import NormalStream

            streams = self._streams = [v for _, _, model, _ in self.sensors for v in vars(model).values()
                                       if isinstance(v, NormalStream)]
        for st in streams:
            st.prefetch(2)

    # ------------------------------------------------------------ batch mode
    def batch(self, traj) -> dict[str, dict[str, np.ndarray]]:
        """Readings of every sensor over a whole `sim.truth.Trajectory` (rows in time order, one per tick).

        Equal, bit for bit, to calling `step` on every row of `traj` with a fresh suite of the same seed.
        Returns {sensor name: {column: array with a leading sample axis}} (see the module docstring).
        """
        out = self.measure_rows(traj)
        t_last = int(np.asarray(traj.t_us)[-1]) if len(traj.t_us) else -1
        for name, kind, _model, _period in self.sensors:
            rec = out[name]
            if kind == "gps" and rec:
                keep = rec["t_deliver_us"] <= t_last
                out[name] = {k: v[keep] for k, v in rec.items()}
        return out

    def measure_rows(self, traj) -> dict[str, dict[str, np.ndarray]]:
        """The readings measured at the rows of `traj` (ticks in time order), continuing this suite's
        streams and state: consecutive slices of a flight give the readings of the whole flight, so a
        flight can be sensed chunk by chunk. Unlike `batch`, every GPS fix measured in `traj` is returned,
        also those delivered (``t_deliver_us``) after its last row: the caller delivers them."""
        parts: dict[str, list[dict]] = {name: [] for name, *_ in self.sensors}
        n = len(traj.t_us)
        t_all = np.asarray(traj.t_us, dtype=np.int64)
        uniform = n > 1 and bool(np.all(np.diff(t_all) == self.dt_us))
        for start in range(0, n, BATCH_CHUNK_ROWS):
            stop = min(n, start + BATCH_CHUNK_ROWS)
            t = t_all[start:stop]
            for name, kind, model, period in self.sensors:
                if uniform:  # rows on the tick grid: the sample rows are a strided slice (views, no copy)
                    first = int((-int(t[0])) % period) // self.dt_us
                    idx = slice(start + first, stop, period // self.dt_us)
                    if first >= len(t):
                        continue
                else:
                    idx = np.nonzero(t % period == 0)[0] + start
                    if len(idx) == 0:
                        continue
                cols = {k: np.asarray(getattr(traj, k))[idx] for k in NEEDS[kind]}
                parts[name].append(model.measure(cols))
        out = {}
        for name, kind, model, period in self.sensors:
            chunks = parts[name]
            if chunks:
                rec = chunks[0] if len(chunks) == 1 else {k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]}
            else:
                rec = {}
            out[name] = rec
        return out
