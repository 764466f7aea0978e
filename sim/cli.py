"""`rockethil simulate`: fly the 6-DOF simulator offline, print a summary, optionally write the CSV.

Only the standard library is imported at module level (the CLI starts fast); the simulator is
imported inside `main`.
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE", default=None,
                        help="TOML configuration (default: the built-in thesis rocket)")
    parser.add_argument("--out", metavar="FILE.csv", default=None, help="write the truth trajectory as CSV")
    parser.add_argument("--rate", metavar="HZ", type=float, default=None,
                        help="CSV output rate in Hz, dividing the tick rate (default: simulation.output_rate_hz)")
    parser.add_argument("--aero", action="store_true",
                        help="print the aerodynamic table (derived from [geometry], or as given in [aero]) and exit")


def main(args: argparse.Namespace) -> int:
    from rockethil.config import check_config, load_config

    from sim.config import load_sim_config
    from sim.io import format_summary, write_trajectory_csv
    from sim.simulation import decimation, simulate

    raw = load_config(args.config)
    check_config(raw)  # the other packages' tables too: a typo there is an error here as well
    cfg = load_sim_config(raw)
    if args.aero:
        print(aero_table(cfg))
        return 0
    rate = args.rate if args.rate is not None else cfg.simulation.output_rate_hz
    every = decimation(cfg, rate, "--rate" if args.rate is not None else "simulation.output_rate_hz")  # before flying
    traj = simulate(cfg, None)  # every tick: the summary's maxima are exact to the tick
    print(format_summary(traj))
    if args.out:
        idx = list(range(0, len(traj) - 1, every)) + [len(traj) - 1]
        sub = traj.slice(idx)
        write_trajectory_csv(sub, args.out)
        print(f"  wrote {len(sub)} rows at {rate:g} Hz to {args.out}")
    return 0


def aero_table(cfg) -> str:
    """The table of `--aero`: per Mach number CN_alpha, CP, CD, damping, control, static margin."""
    from sim.aero import components, drag_components, format_table

    a, v = cfg.aero, cfg.vehicle
    m0, mf = v.mass_initial_kg, v.mass_final_kg
    wet = (mf * v.cg_final_from_nose_m + (m0 - mf) * cfg.motor.propellant_cg_from_nose_m) / m0
    head = [f"{cfg.name}: aerodynamic model {a.model!r}, S = {a.reference_area_m2:.6g} m^2, "
            f"d = {a.span_m:.6g} m (moments Q S d C; damping rates scaled by d/(2V))"]
    out = "\n".join(head) + "\n" + format_table(a.mach, a.coefficients, v.diameter_m, wet, v.cg_final_from_nose_m,
                                                  a.derived if cfg.geometry is not None else None)
    g = cfg.geometry
    if g is not None:
        lines = ["components at Mach 0.3 (Barrowman): " + ", ".join(
            f"{n} CN_alpha {cn:.3f} at {x:.4f} m" for n, cn, x in components(g, 0.3))]
        for m in (0.3, 0.9, 1.2, 2.0):
            dc = drag_components(g, m)
            lines.append(f"drag at Mach {m:g}: " + ", ".join(f"{k} {val:.4f}" for k, val in dc.items())
                         + f" (total {sum(dc.values()):.4f})")
        out += "\n" + "\n".join(lines)
    return out
