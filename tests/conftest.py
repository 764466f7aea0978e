"""Suite-wide set-up.

The simulator, sensor and filter kernels are numba-compiled with ``cache=True``. On a fresh clone the first
process to use them compiles for tens of seconds; several tests start real subprocesses (emulator,
estimator, dask workers) with timeouts, and each would compile on its own. Flying a short offline pipeline
once here compiles every kernel in this process and writes the cache the subprocesses then load.
"""

from __future__ import annotations


def pytest_sessionstart(session):
    from rockethil.config import load_config
    from rockethil.offline import run_flight

    # 12 s of the default flight: rail wait, ignition, rail exit, the first GPS and baro fusions.
    raw = load_config(None, overrides={"simulation": {"t_end_s": 12.0}})
    run_flight(raw, seed=0)  # the bulk path (emulator.link.bulk)
    run_flight(load_config(None, overrides={"simulation": {"t_end_s": 1.0}}), seed=0, per_tick=True)  # tick kernels
