"""`python tools/bench.py sensors`: how much faster than real time the default suite generates a flight.

Flies the built-in thesis rocket once (not timed), then times `SensorSuite.batch` over the whole
trajectory at every simulator tick (best of --repeat runs, fresh suite each time, so the numba kernels
and the WMM coefficient load are warm but each run draws all its random numbers and WMM nodes anew),
and a short tick-by-tick run (`SensorSuite.step`) for the per-tick cost the real-time link pays.
Target: batch >= 2000x real time on one core. Both wall-clock and process CPU time are printed: on a
shared machine the CPU time is the fair one-core figure. numpy/numba run single-threaded here.
"""

from __future__ import annotations

import argparse
import time


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="bench.py sensors")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--config", default=None)
    ap.add_argument("--tick-seconds", type=float, default=2.0, help="simulated seconds of tick-mode timing")
    args = ap.parse_args(argv)

    from emulator.sensors.config import load_sensor_config
    from emulator.sensors.suite import SensorSuite
    from rockethil.config import load_config
    from sim.config import load_sim_config
    from sim.simulation import simulate

    raw = load_config(args.config)
    traj = simulate(load_sim_config(raw))
    cfg = load_sensor_config(raw)
    dt_us = int(traj.meta["dt_us"])
    span_s = (int(traj.t_us[-1]) - int(traj.t_us[0])) * 1e-6
    SensorSuite(cfg, 0, traj.meta, dt_us).batch(traj.slice(slice(0, 100)))  # warm-up (JIT cache, imports)
    best = best_cpu = float("inf")
    for i in range(args.repeat):
        suite = SensorSuite(cfg, i, traj.meta, dt_us)
        t0, c0 = time.perf_counter(), time.process_time()
        rec = suite.batch(traj)
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    n = {k: len(v.get("t_us", [])) for k, v in rec.items()}
    print(f"flight: {span_s:.1f} s, {len(traj)} ticks; sensors: " + ", ".join(f"{k} {v}" for k, v in n.items()))
    print(f"batch: {best * 1e3:.1f} ms wall ({span_s / best:.0f}x real time), {best_cpu * 1e3:.1f} ms CPU "
          f"({span_s / best_cpu:.0f}x real time on one core; target 2000x)")
    rows = [traj.row(i) for i in range(min(len(traj), int(args.tick_seconds * 1e6 / dt_us)))]
    suite = SensorSuite(cfg, 0, traj.meta, dt_us)
    t0, c0 = time.perf_counter(), time.process_time()
    for r in rows:
        suite.step(r)
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    print(f"tick: {dt / len(rows) * 1e6:.0f} us wall, {dc / len(rows) * 1e6:.0f} us CPU per tick ({len(rows)} ticks, "
          f"{len(rows) * dt_us * 1e-6 / dc:.0f}x real time on one core)")
    return 0
