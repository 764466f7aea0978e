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


def main(args: argparse.Namespace) -> int:
    from rockethil.config import check_config, load_config

    from sim.config import load_sim_config
    from sim.io import format_summary, write_trajectory_csv
    from sim.simulation import decimation, simulate

    raw = load_config(args.config)
    check_config(raw)  # the other packages' tables too: a typo there is an error here as well
    cfg = load_sim_config(raw)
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
