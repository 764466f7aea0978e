"""Rerun recording (rerun-sdk 0.41) of one estimator run, logged in columns.

Everything is buffered in Python lists and sent with `rr.send_columns` (integer-nanosecond
`rr.TimeColumn("sim_time", duration=...)`) when the buffered span exceeds `flush_sim_s` (20 s) of simulation
time or `flush_wall_s` (1 s) of wall time, so logging costs a few microseconds per sample and a hard kill loses
at most about a second. (Each flush costs about a millisecond per entity in rerun: a replay at tens of times
real time flushes on the wall clock, not every few seconds of simulation.) `close()` flushes and disconnects
(the file's footer is written). A file that cannot be created, or a viewer URL rerun refuses, raises OSError
with rerun's reason.

Entities (3D in the launch-site NED frame n0, metres, float32; never ECEF):
  world                      ViewCoordinates FRD (x north, y east, z down)
  world/estimate/path, world/truth/path   LineStrips3D of the trajectories
  world/rocket               Transform3D of the estimated pose (+ a box as the body)
  world/rocket_truth         Transform3D of the true pose
  position|velocity|attitude/{estimate,truth}   Scalars, 3 series (N, E, D or roll, pitch, yaw deg)
  error/{position,velocity,attitude}, error/..._3sigma (+3 sigma) and error/..._minus3sigma
  nees, innovation/<sensor>, test_ratio/<sensor>, raw/{gyro,accel,mag,baro_pa,gps_pos,gps_vel}
"""

from __future__ import annotations

import math
import time

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from numba import njit

from estimator import state as S
from estimator.align import quat_to_euler_rows
from estimator.outputs import Sink

TIMELINE = "sim_time"
AXES_NED = ["N", "E", "D"]
AXES_XYZ = ["x", "y", "z"]
AXES_RPY = ["roll", "pitch", "yaw"]
#: the estimate rows kept per logged sample: the nominal state's attitude, velocity and position
_EST_LEN = max(S.XQ + 4, S.XV + 3, S.XP + 3)
_ZERO3 = np.zeros(3)


def blueprint() -> rrb.Blueprint:
    """The default layout: 3D view, states, errors with 3 sigma, innovations, raw sensors."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(origin="/world", name="trajectory (launch NED, m)"),
                rrb.Tabs(
                    rrb.TimeSeriesView(origin="/raw", name="raw sensors"),
                    rrb.TimeSeriesView(origin="/innovation", name="innovations"),
                    rrb.TimeSeriesView(origin="/test_ratio", name="test ratios"),
                    rrb.TimeSeriesView(origin="/nees", name="NEES"),
                ),
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/position", name="position (m)"),
                rrb.TimeSeriesView(origin="/velocity", name="velocity (m/s)"),
                rrb.TimeSeriesView(origin="/attitude", name="attitude (deg)"),
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/error/position", name="position error, +-3 sigma (m)",
                                   contents=["/error/position", "/error/position_3sigma", "/error/position_minus3sigma"]),
                rrb.TimeSeriesView(origin="/error/velocity", name="velocity error, +-3 sigma (m/s)",
                                   contents=["/error/velocity", "/error/velocity_3sigma", "/error/velocity_minus3sigma"]),
                rrb.TimeSeriesView(origin="/error/attitude", name="attitude error, +-3 sigma (deg)",
                                   contents=["/error/attitude", "/error/attitude_3sigma", "/error/attitude_minus3sigma"]),
            ),
        ),
        collapse_panels=True,
    )


def _rerun_reason(msg: str) -> str:
    """The reason in a rerun error: 'Failed to create file: No such file or directory (os error 2), path: x'
    -> 'No such file or directory'; other messages are kept (one line)."""
    head, sep, rest = msg.partition("Failed to create file: ")
    if sep:
        msg = rest.split(" (os error", 1)[0].split(", path:", 1)[0]
    return " ".join(msg.split())


class _Stream:
    """Rows of one buffered stream: times (int us) and values (k floats per row)."""

    __slots__ = ("t", "v", "blocks")

    def __init__(self) -> None:
        self.t: list[int] = []
        self.v: list = []
        self.blocks: list[tuple[np.ndarray, np.ndarray]] = []  # (times (k,), values (k, m)), owned

    def add(self, t_us: int, values) -> None:
        self.t.append(t_us)
        self.v.append(values)

    def add_block(self, t_us: np.ndarray, values: np.ndarray) -> None:
        """k rows at once: int times (k,), float values (k, m); the arrays are kept, not copied."""
        self.blocks.append((t_us, values))

    def __bool__(self) -> bool:
        return bool(self.t or self.blocks)

    def take(self):
        """All rows buffered so far, in time order: (times as timedelta64[ns] (n,), values (n, m))."""
        ts = [b[0] for b in self.blocks]
        vs = [b[1] for b in self.blocks]
        if self.t:
            ts.append(np.asarray(self.t, dtype=np.int64))
            vs.append(np.asarray(self.v, dtype=np.float64).reshape(len(self.t), -1))
        self.t, self.v, self.blocks = [], [], []
        t = np.concatenate(ts).astype(np.int64)
        v = np.concatenate(vs).astype(np.float64, copy=False)
        if len(ts) > 1:  # rows and blocks from both paths of the estimator: back in time order
            order = np.argsort(t, kind="stable")
            t, v = t[order], v[order]
        return (t * 1000).astype("timedelta64[ns]"), v


@njit(cache=True)
def _decimate(t_us: np.ndarray, last_us: int, period_us: int) -> tuple[np.ndarray, int]:
    """Indices of the rows kept when a row is kept once period_us has passed since the last kept one
    (starting from last_us), and the new last kept time (the decimation of `RerunSink.raw_imu` and of the
    estimated path in `estimate`)."""
    keep = np.empty(t_us.shape[0], dtype=np.int64)
    n = 0
    for i in range(t_us.shape[0]):
        if t_us[i] - last_us >= period_us:
            last_us = t_us[i]
            keep[n] = i
            n += 1
    return keep[:n], last_us


class RerunSink(Sink):
    def __init__(self, path: str | None = None, viewer: str | None = None, app_id: str = "rockethil_estimator",
                 flush_sim_s: float = 20.0, flush_wall_s: float = 1.0, path_rate_hz: float = 10.0):
        self.rec = rr.RecordingStream(app_id)
        bp = blueprint()
        try:
            if viewer:
                # the blueprint after the connection: a refused URL must not leave it buffered (rerun then
                # warns about dropped data on exit, a second stderr line after the error)
                self.rec.connect_grpc(viewer)
                self.rec.send_blueprint(bp, make_active=False, make_default=True)
            else:
                self.rec.save(path or "estimate.rrd", default_blueprint=bp)
        except RuntimeError as exc:  # rerun reports an unwritable file or a bad URL so
            raise OSError(_rerun_reason(str(exc))) from None
        self.flush_sim_us = int(flush_sim_s * 1e6)
        self.flush_wall_s = flush_wall_s
        self.path_period_us = int(1e6 / path_rate_hz)
        self.streams: dict[str, _Stream] = {}
        self.series_sent: set[str] = set()
        self.path_est: list = []
        self.path_true: list = []
        self.last_path_est = self.last_path_true = -(10**18)
        self.first_t_us: int | None = None
        self.last_flush_wall = time.monotonic()
        self.last_flush_t_us: int | None = None
        self.last_t_us = 0
        self.closed = False
        self.n_ticks = 0
        self._mag, self._baro = self._s("raw/mag"), self._s("raw/baro_pa")
        self._gyro, self._accel = self._s("raw/gyro"), self._s("raw/accel")
        self._est = self._s("est")
        self._last_raw_t_us = -(10**18)
        self.rec.log("world", rr.ViewCoordinates.FRD, static=True)
        self.rec.log("world/rocket/body", rr.Boxes3D(half_sizes=[[1.5, 0.1, 0.1]], centers=[[0.0, 0.0, 0.0]]),
                     static=True)
        self.rec.log("world/rocket_truth/body", rr.Boxes3D(half_sizes=[[1.5, 0.1, 0.1]], colors=[[80, 200, 80]]),
                     static=True)

    # ---------------------------------------------------------------- buffering
    def _s(self, name: str) -> _Stream:
        s = self.streams.get(name)
        if s is None:
            s = self.streams[name] = _Stream()
        return s

    def _tick(self, t_us: int) -> None:
        self._tick_block(t_us, 1)

    def _tick_block(self, t_us: int, n: int) -> None:
        """n ticks at once, the last at t_us: one flush check (on the wall clock only when the count passed
        a multiple of 64, so the clock is read about once per 64 ticks)."""
        self.last_t_us = t_us
        before = self.n_ticks
        self.n_ticks += n
        if self.last_flush_t_us is None:
            self.last_flush_t_us = t_us
        elif t_us - self.last_flush_t_us >= self.flush_sim_us or (
                (self.n_ticks >> 6) != (before >> 6) and time.monotonic() - self.last_flush_wall >= self.flush_wall_s):
            self.flush()

    # ---------------------------------------------------------------- hooks
    def new_run(self) -> None:
        self.flush()
        self.path_est, self.path_true = [], []

    def raw_imu(self, t_us, gyro, accel, mag_uT, pressure_pa) -> None:
        """Raw channels: mag and baro at their rates, the IMU decimated to 100 Hz (gyro/accel: 3-sequences)."""
        if mag_uT is not None:
            self._mag.add(t_us, mag_uT)
        if pressure_pa is not None:
            self._baro.add(t_us, (pressure_pa,))
        if t_us - self._last_raw_t_us >= 10_000:
            self._last_raw_t_us = t_us
            self._gyro.add(t_us, gyro)
            self._accel.add(t_us, accel)
            self._tick(t_us)

    def raw_imu_block(self, t_us, gyro, accel, mag_uT, has_mag, pressure_pa, has_baro) -> None:
        """`raw_imu` for consecutive rows (see `Sink.raw_imu_block`): the magnetometer and barometer rows at
        once, then the IMU decimated to 100 Hz; one flush check for the block."""
        t_us = np.asarray(t_us, dtype=np.int64)
        if has_mag.any():
            self._mag.add_block(t_us[has_mag], mag_uT[has_mag])
        if has_baro.any():
            self._baro.add_block(t_us[has_baro], pressure_pa[has_baro, None])
        keep, self._last_raw_t_us = _decimate(t_us, self._last_raw_t_us, 10_000)
        if keep.size:
            self._gyro.add_block(t_us[keep], gyro[keep])
            self._accel.add_block(t_us[keep], accel[keep])
            self._tick_block(int(t_us[keep[-1]]), keep.size)

    def initialised(self, frame, t_us) -> None:
        self.frame = frame
        self.rec.log("world/pad", rr.Points3D([[0.0, 0.0, 0.0]], radii=[2.0], labels=["pad"]), static=True)

    def raw_gps(self, fix) -> None:
        fr = getattr(self, "frame", None)
        if fr is None or fix.fix_type < 3:
            return
        self._s("raw/gps_pos").add(fix.t_us, fr.geodetic_to_n0(fix.lat_deg, fix.lon_deg, fix.alt_m))
        if fix.v_ned_mps is not None:
            self._s("raw/gps_vel").add(fix.t_us, fix.v_ned_mps)

    def estimate(self, t_us, x, P) -> None:
        # the nominal state's first _EST_LEN values; the columns sent are made from them at the flush
        self._est.add(t_us, x[:_EST_LEN].copy())
        if t_us - self.last_path_est >= self.path_period_us:
            self.last_path_est = t_us
            self.path_est.append(x[S.XP:S.XP + 3].astype(np.float32))
        self._tick(t_us)

    def estimate_block(self, t_us, x, P) -> None:
        """`estimate` for consecutive rows (see `Sink.estimate_block`): the rows at once, the path decimated
        as `estimate` does, one flush check for the block."""
        if not len(t_us):
            return
        t_us = np.array(t_us, dtype=np.int64)
        self._est.add_block(t_us, x[:, :_EST_LEN].copy())
        keep, self.last_path_est = _decimate(t_us, self.last_path_est, self.path_period_us)
        self.path_est.extend(x[keep, S.XP:S.XP + 3].astype(np.float32))
        self._tick_block(int(t_us[-1]), len(t_us))

    def innovations(self, records) -> None:
        for r in records:
            self._s(f"innovation/{r.sensor}").add(r.t_us, r.innovation)
            self._s(f"test_ratio/{r.sensor}").add(r.t_us, (r.test_ratio,))

    def truth(self, t_us, p_true, v_true, q_true_ned, q_est_ned, rec) -> None:
        v = v_true if v_true is not None else (math.nan,) * 3
        row = np.concatenate([p_true, v, _ZERO3, q_true_ned,  # Euler angles (zeros here) at the flush
                              rec["err_pos_ned_m"], 3 * rec["sig_pos_ned_m"],
                              rec["err_vel_ned_mps"], 3 * rec["sig_vel_ned_mps"],
                              np.degrees(rec["err_att_ned_rad"]), np.degrees(3 * rec["sig_att_ned_rad"]),
                              [rec["nees"]]])
        self._s("truth").add(t_us, row)
        if t_us - self.last_path_true >= self.path_period_us:
            self.last_path_true = t_us
            self.path_true.append(np.asarray(p_true, dtype=np.float32))

    # ---------------------------------------------------------------- sending
    def _series(self, entity: str, names: list[str]) -> None:
        if entity not in self.series_sent:
            self.series_sent.add(entity)
            self.rec.log(entity, rr.SeriesLines(names=names), static=True)

    def _scalars(self, entity: str, t, v: np.ndarray, names: list[str]) -> None:
        if v.ndim == 1:
            v = v[:, None]
        k = v.shape[1]
        self._series(entity, names[:k] if k > 1 else [entity.rsplit("/", 1)[-1]])
        cols = rr.Scalars.columns(scalars=v.ravel())
        if k > 1:
            cols = cols.partition(np.full(len(t), k))
        self.rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, duration=t)], columns=cols)

    def flush(self) -> None:
        if self.closed:
            return
        self.last_flush_wall = time.monotonic()
        self.last_flush_t_us = self.last_t_us
        for name, s in self.streams.items():
            if not s:
                continue
            t, v = s.take()
            if name == "est":
                q, pos = v[:, S.XQ:S.XQ + 4], v[:, S.XP:S.XP + 3]
                self._scalars("position/estimate", t, pos, AXES_NED)
                self._scalars("velocity/estimate", t, v[:, S.XV:S.XV + 3], AXES_NED)
                self._scalars("attitude/estimate", t, np.degrees(quat_to_euler_rows(q)), AXES_RPY)
                self.rec.send_columns("world/rocket", indexes=[rr.TimeColumn(TIMELINE, duration=t)],
                                      columns=rr.Transform3D.columns(translation=pos.astype(np.float32),
                                                                     quaternion=q[:, [1, 2, 3, 0]].astype(np.float32)))
            elif name == "truth":
                v[:, 6:9] = np.degrees(quat_to_euler_rows(v[:, 9:13]))
                self._scalars("position/truth", t, v[:, 0:3], AXES_NED)
                self._scalars("velocity/truth", t, v[:, 3:6], AXES_NED)
                self._scalars("attitude/truth", t, v[:, 6:9], AXES_RPY)
                self._truth_pose(t, v)
                for j, (ent, axes) in enumerate((("position", AXES_NED), ("velocity", AXES_NED),
                                                 ("attitude", AXES_NED))):
                    e = v[:, 13 + 6 * j:16 + 6 * j]
                    s3 = v[:, 16 + 6 * j:19 + 6 * j]
                    self._scalars(f"error/{ent}", t, e, axes)
                    self._scalars(f"error/{ent}_3sigma", t, s3, [f"+3s {a}" for a in axes])
                    self._scalars(f"error/{ent}_minus3sigma", t, -s3, [f"-3s {a}" for a in axes])
                self._scalars("nees", t, v[:, 31], ["nees"])
            else:
                names = AXES_NED if name.startswith(("innovation/gps", "raw/gps", "innovation/rail",
                                                     "innovation/pad")) else AXES_XYZ
                self._scalars(name, t, v, names)
        tl = [rr.TimeColumn(TIMELINE, duration=np.array([self.last_t_us * 1000], dtype="timedelta64[ns]"))]
        if len(self.path_est) > 1:
            self.rec.send_columns("world/estimate/path", indexes=tl,
                                  columns=rr.LineStrips3D.columns(strips=[np.array(self.path_est)],
                                                                  colors=[[230, 120, 30]]))
        if len(self.path_true) > 1:
            self.rec.send_columns("world/truth/path", indexes=tl,
                                  columns=rr.LineStrips3D.columns(strips=[np.array(self.path_true)],
                                                                  colors=[[80, 200, 80]]))
        self.rec.flush()

    def _truth_pose(self, t, v) -> None:
        # truth attitude is body-to-local-NED; near the pad that is the n0 frame (display only)
        q = v[:, [10, 11, 12, 9]]
        self.rec.send_columns("world/rocket_truth", indexes=[rr.TimeColumn(TIMELINE, duration=t)],
                              columns=rr.Transform3D.columns(translation=v[:, 0:3].astype(np.float32),
                                                             quaternion=q.astype(np.float32)))

    def close(self) -> None:
        if self.closed:
            return
        self.flush()
        self.closed = True
        self.rec.disconnect()
