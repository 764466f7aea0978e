"""`SensorSuite.warm_up`: the emulator compiles the sensor models before its real-time clock starts, and
doing so changes no sample of the run."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

# In a fresh process, numba's dispatchers list the specialisations compiled (or loaded) so far; after
# the warm-up, two seconds of the thesis flight (rest, GPS fixes) must add none.
PROBE = r"""
import importlib, json, pkgutil
import numba
import emulator.sensors
from rockethil.config import load_config
from sim.config import load_sim_config
from sim.simulation import Simulation
from emulator.sensors.config import load_sensor_config
from emulator.sensors.suite import SensorSuite

mods = [importlib.import_module(m.name) for m in pkgutil.walk_packages(emulator.sensors.__path__, "emulator.sensors.")]

def signatures():
    return {f"{m.__name__}.{k}": len(v.signatures) for m in mods for k, v in vars(m).items()
            if isinstance(v, numba.core.registry.CPUDispatcher) and v.__module__ == m.__name__}

raw = load_config(None)
sim = Simulation(load_sim_config(raw))
suite = SensorSuite(load_sensor_config(raw), 0, sim.meta, sim.dt_us)
before = signatures()
suite.warm_up(sim.truth())
warm = signatures()
kinds = set()
for _ in range(2000):
    kinds.update(type(s).__name__ for s in suite.step(sim.step()))
print(json.dumps({"before": before, "warm": warm, "after": signatures(), "kinds": sorted(kinds)}))
"""


def test_warm_up_compiles_what_the_first_ticks_need():
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert not any(r["before"].values()) and any(r["warm"].values())
    assert r["after"] == r["warm"]
    assert r["kinds"] == ["BaroSample", "GpsSample", "ImuSample", "MagSample"]


def test_warm_up_leaves_the_run_unchanged():
    from rockethil.config import load_config
    from sim.config import load_sim_config
    from sim.simulation import Simulation
    from emulator.sensors.config import load_sensor_config
    from emulator.sensors.suite import SensorSuite

    raw = load_config(None)
    runs = []
    for warm in (False, True):
        sim = Simulation(load_sim_config(raw))
        suite = SensorSuite(load_sensor_config(raw), 7, sim.meta, sim.dt_us)
        if warm:
            suite.warm_up(sim.truth())
        rows = []
        for _ in range(1500):
            for s in suite.step(sim.step()):
                rows.append([s.t_us] + [float(v) for f in ("accel_mps2", "gyro_radps", "field_T", "pressure_pa",
                                                            "lat_deg", "v_ned_mps")
                                        if hasattr(s, f) for v in np.atleast_1d(getattr(s, f))])
        runs.append(rows)
    assert len(runs[0]) > 1500 and len(runs[0]) == len(runs[1])
    for a, b in zip(*runs):  # bit for bit (a high-g accelerometer has no gyro: NaN)
        assert np.array_equal(a, b, equal_nan=True), (a, b)
