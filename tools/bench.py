#!/usr/bin/env python3
"""Benchmarks: `python tools/bench.py TARGET` with TARGET one of sim, sensors, link, ekf, montecarlo, faults, px4, all.

`all` runs every benchmark and writes `docs/benchmarks.md` (see `tools/bench_all.py`). `px4` needs a PX4
SITL build (`--build` or PX4_BUILD_DIR; see `tools/bench_px4.py`) and is not part of `all`.

Each target lives in `tools/bench_TARGET.py` with a `main(argv) -> int` and prints its figures.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

TARGETS = ("sim", "sensors", "link", "ekf", "montecarlo", "faults", "px4", "all")


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in TARGETS:
        print(f"usage: python tools/bench.py {{{'|'.join(TARGETS)}}} [options]", file=sys.stderr)
        return 2
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    module = importlib.import_module(f"bench_{argv[0]}")
    return int(module.main(argv[1:]) or 0)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
