"""The live estimator's warm-up (estimator/warmup.py) reaches every compiled kernel a real flight's stream
needs, so a first run after an install compiles before listening, never while the stream waits."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

TLOG = Path(__file__).resolve().parents[1] / "data" / "thesis_first25s.tlog.gz"

# numba compiles a kernel on its first call from Python with new argument types; each compiled (or
# cache-loaded) specialisation appears in the dispatcher's `signatures`. In a fresh process, counting
# them after the warm-up and again after the recorded flight shows what the flight would have compiled.
PROBE = r"""
import importlib, json, pkgutil, sys
import numba
import estimator
from estimator import tlog
from estimator.pipeline import Estimator, EstimatorOptions
from estimator.warmup import warm_up

mods = [importlib.import_module(m.name) for m in pkgutil.walk_packages(estimator.__path__, "estimator.")
        if m.name != "estimator.__main__"]

def signatures():
    return {f"{m.__name__}.{k}": len(v.signatures) for m in mods for k, v in vars(m).items()
            if isinstance(v, numba.core.registry.CPUDispatcher) and v.__module__ == m.__name__}

site = json.loads(sys.argv[2])
opts = EstimatorOptions(pad=site and tuple(site[0]), launcher_deg=site and tuple(site[1]))
before = signatures()
s = warm_up(opts)
after_warm = signatures()
est = Estimator(opts, [])
for d in tlog.datagrams(sys.argv[1], 0):
    est.feed(d)
after_flight = signatures()
print(json.dumps({"before": before, "warm": after_warm, "flight": after_flight, "summary": {
    "alignment": s.get("alignment"), "liftoff_s": s.get("liftoff_s"), "sensors": s.get("sensors"),
    "implausible": s["link"]["implausible"], "launcher_check": s.get("launcher_check")}, "flight_liftoff_s": est.summary_dict()["liftoff_s"]}))
"""


#: the recording's launch site, as `rockethil run` passes it (--pad, --launcher)
THESIS_SITE = [[38.60, 33.60, 930.0], [89.0, 0.0, 0.0]]


@pytest.mark.parametrize("site", [None, THESIS_SITE], ids=["unsurveyed", "surveyed-pad-and-launcher"])
def test_warm_up_compiles_every_kernel_the_recorded_flight_uses(site):
    out = subprocess.run([sys.executable, "-c", PROBE, str(TLOG), json.dumps(site)], capture_output=True, text=True,
                         timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert not any(r["before"].values())  # a fresh process: nothing was loaded before the warm-up
    compiled = {k for k, n in r["warm"].items() if n}
    assert {"estimator.ekf.imu_step", "estimator.ekf.propagate_covariance", "estimator.ekf.update",
            "estimator.summary.truth_row"} <= compiled
    # the recorded flight (rail, lift-off, boost; GNSS, baro, mag, truth) compiles nothing more
    grown = {k: (r["warm"][k], n) for k, n in r["flight"].items() if n != r["warm"][k]}
    assert grown == {}
    assert r["flight_liftoff_s"] is not None
    # the synthetic flight went through the filter's in-flight code: aligned at rest, lifted off, and
    # every sensor was fused (no sample was implausible to the decoder)
    s = r["summary"]
    assert s["alignment"] == ("launcher" if site else "static") and s["liftoff_s"] is not None and s["implausible"] == 0
    for name in ("gps_pos", "gps_vel", "baro", "mag", "rail_vel"):
        assert s["sensors"][name]["fused"] > 0, name
    assert s["sensors"]["pad_pos"]["fused"] == 0  # the pad survey is the position prior, fused once
    if site:  # the synthetic rail agrees with the surveyed launcher, as a real one would
        lc = s["launcher_check"]
        assert lc["used"] and lc["tilt_difference_deg"] < 0.1
