"""`python tools/bench.py sim`: speed of the 6-DOF simulator on one core.

Flies the default configuration (the thesis rocket, launch to impact) with 1 kHz output through the
offline path `sim.simulation.simulate` and prints the wall time and the real-time factor (flight time
/ wall time; target >= 500). Also times `Simulation.step()` from Python, the real-time emulator's
interface (target < 10 us per call), and `Simulation.step_n(4)` (the PX4 lockstep profile: 4 ticks per
250 Hz HIL_ACTUATOR_CONTROLS). The first run includes loading (or compiling) the numba kernel and is
reported separately; the figures are the best of `--repeat` runs. Both wall and CPU
(`time.process_time`) times are printed: on shared cores the CPU figure is the steadier one.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def main(argv: list[str]) -> int:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    ap = argparse.ArgumentParser(prog="python tools/bench.py sim", description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=None, help="TOML configuration (default: the built-in thesis rocket)")
    ap.add_argument("--repeat", type=int, default=5, help="timed runs of the whole flight (best is reported)")
    ap.add_argument("--steps", type=int, default=20000, help="Simulation.step() calls to time")
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    from rockethil.config import load_config
    from sim.config import load_sim_config
    from sim.simulation import Simulation, simulate

    cfg = load_sim_config(load_config(args.config))
    traj = simulate(cfg)  # warm-up: loads the cached kernel (or compiles it, ~20-40 s the first time)
    t_first = time.perf_counter() - t0
    flight_s = traj.t_s[-1]
    best_wall = best_cpu = float("inf")
    for _ in range(max(args.repeat, 1)):
        w0, c0 = time.perf_counter(), time.process_time()
        traj = simulate(cfg)
        best_wall = min(best_wall, time.perf_counter() - w0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    n = len(traj)
    print(f"sim: {cfg.name}, {flight_s:.1f} s of flight (launch to impact), {n} rows at 1 kHz")
    print(f"  first run (import + kernel load/compile + flight): {t_first:.2f} s")
    print(f"  simulate(): wall {best_wall * 1e3:.1f} ms, cpu {best_cpu * 1e3:.1f} ms, "
          f"{best_wall / n * 1e6:.2f} us/tick (cpu {best_cpu / n * 1e6:.2f}), real-time factor {flight_s / best_wall:.0f}x "
          f"(cpu {flight_s / best_cpu:.0f}x; target 500x)")
    sim = Simulation(cfg)
    steps = min(args.steps, n - 1)
    best = best_c = float("inf")
    for _ in range(3):
        sim = Simulation(cfg)
        w0, c0 = time.perf_counter(), time.process_time()
        for _ in range(steps):
            sim.step()
        best = min(best, time.perf_counter() - w0)
        best_c = min(best_c, time.process_time() - c0)
    print(f"  Simulation.step(): wall {best / steps * 1e6:.2f} us/call, cpu {best_c / steps * 1e6:.2f} us/call over "
          f"{steps} ticks (real-time factor {1e-3 * steps / best:.0f}x at 1 kHz; target < 10 us)")
    best = best_c = float("inf")
    for _ in range(3):
        sim = Simulation(cfg)
        w0, c0 = time.perf_counter(), time.process_time()
        for _ in range(steps // 4):
            sim.step_n(4)
        best = min(best, time.perf_counter() - w0)
        best_c = min(best_c, time.process_time() - c0)
    k = 4 * (steps // 4)
    print(f"  Simulation.step_n(4): wall {best / k * 1e6:.2f} us/tick, cpu {best_c / k * 1e6:.2f} us/tick "
          f"(PX4 lockstep profile: 4 ticks per 250 Hz step)")
    # calibration: how fast this machine runs plain Python right now (shared cores vary)
    w0 = time.perf_counter()
    s = 0
    for i in range(1_000_000):
        s += i
    print(f"  (machine calibration: a plain Python 'for i: s += i' loop runs at "
          f"{(time.perf_counter() - w0) * 1e3:.0f} ns/iteration; ~30-50 on an idle modern core)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
