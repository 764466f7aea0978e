"""Sensor mounting: HIL_SENSOR carries each part's readings in the part's own axes, as a flight controller's
drivers report them before the board rotation (`[sensors] orientation_deg` = [roll, pitch, yaw] body ->
sensor, ZYX; `emulator.sensors._util.dcm_body_to_sensor`). The filter works in body axes, so the readings of
a part mounted turned are turned back with the configured mounting: v_body = C v_sensor, C = the
body-from-sensor rotation. Both paths of the estimator (`Estimator._process` for decoded ticks,
`Estimator.feed_many` for the compiled path's rows) use the same scalar formula, so they agree to the last
bit; a part mounted along the body axes is left untouched.

The saturation checks (`estimator.saturation`) then see body-axis components: exact for mountings in steps
of 90 deg, an underestimate of a clipped axis's magnitude for a part mounted at another angle.
"""

from __future__ import annotations

import math

import numpy as np

from estimator import ekf as E
from estimator.align import euler_to_quat


def body_from_sensor(orientation_deg) -> np.ndarray | None:
    """C (3, 3) with v_body = C v_sensor for a part mounted at [roll, pitch, yaw] deg (body -> sensor, ZYX);
    None for a part along the body axes."""
    r, p, y = (float(a) for a in orientation_deg)
    if r == 0.0 and p == 0.0 and y == 0.0:
        return None
    c = E.qdcm(euler_to_quat(math.radians(r), math.radians(p), math.radians(y)))
    return np.where(np.abs(c) < 1e-15, 0.0, c)  # exact zeros for right angles


def turn(c: np.ndarray, v) -> tuple[float, float, float]:
    """c @ v for one reading (3,), as `turn_columns` computes it."""
    v0, v1, v2 = float(v[0]), float(v[1]), float(v[2])
    return (c[0, 0] * v0 + c[0, 1] * v1 + c[0, 2] * v2,
            c[1, 0] * v0 + c[1, 1] * v1 + c[1, 2] * v2,
            c[2, 0] * v0 + c[2, 1] * v1 + c[2, 2] * v2)


def turn_columns(c: np.ndarray, rows: np.ndarray, col: int) -> None:
    """Turn the readings in columns col .. col + 2 of rows (n, k) in place: each row as `turn`."""
    v0, v1, v2 = rows[:, col].copy(), rows[:, col + 1].copy(), rows[:, col + 2].copy()
    rows[:, col] = c[0, 0] * v0 + c[0, 1] * v1 + c[0, 2] * v2
    rows[:, col + 1] = c[1, 0] * v0 + c[1, 1] * v1 + c[1, 2] * v2
    rows[:, col + 2] = c[2, 0] * v0 + c[2, 1] * v1 + c[2, 2] * v2
