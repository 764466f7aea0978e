"""Variable mass against RocketPy: the thesis rocket on a windy 85 deg rail, its propellant grain aft
(as in rockethil/configs/thesis.toml) or at the dry CG, flown by RocketPy and by rockethil with
RocketPy's own Barrowman coefficients typed into [aero].

    python tools/rocketpy_variable_mass.py --rocketpy-python /path/to/venv-with-rocketpy/bin/python \
        [--out tests/data/rocketpy_variable_mass.json]

RocketPy runs in its own interpreter (`--rocketpy-python`, this script re-run with `--rocketpy-side`),
rockethil in this one. RocketPy's motor is a GenericMotor: a cylinder of propellant of fixed size whose
mass falls with the delivered impulse, the grain model of sim.kernel.mass_properties; its equations of
motion are RocketPy's default ("standard", Flight.u_dot_generalized: the CG moving in the body, the
inertia change and the nozzle's jet damping). rockethil is flown in three ways: the damping coefficients
taken as given at every CG (the kernel before the variable-mass terms), with the jet damping, and with
the jet damping and the damping coefficients moved to the current CG (aero.damping_cg_from_nose_m).

RocketPy is also flown "mended" (cases *_rocketpy_mended), with two of its variable-mass terms set to
what its own equations need: Rocket.com_to_cdm_function (the vector from the CM to the dry CG) is used by
u_dot_generalized as r_CM (the CM's position from the dry CG), so its sign is flipped; and the nozzle
gyration S_11 = r_n^2/4 + l^2/4 (Rocket.evaluate_nozzle_gyration_tensor) becomes r_n^2/4 + l^2, the
angular momentum mdot l^2 w the exhaust carries away at l from the reference point.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

LAT, LON = 41.1, 29.0
RAIL_M, ELEV_DEG, HEADING_DEG = 12.0, 85.0, 90.0
WIND_EAST_MPS = 4.0  # air moving east (from the west), constant with height
NOZZLE_R_M = 0.05
X_DRY = 1.5  # dry CG, m from the nose tip
GRAINS = {"aft": 2.616, "dry_cg": X_DRY}  # propellant grain centre, m from the nose tip
MACH = [0.0, 0.3, 0.6, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3, 1.5, 2.0, 3.0]
CD = [0.40, 0.40, 0.40, 0.42, 0.45, 0.52, 0.60, 0.59, 0.58, 0.53, 0.45, 0.38]  # thesis.toml's table, resampled


def rocketpy_side() -> dict:
    """Fly both grain cases in RocketPy; return its flights and its Barrowman coefficients."""
    from rocketpy import Environment, Flight, GenericMotor, Rocket

    out = {"coefficients": {}, "flights": {}}
    import rocketpy
    import importlib.metadata as md
    out["rocketpy_version"] = md.version("rocketpy")
    cases = [(case, xp, "") for case, xp in GRAINS.items()] + [(f"{case}_rocketpy_mended", xp, "mend")
                                                              for case, xp in GRAINS.items()]
    for case, xp, flip in cases:
        env = Environment(latitude=LAT, longitude=LON, elevation=0.0)
        env.set_atmospheric_model(type="custom_atmosphere", pressure=None, temperature=None,
                                  wind_u=[(0.0, WIND_EAST_MPS), (40000.0, WIND_EAST_MPS)],
                                  wind_v=[(0.0, 0.0), (40000.0, 0.0)])
        motor = GenericMotor(thrust_source=[(0.0, 600.0), (40.0, 600.0)], burn_time=40.0, chamber_radius=0.07,
                             chamber_height=0.668, chamber_position=3.0 - xp, propellant_initial_mass=18.0,
                             nozzle_radius=NOZZLE_R_M, dry_mass=0.0, center_of_dry_mass_position=0.0,
                             dry_inertia=(0.0, 0.0, 0.0), nozzle_position=0.0,
                             coordinate_system_orientation="nozzle_to_combustion_chamber")
        drag = list(zip(MACH, CD))
        rocket = Rocket(radius=0.075, mass=15.0, inertia=(11.292, 11.292, 0.0844), power_off_drag=drag,
                        power_on_drag=drag, center_of_mass_without_motor=X_DRY,
                        coordinate_system_orientation="nose_to_tail")
        rocket.add_motor(motor, position=3.0)
        if flip:
            # Rocket.com_to_cdm_function is the vector from the CM to the dry CG (its docstring: "plus
            # center_of_mass equals center_of_dry_mass_position"), but u_dot_generalized uses it as r_CM,
            # the CM's position from the dry CG; flipping its sign makes it what the equations expect
            rocket.com_to_cdm_function = rocket.com_to_cdm_function * -1
            # Rocket.evaluate_nozzle_gyration_tensor: S_11 = r_n^2/4 + nozzle_to_cdm^2 / 4; the exhaust leaving
            # at l from the reference point carries mdot l^2 w (jet damping, Box, Bishop and Hunt 2009), so
            # S_11 = r_n^2/4 + l^2
            from rocketpy.mathutils.vector_matrix import Matrix
            s33 = 0.5 * NOZZLE_R_M ** 2
            s11 = 0.5 * s33 + rocket.nozzle_to_cdm ** 2
            rocket.nozzle_gyration_tensor = Matrix([[s11, 0, 0], [0, s11, 0], [0, 0, s33]])
        rocket.add_nose(length=0.6, kind="tangent", position=0.0)
        rocket.add_trapezoidal_fins(4, root_chord=0.15, tip_chord=0.075, span=0.15, position=2.85, sweep_length=0.075)
        if not out["coefficients"]:
            comps = [(s.clalpha, p.z + s.cpz) for s, p in rocket.aerodynamic_surfaces]
            out["coefficients"] = {
                "mach": MACH,
                "cl_alpha": [float(rocket.total_lift_coeff_der(m)) for m in MACH],
                "cp_from_nose_m": [float(rocket.cp_position(m)) for m in MACH],
                # Barrowman damping about the dry CG: Cm_q = -2 sum CN_alpha,i ((x_i - x_cg)/d)^2
                "cm_q_dry_cg": [float(-2 * sum(c(m) * ((x - X_DRY) / 0.15) ** 2 for c, x in comps)) for m in MACH],
            }
        fl = Flight(rocket=rocket, environment=env, rail_length=RAIL_M, inclination=ELEV_DEG, heading=HEADING_DEG,
                    max_time=600.0)
        out["flights"][case] = {
            "apogee_m": float(fl.apogee - env.elevation), "apogee_t_s": float(fl.apogee_time),
            "apogee_east_m": float(fl.apogee_x), "apogee_north_m": float(fl.apogee_y),
            "impact_east_m": float(fl.x_impact), "impact_north_m": float(fl.y_impact), "impact_t_s": float(fl.t_final),
            "rail_exit_speed_mps": float(fl.out_of_rail_velocity),
        }
    return out


def rockethil_flight(case: str, coefs: dict, variant: str) -> dict:
    from rockethil.config import load_config
    from sim.config import load_sim_config
    from sim.simulation import simulate

    xp = GRAINS[case]
    aero = {"mach": coefs["mach"], "cd": [float(v) for v in _resample(MACH, CD, coefs["mach"])],
            "cl_alpha": coefs["cl_alpha"], "cp_from_nose_m": coefs["cp_from_nose_m"],
            "cm_q": coefs["cm_q_dry_cg"], "cn_r": coefs["cm_q_dry_cg"]}
    if variant == "jet+cg":
        aero["damping_cg_from_nose_m"] = X_DRY
    lines = ['base = "thesis"', "[vehicle]", "cg_final_from_nose_m = 1.5", "[motor]", 'kind = "constant"',
             "thrust_n = 600.0", "burn_time_s = 40.0", f"propellant_cg_from_nose_m = {xp}",
             f"nozzle_from_nose_m = 3.0", f"nozzle_exit_radius_m = {NOZZLE_R_M}",
             f"jet_damping = {'false' if variant == 'given' else 'true'}", "[aero]"]
    lines += [f"{k} = {json.dumps(v)}" for k, v in aero.items()]
    lines += ["cm_alpha = 0.0", "cn_beta = 0.0", "[launch]", f"lat_deg = {LAT}", f"lon_deg = {LON}", "alt_m = 0.0",
              f"rail_length_m = {RAIL_M}", f"elevation_deg = {ELEV_DEG}", f"azimuth_deg = {HEADING_DEG}", "wait_s = 0.0",
              "[environment]", 'earth_model = "flat"', f"wind_ned_mps = [0.0, {WIND_EAST_MPS}, 0.0]", "ground_alt_m = 0.0",
              "[fins]", "schedule = []"]
    with tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False) as f:
        f.write("\n".join(lines) + "\n")
    traj = simulate(load_sim_config(load_config(f.name)), 10.0)
    Path(f.name).unlink()
    i = int(traj.alt_m.argmax())
    return {"apogee_m": float(traj.alt_m[i]), "apogee_t_s": float(traj.t_s[i]),
            "apogee_east_m": float(traj.ned_m[i, 1]), "apogee_north_m": float(traj.ned_m[i, 0]),
            "impact_east_m": float(traj.ned_m[-1, 1]), "impact_north_m": float(traj.ned_m[-1, 0]),
            "impact_t_s": float(traj.t_s[-1])}


def _resample(xs, ys, xq):
    import numpy as np
    return np.interp(xq, xs, ys)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rocketpy-python", help="interpreter with RocketPy installed")
    ap.add_argument("--rocketpy-side", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--out", help="write the figures (JSON)")
    a = ap.parse_args(argv)
    if a.rocketpy_side:
        print(json.dumps(rocketpy_side()))
        return 0
    if not a.rocketpy_python:
        ap.error("--rocketpy-python is required (an interpreter with RocketPy)")
    res = subprocess.run([a.rocketpy_python, __file__, "--rocketpy-side"], capture_output=True, text=True, check=True)
    rp = json.loads(res.stdout.strip().splitlines()[-1])
    ours = {v: {case: rockethil_flight(case, rp["coefficients"], v) for case in GRAINS} for v in ("given", "jet", "jet+cg")}
    print(f"RocketPy {rp['rocketpy_version']}; wind {WIND_EAST_MPS} m/s from the west, rail {RAIL_M} m at {ELEV_DEG} deg "
          f"heading {HEADING_DEG} deg")
    print(f"{'case':8s} {'model':10s} {'apogee m':>10s} {'apogee E m':>11s} {'impact E m':>11s} {'impact N m':>11s}")
    for case in list(GRAINS) + [f"{c}_rocketpy_mended" for c in GRAINS]:
        r = rp["flights"][case]
        if case not in GRAINS:
            print(f"{case:8s}\n{'':8s} {'RocketPy':10s} {r['apogee_m']:10.1f} {r['apogee_east_m']:11.1f} "
                  f"{r['impact_east_m']:11.1f} {r['impact_north_m']:11.1f}   (r_CM sign and nozzle gyration mended)")
            for v, res_v in ours.items():
                o = res_v[case.split("_rocketpy")[0]]
                de = 100 * (o["impact_east_m"] - r["impact_east_m"]) / abs(r["impact_east_m"])
                da = 100 * (o["apogee_m"] - r["apogee_m"]) / r["apogee_m"]
                print(f"{'':8s} {v:10s} {o['apogee_m']:10.1f} {o['apogee_east_m']:11.1f} {o['impact_east_m']:11.1f} "
                      f"{o['impact_north_m']:11.1f}   drift {de:+.2f} %, apogee {da:+.3f} %")
            continue
        print(f"{case:8s} {'RocketPy':10s} {r['apogee_m']:10.1f} {r['apogee_east_m']:11.1f} {r['impact_east_m']:11.1f} "
              f"{r['impact_north_m']:11.1f}")
        for v, res_v in ours.items():
            o = res_v[case]
            de = 100 * (o["impact_east_m"] - r["impact_east_m"]) / abs(r["impact_east_m"])
            da = 100 * (o["apogee_m"] - r["apogee_m"]) / r["apogee_m"]
            print(f"{'':8s} {v:10s} {o['apogee_m']:10.1f} {o['apogee_east_m']:11.1f} {o['impact_east_m']:11.1f} "
                  f"{o['impact_north_m']:11.1f}   drift {de:+.2f} %, apogee {da:+.3f} %")
    if a.out:
        Path(a.out).write_text(json.dumps({
            "source": "tools/rocketpy_variable_mass.py --rocketpy-python PY --out FILE (rockethil sim vs RocketPy "
                      f"{rp['rocketpy_version']} Flight, equations_of_motion='standard', GenericMotor)",
            "rocketpy": rp, "rockethil": ours}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
