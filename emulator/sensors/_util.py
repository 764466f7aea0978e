"""Shared helpers of the sensor models: random streams, rotations, recursive filters, sampling.

Everything here works on a leading sample axis of any length N (N = 1 in tick mode), using only
element-wise IEEE arithmetic (no BLAS, no SIMD transcendental functions on truth-dependent paths), so
one tick computed alone gives bit-for-bit the value of the same row computed in a batch.
"""

from __future__ import annotations

import math

import numpy as np

from earthmodel.geodesy import quat_to_dcm9
from rockethil.errors import ConfigError

G0_MPS2 = 9.80665  # standard gravity (used only to convert datasheet "g" and "mg" figures)
DEG = np.pi / 180.0

#: Stream ids by sensor kind: SeedSequence([seed, KIND * 100 + instance]); adding a sensor never
#: changes the readings of another.
STREAM_KIND = {"imu": 1, "mag": 2, "baro": 3, "gps": 4}


def sensor_streams(seed: int, kind: str, instance: int, n: int = 2) -> tuple[np.random.Generator, ...]:
    """`n` independent generators of one sensor: (turn-on draws, per-sample noise[, bias-process knots]).

    Derived as ``SeedSequence([seed, STREAM_KIND[kind] * 100 + instance]).spawn(n)``; never the global RNG.
    """
    ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFFFFFFFFFF, STREAM_KIND[kind] * 100 + int(instance)])
    return tuple(np.random.Generator(np.random.PCG64(c)) for c in ss.spawn(n))


class NormalStream:
    """Rows of standard normals from one generator, drawn ahead in blocks.

    `take(n)` returns the next n rows (n, cols). numpy's Generator fills arrays sequentially, so the rows
    are the same whatever the block sizes: one row per tick and one call for a whole flight agree bit
    for bit (tested). Blocks amortise the per-call cost in tick mode.
    """

    def __init__(self, rng: np.random.Generator, cols: int, block: int = 1024):
        self.rng, self.cols, self.block = rng, int(cols), int(block)
        self._buf = np.empty((0, self.cols))
        self._pos = 0

    def take(self, n: int) -> np.ndarray:
        avail = self._buf.shape[0] - self._pos
        if n <= avail:
            out = self._buf[self._pos:self._pos + n]
            self._pos += n
            return out
        head = self._buf[self._pos:]
        if n > self.block:  # a batch: draw what is missing in one call, keep nothing ahead
            new = self.rng.standard_normal((n - avail, self.cols))
            out = np.concatenate([head, new]) if avail else new
            self._buf, self._pos = np.empty((0, self.cols)), 0
            return out
        self._buf = np.concatenate([head, self.rng.standard_normal((self.block, self.cols))])
        self._pos = n
        return self._buf[:n]

    def prefetch(self, rows: int = 1) -> None:
        """Draw the next block now if fewer than `rows` rows are left (the same numbers, drawn earlier: a
        caller with idle time, the real-time link after a send, spares the tick that would draw them)."""
        if self._buf.shape[0] - self._pos < rows:
            self._buf = np.concatenate([self._buf[self._pos:], self.rng.standard_normal((self.block, self.cols))])
            self._pos = 0


def mat3_apply(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    """y = m @ v for v of shape (N, 3) and a fixed (3, 3) matrix m, by explicit element-wise sums."""
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    return np.stack(
        [m[0, 0] * x + m[0, 1] * y + m[0, 2] * z, m[1, 0] * x + m[1, 1] * y + m[1, 2] * z, m[2, 0] * x + m[2, 1] * y + m[2, 2] * z],
        axis=1,
    )


def rotate_ned_to_body(q_body_to_ned: np.ndarray, v_ned: np.ndarray) -> np.ndarray:
    """v_body = C(q)^T v_ned for Hamilton q = [w, x, y, z] (v_ned = q v_body q^-1). Shapes (N, 4), (N, 3)."""
    w, x, y, z = q_body_to_ned[:, 0], q_body_to_ned[:, 1], q_body_to_ned[:, 2], q_body_to_ned[:, 3]
    # C_body_to_ned (Sola 2017, eq. 115), rows are NED axes; C^T maps NED -> body.
    c00, c01, c02, c10, c11, c12, c20, c21, c22 = quat_to_dcm9.py_func(w, x, y, z)
    n, e, d = v_ned[:, 0], v_ned[:, 1], v_ned[:, 2]
    return np.stack([c00 * n + c10 * e + c20 * d, c01 * n + c11 * e + c21 * d, c02 * n + c12 * e + c22 * d], axis=1)


def rotate_body_to_ned(q_body_to_ned: np.ndarray, v_body: np.ndarray) -> np.ndarray:
    """v_ned = C(q) v_body for Hamilton q = [w, x, y, z]. Shapes (N, 4), (N, 3) -> (N, 3)."""
    w, x, y, z = q_body_to_ned[:, 0], q_body_to_ned[:, 1], q_body_to_ned[:, 2], q_body_to_ned[:, 3]
    a, b, c = v_body[:, 0], v_body[:, 1], v_body[:, 2]
    c00, c01, c02, c10, c11, c12, c20, c21, c22 = quat_to_dcm9.py_func(w, x, y, z)
    return np.stack([c00 * a + c01 * b + c02 * c, c10 * a + c11 * b + c12 * c, c20 * a + c21 * b + c22 * c], axis=1)


def dcm_body_to_sensor(orientation_deg: list[float] | np.ndarray) -> np.ndarray:
    """Rotation matrix C_sensor_from_body (3, 3) from mounting Euler angles [roll, pitch, yaw] in degrees.

    Aerospace ZYX sequence: the sensor axes are the body axes turned by yaw about z, then pitch about
    the new y, then roll about the new x; v_sensor = C v_body with C = R_x(roll) R_y(pitch) R_z(yaw)
    (passive rotations, Stevens & Lewis eq. 1.3-20).
    """
    r, p, y = (float(a) * DEG for a in orientation_deg)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cp * cy, cp * sy, -sp],
            [sr * sp * cy - cr * sy, sr * sp * sy + cr * cy, sr * cp],
            [cr * sp * cy + sr * sy, cr * sp * sy - sr * cy, cr * cp],
        ]
    )


def ar1(drive: np.ndarray, a: float | np.ndarray, y_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First-order recursion y_k = a y_{k-1} + drive_k along axis 0, starting from y_prev (shape drive[0]).

    One row (tick mode) is computed as drive + a * y_prev directly: the arithmetic of scipy's
    direct-form-II-transposed loop, so one row at a time equals one call on all rows bit for bit.
    Returns (y with drive's shape, last y).
    """
    if drive.shape[0] == 0:
        return drive.copy(), y_prev
    if drive.shape[0] == 1:  # tick mode: the same arithmetic as lfilter's loop, drive + a * y_prev
        y = drive + a * np.asarray(y_prev)
        return y, y[-1].copy() if drive.ndim > 1 else float(y[-1])
    from scipy.signal import lfilter  # batches only: the live (tick) path starts without scipy.signal

    if np.ndim(a) == 0 and drive.ndim == 2:
        af = float(a)
        out, _ = lfilter([1.0], [1.0, -af], drive, axis=0, zi=(af * np.asarray(y_prev, float))[None, :])
        return out, out[-1].copy()
    a = np.broadcast_to(np.asarray(a, dtype=float), drive.shape[1:])
    if drive.ndim == 1:
        y, _ = lfilter([1.0], [1.0, -float(a)], drive, zi=[float(a) * float(y_prev)])
        return y, y[-1]
    out = np.empty_like(drive)
    for j in range(drive.shape[1]):
        aj = float(a[j])
        out[:, j], _ = lfilter([1.0], [1.0, -aj], drive[:, j], zi=[aj * float(y_prev[j])])
    return out, out[-1].copy()


def saturate_quantize(y: np.ndarray, range_: float, resolution: float) -> tuple[np.ndarray, np.ndarray]:
    """Saturate at +-range_ and quantize to the resolution grid; returns (reading, clipped per row).

    A value at or beyond the range reads exactly the extreme grid reading `grid_top` (the range itself
    when it lies on the grid, else the last grid point inside it) and is flagged; any other value is
    rounded half up, res * floor(y / res + 0.5). resolution 0 means no quantization.
    """
    sat = np.abs(y) >= range_
    if resolution > 0.0:
        top = grid_top(range_, resolution)
        out = np.clip(np.floor(y / resolution + 0.5) * resolution, -top, top)
    else:
        top = range_
        out = y.copy()
    out = np.where(sat, np.copysign(top, y), out)
    clipped = sat.any(axis=1) if out.ndim == 2 else sat
    return out, clipped


def grid_top(range_: float, resolution: float) -> float:
    """Largest reading on the resolution grid inside +-range_ (range_ itself when it is on the grid)."""
    top = resolution * math.floor(range_ / resolution + 1e-9)
    return range_ if abs(top - range_) <= 1e-9 * range_ else top


def sample_period_us(rate_hz: float, dt_us: int, field: str) -> int:
    """Sample period in us for `rate_hz`, which must put samples on the simulation tick grid."""
    period = 1e6 / rate_hz
    p = int(round(period))
    if abs(period - p) > 1e-6 or p % dt_us != 0 or p < dt_us:
        tick_hz = 1e6 / dt_us
        raise ConfigError(
            f"{field} = {rate_hz!r}: expected a rate that divides the simulation tick rate {tick_hz:g} Hz "
            f"(period a whole multiple of {dt_us} us)"
        )
    return p
