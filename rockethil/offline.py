"""One whole flight in one process, without sockets: simulator -> sensors -> link -> estimator.

The stream is the one `rockethil run` sends: without an autopilot in the loop the flight is open loop,
so `emulator.link.bulk.BulkEmulator` makes it in bulk (the simulator in chunks of ticks, the sensors in
batch, the MAVLink frames column-wise), byte for byte the datagrams the per-tick emulator
(`emulator.link.emulator.Emulator` with the in-process transport; ``run_flight(..., per_tick=True)``)
sends, in the same order; the estimator's decoder, filter and summary are the ones `rockethil estimate`
runs, fed the datagrams in batches (`Estimator.feed_many`). No pacing: as fast as the CPU goes.

`run_dispersed` is the Monte Carlo task a dask worker executes: it rebuilds run `index`'s
configuration from (nominal data, base seed, index) alone, so any worker reproduces any run.
"""

from __future__ import annotations

import math
import os
import socket
import time
import traceback
from pathlib import Path
from typing import Any

from rockethil.config import RawConfig


# ---------------------------------------------------------------------------- adapters to the pieces
Site = tuple[float, float, float]


def launch_site(raw: RawConfig) -> tuple[Site, Site | None]:
    """The configured launch pad (geodetic latitude deg, longitude deg, ellipsoidal height m) and launcher
    (rail elevation deg, azimuth deg, roll deg; None for a free-flight start): what the estimator is given
    as surveyed."""
    from sim.config import load_sim_config

    cfg = load_sim_config(raw)
    launch = cfg.launch
    pad = (float(launch.lat_deg), float(launch.lon_deg), float(launch.alt_m))
    if launch.free_flight:
        return pad, None
    launcher = (float(launch.elevation_deg), float(launch.azimuth_deg), float(launch.roll_deg))
    return nav_point_on_rail(raw, cfg, pad, launcher), launcher


def nav_point_on_rail(raw: RawConfig, cfg, pad: Site, launcher: Site) -> Site:
    """The surveyed pad as the estimator takes it: the position of its navigation point, the primary IMU,
    at rest on the rail. The simulator's launch point is the centre of mass at ignition; the IMU sits at
    r = [x_cg - x_imu, y, z] from it (body FRD, positions aft of the nose), so p_imu = p_cg + C r with C the
    launcher's attitude (ZYX: azimuth, elevation, roll)."""
    from emulator.sensors.config import load_sensor_config

    imus = sorted(load_sensor_config(raw).imu, key=lambda c: c.instance)
    if not imus:
        return pad
    v = cfg.vehicle
    m_p = v.mass_initial_kg - v.mass_final_kg
    x_p = cfg.motor.propellant_cg_from_nose_m if cfg.motor.kind != "none" else v.cg_final_from_nose_m
    x_cg = (v.mass_final_kg * v.cg_final_from_nose_m + m_p * x_p) / v.mass_initial_kg  # sim.kernel.mass_properties
    x, y, z = imus[0].position_m
    r = (x_cg - x, y, z)
    el, az, roll = (math.radians(a) for a in launcher)
    ce, se, ca, sa, cr, sr = math.cos(el), math.sin(el), math.cos(az), math.sin(az), math.cos(roll), math.sin(roll)
    c = ((ca * ce, ca * se * sr - sa * cr, ca * se * cr + sa * sr),
         (sa * ce, sa * se * sr + ca * cr, sa * se * cr - ca * sr),
         (-se, ce * sr, ce * cr))
    d = [sum(c[i][k] * r[k] for k in range(3)) for i in range(3)]
    lat = math.radians(pad[0])
    from earthmodel.geodesy import WGS84_A_M, WGS84_E2, radii_of_curvature

    n_m, m_m = radii_of_curvature.py_func(WGS84_A_M, WGS84_E2, math.sin(lat))
    return (pad[0] + math.degrees(d[0] / (m_m + pad[2])),
            pad[1] + math.degrees(d[1] / ((n_m + pad[2]) * math.cos(lat))), pad[2] - d[2])


def make_estimator(raw: RawConfig, pad: Site | None, launcher: Site | None = None, *,
                   pad_sigma_ned_m: Site | None = None, launcher_sigma_deg: Site | None = None):
    """The estimator pipeline as `rockethil estimate` builds it, without output sinks (no Rerun, no CSV).

    `pad`: the surveyed launch pad (lat deg, lon deg, ellipsoidal alt m) and `launcher` the surveyed
    launcher attitude (elevation, azimuth, roll deg), with their survey 1-sigmas (NED m; deg), as
    `rockethil run` passes them. The sensor specification comes from the configuration's `[sensors]`
    table, as `rockethil estimate --config` reads it. Options this build's estimator does not have are
    not passed.
    """
    import dataclasses

    from estimator.pipeline import Estimator, EstimatorOptions

    have = {f.name for f in dataclasses.fields(EstimatorOptions)}
    kw: dict[str, Any] = {"pad": pad, "launcher_deg": launcher}
    if launcher is not None and "rail_length_m" in {f.name for f in dataclasses.fields(EstimatorOptions().rail)}:
        from sim.config import load_sim_config

        # the launcher's length, as its elevation and azimuth: the rail guides the vehicle along it
        kw["rail"] = dataclasses.replace(EstimatorOptions().rail, rail_length_m=float(load_sim_config(raw).launch.rail_length_m))
    if "pad_sigma_ned_m" in have and pad is not None:
        kw["pad_sigma_ned_m"] = pad_sigma_ned_m
    if "launcher_sigma_deg" in have and launcher is not None:
        kw["launcher_sigma_deg"] = launcher_sigma_deg
    if "sensor_spec" in have:
        from emulator.sensors.config import load_sensor_config

        kw["sensor_spec"] = load_sensor_config(raw)  # what `estimator.spec.load_sensor_spec` reads from a file
        if "sensor_spec_source" in have:
            kw["sensor_spec_source"] = f"configuration {raw.path if raw.path else '(built-in thesis)'}"
    return Estimator(EstimatorOptions(**kw))


def make_emulator(raw: RawConfig, seed: int, sink, truth_sink=None):
    """The emulator, unpaced, with the in-process transport delivering each datagram (bytes) to `sink`."""
    from emulator.link.emulator import Emulator
    from emulator.link.transport import CallbackTransport

    return Emulator(raw, seed=seed, transport=CallbackTransport(sink), speed=None, lockstep=False,
                    truth_sink=truth_sink)


class TruthFigures:
    """Flight figures accumulated tick by tick from the emulator's `truth_sink` (`sim.truth.Truth`).

    Heights are above the launch point (-down of the launch-point NED frame). The impact point
    (``impact_*``: NED north/east in m from the pad, geodetic position, time) is the first tick on
    the ground, present only when the flight landed (``landed`` = 1); ``end_*`` is the last tick
    simulated either way (a flight cut short by `simulation.t_end_s`).

    With `accel_limit_mps2` (a receiver's dynamic-model limit) the intervals in which the kinematic
    acceleration |C f + g| exceeds it are kept in `over_limit` (run time s, start and end), each end
    extended by `reacquisition_s`: where that receiver has no fix.
    """

    def __init__(self, accel_limit_mps2: float = math.inf, reacquisition_s: float = 0.0):
        self.limit2 = accel_limit_mps2 ** 2 if math.isfinite(accel_limit_mps2) else math.inf
        self.reacq_s = float(reacquisition_s)
        self.over_limit: list[list[float]] = []
        self.f2_max = 0.0
        self.h_max = -math.inf
        self.t_apogee = math.nan
        self.v2_max = 0.0
        self.mach_max = 0.0
        self.last = None
        self.at_impact = None
        self.phase_impact = None

    def __call__(self, truth) -> None:
        ned = truth.ned_m
        h = -float(ned[2])
        if h > self.h_max:
            self.h_max = h
            self.t_apogee = truth.t_us * 1e-6
        v = truth.v_ned_mps
        v2 = float(v[0]) ** 2 + float(v[1]) ** 2 + float(v[2]) ** 2
        if v2 > self.v2_max:
            self.v2_max = v2
        if truth.mach > self.mach_max:
            self.mach_max = float(truth.mach)
        f0, f1, f2 = truth.f_body_mps2.tolist()
        if f0 * f0 + f1 * f1 + f2 * f2 > self.f2_max:
            self.f2_max = f0 * f0 + f1 * f1 + f2 * f2
        if self.limit2 != math.inf:
            w, x, y, z = truth.q_body_to_ned.tolist()
            g0, g1, g2 = truth.g_ned_mps2.tolist()
            a0 = (w * w + x * x - y * y - z * z) * f0 + 2.0 * (x * y - w * z) * f1 + 2.0 * (x * z + w * y) * f2 + g0
            a1 = 2.0 * (x * y + w * z) * f0 + (w * w - x * x + y * y - z * z) * f1 + 2.0 * (y * z - w * x) * f2 + g1
            a2 = 2.0 * (x * z - w * y) * f0 + 2.0 * (y * z + w * x) * f1 + (w * w - x * x - y * y + z * z) * f2 + g2
            if a0 * a0 + a1 * a1 + a2 * a2 > self.limit2:
                t = truth.t_us * 1e-6
                if self.over_limit and t <= self.over_limit[-1][1]:
                    self.over_limit[-1][1] = t + self.reacq_s
                else:
                    self.over_limit.append([t, t + self.reacq_s])
        self.last = truth
        if self.at_impact is None and int(truth.phase) == 5:  # FlightPhase.LANDED
            self.at_impact = truth

    def update(self, traj) -> None:
        """`__call__` on every row of `traj` (a `sim.truth.Trajectory`, rows in time order), in columns:
        the same figures bit for bit (the same IEEE operations in the same order; the squares that
        `__call__` takes with ``**`` are taken so again for the rows that can hold the maximum)."""
        import numpy as np

        n = len(traj.t_us)
        if n == 0:
            return
        t_us = np.asarray(traj.t_us)
        h = -np.asarray(traj.ned_m)[:, 2]
        hh = np.where(np.isnan(h), -math.inf, h)
        i = int(np.argmax(hh))  # the first of the highest (strict > in __call__)
        if hh[i] > self.h_max:
            self.h_max = float(h[i])
            self.t_apogee = int(t_us[i]) * 1e-6
        v = np.asarray(traj.v_ned_mps)
        self.v2_max = self._max_square_sum(v, self.v2_max)
        mach = np.asarray(traj.mach)
        m = float(np.max(np.where(np.isnan(mach), -math.inf, mach)))
        if m > self.mach_max:
            self.mach_max = m
        f = np.asarray(traj.f_body_mps2)
        f0, f1, f2 = f[:, 0], f[:, 1], f[:, 2]
        f2n = f0 * f0 + f1 * f1 + f2 * f2
        k = int(np.argmax(np.where(np.isnan(f2n), -math.inf, f2n)))
        if f2n[k] > self.f2_max:
            self.f2_max = float(f2n[k])
        if self.limit2 != math.inf:
            q = np.asarray(traj.q_body_to_ned)
            w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
            g = np.asarray(traj.g_ned_mps2)
            g0, g1, g2 = g[:, 0], g[:, 1], g[:, 2]
            a0 = (w * w + x * x - y * y - z * z) * f0 + 2.0 * (x * y - w * z) * f1 + 2.0 * (x * z + w * y) * f2 + g0
            a1 = 2.0 * (x * y + w * z) * f0 + (w * w - x * x + y * y - z * z) * f1 + 2.0 * (y * z - w * x) * f2 + g1
            a2 = 2.0 * (x * z - w * y) * f0 + 2.0 * (y * z + w * x) * f1 + (w * w - x * x - y * y + z * z) * f2 + g2
            over = np.flatnonzero(a0 * a0 + a1 * a1 + a2 * a2 > self.limit2)
            for t in t_us[over].tolist():
                t = t * 1e-6
                if self.over_limit and t <= self.over_limit[-1][1]:
                    self.over_limit[-1][1] = t + self.reacq_s
                else:
                    self.over_limit.append([t, t + self.reacq_s])
        self.last = traj.row(n - 1)
        if self.at_impact is None:
            landed = np.flatnonzero(np.asarray(traj.phase) == 5)  # FlightPhase.LANDED
            if landed.size:
                self.at_impact = traj.row(int(landed[0]))

    @staticmethod
    def _max_square_sum(v, current: float) -> float:
        """max(current, max of float(v0) ** 2 + float(v1) ** 2 + float(v2) ** 2 over the rows), with
        Python's ``**`` (libm pow) on the rows within a few ulp of the column-wise maximum."""
        import numpy as np

        s = v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2]
        s = np.where(np.isnan(s), -math.inf, s)
        top = float(np.max(s))
        if top < current * (1.0 - 1e-12):
            return current
        near = np.flatnonzero(s >= top * (1.0 - 1e-12))
        for a, b, c in v[near].tolist():
            x = a ** 2 + b ** 2 + c ** 2
            if x > current:
                current = x
        return current

    def result(self, events=()) -> dict[str, float]:
        out = {
            "apogee_m": self.h_max,
            "apogee_t_s": self.t_apogee,
            "max_speed_mps": math.sqrt(self.v2_max),
            "max_mach": self.mach_max,
            "max_specific_force_g": math.sqrt(self.f2_max) / 9.80665,
        }
        if self.limit2 != math.inf:
            out["gps_accel_loss_s"] = float(sum(b - a for a, b in self.over_limit))
        end = self.last
        if end is not None:
            out.update({
                "end_n_m": float(end.ned_m[0]),
                "end_e_m": float(end.ned_m[1]),
                "end_alt_m": -float(end.ned_m[2]),
                "flight_time_s": end.t_us * 1e-6,
            })
        imp = self.at_impact
        if imp is not None:
            out.update({
                "impact_n_m": float(imp.ned_m[0]),
                "impact_e_m": float(imp.ned_m[1]),
                "impact_range_m": float(math.hypot(imp.ned_m[0], imp.ned_m[1])),
                "impact_t_s": imp.t_us * 1e-6,
                "impact_lat_deg": math.degrees(imp.lat_rad),
                "impact_lon_deg": math.degrees(imp.lon_rad),
            })
        out["landed"] = 1.0 if self.at_impact is not None else 0.0
        for e in events:
            name = getattr(e, "name", None)
            if name in ("rail_exit", "burnout", "apogee", "impact") and f"{name}_event_t_s" not in out:
                out[f"{name}_event_t_s"] = float(e.t_s)
        return out


#: estimator summary keys copied into a run's row (numbers only)
SUMMARY_KEYS = ("position_rms_m", "position_max_m", "velocity_rms_mps", "tilt_rms_deg", "heading_rms_deg",
                "nees_mean", "nees_dof", "position_n_rms_m", "position_e_rms_m", "position_d_rms_m",
                "velocity_max_mps", "tilt_max_deg", "heading_max_deg", "flight_position_rms_m",
                "flight_position_max_m", "flight_nees_mean", "samples",
                *(f"outside3_{q}_{ax}" for q in ("pos", "vel", "att") for ax in "ned"), "outside3_max",
                "outside3_gpsloss_max")


def run_flight(raw: RawConfig, seed: int, surveyed=None, *, per_tick: bool = False) -> tuple[dict[str, Any], dict[str, float]]:
    """Fly `raw` once through emulator and estimator in this process.

    The estimator is given the surveyed pad and launcher of run seed `seed` (`rockethil.survey`; or
    `surveyed`, a `Surveyed`, when given). The link's datagrams come from `emulator.link.bulk.BulkEmulator`
    (the open-loop flight in bulk: byte for byte the datagrams of the per-tick `Emulator`, which
    `per_tick` selects instead). Returns (estimator summary with ``datagrams``/``bytes`` counts, the
    ``survey`` block (`Surveyed.as_dict`) and the consistency figures of `consistency_figures` added;
    truth figures of `TruthFigures`).
    """
    from rockethil.survey import surveyed_site

    site = surveyed if surveyed is not None else surveyed_site(raw, seed)
    est = make_estimator(raw, site.pad, site.launcher, pad_sigma_ned_m=site.pad_sigma_ned_m,
                         launcher_sigma_deg=site.launcher_sigma_deg)
    counts = {"datagrams": 0, "bytes": 0}

    from emulator.sensors.config import load_sensor_config

    gps = load_sensor_config(raw).gps
    figures = TruthFigures(gps[0].max_accel_mps2, gps[0].reacquisition_s) if gps else TruthFigures()
    if per_tick:
        pending: list[bytes] = []  # the estimator takes the stream in batches (Estimator.feed_many)

        def sink(datagram: bytes) -> None:
            counts["datagrams"] += 1
            counts["bytes"] += len(datagram)
            pending.append(datagram)
            if len(pending) >= 2000:
                est.feed_many(pending)
                pending.clear()

        emu = make_emulator(raw, seed, sink, truth_sink=figures)
        emu.run()
        est.feed_many(pending)
        events = getattr(emu.sim, "events", ())
    else:
        from emulator.link.bulk import BulkEmulator

        bulk = BulkEmulator(raw, seed=seed)
        for datagrams, rows in bulk.chunks():
            figures.update(rows)
            est.feed_many(datagrams)
        counts["datagrams"] = bulk.datagrams_sent
        counts["bytes"] = bulk.bytes_sent
        events = bulk.events
    summary = dict(est.finish() or {})
    summary.update(counts)
    summary["survey"] = site.as_dict()
    table = est.summary.table()
    summary.update(consistency_figures(table))
    if figures.over_limit and len(table):  # the same figures inside the receiver's high-g fix loss
        import numpy as np

        inside = np.zeros(len(table), dtype=bool)
        for a, b in figures.over_limit:
            inside |= (table[:, 0] >= a) & (table[:, 0] <= b)
        summary.update({k.replace("outside3_", "outside3_gpsloss_"): v
                        for k, v in consistency_figures(table[inside]).items()})
    return summary, figures.result(events)


#: axes of the consistency figures: (name, error column, sigma column) of `SummaryAccumulator.table`
_AXES = tuple((f"{q}_{ax}", e0 + k, s0 + k) for q, e0, s0 in (("pos", 2, 12), ("vel", 5, 15), ("att", 8, 18))
              for k, ax in enumerate("ned"))


def consistency_figures(table) -> dict[str, float]:
    """Share of truth comparisons whose error lies outside +-3 sigma of the filter's covariance, per
    local NED axis of position, velocity and attitude (``outside3_pos_n`` ...), and the worst of them
    (``outside3_max``), over the whole run; ``outside3_samples`` counts the comparisons (those with a
    finite error and sigma). A consistent Gaussian filter has 0.27 % per axis."""
    import numpy as np

    a = np.asarray(table, dtype=float)
    out: dict[str, float] = {}
    if a.ndim != 2 or a.shape[0] == 0 or a.shape[1] < 21:
        return out
    worst = 0.0
    n_min = a.shape[0]
    for name, ei, si in _AXES:
        e, s = a[:, ei], a[:, si]
        ok = np.isfinite(e) & np.isfinite(s)
        n_min = min(n_min, int(ok.sum()))
        share = float(np.mean(np.abs(e[ok]) > 3.0 * s[ok])) if ok.any() else float("nan")
        out[f"outside3_{name}"] = share
        if share == share:
            worst = max(worst, share)
    out["outside3_max"] = worst
    out["outside3_samples"] = float(n_min)
    return out


def _flat_numbers(summary: dict[str, Any]) -> dict[str, float]:
    out = {}
    for k in SUMMARY_KEYS:
        v = summary.get(k)
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            out[k] = float(v)
    return out


def run_dispersed(data: dict[str, Any], directory: str, base_seed: int, index: int) -> dict[str, Any]:
    """Monte Carlo task: run `index` of the study on configuration `data` (with its `[montecarlo]`).

    Always returns a row (dict); an exception becomes ``status = "error"`` with its text, so one
    failed run never stops a study.
    """
    from rockethil import dispersion

    t0 = time.perf_counter()
    c0 = time.process_time()
    row: dict[str, Any] = {"run": int(index), "worker": f"{socket.gethostname()}:{os.getpid()}"}
    try:
        from rockethil.survey import surveyed_site

        row["seed"] = dispersion.run_seed(base_seed, index)
        nominal = RawConfig(data=data, path=None, directory=Path(directory))
        mc = dispersion.load_montecarlo_config(nominal)
        values = dispersion.sample_run(mc.dispersions, base_seed, index)
        row.update(dispersion.flat_inputs(mc.dispersions, values))
        raw = RawConfig(data=dispersion.apply_values(data, mc.dispersions, values), path=None, directory=Path(directory))
        site = surveyed_site(raw, row["seed"])  # about the dispersed launch site and rail
        row.update(site.record())
        summary, figures = run_flight(raw, row["seed"], surveyed=site)
        row.update(figures)
        row.update(_flat_numbers(summary))
        row["status"] = "ok"
    except Exception as exc:  # noqa: BLE001 - a failed run is a result, not a crash
        row["status"] = "error"
        tb = traceback.extract_tb(exc.__traceback__)
        where = f" at {Path(tb[-1].filename).name}:{tb[-1].lineno}" if tb else ""
        row["error"] = f"{type(exc).__name__}: {exc}{where}".replace("\n", " ")[:500]
    row["wall_s"] = time.perf_counter() - t0
    row["cpu_s"] = time.process_time() - c0
    return row
