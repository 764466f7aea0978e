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


#: --static records at most this long (s): one hour on the rail is 3.6 M ticks at 1 kHz (about 1 GB in
#: memory); a longer record is refused before any work instead of failing on a huge allocation
MAX_STATIC_S = 3600.0


def _check_out(option: str, out) -> None:
    """Fail now, not after the work, when the archive cannot be created (one-line UserError)."""
    import os

    from rockethil.errors import UserError

    parent = out.parent if str(out.parent) else type(out)(".")
    if out.is_dir():
        raise UserError(f"{option} {str(out)!r}: cannot write (is a directory)")
    if not parent.is_dir():
        raise UserError(f"{option} {str(out)!r}: cannot write (no such directory {str(parent)!r})")
    if not os.access(parent, os.W_OK | os.X_OK) or (out.exists() and not os.access(out, os.W_OK)):
        raise UserError(f"{option} {str(out)!r}: cannot write (permission denied)")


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

    import math
    import os

    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise UserError(f"--duration {args.duration!r}: expected a finite number of seconds > 0")
    if args.static and args.duration is not None and args.duration > MAX_STATIC_S:
        raise UserError(f"--duration {args.duration!r}: expected at most {MAX_STATIC_S:g} s with --static "
                        f"({args.duration * 1000:.3g} ticks at 1 kHz would not fit in memory)")
    if args.seed < 0:
        raise UserError(f"--seed {args.seed}: expected an integer >= 0")
    out = Path(args.out)
    if out.suffix != ".npz" and not (out.exists() and not out.is_file()):  # (a device is taken as it is)
        out = out.with_name(out.name + ".npz")
    _check_out("--out", out)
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
    # written whole or not at all: a temporary file in the same folder, renamed over the target
    special = out.exists() and not out.is_file()  # a device (/dev/full) is written directly, never renamed over
    tmp = out if special else out.with_name(f".{out.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
        if not special:
            os.replace(tmp, out)
    except OSError as exc:
        if not special:
            tmp.unlink(missing_ok=True)
        why = "no space left on the device" if exc.errno == 28 else (exc.strerror or str(exc))
        raise UserError(f"--out {str(out)!r}: cannot write ({why})") from None
    span = (int(traj.t_us[-1]) - int(traj.t_us[0])) * 1e-6
    counts = ", ".join(f"{k} {len(v.get('t_us', []))}" for k, v in rec.items())
    print(f"wrote {out}: {counts} samples over {span:g} s "
          f"(truth {t1 - t0:.2f} s, sensors {t2 - t1:.2f} s)")
    return 0
