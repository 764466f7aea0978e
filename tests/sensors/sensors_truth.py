"""Hand-made truth for the sensor tests: at rest on a vertical rail, free fall, constant rotation."""

from __future__ import annotations

import numpy as np

from emulator.sensors.static import rail_trajectory
from sim.truth import Trajectory

META = dict(launch_lat_deg=38.6, launch_lon_deg=33.6, launch_alt_m=930.0, earth_model="wgs84",
            date="2026-08-25", dt_us=1000)


def make_traj(n: int, dt_us: int = 1000, **cols) -> Trajectory:
    """A Trajectory of n rows (vertical rocket on the rail at rest as the base), with columns overridden
    by `cols` (each broadcast to n rows)."""
    base = rail_trajectory(META, (n - 1) * dt_us * 1e-6, dt_us)
    kw = {name: np.array(np.broadcast_to(getattr(base, name), getattr(base, name).shape)) for name in Trajectory.column_names()}
    for k, v in cols.items():
        v = np.asarray(v, dtype=kw[k].dtype)
        kw[k] = np.array(np.broadcast_to(v, kw[k].shape))
    return Trajectory(**kw, meta=dict(base.meta))
