"""`rockethil sensors`: record every sensor's readings for the configured flight or at rest on the rail.

Output: one NumPy ``.npz`` archive (``--out FILE``; ``.npz`` appended if missing) holding, for each
sensor (``imu0``, ``imu1``, ``mag0``, ``baro0``, ``gps0``, ...), its columns as ``SENSOR/COLUMN`` arrays
with a leading sample axis: each sensor has its own ``SENSOR/t_us`` (int64 microseconds of simulation
time; GPS also ``gps0/t_deliver_us``). SI units, sensor frames: ``accel_mps2``, ``gyro_radps``,
``temperature_degc``, ``field_T``, ``pressure_pa``, ``lat_deg``/``lon_deg``/``alt_m``, ``v_ned_mps``,
``eph_m``... (see `emulator.sensors.suite`). ``meta`` holds a JSON string: seed, the run meta, the
sensors' presets and rates. Read with ``numpy.load(FILE)``.
Only the standard library is imported at module level (the CLI starts fast).
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE", default=None, help="TOML configuration (default: built-in thesis rocket)")
    parser.add_argument("--duration", metavar="S", type=float, default=None,
                        help="seconds to record (flight: stop early; --static: record length, default 60)")
    parser.add_argument("--static", action="store_true", help="the vehicle standing still on the launch rail (batch, fast)")
    parser.add_argument("--seed", metavar="N", type=int, default=0, help="run seed (default 0)")
    parser.add_argument("--out", metavar="FILE", required=True, help="output .npz archive")


def main(args: argparse.Namespace) -> int:
    import json
    import time
    from pathlib import Path

    import numpy as np

    from emulator.sensors.config import load_sensor_config
    from emulator.sensors.static import rail_trajectory
    from emulator.sensors.suite import SensorSuite
    from rockethil.config import check_config, load_config
    from rockethil.errors import UserError

    if args.duration is not None and not args.duration > 0:
        raise UserError(f"--duration = {args.duration!r}: expected a number of seconds > 0")
    out = Path(args.out)
    if out.suffix != ".npz":
        out = out.with_name(out.name + ".npz")
    if not out.parent.exists():
        raise UserError(f"--out = {args.out!r}: folder {str(out.parent)!r} does not exist")
    raw = load_config(args.config)
    check_config(raw)  # every table, not only this command's
    scfg = load_sensor_config(raw)
    from sim.config import load_sim_config

    sim_cfg = load_sim_config(raw)
    t0 = time.perf_counter()
    if args.static:
        from sim.simulation import Simulation

        sim = Simulation(sim_cfg)  # only for the run meta and the CG on the rail
        lc = sim_cfg.launch
        traj = rail_trajectory(dict(sim.meta), args.duration or 60.0, sim_cfg.simulation.dt_us,
                               rail_elevation_deg=lc.elevation_deg, rail_azimuth_deg=lc.azimuth_deg,
                               cg_from_nose_m=float(sim.truth().cg_from_nose_m))
    else:
        from sim.simulation import simulate

        traj = simulate(sim_cfg)
        if args.duration is not None:
            n = int(np.searchsorted(traj.t_us, int(round(args.duration * 1e6)), side="right"))
            traj = traj.slice(slice(0, max(n, 1)))
    t1 = time.perf_counter()
    suite = SensorSuite(scfg, args.seed, traj.meta, int(traj.meta["dt_us"]))
    rec = suite.batch(traj)
    t2 = time.perf_counter()
    arrays = {f"{name}/{col}": v for name, cols in rec.items() for col, v in cols.items()}
    meta = {
        "seed": args.seed,
        "static": bool(args.static),
        "run": {k: v for k, v in traj.meta.items() if isinstance(v, (int, float, str, bool))},
        "sensors": {name: {"preset": m.cfg.preset, "rate_hz": m.cfg.rate_hz, "instance": m.cfg.instance}
                    for name, _, m, _ in suite.sensors},
    }
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez(out, **arrays)
    span = (int(traj.t_us[-1]) - int(traj.t_us[0])) * 1e-6
    counts = ", ".join(f"{k} {len(v.get('t_us', []))}" for k, v in rec.items())
    print(f"wrote {out}: {counts} samples over {span:g} s "
          f"(truth {t1 - t0:.2f} s, sensors {t2 - t1:.2f} s)")
    return 0
