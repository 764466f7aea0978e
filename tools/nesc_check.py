#!/usr/bin/env python3
"""`python tools/nesc_check.py [CASE ...]`: the simulator against NASA's NESC 6-DOF check-cases.

Flies configs/nesc/caseNN.toml and compares it over the whole 30 s with the reference trajectory of
participating simulation "sim 05" (NASA/TM-2015-218675; gzipped copies in tests/data/nesc/), printing
the largest difference of each quantity. Cases 1, 2, 3 and 6 have reference data (the default).
tests/sim/test_nesc.py asserts the same figures against its tolerances.
"""

from __future__ import annotations

import gzip
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
NESC_DIR = REPO / "tests" / "data" / "nesc"
FT = 0.3048
SLUG_FT3 = 14.593902937206364 / FT**3  # kg/m^3 per slug/ft^3
CASES_WITH_DATA = (1, 2, 3, 6)


def fly_case(n: int):
    from rockethil.config import load_config
    from sim.config import load_sim_config
    from sim.simulation import simulate

    return simulate(load_sim_config(load_config(REPO / "configs" / "nesc" / f"case{n:02d}.toml")))


def read_reference(n: int) -> tuple[np.ndarray, dict[str, int]]:
    with gzip.open(NESC_DIR / f"Atmos_{n:02d}_sim_05.csv.gz", "rt") as fh:
        header = fh.readline().strip().split(",")
        data = np.loadtxt(fh, delimiter=",")
    col: dict[str, int] = {}
    for i, name in enumerate(header):
        col.setdefault(name, i)  # the header ends with a duplicated name: keep the first
    return data, col


def _wrap_deg(d):
    return (d + 180.0) % 360.0 - 180.0


def max_errors(n: int) -> dict[str, float]:
    """Largest |ours - reference| over the reference's times, per quantity (the reference's units)."""
    ref, col = read_reference(n)
    tr = fly_case(n)
    t_ref = ref[:, 0]
    if tr.t_s[-1] < t_ref[-1] - 1e-6:
        raise RuntimeError(f"case {n}: the flight ends at {tr.t_s[-1]} s, before the reference ({t_ref[-1]} s)")

    def at(y):
        return np.interp(t_ref, tr.t_s, y)

    out = {"altitude_ft": np.abs(at(tr.alt_m) / FT - ref[:, col["altitudeMsl_ft"]]).max()}
    out["velocity_ned_ft_s"] = max(np.abs(at(tr.v_ned_mps[:, k]) / FT - ref[:, col[f"feVelocity_ft_s_{ax}"]]).max()
                                   for k, ax in enumerate("XYZ"))
    euler = tr.extra["euler_rad"]
    out["euler_deg"] = max(np.abs(_wrap_deg(at(np.degrees(np.unwrap(euler[:, k]))) - ref[:, col[f"eulerAngle_deg_{nm}"]])).max()
                           for k, nm in enumerate(("Roll", "Pitch", "Yaw")))
    out["lat_lon_deg"] = max(np.abs(at(np.degrees(tr.lat_rad)) - ref[:, col["latitude_deg"]]).max(),
                             np.abs(at(np.degrees(tr.lon_rad)) - ref[:, col["longitude_deg"]]).max())
    out["body_rate_deg_s"] = max(np.abs(at(np.degrees(tr.omega_body_radps[:, k]))
                                        - ref[:, col[f"bodyAngularRateWrtEi_deg_s_{nm}"]]).max()
                                 for k, nm in enumerate(("Roll", "Pitch", "Yaw")))
    out["gravitation_ft_s2"] = np.abs(at(tr.extra["gravitation_mps2"]) / FT - ref[:, col["localGravity_ft_s2"]]).max()
    out["density_rel"] = np.abs(at(tr.rho_kgpm3) / (ref[:, col["airDensity_slug_ft3"]] * SLUG_FT3) - 1).max()
    return {k: float(v) for k, v in out.items()}


def main(argv: list[str]) -> int:
    cases = [int(a) for a in argv] or list(CASES_WITH_DATA)
    keys = None
    for n in cases:
        e = max_errors(n)
        if keys is None:
            keys = list(e)
            print("case  " + "  ".join(f"{k:>18s}" for k in keys))
        print(f"{n:4d}  " + "  ".join(f"{e[k]:18.3g}" for k in keys))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
