"""`python tools/bench.py ekf [--tlog FILE] [--no-rrd] [--per-datagram] [--repeat N]`: estimator replay throughput.

`python tools/bench.py ekf --profiles [--seeds N] [--jobs J] [--only NAME,...] [--json FILE]`: accuracy and
consistency on the profile suite `configs/profiles/*.toml` (and the survey cases), N seeded real flights
each through the offline path (`rockethil.offline.run_flight`: surveyed pad and launcher drawn from the
seed, the configuration's sensor specification given), with the issue's acceptance bars (see
`bench_profiles.py`).

`python tools/bench.py ekf --nees-runs N [--jobs J] [--seed0 S] [--config FILE]`: filter consistency on
the real default flight: N seeded runs of simulator -> sensors -> MAVLink -> estimator in process
(`rockethil.offline.run_flight`, the `rockethil run` code path without sockets, surveyed pad given),
prints each run's figures, the mean NEES over the runs and its two-sided 95 % chi-square band
chi2inv(0.025, N n)/N .. chi2inv(0.975, N n)/N (n = 9 dof; reference/sensors.md "Filter consistency").

Replays a recorded flight (default: the committed tests/data/thesis_first25s.tlog.gz, 1 kHz IMU) through
`estimator.pipeline.Estimator` -- decoding, filter, Rerun logging to a temporary .rrd -- on one core, in
batches as `rockethil estimate --replay` feeds it (`Estimator.feed_many`; --per-datagram: `feed`, the live
path), and
prints the speed as a multiple of real time (target >= 50x) and the cost per IMU sample (target <= 20 us).
The datagrams are read into memory first, so file I/O is not counted; numba kernels are compiled (or loaded
from cache) before the clock starts.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

DEFAULT_TLOG = Path(__file__).resolve().parent.parent / "tests" / "data" / "thesis_first25s.tlog.gz"


def _pymavlink_reference_us() -> float:
    """Time of pymavlink's own parse of one HIL_SENSOR on this machine now (a yardstick for the load)."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import common as mavlink

    pkt = mavlink.MAVLink_hil_sensor_message(1, 0, 0, -9.8, 0, 0, 0, 0.2, 0, 0.4, 1013, 0, 0, 15, 0x3F, 0).pack(
        mavlink.MAVLink(None))
    p = mavlink.MAVLink(None)
    n = 5000
    t = time.process_time()
    for _ in range(n):
        p.parse_buffer(pkt)
    return (time.process_time() - t) / n * 1e6


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python tools/bench.py ekf")
    ap.add_argument("--tlog", default=str(DEFAULT_TLOG))
    ap.add_argument("--pad", default="38.60,33.60,930.0")
    # the default recording was made with the rail at 87 deg (the thesis configuration now stands it at 89)
    ap.add_argument("--launcher", default="87.0,0.0,0.0", help="surveyed launcher EL,AZ,ROLL deg ('' for none)")
    ap.add_argument("--no-rrd", action="store_true")
    ap.add_argument("--per-datagram", action="store_true",
                    help="feed datagram by datagram (Estimator.feed, the live UDP path) instead of in batches "
                         "(Estimator.feed_many, what `rockethil estimate --replay` does)")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--nees-runs", type=int, default=0, help="consistency mode: this many seeded real flights")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes for --nees-runs")
    ap.add_argument("--seed0", type=int, default=0, help="first seed for --nees-runs")
    ap.add_argument("--config", default=None, help="configuration for --nees-runs (default: the thesis flight)")
    if "--profiles" in argv:
        from bench_profiles import main as profiles_main

        return profiles_main([v for v in argv if v != "--profiles"])
    a = ap.parse_args(argv)
    if a.nees_runs > 0:
        return _nees_main(a)
    from estimator import tlog
    from estimator.pipeline import Estimator, EstimatorOptions

    datagrams = list(tlog.datagrams(a.tlog))
    pad = tuple(float(v) for v in a.pad.split(","))
    launcher = tuple(float(v) for v in a.launcher.split(",")) if a.launcher else None
    best = None
    for _ in range(max(1, a.repeat)):
        with tempfile.TemporaryDirectory() as td:
            sinks = []
            if not a.no_rrd:
                from estimator.rerun_log import RerunSink

                sinks.append(RerunSink(path=os.path.join(td, "bench.rrd")))
            est = Estimator(EstimatorOptions(pad=pad, launcher_deg=launcher), sinks)
            # warm-up: compile / load the numba kernels outside the timed region
            warm = Estimator(EstimatorOptions(pad=pad, launcher_deg=launcher))
            warm.feed_many(datagrams[:3000])
            w0, c0 = time.perf_counter(), time.process_time()
            if a.per_datagram:
                for d in datagrams:
                    est.feed(d)
            else:
                est.feed_many(datagrams)
            res = est.finish()
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        n_imu = res["link"]["sensor_received"]
        sim_s = n_imu * (res["link"]["nominal_step_us"] or 1000) * 1e-6
        r = {"tlog": a.tlog, "imu_samples": n_imu, "sim_s": sim_s, "wall_s": wall, "cpu_s": cpu,
             "speed_x_wall": sim_s / wall, "speed_x_cpu": sim_s / cpu, "us_per_imu_wall": wall / n_imu * 1e6,
             "us_per_imu_cpu": cpu / n_imu * 1e6, "rerun": not a.no_rrd, "position_rms_m": res["position_rms_m"]}
        if best is None or r["cpu_s"] < best["cpu_s"]:
            best = r
    best["pymavlink_parse_us_per_hil_sensor"] = _pymavlink_reference_us()
    if a.json:
        print(json.dumps(best, indent=2))
    else:
        print(f"ekf replay: {best['imu_samples']} IMU samples ({best['sim_s']:.1f} s of flight), Rerun "
              f"{'on' if best['rerun'] else 'off'}")
        print(f"  wall {best['wall_s']:.2f} s = {best['speed_x_wall']:.1f}x real time, "
              f"{best['us_per_imu_wall']:.1f} us per IMU sample")
        print(f"  cpu  {best['cpu_s']:.2f} s = {best['speed_x_cpu']:.1f}x real time, "
              f"{best['us_per_imu_cpu']:.1f} us per IMU sample (target <= 20 us, >= 50x)")
        print(f"  load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; machine reference: pymavlink parses "
              f"one HIL_SENSOR in {best['pymavlink_parse_us_per_hil_sensor']:.1f} us here (~8-10 us on an idle core)")
    return 0


# ---------------------------------------------------------------------------- consistency mode
_FIELDS = ("position_rms_m", "position_max_m", "velocity_rms_mps", "tilt_rms_deg", "heading_rms_deg", "nees_mean")


def _one_flight(job: tuple[str | None, int]) -> dict:
    """One real flight (seed) through emulator and estimator in this process; the summary figures."""
    from rockethil.config import load_config
    from rockethil.offline import run_flight

    path, seed = job
    t0 = time.perf_counter()
    summary, _ = run_flight(load_config(path), seed)
    row = {k: float(summary.get(k, float("nan"))) for k in _FIELDS + ("flight_nees_mean",)}
    row["nees_dof"] = int(summary.get("nees_dof", 9))
    row["seed"] = seed
    row["wall_s"] = time.perf_counter() - t0
    row["gps_vel_rejected"] = summary.get("sensors", {}).get("gps_vel", {}).get("rejected")
    return row


def _nees_main(a) -> int:
    import math

    import numpy as np
    from scipy.stats import chi2

    jobs = [(a.config, a.seed0 + i) for i in range(a.nees_runs)]
    if a.jobs > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(a.jobs) as ex:
            rows = [_progress(r, a.json) for r in ex.map(_one_flight, jobs)]
    else:
        rows = [_progress(_one_flight(j), a.json) for j in jobs]
    n = len(rows)
    dof = rows[0]["nees_dof"]
    lo, hi = chi2.ppf(0.025, n * dof) / n, chi2.ppf(0.975, n * dof) / n
    nees = np.array([r["nees_mean"] for r in rows])
    mean = float(np.nanmean(nees))
    flight_mean = float(np.nanmean(np.array([r["flight_nees_mean"] for r in rows])))
    agg = {k: float(np.sqrt(np.nanmean(np.array([r[k] for r in rows]) ** 2))) for k in _FIELDS if k != "nees_mean"}
    res = {"runs": n, "nees_dof": dof, "nees_mean": mean, "band_95": [lo, hi], "consistent": bool(lo <= mean <= hi),
           "flight_nees_mean": flight_mean,
           "rms_over_runs": agg, "per_run": rows}
    if a.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"NEES over {n} real flights ({dof} dof): mean {mean:.2f}, 95 % band [{lo:.2f}, {hi:.2f}]: "
          f"{'inside' if lo <= mean <= hi else 'OUTSIDE'}; after lift-off only: mean {flight_mean:.2f} "
          f"({'inside' if lo <= flight_mean <= hi else 'OUTSIDE'})")
    print("RMS over runs: " + ", ".join(f"{k} {v:.3f}" for k, v in agg.items()))
    return 0 if not math.isnan(mean) else 1


def _progress(r: dict, quiet: bool) -> dict:
    """Print one run's figures as it completes (unless --json); returns the row."""
    if not quiet:
        print(f"  seed {r['seed']:3d}: pos {r['position_rms_m']:.3f}/{r['position_max_m']:.3f} m, vel "
              f"{r['velocity_rms_mps']:.3f} m/s, tilt {r['tilt_rms_deg']:.3f} deg, heading "
              f"{r['heading_rms_deg']:.3f} deg, NEES {r['nees_mean']:.2f}, GPS vel rejected {r['gps_vel_rejected']} ({r['wall_s']:.0f} s)", flush=True)
    return r
