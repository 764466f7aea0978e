"""Rerun recording (rerun-sdk 0.41) of one estimator run, logged in columns, with a layout for reading it.

Logging. Everything is buffered in Python lists and sent with `rr.send_columns` (integer-nanosecond
`rr.TimeColumn("sim_time", duration=...)`) when the buffered span exceeds `flush_sim_s` (60 s) of simulation
time or `flush_wall_s` (1 s) of wall time, so logging costs about a microsecond per IMU sample and a hard kill
loses at most about a second. (Each flush costs about 0.1 ms per entity in rerun, some 40 entities: a replay at
a hundred times real time flushes on the simulation clock, every 60 s of flight; a flush with nothing new
sends nothing.) `close()` flushes, sends the final
layout (the camera framed on the whole trajectory, one tab per flight phase) and disconnects (the file's footer
is written). A file that cannot be created, or a viewer URL rerun refuses, raises OSError with rerun's reason.

Sources. Every quantity is logged per *source*: `TRUTH` ("truth", the simulator), `ESTIMATE` ("estimate", this
filter) and `PX4` ("px4", the autopilot's EKF2, added after a flight with `append_source`). A source's
entities and series names come from the functions below, so a series always says what it is: "truth N",
"estimate N", "px4 N", "estimate error N", "estimate ±3σ N". Styles: colour is the axis (N / x / roll red,
E / y / pitch green, D / z / yaw blue, `AXIS_RGB`), the source is the shade and width (truth light and wide,
estimate full colour, px4 dark); a ±3σ bound is the lighter, thin shade of its axis' colour and the + and -
bounds of one axis share one legend entry. In 3-D (one colour per source): truth dots (one per second),
estimate an orange line, px4 a magenta line; each rocket a marker of constant screen size plus its 3 m body.

Entities (3-D in the launch-site NED frame n0, metres, float32; never ECEF; S = truth | estimate | px4):
  world                              ViewCoordinates FRD (x north, y east, z down)
  world/pad, world/north             the pad (a marker of constant screen size), an arrow to the north
  world/S/path                       the path so far (LineStrips3D; truth: Points3D, one per second)
  world/S/rocket                     Transform3D of the pose; children body (Boxes3D) and marker (Points3D)
  position/S, velocity/S             Scalars N, E, D (m, m/s; n0 axes), series "S N", "S E", "S D"
  attitude/S                         Scalars roll, pitch, yaw (deg, ZYX Euler of body to NED)
  error/position/S, error/velocity/S   truth - S, N E D (m, m/s), series "S error N" ... (S != truth)
  error/attitude/S                   attitude error as the rotation (deg) about N, E, D: the N and E terms
                                     are tilt, the D term heading (series "S error about N" ...), not Euler
                                     differences (those are singular on a near-vertical rocket)
  error/<quantity>/S/3sigma          +-3 sigma of the filter's covariance, 6 per row (+N, -N, +E, ...)
  nees/S, nees/expected, nees/chi2_95   NEES of the 9 position/velocity/attitude errors, its expected
                                     value (9) and the two-sided 95 % chi-square interval of one sample
  innovation/<sensor>                innovation z - h(x) in the sensor's unit (gps_pos m N E D, gps_vel m/s,
                                     baro m of pressure altitude, mag uT x y z, rail_vel m/s, pad_pos m)
  innovation/<sensor>/3sigma         +-3 sqrt(S) of the innovation variance
  test_ratio/<sensor>, test_ratio/gate   NIS / gate per measurement (rejected above 1) and the gate at 1
  raw/accel (m/s^2), raw/gyro (rad/s), raw/mag (uT), raw/baro_pa (Pa), raw/gps_pos (m, n0), raw/gps_vel (m/s)

Layout (`blueprint`): tabs "flight" (3-D view, position, velocity, attitude), "errors" (the errors with their
bands, NEES, test ratios), "sensors" (one plot per sensor and unit), "innovations" (one per sensor), then one
tab per flight phase ("lift-off", "ascent", "apogee", "descent", in the final layout once the recording knows
its lift-off and apogee). The plots of the first four tabs show the whole recording and keep it while the time
cursor moves; the phase tabs show their span. In a plot (the viewer's controls, its "?" button): Ctrl + wheel
zooms, Ctrl + Shift + wheel the time axis only, Ctrl + Alt + wheel the value axis only, a drag pans, a
double-click resets; a click on a legend entry hides or shows that line.
The px4 entities appear in the same views as soon as they are in the recording.
"""

from __future__ import annotations

import functools
import json
import math
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from numba import njit

from estimator import state as S
from estimator.align import quat_to_euler_rows
from estimator.outputs import Sink
from estimator.summary import NEES_DOF

TIMELINE = "sim_time"
APP_ID = "rockethil_estimator"
TRUTH, ESTIMATE, PX4 = "truth", "estimate", "px4"
SOURCES = (TRUTH, ESTIMATE, PX4)
AXES_NED = ("N", "E", "D")
AXES_XYZ = ("x", "y", "z")
AXES_RPY = ("roll", "pitch", "yaw")
AXES_ROT = ("about N", "about E", "about D")  # the attitude error: a rotation vector in NED
QUANTITIES = ("position", "velocity", "attitude")
UNITS = {"position": "m", "velocity": "m/s", "attitude": "deg"}
STATE_AXES = {"position": AXES_NED, "velocity": AXES_NED, "attitude": AXES_RPY}
ERROR_AXES = {"position": AXES_NED, "velocity": AXES_NED, "attitude": AXES_ROT}
#: sensors whose innovation is in NED axes (the others in body x y z), and the unit of each
INNOVATION_UNITS = {"gps_pos": ("m", AXES_NED), "gps_vel": ("m/s", AXES_NED), "baro": ("m", ("alt",)),
                    "mag": ("uT", AXES_XYZ), "rail_vel": ("m/s", AXES_NED), "pad_pos": ("m", AXES_NED)}
#: raw sensor entities: (view title, series names)
RAW = {"raw/accel": ("accelerometer (m/s^2, body)", tuple(f"accel {a}" for a in AXES_XYZ)),
       "raw/gyro": ("gyroscope (rad/s, body)", tuple(f"gyro {a}" for a in AXES_XYZ)),
       "raw/mag": ("magnetometer (uT, body)", tuple(f"mag {a}" for a in AXES_XYZ)),
       "raw/baro_pa": ("barometer (Pa)", ("static pressure",)),
       "raw/gps_pos": ("GPS position (m, launch frame N E D)", tuple(f"GPS {a}" for a in AXES_NED)),
       "raw/gps_vel": ("GPS velocity (m/s, N E D)", tuple(f"GPS v{a}" for a in AXES_NED))}

#: colour of each axis (N / x / roll, E / y / pitch, D / z / yaw), RGB
AXIS_RGB = ((235, 80, 80), (80, 200, 90), (80, 150, 250))
#: per source: (blend towards white (+) or black (-), line width in UI points)
SOURCE_STYLE = {TRUTH: (0.45, 3.5), ESTIMATE: (0.0, 1.5), PX4: (-0.4, 1.5)}
SIGMA_STYLE = (0.6, 1.0)
#: 3-D colour of each source, RGB
SOURCE_RGB = {TRUTH: (235, 235, 235), ESTIMATE: (255, 150, 30), PX4: (230, 80, 230)}
SENSOR_RGB = {"gps_pos": (80, 150, 250), "gps_vel": (80, 220, 220), "baro": (80, 200, 90), "mag": (235, 80, 80),
              "rail_vel": (240, 190, 60), "pad_pos": (200, 130, 240)}
REF_RGB = (200, 200, 200)
#: the two-sided 95 % interval of a chi-square variable with NEES_DOF degrees of freedom (one sample)
try:
    from scipy.stats import chi2 as _chi2

    NEES_BAND = (float(_chi2.ppf(0.025, NEES_DOF)), float(_chi2.ppf(0.975, NEES_DOF)))
except ImportError:  # pragma: no cover - scipy is a dependency
    NEES_BAND = (2.70, 19.02)

#: the estimate rows kept per logged sample: the nominal state's attitude, velocity and position
_EST_LEN = max(S.XQ + 4, S.XV + 3, S.XP + 3)
_ZERO3 = np.zeros(3)
#: columns of a buffered truth row (see `RerunSink.truth`)
_TR_P, _TR_V, _TR_Q, _TR_EP, _TR_SP, _TR_EV, _TR_SV, _TR_EA, _TR_SA, _TR_NEES = 0, 3, 6, 10, 13, 16, 19, 22, 25, 28
#: speed (m/s) of the estimate taken as "in flight" for the phase tabs
_FLYING_MPS = 5.0


# ---------------------------------------------------------------- the naming scheme
def state_path(quantity: str, source: str) -> str:
    """'position/estimate' (quantity: position | velocity | attitude)."""
    return f"{quantity}/{source}"


def error_path(quantity: str, source: str) -> str:
    """'error/position/estimate': truth - source (the error-state sign, as the summary)."""
    return f"error/{quantity}/{source}"


def sigma3_path(quantity: str, source: str) -> str:
    """'error/position/estimate/3sigma': the +-3 sigma bounds of that error."""
    return f"error/{quantity}/{source}/3sigma"


def nees_path(source: str) -> str:
    return f"nees/{source}"


def path3d(source: str) -> str:
    return f"world/{source}/path"


def pose3d(source: str) -> str:
    return f"world/{source}/rocket"


def state_names(quantity: str, source: str) -> list[str]:
    """['estimate N', 'estimate E', 'estimate D'] (attitude: roll, pitch, yaw)."""
    return [f"{source} {a}" for a in STATE_AXES[quantity]]


def error_names(quantity: str, source: str) -> list[str]:
    return [f"{source} error {a}" for a in ERROR_AXES[quantity]]


def sigma3_names(quantity: str, source: str) -> list[str]:
    """Six names, one per bound (+N, -N, +E, ...): the two bounds of an axis share one name (one legend entry)."""
    return [f"{source} ±3σ {a}" for a in ERROR_AXES[quantity] for _ in (0, 1)]


def _shade(rgb, f: float) -> list[int]:
    """rgb blended towards white (f > 0) or black (f < 0) by |f|."""
    return list(_shade_t(tuple(rgb), float(f)))


@functools.lru_cache(maxsize=256)
def _shade_t(rgb: tuple, f: float) -> tuple[int, ...]:
    """`_shade` on a tuple (its results kept: a flush asks for the same few shades of every series)."""
    c = np.asarray(rgb, dtype=float)
    c = c + f * (255.0 - c) if f >= 0 else c * (1.0 + f)
    return tuple(int(round(v)) for v in np.clip(c, 0, 255))


def source_style(source: str, k: int = 3) -> tuple[list[list[int]], list[float]]:
    """(colours, widths) of the k axis series of a source."""
    f, w = SOURCE_STYLE[source]
    return [_shade(AXIS_RGB[i], f) for i in range(k)], [w] * k


def sigma3_style(k: int = 3) -> tuple[list[list[int]], list[float]]:
    """(colours, widths) of the 2k bounds (+ and - per axis)."""
    f, w = SIGMA_STYLE
    return [_shade(AXIS_RGB[i], f) for i in range(k) for _ in (0, 1)], [w] * (2 * k)


# ---------------------------------------------------------------- logging columns
def _ns(t_us: np.ndarray) -> np.ndarray:
    """Integer microseconds (n,) -> timedelta64[ns] (n,)."""
    return (np.asarray(t_us, dtype=np.int64) * 1000).astype("timedelta64[ns]")


def _style(rec: rr.RecordingStream, entity: str, names, colors=None, widths=None, styled: set | None = None) -> None:
    if styled is not None:
        if entity in styled:
            return
        styled.add(entity)
    key = (tuple(names), None if colors is None else tuple(tuple(c) for c in colors),
           None if widths is None else tuple(widths))
    batches = _STYLES.get(key)
    if batches is None:
        batches = rr.SeriesLines(names=list(names), colors=colors, widths=widths).as_component_batches()
        if len(_STYLES) < 4096:
            _STYLES[key] = batches
    rec.log(entity, batches, static=True)


#: the component batches of each series style logged (`_style`): the same few dozen styles in every recording
#: of a process, built once (the archetype's conversion costs about 0.1 ms)
_STYLES: dict[tuple, list] = {}


def send_scalars(rec: rr.RecordingStream, entity: str, t_ns: np.ndarray, v: np.ndarray, names, colors=None,
                 widths=None, styled: set | None = None) -> None:
    """Rows v (n,) or (n, k) at times t_ns (timedelta64[ns] (n,)) as one column of k series; the series style
    (names, colours, widths) is logged first unless the entity is in `styled` (the set is updated)."""
    v = np.asarray(v, dtype=np.float64)
    if v.ndim == 1:
        v = v[:, None]
    k = v.shape[1]
    _style(rec, entity, list(names)[:k], None if colors is None else list(colors)[:k],
           None if widths is None else list(widths)[:k], styled)
    cols = rr.Scalars.columns(scalars=v.ravel())
    if k > 1:
        cols = cols.partition(np.full(len(t_ns), k))
    rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, duration=t_ns)], columns=cols)


def _bounds(sig: np.ndarray) -> np.ndarray:
    """1-sigma (n, k) -> (n, 2k): +3 sigma, -3 sigma per axis."""
    s3 = 3.0 * np.asarray(sig, dtype=np.float64)
    return np.stack((s3, -s3), axis=2).reshape(len(s3), -1)


def log_source(rec: rr.RecordingStream, source: str, t_us: np.ndarray, *, p_n0_m: np.ndarray | None = None,
               v_ned_mps: np.ndarray | None = None, q_body_to_ned: np.ndarray | None = None,
               err_pos_ned_m: np.ndarray | None = None, err_vel_ned_mps: np.ndarray | None = None,
               err_att_ned_rad: np.ndarray | None = None, sig_pos_ned_m: np.ndarray | None = None,
               sig_vel_ned_mps: np.ndarray | None = None, sig_att_ned_rad: np.ndarray | None = None,
               nees: np.ndarray | None = None, pose: bool = True, styled: set | None = None) -> None:
    """Log the columns of one source (`TRUTH`, `ESTIMATE`, `PX4`) into an open recording, in its entities
    and styles. Every array has one row per time; any of them may be None (not logged).

    t_us (n,) int microseconds of simulation time; p_n0_m (n, 3) m in the launch frame n0; v_ned_mps (n, 3);
    q_body_to_ned (n, 4) Hamilton [w, x, y, z]; err_* (n, 3) truth - source, the sign of `estimator.summary`
    (position, velocity in NED; attitude as the rotation vector of the error in NED, rad); sig_* (n, 3) 1-sigma
    of those errors from the source's covariance (logged as +-3 sigma); nees (n,). pose: also log the 3-D pose (Transform3D) when
    p_n0_m and q_body_to_ned are given. The 3-D path is not logged here (`path_columns`)."""
    t_ns = _ns(t_us)
    cols, widths = source_style(source)
    if p_n0_m is not None:
        send_scalars(rec, state_path("position", source), t_ns, p_n0_m, state_names("position", source), cols, widths,
                     styled)
    if v_ned_mps is not None:
        send_scalars(rec, state_path("velocity", source), t_ns, v_ned_mps, state_names("velocity", source), cols,
                     widths, styled)
    if q_body_to_ned is not None:
        q = np.asarray(q_body_to_ned, dtype=np.float64)
        send_scalars(rec, state_path("attitude", source), t_ns, np.degrees(quat_to_euler_rows(q)),
                     state_names("attitude", source), cols, widths, styled)
        if pose and p_n0_m is not None:
            _rocket(rec, source, styled)
            rec.send_columns(pose3d(source), indexes=[rr.TimeColumn(TIMELINE, duration=t_ns)],
                             columns=rr.Transform3D.columns(translation=np.asarray(p_n0_m, dtype=np.float32),
                                                            quaternion=q[:, [1, 2, 3, 0]].astype(np.float32)))
    ecols, ewidths = cols, widths
    scols, swidths = sigma3_style()
    for quantity, err, sig, scale in (("position", err_pos_ned_m, sig_pos_ned_m, 1.0),
                                      ("velocity", err_vel_ned_mps, sig_vel_ned_mps, 1.0),
                                      ("attitude", err_att_ned_rad, sig_att_ned_rad, math.degrees(1.0))):
        if err is not None:
            send_scalars(rec, error_path(quantity, source), t_ns, np.asarray(err, dtype=np.float64) * scale,
                         error_names(quantity, source), ecols, ewidths, styled)
        if sig is not None:
            send_scalars(rec, sigma3_path(quantity, source), t_ns, _bounds(np.asarray(sig, dtype=np.float64) * scale),
                         sigma3_names(quantity, source), scols, swidths, styled)
    if nees is not None:
        send_scalars(rec, nees_path(source), t_ns, nees, [f"{source} NEES"],
                     [_shade((255, 150, 30), SOURCE_STYLE[source][0])], [1.5], styled)


def _rocket(rec: rr.RecordingStream, source: str, styled: set | None) -> None:
    """The static parts of a source's rocket: its 3 m body and a marker of constant screen size."""
    key = pose3d(source) + "/marker"
    if styled is not None:
        if key in styled:
            return
        styled.add(key)
    rgb = SOURCE_RGB[source]
    rec.log(pose3d(source) + "/body", rr.Boxes3D(half_sizes=[[1.5, 0.1, 0.1]], colors=[rgb]), static=True)
    rec.log(key, rr.Points3D([[0.0, 0.0, 0.0]], radii=[-6.0 if source == TRUTH else -4.0], colors=[rgb]), static=True)


def path_columns(rec: rr.RecordingStream, source: str, t_us: np.ndarray, p_n0_m: np.ndarray,
                 every_s: float = 1.0, rate_hz: float = 10.0) -> None:
    """The 3-D path of a whole source at once: the path so far (points at `rate_hz`, truth at 1 Hz as dots)
    at one row per `every_s` of simulation time and at the last time. t_us (n,) int us, p_n0_m (n, 3) m."""
    t_us = np.asarray(t_us, dtype=np.int64)
    if len(t_us) < 2:
        return
    p = np.asarray(p_n0_m, dtype=np.float32)
    keep, _ = _decimate(t_us, -(10**18), int(1e6 / (1.0 if source == TRUTH else rate_hz)))
    tk, pk = t_us[keep], p[keep]
    rows, _ = _decimate(tk, -(10**18), int(every_s * 1e6))
    rows = np.unique(np.append(rows, len(tk) - 1))
    rows = rows[rows >= 1]
    if not len(rows):
        return
    t_ns = _ns(tk[rows])
    if source == TRUTH:
        cols = rr.Points3D.columns(positions=np.concatenate([pk[:i + 1] for i in rows])).partition(rows + 1)
    else:
        cols = rr.LineStrips3D.columns(strips=[pk[:i + 1] for i in rows])
    rec.send_columns(path3d(source), indexes=[rr.TimeColumn(TIMELINE, duration=t_ns)], columns=cols)
    _path_style(rec, source, None)


def _path_style(rec: rr.RecordingStream, source: str, styled: set | None) -> None:
    key = path3d(source) + "#style"
    if styled is not None:
        if key in styled:
            return
        styled.add(key)
    rgb = SOURCE_RGB[source]
    if source == TRUTH:
        rec.log(path3d(source), rr.Points3D.from_fields(radii=[-2.5], colors=[rgb]), static=True)
    else:
        rec.log(path3d(source), rr.LineStrips3D.from_fields(radii=[-1.25], colors=[rgb]), static=True)


def append_source(rrd_path: str | os.PathLike, source: str, t_us: np.ndarray, **columns) -> None:
    """Add one source's columns (`log_source` keywords) and its 3-D path to a finished recording: they are
    written with the recording's own application and recording ids and merged into the file (`rerun rrd
    merge`), so its layout shows them in the views already named for that source. Raises OSError when the
    file is not a recording or the merge fails."""
    from rerun.chunk import RrdReader

    rrd_path = Path(rrd_path)
    try:
        store = RrdReader(str(rrd_path)).recordings()[0]
    except Exception as exc:  # rerun raises ValueError / OSError on an unreadable file
        raise OSError(f"{rrd_path}: not a Rerun recording ({exc})") from None
    rec = rr.RecordingStream(store.application_id, recording_id=store.recording_id)
    with tempfile.TemporaryDirectory(dir=rrd_path.parent) as td:
        part, merged = Path(td) / f"{source}.rrd", Path(td) / "merged.rrd"
        rec.save(str(part))
        log_source(rec, source, t_us, styled=set(), **columns)
        if columns.get("p_n0_m") is not None:
            path_columns(rec, source, t_us, columns["p_n0_m"])
        rec.disconnect()
        cli = _rerun_cli()
        r = subprocess.run([cli, "rrd", "merge", str(rrd_path), str(part), "-o", str(merged)], capture_output=True,
                           text=True)
        if r.returncode != 0 or not merged.is_file():
            raise OSError(f"rerun rrd merge failed: {' '.join(r.stderr.split())[-300:]}")
        os.replace(merged, rrd_path)


def _rerun_cli() -> str:
    """The rerun command-line tool of the installed rerun-sdk (falls back to `rerun` on PATH)."""
    try:
        import rerun_cli

        exe = Path(rerun_cli.__file__).parent / "rerun"
        if exe.is_file():
            return str(exe)
    except ImportError:
        pass
    return shutil.which("rerun") or "rerun"


# ---------------------------------------------------------------- the layout
def _whole() -> rrb.TimeAxis:
    inf = rrb.TimeRangeBoundary.infinite()
    return rrb.TimeAxis(view_range=rrb.TimeRange(start=inf, end=inf))


def _span(t0_s: float, t1_s: float) -> rrb.TimeAxis:
    return rrb.TimeAxis(view_range=rrb.TimeRange(start=rrb.TimeRangeBoundary.absolute(seconds=float(t0_s)),
                                                 end=rrb.TimeRangeBoundary.absolute(seconds=float(t1_s))))


def _plot(name: str, contents, axis_x: rrb.TimeAxis, y_range=None, corner: str = "LeftTop") -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(name=name, origin="/", contents=contents, axis_x=axis_x,
                              axis_y=rrb.ScalarAxis(range=y_range) if y_range else None,
                              plot_legend=rrb.PlotLegend(corner=corner))


def _state_plots(axis_x) -> list[rrb.TimeSeriesView]:
    return [_plot("position (m, launch frame N E D; D is down)", "/position/**", axis_x),
            _plot("velocity (m/s, N E D)", "/velocity/**", axis_x),
            _plot("attitude (deg, roll pitch yaw of body to NED)", "/attitude/**", axis_x)]


def _error_plots(axis_x) -> list[rrb.TimeSeriesView]:
    return [_plot("position error, truth - estimate, with ±3σ (m, N E D)", "/error/position/**", axis_x),
            _plot("velocity error with ±3σ (m/s, N E D)", "/error/velocity/**", axis_x),
            _plot("attitude error with ±3σ (deg, rotation about N E D: tilt N E, heading D)", "/error/attitude/**",
                  axis_x)]


def _ratio_plots(axis_x) -> list[rrb.TimeSeriesView]:
    lo, hi = NEES_BAND
    # the y range shows the band (a spike goes off the top; Ctrl + Alt + wheel zooms the value axis out)
    return [_plot(f"NEES (expected {NEES_DOF}, 95 % band {lo:.1f} - {hi:.1f}; y to {2 * hi:.0f})", "/nees/**",
                  axis_x, y_range=(0.0, 2.0 * hi)),
            _plot("test ratio NIS / gate (rejected above the gate at 1)", "/test_ratio/**", axis_x)]


def blueprint(phases: dict[str, tuple[float, float]] | None = None,
              eye: tuple[np.ndarray, np.ndarray] | None = None, active_tab: int | str = 0) -> rrb.Blueprint:
    """The layout: tabs "flight", "errors", "sensors", "innovations" over the whole recording, then one tab
    per phase ({name: (start s, end s) of sim_time}). eye: (camera position, look target) in n0 metres for
    the 3-D view (None: the viewer frames the scene). active_tab: the tab shown first (index or name)."""
    whole = _whole()
    spatial = dict(origin="/world", name="trajectory (launch frame; truth: white dots 1/s, estimate: orange, "
                                         "PX4: magenta)")
    if eye is not None:
        spatial["eye_controls"] = rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, position=eye[0], look_target=eye[1],
                                                    eye_up=[0.0, 0.0, -1.0])
    tabs: list = [
        rrb.Horizontal(rrb.Spatial3DView(**spatial), rrb.Vertical(*_state_plots(whole)), column_shares=[3, 2],
                       name="flight"),
        rrb.Horizontal(rrb.Vertical(*_error_plots(whole)), rrb.Vertical(*_ratio_plots(whole)), name="errors"),
        rrb.Grid(*[_plot(title, f"/{ent}", whole) for ent, (title, _) in RAW.items()], grid_columns=2,
                 name="sensors"),
        # rail and pad constraints end at lift-off: their legend on the right, off their data
        rrb.Grid(*[_plot(f"{s} innovation with ±3σ ({u})", f"/innovation/{s}/**", whole,
                         corner="RightTop" if s in ("rail_vel", "pad_pos") else "LeftTop")
                   for s, (u, _) in INNOVATION_UNITS.items()], grid_columns=2, name="innovations"),
    ]
    for name, (t0, t1) in (phases or {}).items():
        ax = _span(t0, t1)
        tabs.append(rrb.Grid(*_state_plots(ax), *_error_plots(ax), grid_columns=3, name=name))
    if isinstance(active_tab, str):
        names = ["flight", "errors", "sensors", "innovations", *(phases or {})]
        active_tab = names.index(active_tab)
    return rrb.Blueprint(rrb.Tabs(*tabs, active_tab=active_tab),
                         rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
                         rrb.TimePanel(state="collapsed", timeline=TIMELINE, play_state="following"))


def tab_names(phases: dict | None = None) -> list[str]:
    return ["flight", "errors", "sensors", "innovations", *(phases or {})]


def read_layout_property(rrd_path: str | os.PathLike) -> dict | None:
    """The "layout" property `RerunSink.close` writes ({"phases": {name: [t0 s, t1 s]}, "eye": [position,
    look target] or None}) of a recording, or None when it has none."""
    from rerun.chunk import RrdReader

    for ch in RrdReader(str(rrd_path)).stream().to_chunks():
        if ch.entity_path != "/__properties/layout":
            continue
        rb = ch.to_record_batch()
        for name in rb.schema.names:
            if name.endswith("json"):
                vals = rb.column(name).to_pylist()
                if vals and vals[-1]:
                    v = vals[-1][0] if isinstance(vals[-1], list) else vals[-1]
                    return json.loads(v)
    return None


def _phase_spans(t_first: float, t_liftoff: float, t_apogee: float, t_end: float) -> dict[str, tuple[float, float]]:
    """The phase tabs' spans (s) from the first time, lift-off, apogee and the last time."""
    out = {"lift-off": (max(t_first, t_liftoff - 2.0), min(t_end, t_liftoff + 8.0))}
    if t_apogee - t_liftoff > 1.0:
        out["ascent"] = (t_liftoff - 1.0, t_apogee)
    if t_end - t_apogee > 1.0:
        out["apogee"] = (t_apogee - 10.0, min(t_end, t_apogee + 10.0))
        out["descent"] = (t_apogee, t_end)
    return out


def framing(points: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(camera position, look target) in n0 metres that show all points (m, 3): looking at the middle of
    their box from the side of the main horizontal direction of travel, a little above, far enough for the
    whole box. None for no points."""
    p = np.asarray(points, dtype=np.float64)
    p = p[np.isfinite(p).all(axis=1)] if len(p) else p
    if not len(p):
        return None
    lo, hi = p.min(axis=0), p.max(axis=0)
    c = 0.5 * (lo + hi)
    r = max(0.5 * float(np.linalg.norm(hi - lo)), 10.0)
    far = p[int(np.argmax(np.hypot(p[:, 0], p[:, 1])))]
    h = far[:2] if np.hypot(*far[:2]) > 1.0 else np.array([1.0, 0.0])
    h = h / np.linalg.norm(h)
    side = np.array([-h[1], h[0], 0.0])  # 90 deg to the right of the direction of travel, seen from there
    d = side + np.array([-0.6 * h[0], -0.6 * h[1], -0.35])  # a little behind the pad, a little above
    d /= np.linalg.norm(d)
    return c + 2.2 * r * d, c


# ---------------------------------------------------------------- the estimator's sink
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
        """All rows buffered so far, in time order: (times int us (n,), values (n, m))."""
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
        return t, v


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
    """The estimator's recording (see the module docstring for entities and layout)."""

    #: the logged estimates' covariances are not recorded (`Estimator.feed_many` need not copy them)
    uses_covariance = False

    def __init__(self, path: str | None = None, viewer: str | None = None, app_id: str = APP_ID,
                 flush_sim_s: float = 60.0, flush_wall_s: float = 1.0, path_rate_hz: float = 10.0):
        self.rec = rr.RecordingStream(app_id)
        self.live = bool(viewer)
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
        self.styled: set[str] = set()
        self.path_est: list = []
        self.path_true: list = []
        self.last_path_est = self.last_path_true = -(10**18)
        self.last_flush_wall = time.monotonic()
        self.last_flush_t_us: int | None = None
        self._sent_paths = (0, 0)  # lengths of the 3-D paths at the last flush
        self.last_t_us = 0
        # per reference line (gate, NEES band): (time of its last row, last time of its data), us
        self.ref_t_us: dict[str, tuple] = {}
        self.closed = False
        self.n_ticks = 0
        # phase detection from the estimate, kept up to date at each flush: first time in flight, the highest
        # point so far (altitude, time), the first and last logged times (us)
        self.t_flying_us: int | None = None
        self.apogee = (-math.inf, None)
        self.t_first_us: int | None = None
        self._mag, self._baro = self._s("raw/mag"), self._s("raw/baro_pa")
        self._gyro, self._accel = self._s("raw/gyro"), self._s("raw/accel")
        self._est = self._s("est")
        self._last_raw_t_us = -(10**18)
        self.rec.log("world", rr.ViewCoordinates.FRD, static=True)
        self._north(50.0)

    def _north(self, length_m: float) -> None:
        self.rec.log("world/north", rr.Arrows3D(origins=[[0.0, 0.0, 0.0]], vectors=[[length_m, 0.0, 0.0]],
                                                colors=[AXIS_RGB[0]], labels=["N"], radii=[-1.5]), static=True)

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
        self._sent_paths = (0, 0)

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
        keep = self._add_raw(t_us, gyro, accel, mag_uT, has_mag, pressure_pa, has_baro)
        if keep.size:
            self._tick_block(int(t_us[keep[-1]]), keep.size)

    def _add_raw(self, t_us, gyro, accel, mag_uT, has_mag, pressure_pa, has_baro) -> np.ndarray:
        """The buffering of `raw_imu_block`; returns the indices of the IMU rows kept."""
        if has_mag.any():
            self._mag.add_block(t_us[has_mag], mag_uT[has_mag])
        if has_baro.any():
            self._baro.add_block(t_us[has_baro], pressure_pa[has_baro, None])
        keep, self._last_raw_t_us = _decimate(t_us, self._last_raw_t_us, 10_000)
        if keep.size:
            self._gyro.add_block(t_us[keep], gyro[keep])
            self._accel.add_block(t_us[keep], accel[keep])
        return keep

    #: `Estimator.feed_many` may hand this sink the rows of several compiled runs at once (`add_blocks`), later
    #: than the per-datagram hooks of the samples in between: every stream is put back in time order at the
    #: flush, and nothing here depends on the order of the hooks but the raw and estimate decimations, whose
    #: rows never come from both paths between two hand-overs
    order_free = True

    def add_blocks(self, raw: tuple, raw_ends: np.ndarray, est_t: np.ndarray, est_x: np.ndarray, est_ends: np.ndarray,
                   innovations: list, truth: tuple | None) -> None:
        """The rows of consecutive compiled runs at once (`Estimator.feed_many`), as `raw_imu_block`,
        `innovation_block`, `estimate_block` and `truth_block` on each run in turn would buffer them, with
        one flush check at the end: raw = the arguments of `raw_imu_block` for all runs, raw_ends (runs,)
        the end of each run's rows; est_t (k,), est_x (k, NX) the logged estimates and est_ends their ends
        per run; innovations [(sensor, t, innovation, variance, test ratio)]; truth the arguments of
        `truth_block` or None. The time of the last flush check is that of the last run with a kept raw row
        or an estimate (its last estimate if it has one), as the hooks run by run would leave it."""
        t_raw = raw[0]
        keep = self._add_raw(*raw)
        for args in innovations:
            self.innovation_block(*args)
        if truth is not None:
            self.truth_block(*truth)
        if len(est_t):
            self._est.add_block(est_t, est_x[:, :_EST_LEN].copy())
            k, self.last_path_est = _decimate(est_t, self.last_path_est, self.path_period_us)
            self.path_est.extend(est_x[k, S.XP:S.XP + 3].astype(np.float32))
        n = keep.size + len(est_t)
        if not n:
            return
        kept_ends = np.searchsorted(keep, raw_ends)
        for b in range(len(raw_ends) - 1, -1, -1):
            if est_ends[b] > (est_ends[b - 1] if b else 0):
                self._tick_block(int(est_t[est_ends[b] - 1]), n)
                return
            if kept_ends[b] > (kept_ends[b - 1] if b else 0):
                self._tick_block(int(t_raw[keep[kept_ends[b] - 1]]), n)
                return

    def initialised(self, frame, t_us) -> None:
        self.frame = frame
        self.rec.log("world/pad", rr.Points3D([[0.0, 0.0, 0.0]], radii=[-7.0], colors=[[250, 210, 40]],
                                              labels=["pad"]), static=True)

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
            # innovation and its variance in one row (split at the flush)
            self._s(f"innovation/{r.sensor}").add(r.t_us, np.concatenate((r.innovation, r.variance)))
            self._s(f"test_ratio/{r.sensor}").add(r.t_us, (r.test_ratio,))

    def innovation_block(self, sensor: str, t_us: np.ndarray, innovation: np.ndarray, variance: np.ndarray,
                         test_ratio: np.ndarray) -> None:
        """`innovations` for the records of one sensor at once (`Estimator.feed_many`): times (k,), innovations
        and their variances (k, m), test ratios (k,)."""
        if not len(t_us):
            return
        self._s(f"innovation/{sensor}").add_block(t_us, np.concatenate((innovation, variance), axis=1))
        self._s(f"test_ratio/{sensor}").add_block(t_us, test_ratio.reshape(-1, 1).copy())

    def truth(self, t_us, p_true, v_true, q_true_ned, q_est_ned, rec) -> None:
        v = v_true if v_true is not None else (math.nan,) * 3
        row = np.concatenate([p_true, v, q_true_ned,
                              rec["err_pos_ned_m"], rec["sig_pos_ned_m"], rec["err_vel_ned_mps"], rec["sig_vel_ned_mps"],
                              rec["err_att_ned_rad"], rec["sig_att_ned_rad"], [rec["nees"]]])
        self._s("truth").add(t_us, row)  # (the 3-D dots, one per second, are taken at the flush)

    def truth_block(self, t_us: np.ndarray, p_true: np.ndarray, v_true: np.ndarray, q_true_ned: np.ndarray,
                    q_est_ned: np.ndarray, rows: np.ndarray) -> None:
        """`truth` for consecutive comparisons at once (`Estimator.feed_many`): times (k,), true position and
        velocity n0 (k, 3), true and estimated attitude body to NED (k, 4), and the summary's rows
        (`estimator.summary.truth_row`, (k, TABLE_COLS): the errors, sigmas and NEES that `truth` takes from
        the record). The arrays are copied."""
        if not len(t_us):
            return
        block = np.concatenate((p_true, v_true, q_true_ned, rows[:, 2:5], rows[:, 12:15], rows[:, 5:8],
                                rows[:, 15:18], rows[:, 8:11], rows[:, 18:21], rows[:, 11:12]), axis=1)
        self._s("truth").add_block(np.array(t_us, dtype=np.int64), block)

    # ---------------------------------------------------------------- sending
    def flush(self) -> None:
        if self.closed:
            return
        self.last_flush_wall = time.monotonic()
        self.last_flush_t_us = self.last_t_us
        sent = (len(self.path_est), len(self.path_true))
        if sent == self._sent_paths and not any(self.streams.values()):
            return  # nothing new since the last flush
        rec, styled = self.rec, self.styled
        spans: dict[str, tuple[int, int]] = {}
        for name, s in self.streams.items():
            if not s:
                continue
            t, v = s.take()
            spans[name] = (int(t[0]), int(t[-1]))
            if name == "est":
                pos, vel = v[:, S.XP:S.XP + 3], v[:, S.XV:S.XV + 3]
                log_source(rec, ESTIMATE, t, p_n0_m=pos, v_ned_mps=vel, q_body_to_ned=v[:, S.XQ:S.XQ + 4],
                           styled=styled)
                self._phases(t, pos, vel)
            elif name == "truth":
                # the truth's 3-D dots: one per second, over the rows in time order (rows the batched path
                # handed over late are in place here)
                keep, self.last_path_true = _decimate(t, self.last_path_true, 1_000_000)
                self.path_true.extend(v[keep, _TR_P:_TR_P + 3].astype(np.float32))
                log_source(rec, TRUTH, t, p_n0_m=v[:, _TR_P:_TR_P + 3], v_ned_mps=v[:, _TR_V:_TR_V + 3],
                           q_body_to_ned=v[:, _TR_Q:_TR_Q + 4], styled=styled)
                # truth attitude is body-to-local-NED; near the pad that is the n0 frame (display only)
                log_source(rec, ESTIMATE, t, err_pos_ned_m=v[:, _TR_EP:_TR_EP + 3], sig_pos_ned_m=v[:, _TR_SP:_TR_SP + 3],
                           err_vel_ned_mps=v[:, _TR_EV:_TR_EV + 3], sig_vel_ned_mps=v[:, _TR_SV:_TR_SV + 3],
                           err_att_ned_rad=v[:, _TR_EA:_TR_EA + 3], sig_att_ned_rad=v[:, _TR_SA:_TR_SA + 3],
                           nees=v[:, _TR_NEES], styled=styled)
            elif name.startswith("innovation/"):
                sensor = name.split("/", 1)[1]
                unit, axes = INNOVATION_UNITS.get(sensor, ("", AXES_XYZ))
                m = v.shape[1] // 2
                axes = axes if len(axes) == m else AXES_XYZ[:m]
                colors = [_shade(AXIS_RGB[i], 0.0) for i in range(m)]
                t_ns = _ns(t)
                send_scalars(rec, name, t_ns, v[:, :m], [f"{sensor} {a}" for a in axes], colors, [1.5] * m, styled)
                scols, swidths = sigma3_style(m)
                send_scalars(rec, name + "/3sigma", t_ns, _bounds(np.sqrt(v[:, m:])),
                             [f"±3σ {a}" for a in axes for _ in (0, 1)], scols, swidths, styled)
            elif name.startswith("test_ratio/"):
                sensor = name.split("/", 1)[1]
                send_scalars(rec, name, _ns(t), v, [sensor], [SENSOR_RGB.get(sensor, REF_RGB)], [1.5], styled)
            else:
                send_scalars(rec, name, _ns(t), v, RAW[name][1], [_shade(c, 0.0) for c in AXIS_RGB], [1.5] * 3, styled)
        self._references(spans)
        tl = [rr.TimeColumn(TIMELINE, duration=_ns(np.array([self.last_t_us])))]
        if len(self.path_est) > 1:
            _path_style(rec, ESTIMATE, styled)
            rec.send_columns(path3d(ESTIMATE), indexes=tl, columns=rr.LineStrips3D.columns(strips=[np.array(self.path_est)]))
        if len(self.path_true) > 1:
            _path_style(rec, TRUTH, styled)
            rec.send_columns(path3d(TRUTH), indexes=tl,
                             columns=rr.Points3D.columns(positions=np.array(self.path_true)).partition([len(self.path_true)]))
        self._sent_paths = (len(self.path_est), len(self.path_true))
        rec.flush()

    def _references(self, spans: dict[str, tuple[int, int]], end: bool = False) -> None:
        """The constant reference lines over the span of their data (spans: {stream: (first us, last us)} of
        the rows just sent): the test-ratio gate over the test ratios, the NEES expected value and band over
        the truth comparisons. A row at the first time of the data, then one per whole second of simulation
        time, and (end: at close) one at the last time: the same rows however the flushes fell."""
        lo, hi = NEES_BAND
        refs = (("test_ratio/gate", [k for k in spans if k.startswith("test_ratio/")], ["gate (1)"], [REF_RGB],
                 np.array([1.0])),
                ("nees/expected", ["truth"] if "truth" in spans else [], [f"expected ({NEES_DOF})"], [REF_RGB],
                 np.array([float(NEES_DOF)])),
                ("nees/chi2_95", ["truth"] if "truth" in spans else [], ["95 % χ² band"] * 2, [[120, 120, 120]] * 2,
                 np.array([lo, hi])))
        for ent, sources, names, colors, value in refs:
            last, data_end = self.ref_t_us.get(ent, (None, None))
            if sources:
                t0 = min(spans[k][0] for k in sources)
                data_end = max([spans[k][1] for k in sources] + ([data_end] if data_end is not None else []))
            if data_end is None:
                continue
            rows = [] if last is not None else [t0]
            start = t0 if last is None else last
            rows += list(range((start // 1_000_000 + 1) * 1_000_000, data_end + 1, 1_000_000))
            if end and data_end > (rows[-1] if rows else start):
                rows.append(data_end)
            if rows:
                send_scalars(self.rec, ent, _ns(np.array(rows)), np.tile(value, (len(rows), 1)), names, colors,
                             [1.0] * len(names), self.styled)
                last = rows[-1]
            self.ref_t_us[ent] = (last, data_end)

    def _phases(self, t: np.ndarray, pos: np.ndarray, vel: np.ndarray) -> None:
        """Keep the lift-off time, the apogee and the first time up to date from a flush of estimates."""
        if self.t_first_us is None:
            self.t_first_us = int(t[0])
        if self.t_flying_us is None:
            fly = np.flatnonzero(np.einsum("ij,ij->i", vel, vel) > _FLYING_MPS ** 2)
            if not len(fly):
                return
            self.t_flying_us = int(t[fly[0]])
            i0 = int(fly[0])
        else:
            i0 = 0
        alt = -pos[i0:, 2]
        if len(alt):
            i = int(np.argmax(alt))
            if alt[i] > self.apogee[0]:
                self.apogee = (float(alt[i]), int(t[i0 + i]))

    def phases(self) -> dict[str, tuple[float, float]]:
        """The phase spans of the recording so far: lift-off is the first estimate faster than 5 m/s, apogee the
    highest estimate after it (`_phase_spans`; {} before a lift-off)."""
        if self.t_flying_us is None or self.t_first_us is None:
            return {}
        return _phase_spans(self.t_first_us * 1e-6, self.t_flying_us * 1e-6, self.apogee[1] * 1e-6,
                            self.last_t_us * 1e-6)

    def eye(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The 3-D camera framed on the whole trajectory so far (`framing`)."""
        pts = [np.array(p, dtype=np.float64).reshape(-1, 3) for p in (self.path_est, self.path_true) if len(p)]
        return framing(np.concatenate(pts)) if pts else None

    def close(self) -> None:
        if self.closed:
            return
        self.flush()
        self._references({}, end=True)
        pts = [np.array(p, dtype=np.float64).reshape(-1, 3) for p in (self.path_est, self.path_true) if len(p)]
        if pts:
            p = np.concatenate(pts)
            self._north(max(20.0, 0.12 * float(np.linalg.norm(np.ptp(p, axis=0)))))
        phases, eye = self.phases(), self.eye()
        self.rec.send_property("layout", rr.AnyValues(json=json.dumps(
            {"phases": phases, "eye": None if eye is None else [list(map(float, e)) for e in eye]})))
        self.rec.send_blueprint(blueprint(phases, eye), make_active=not self.live, make_default=True)
        self.closed = True
        self.rec.disconnect()
