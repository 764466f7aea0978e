#!/usr/bin/env python3
"""Lockstep against real PX4 SITL: how fast, and where the time goes.

    python tools/bench.py px4 [--build PX4_BUILD_DIR] [--duration S] [--repeat N]

Flies `rockethil run --px4 BUILD --lockstep` (as fast as the lockstep goes) and reports, from the run's
summary: simulation time per wall second (real-time factor), lockstep steps per second, and the CPU
time of each side per lockstep step (the emulator's from its own summary, over the flight; PX4's from
/proc: user + system of all its threads from its start, i.e. a few seconds of start-up included). In
lockstep the two sides take
turns: wall time per step ~ emulator CPU per step + PX4 CPU per step + the socket round trip, on a
free machine; less than that sum when both run at once on 2 cores, more on a loaded one. The machine's
condition (load average, cores) is printed with the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _commit() -> str:
    try:
        return subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=10).stdout.strip() or "?"
    except (OSError, subprocess.SubprocessError):
        return "?"


def run_once(build: Path, duration: float | None, out: Path) -> dict:
    argv = [sys.executable, "-m", "rockethil.cli", "run", "--px4", str(build), "--lockstep", "--quiet", "--out", str(out)]
    if duration:
        argv += ["--duration", repr(duration)]
    t0 = time.monotonic()
    r = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT)
    if r.returncode != 0:
        raise SystemExit(f"bench px4: run failed (exit {r.returncode}):\n{r.stderr[-2000:]}")
    px = json.loads((out / "summary.json").read_text())["px4"]
    ls = px["lockstep"]
    steps = ls.get("replies") or 0
    res = {
        "sim_s": ls["sim_time_s"], "wall_s": ls["wall_time_s"], "rtf": ls["real_time_factor"],
        "steps": steps, "steps_per_s": steps / ls["wall_time_s"] if ls["wall_time_s"] else 0.0,
        "emulator_cpu_s": ls.get("emulator_cpu_s"), "px4_cpu_s": ls.get("px4_cpu_s"),
        "load": ls.get("load_average"), "command_wall_s": time.monotonic() - t0,
        "alt_max_m": px.get("liftoff_to_apogee", {}).get("altitude_max_m"),
        "px4_threads": ls.get("px4_thread_cpu_s") or {},
    }
    if steps:
        res["emulator_us_per_step"] = 1e6 * (res["emulator_cpu_s"] or 0.0) / steps
        res["px4_us_per_step"] = 1e6 * (res["px4_cpu_s"] or 0.0) / steps
        res["wall_us_per_step"] = 1e6 * res["wall_s"] / steps
    return res


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="bench.py px4", description=__doc__.split("\n\n")[0])
    ap.add_argument("--build", default=os.environ.get("PX4_BUILD_DIR"), help="PX4 build dir (default $PX4_BUILD_DIR)")
    ap.add_argument("--duration", type=float, default=None, help="seconds of flight (default: the whole flight)")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--json", metavar="FILE", default=None, help="also write the figures as JSON")
    a = ap.parse_args(argv)
    if not a.build or not (Path(a.build).expanduser() / "bin" / "px4").is_file():
        print("bench px4: give --build (or PX4_BUILD_DIR) = a built PX4 build/px4_sitl_default", file=sys.stderr)
        return 2
    build = Path(a.build).expanduser()
    print(f"bench px4: {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, commit {_commit()}, {os.cpu_count()} cores, "
          f"load average before {', '.join(f'{x:.1f}' for x in os.getloadavg())}")
    rows = []
    for k in range(a.repeat):
        with tempfile.TemporaryDirectory(prefix="bench-px4-") as tmp:
            r = run_once(build, a.duration, Path(tmp) / "run")
        rows.append(r)
        print(f"  run {k + 1}: {r['sim_s']:.1f} s of flight in {r['wall_s']:.1f} s wall = {r['rtf']:.2f}x real time, "
              f"{r['steps_per_s']:.0f} lockstep steps/s; per step: wall {r.get('wall_us_per_step', 0):.0f} us, "
              f"emulator CPU {r.get('emulator_us_per_step', 0):.0f} us, PX4 CPU {r.get('px4_us_per_step', 0):.0f} us "
              f"(PX4 start-up included); load average after {', '.join(f'{x:.1f}' for x in r['load'] or [])}")
        if r["px4_threads"]:
            print("    PX4 CPU by thread (s): " + ", ".join(f"{k} {v:.1f}" for k, v in r["px4_threads"].items()))
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
