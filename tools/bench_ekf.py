"""`python tools/bench.py ekf [--tlog FILE] [--no-rrd] [--repeat N]`: estimator replay throughput.

Replays a recorded flight (default: the committed tests/data/thesis_first25s.tlog.gz, 1 kHz IMU) through
`estimator.pipeline.Estimator` -- decoding, filter, Rerun logging to a temporary .rrd -- on one core, and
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
    ap.add_argument("--no-rrd", action="store_true")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    from estimator import tlog
    from estimator.pipeline import Estimator, EstimatorOptions

    datagrams = list(tlog.datagrams(a.tlog))
    pad = tuple(float(v) for v in a.pad.split(","))
    best = None
    for _ in range(max(1, a.repeat)):
        with tempfile.TemporaryDirectory() as td:
            sinks = []
            if not a.no_rrd:
                from estimator.rerun_log import RerunSink

                sinks.append(RerunSink(path=os.path.join(td, "bench.rrd")))
            est = Estimator(EstimatorOptions(pad=pad), sinks)
            # warm-up: compile / load the numba kernels outside the timed region
            warm = Estimator(EstimatorOptions(pad=pad))
            for d in datagrams[:3000]:
                warm.feed(d)
            w0, c0 = time.perf_counter(), time.process_time()
            for d in datagrams:
                est.feed(d)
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
