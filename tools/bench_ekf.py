"""`python tools/bench.py ekf [--tlog FILE | --flight] [--no-rrd] [--per-datagram] [--repeat N] [--profile N]`:
estimator replay throughput.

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

Replays a recorded flight (default: the committed tests/data/thesis_first25s.tlog.gz, 1 kHz IMU; --flight:
the whole flight of --config (default: the thesis flight), launch to impact, streamed by the emulator in
process first, seed --seed0, with that seed's surveyed pad and launcher and the configuration's sensor
specification, as `rockethil run`'s offline path gives them) through
`estimator.pipeline.Estimator` -- decoding, filter, Rerun logging to a temporary .rrd -- on one core, in
batches as `rockethil estimate --replay` feeds it (`Estimator.feed_many`; --per-datagram: `feed`, the live
path), and prints the speed as a multiple of real time (target >= 200x) and the cost per IMU sample (target
<= 5 us), CPU time of the whole process (Rerun's writer threads included), the best of --repeat runs (3).
The datagrams are read into memory first, so file I/O is not counted; one untimed replay of the same
datagrams with the same sinks before the clock starts loads every numba kernel and Rerun's lazily imported
code (what a first replay in a fresh process pays once, about a second with a warm cache).
`--profile N` profiles one replay after the warm-up (cProfile, the N functions with the most own time) and
splits its CPU into the main thread and Rerun's threads.
`--fingerprint FILE` writes digests of what the replay produced (summary, per-truth-sample table, logged
states, the recording's rows) and `--against FILE` compares with such a file: the check that a change of the
pipeline leaves its results the same to the last bit.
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
    ap.add_argument("--flight", action="store_true",
                    help="replay the whole flight of --config (emulated in process first, seed --seed0)")
    ap.add_argument("--pad", default="38.60,33.60,930.0")
    # the committed recording's rail stands at 87 deg (the thesis configuration's at 89)
    ap.add_argument("--launcher", default="87.0,0.0,0.0", help="surveyed launcher EL,AZ,ROLL deg ('' for none)")
    ap.add_argument("--no-rrd", action="store_true")
    ap.add_argument("--per-datagram", action="store_true",
                    help="feed datagram by datagram (Estimator.feed, the live UDP path) instead of in batches "
                         "(Estimator.feed_many, what `rockethil estimate --replay` does)")
    ap.add_argument("--repeat", type=int, default=3, help="timed runs; the best is reported")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--fingerprint", default=None, help="write the digests of the replay's results to FILE")
    ap.add_argument("--against", default=None, help="compare the digests of the replay's results with FILE")
    ap.add_argument("--profile", type=int, default=0, metavar="N",
                    help="after the warm-up, profile one replay (cProfile) and print its N costliest functions "
                         "by own time, and the CPU of the main thread against the whole process")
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

    if a.flight:
        datagrams, opts = _emulated_flight(a.config, a.seed0)
    else:
        datagrams = list(tlog.datagrams(a.tlog))
        opts = {"pad": tuple(float(v) for v in a.pad.split(",")),
                "launcher_deg": tuple(float(v) for v in a.launcher.split(",")) if a.launcher else None}

    def sinks_in(td: str) -> list:
        if a.no_rrd:
            return []
        from estimator.rerun_log import RerunSink

        return [RerunSink(path=os.path.join(td, "bench.rrd"))]

    if a.fingerprint or a.against:
        return _fingerprint_main(a, datagrams, EstimatorOptions(**opts))
    with tempfile.TemporaryDirectory() as td:  # warm-up: kernels and lazy imports, outside the timed region
        warm = Estimator(EstimatorOptions(**opts), sinks_in(td))
        if a.per_datagram:
            for d in datagrams:
                warm.feed(d)
        else:
            warm.feed_many(datagrams)
        warm.finish()
    if a.profile > 0:
        return _profile_main(a, datagrams, EstimatorOptions(**opts), sinks_in)
    best = None
    runs = []
    for _ in range(max(1, a.repeat)):
        with tempfile.TemporaryDirectory() as td:
            est = Estimator(EstimatorOptions(**opts), sinks_in(td))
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
        r = {"tlog": "whole flight, emulated" if a.flight else a.tlog, "imu_samples": n_imu, "sim_s": sim_s, "wall_s": wall, "cpu_s": cpu,
             "speed_x_wall": sim_s / wall, "speed_x_cpu": sim_s / cpu, "us_per_imu_wall": wall / n_imu * 1e6,
             "us_per_imu_cpu": cpu / n_imu * 1e6, "rerun": not a.no_rrd, "position_rms_m": res["position_rms_m"]}
        runs.append(r["us_per_imu_cpu"])
        if best is None or r["cpu_s"] < best["cpu_s"]:
            best = r
    best["runs_us_per_imu_cpu"] = runs
    best["load_average"] = os.getloadavg()[0]
    best["pymavlink_parse_us_per_hil_sensor"] = _pymavlink_reference_us()
    if a.json:
        print(json.dumps(best, indent=2))
    else:
        print(f"ekf replay: {best['imu_samples']} IMU samples ({best['sim_s']:.1f} s of flight), Rerun "
              f"{'on' if best['rerun'] else 'off'}")
        print(f"  wall {best['wall_s']:.2f} s = {best['speed_x_wall']:.1f}x real time, "
              f"{best['us_per_imu_wall']:.1f} us per IMU sample")
        print(f"  cpu  {best['cpu_s']:.2f} s = {best['speed_x_cpu']:.1f}x real time, "
              f"{best['us_per_imu_cpu']:.1f} us per IMU sample (target <= 5 us, >= 200x; best of "
              f"{len(runs)}: {', '.join(f'{v:.1f}' for v in runs)} us)")
        print(f"  load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; machine reference: pymavlink parses "
              f"one HIL_SENSOR in {best['pymavlink_parse_us_per_hil_sensor']:.1f} us here (~8-10 us on an idle core)")
    return 0


def _emulated_flight(config: str | None, seed: int) -> tuple[list[bytes], dict]:
    """The datagrams of one whole flight of `config` streamed by the emulator in process (seed `seed`), and
    the estimator options `rockethil run`'s offline path gives (surveyed pad and launcher of the seed, the
    configuration's sensor specification)."""
    from emulator.sensors.config import load_sensor_config
    from rockethil.config import load_config
    from rockethil.offline import make_emulator
    from rockethil.survey import surveyed_site

    raw = load_config(config)
    site = surveyed_site(raw, seed)
    datagrams: list[bytes] = []
    make_emulator(raw, seed, datagrams.append).run()
    return datagrams, dict(pad=site.pad, launcher_deg=site.launcher, pad_sigma_ned_m=site.pad_sigma_ned_m,
                           launcher_sigma_deg=site.launcher_sigma_deg, sensor_spec=load_sensor_config(raw),
                           sensor_spec_source=f"configuration {config or '(built-in thesis)'}")


# ---------------------------------------------------------------------------- results fingerprint
def fingerprint(est, summary: dict, rrd_path: str | None, states: list) -> dict:
    """Digests (SHA-256, 16 hex digits) of what one replay produced: the summary (JSON), the per-truth-sample
    table, the logged states and covariances (`states`: the bytes a `_StateLog` sink kept), the final state
    and covariance, and per entity of the recording its rows (time, values; a 3-D path only its last row,
    the whole path, as the path is re-sent at each flush and the flushes follow the wall clock)."""
    import hashlib

    def h(b: bytes) -> str:
        return hashlib.sha256(b).hexdigest()[:16]

    out = {"summary": h(json.dumps(summary, sort_keys=True, default=str).encode()),
           "table": h(est.summary.table().tobytes()), "states": h(b"".join(states)),
           "x": h(est.filt.x.tobytes()), "P": h(est.filt.P.tobytes()), "logged_states": len(states) // 2,
           "position_rms_m": repr(summary["position_rms_m"])}
    if rrd_path:
        from rerun.chunk import RrdReader

        rows: dict[str, list] = {}
        for ch in RrdReader(rrd_path).stream().filter(is_static=False).to_chunks():
            rb = ch.to_record_batch()
            t = rb.column("sim_time").cast("int64").to_pylist()
            cols = [n for n in rb.schema.names if not n.startswith("sim_time") and not n.startswith("rerun.")]
            vals = [rb.column(c).to_pylist() for c in cols]
            rows.setdefault(ch.entity_path, []).extend(
                (ti, json.dumps([v[i] for v in vals], default=str)) for i, ti in enumerate(t))
        out["recording"] = {k: h(json.dumps(sorted(v)[-1:] if k.endswith("/path") else sorted(v)).encode())
                            for k, v in sorted(rows.items())}
    return out


def _state_log():
    """A sink that keeps the bytes of every logged state (with its time) and covariance, in order."""
    from estimator.outputs import Sink

    class StateLog(Sink):
        def __init__(self):
            self.rows: list[bytes] = []

        def estimate(self, t_us, x, P) -> None:
            self.rows += [int(t_us).to_bytes(8, "little") + x.tobytes(), P.tobytes()]

    return StateLog()


def _profile_main(a, datagrams: list, options, sinks_in) -> int:
    """`--profile N`: one replay under cProfile (its figures are slower than the bench's: the profiler
    costs about a microsecond per Python call), the N functions with the most own time; then one replay
    without the profiler, its CPU split into the main thread (Python, the compiled loops, rerun-sdk's calls)
    and the rest of the process (rerun's encoding and writer threads), for the feeding and for `finish`."""
    import cProfile
    import io
    import pstats

    from estimator.pipeline import Estimator

    def replay(est):
        if a.per_datagram:
            for d in datagrams:
                est.feed(d)
        else:
            est.feed_many(datagrams)

    with tempfile.TemporaryDirectory() as td:
        est = Estimator(options, sinks_in(td))
        prof = cProfile.Profile()
        prof.enable()
        replay(est)
        est.finish()
        prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(a.profile)
    print(out.getvalue().rstrip())
    with tempfile.TemporaryDirectory() as td:
        est = Estimator(options, sinks_in(td))
        p0, t0 = time.process_time(), time.thread_time()
        replay(est)
        p1, t1 = time.process_time(), time.thread_time()
        est.finish()
        p2, t2 = time.process_time(), time.thread_time()
    print(f"without the profiler: feeding {1e3 * (p1 - p0):.1f} ms CPU ({1e3 * (t1 - t0):.1f} ms main thread), "
          f"finish {1e3 * (p2 - p1):.1f} ms ({1e3 * (t2 - t1):.1f} ms main thread)")
    return 0


def _fingerprint_main(a, datagrams: list, options) -> int:
    from estimator.pipeline import Estimator
    from estimator.rerun_log import RerunSink

    with tempfile.TemporaryDirectory() as td:
        path = None if a.no_rrd else os.path.join(td, "fp.rrd")
        log = _state_log()
        est = Estimator(options, ([] if path is None else [RerunSink(path)]) + [log])
        if a.per_datagram:
            for d in datagrams:
                est.feed(d)
        else:
            est.feed_many(datagrams)
        fp = fingerprint(est, est.finish(), path, log.rows)
    if a.fingerprint:
        Path(a.fingerprint).write_text(json.dumps(fp, indent=1) + "\n")
    if a.against:
        ref = json.loads(Path(a.against).read_text())
        diff = [k for k in sorted(set(ref) | set(fp)) if k != "recording" and ref.get(k) != fp.get(k)]
        rec_a, rec_b = ref.get("recording", {}), fp.get("recording", {})
        diff += [f"recording {k}" for k in sorted(set(rec_a) | set(rec_b)) if rec_a.get(k) != rec_b.get(k)]
        print("the same results" if not diff else "DIFFERENT: " + ", ".join(diff))
        return 0 if not diff else 1
    print(json.dumps(fp, indent=1))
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
