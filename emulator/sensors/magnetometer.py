"""Magnetometer model: the World Magnetic Model field at the vehicle, in the sensor frame, with errors.

Field: WMM (via `pygeomag`, coefficients chosen by the flight year: WMM2025 for 2025-2029) evaluated
at the vehicle's geodetic position on the flight date, in local NED (X north, Y east, Z down = the
truth's NED at the vehicle), converted nT -> T. pygeomag is pure Python (~0.2 ms a call), so it is
evaluated only on the nodes of a coarse geodetic grid anchored at the launch point (default 0.1 deg
in latitude and longitude, 5 km in height; nodes computed lazily and cached) and interpolated
trilinearly. The second derivative of the main field is about 12 F / R^2 ~ 0.015 nT/km^2, so the
interpolation error is below ~0.1 nT (tested), two orders below the noise of the best part (RM3100,
15 nT rms).

The local field departs from the model (the crustal field the model's degree 12 leaves out, and the
model's own error): a constant NED offset per run, drawn by the suite with the model's published error
model at the launch point and date as its 1 sigma (pygeomag `calculate_uncertainty`: WMM2025 137, 89,
141 nT north, east, down) or the configured `[sensors] field_anomaly_sigma_ned_uT`, the same for every
magnetometer of the run. B_ned below is the model's field plus that offset.

Reading (sensor frame, tesla), in this order:
    B_s = soft_iron @ (C_sensor_from_body C_body_from_ned B_ned) + hard_iron + turn-on offset + noise
then saturation at +-range_T (clipped flag) and quantization to resolution_T.
Hard and soft iron are the installed errors (vehicle plus part) expressed in sensor axes.
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass

import numpy as np

from earthmodel import wmm
from earthmodel.geodesy import quat_to_dcm9
from emulator.sensors._util import (
    NormalStream, dcm_body_to_sensor, grid_top, mat3_apply, rotate_ned_to_body, saturate_quantize, sensor_streams,
)
from emulator.sensors.samples import MagSample
from rockethil.errors import ConfigError

NT_TO_T = 1e-9
PREBUILD_ALT_M = 30000.0  # WMM nodes evaluated up front up to this height above the launch point
_NODE_CACHE: dict[tuple, dict] = {}  # grid parameters -> {node index: field (3,)}


def decimal_year(date_iso: str) -> float:
    """Decimal year of an ISO date 'YYYY-MM-DD' (pygeomag's convention: day of year / days in year)."""
    try:
        d = _dt.date.fromisoformat(str(date_iso)[:10])
    except ValueError:
        raise ConfigError(f"date = {date_iso!r}: expected an ISO date such as '2026-06-15'") from None
    from pygeomag import decimal_year_from_date

    return float(decimal_year_from_date(d))


class WmmField:
    """World Magnetic Model field in local NED (tesla) on a lazily evaluated geodetic grid.

    `field_ned_T(lat_deg, lon_deg, alt_m)` takes (N,) arrays and returns (N, 3) [north, east, down].
    `exact_ned_T` evaluates pygeomag directly (for tests).
    """

    def __init__(self, date_iso: str, lat0_deg: float, lon0_deg: float, alt0_m: float,
                 dlat_deg: float = 0.1, dlon_deg: float = 0.1, dalt_m: float = 5000.0, prebuild: bool = True):
        self.year = decimal_year(date_iso)
        try:
            self._gm = wmm.model(int(self.year))
        except ValueError:
            raise ConfigError(f"date = {date_iso!r}: no World Magnetic Model coefficients for that year "
                              "(pygeomag ships 2010-2029)") from None
        self.lat0, self.lon0, self.alt0 = float(lat0_deg), float(lon0_deg), float(alt0_m)
        self.dlat, self.dlon, self.dalt = float(dlat_deg), float(dlon_deg), float(dalt_m)
        # Nodes are a pure function of these parameters: shared by every field of this process with the
        # same grid (Monte Carlo runs, repeated suites), so each node is evaluated once per process.
        grid = (self.year, self.lat0, self.lon0, self.alt0, self.dlat, self.dlon, self.dalt)
        self._nodes: dict[tuple[int, int, int], np.ndarray] = _NODE_CACHE.setdefault(grid, {})
        #: per-cell corner tuples for the scalar tick path (`field_ned_T_one`)
        self._cells: dict[tuple[int, int, int], tuple] = {}
        if prebuild:
            self.prebuild()

    def prebuild(self, alt_above_m: float = PREBUILD_ALT_M, cells_around: int = 1) -> None:
        """Evaluate, now, the nodes of the cells within `cells_around` cells of the launch point in
        latitude and longitude, from one cell below it to `alt_above_m` above it, so that a flight
        there never pays a node's ~0.2-1 ms pygeomag evaluation in the middle of a real-time tick."""
        top = int(math.ceil(max(alt_above_m, 0.0) / self.dalt)) + 1
        r = int(cells_around)
        for i in range(-r, r + 2):
            for j in range(-r, r + 2):
                for k in range(-1, top + 1):
                    self._node((i, j, k))

    def error_sigma_ned_T(self) -> np.ndarray:
        """The model's 1-sigma error (3,) [north, east, down] in tesla at the launch point and date, from its
        published error model (pygeomag `GeoMagResult.calculate_uncertainty`)."""
        r = self._gm.calculate(glat=self.lat0, glon=(self.lon0 + 180.0) % 360.0 - 180.0, alt=self.alt0 / 1000.0,
                               time=self.year, allow_date_outside_lifespan=True)
        u = r.calculate_uncertainty()
        return np.array([u.x, u.y, u.z]) * NT_TO_T

    def exact_ned_T(self, lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
        """WMM field (3,) [north, east, down] in tesla at one geodetic point (height above the ellipsoid)."""
        lon = (float(lon_deg) + 180.0) % 360.0 - 180.0
        alt_km = float(alt_m) / 1000.0  # pygeomag evaluates the series outside its nominal -1..850 km too
        r = self._gm.calculate(glat=float(lat_deg), glon=lon, alt=alt_km, time=self.year, allow_date_outside_lifespan=True)
        return np.array([r.x, r.y, r.z]) * NT_TO_T

    def _node(self, key: tuple[int, int, int]) -> np.ndarray:
        v = self._nodes.get(key)
        if v is None:
            i, j, k = key
            v = self.exact_ned_T(self.lat0 + i * self.dlat, self.lon0 + j * self.dlon, self.alt0 + k * self.dalt)
            self._nodes[key] = v
        return v

    def field_ned_T_one(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """`field_ned_T` of one point in scalar arithmetic (the tick path): the same operations in the
        same order on IEEE doubles, so the value is bit for bit the batch row."""
        u = (lat_deg - self.lat0) / self.dlat
        v = (lon_deg - self.lon0) / self.dlon
        w = (alt_m - self.alt0) / self.dalt
        fi, fj, fk = float(math.floor(u)), float(math.floor(v)), float(math.floor(w))
        fu, fv, fw = u - fi, v - fj, w - fk
        key = (int(fi), int(fj), int(fk))
        corners = self._cells.get(key)
        if corners is None:
            ci, cj, ck = key
            corners = tuple((di, dj, dk, *(float(x) for x in self._node((ci + di, cj + dj, ck + dk))))
                            for di, dj, dk in _CORNERS)
            self._cells[key] = corners
        gu, gv, gw = 1.0 - fu, 1.0 - fv, 1.0 - fw
        x = y = z = 0.0
        for di, dj, dk, cx, cy, cz in corners:
            wgt = (fu if di else gu) * (fv if dj else gv) * (fw if dk else gw)
            x = x + wgt * cx
            y = y + wgt * cy
            z = z + wgt * cz
        return x, y, z

    def field_ned_T(self, lat_deg: np.ndarray, lon_deg: np.ndarray, alt_m: np.ndarray) -> np.ndarray:
        u = (np.asarray(lat_deg, float) - self.lat0) / self.dlat
        v = (np.asarray(lon_deg, float) - self.lon0) / self.dlon
        w = (np.asarray(alt_m, float) - self.alt0) / self.dalt
        i, j, k = np.floor(u), np.floor(v), np.floor(w)
        fu, fv, fw = u - i, v - j, w - k
        key = (i.astype(np.int64) + 4096) * (1 << 26) + (j.astype(np.int64) + 4096) * (1 << 13) + (k.astype(np.int64) + 4096)
        uniq, inv = np.unique(key, return_inverse=True)
        inv = inv.reshape(-1)
        corners = np.empty((len(uniq), 8, 3))
        for c, kk in enumerate(uniq.tolist()):
            ci, cj, ck = kk // (1 << 26) - 4096, (kk // (1 << 13)) % (1 << 13) - 4096, kk % (1 << 13) - 4096
            for n, (di, dj, dk) in enumerate(_CORNERS):
                corners[c, n] = self._node((ci + di, cj + dj, ck + dk))
        vals = corners[inv]  # (N, 8, 3)
        out = np.zeros((len(u), 3))
        for n, (di, dj, dk) in enumerate(_CORNERS):
            wgt = (fu if di else 1.0 - fu) * (fv if dj else 1.0 - fv) * (fw if dk else 1.0 - fw)
            out = out + wgt[:, None] * vals[:, n, :]
        return out


_CORNERS = [(a, b, c) for a in (0, 1) for b in (0, 1) for c in (0, 1)]


@dataclass(frozen=True)
class MagConfig:
    """One magnetometer instance (tesla, sensor frame)."""

    preset: str
    range_T: float  # saturation +-
    resolution_T: float = 0.0
    noise_rms_T: float = 0.0  # white noise per axis per sample at the configured rate
    turn_on_offset_T: float = 0.0  # 1-sigma of the offset drawn at each run start
    hard_iron_T: tuple = (0.0, 0.0, 0.0)
    soft_iron: tuple = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    rate_hz: float = 100.0
    instance: int = 0
    orientation_deg: tuple = (0.0, 0.0, 0.0)


class MagModel:
    """One magnetometer instance; `measure(cols)` turns N truth rows into N readings (stateful)."""

    kind = "mag"
    columns = 3

    def __init__(self, cfg: MagConfig, seed: int, dt_s: float, wmm: WmmField, anomaly_ned_T=(0.0, 0.0, 0.0)):
        self.cfg = cfg
        rng_on, self.rng = sensor_streams(seed, "mag", cfg.instance)
        self.wmm = wmm
        #: the local field's departure from the model, NED tesla (the suite's draw for the run)
        self.anomaly_ned_T = np.asarray(anomaly_ned_T, dtype=np.float64).reshape(3)
        self._anom = tuple(float(v) for v in self.anomaly_ned_T)
        self.c_s_b = dcm_body_to_sensor(cfg.orientation_deg)
        self.soft = np.asarray(cfg.soft_iron, float)
        self.offset = np.asarray(cfg.hard_iron_T, float) + cfg.turn_on_offset_T * rng_on.standard_normal(3)
        self.noise = NormalStream(self.rng, 3)  # one row of 3 normals per sample, drawn ahead in blocks
        # scalar copies for the tick path
        self._csb = tuple(tuple(float(x) for x in row) for row in self.c_s_b)
        self._soft = tuple(tuple(float(x) for x in row) for row in self.soft)
        self._off = tuple(float(x) for x in self.offset)
        self._top = grid_top(cfg.range_T, cfg.resolution_T) if cfg.resolution_T > 0.0 else cfg.range_T

    def tick(self, truth, t_us: int) -> MagSample:
        """One sample from one truth tick in scalar arithmetic: bit for bit the row `measure` gives."""
        cfg = self.cfg
        r2d = 180.0 / math.pi
        n_, e_, d_ = self.wmm.field_ned_T_one(float(truth.lat_rad) * r2d, float(truth.lon_rad) * r2d, float(truth.alt_m))
        a = self._anom
        n_, e_, d_ = n_ + a[0], e_ + a[1], d_ + a[2]
        w, x, y, z = truth.q_body_to_ned.tolist()
        # rotate_ned_to_body
        c00, c01, c02, c10, c11, c12, c20, c21, c22 = quat_to_dcm9.py_func(w, x, y, z)
        b0 = c00 * n_ + c10 * e_ + c20 * d_
        b1 = c01 * n_ + c11 * e_ + c21 * d_
        b2 = c02 * n_ + c12 * e_ + c22 * d_
        m = self._csb
        s0 = m[0][0] * b0 + m[0][1] * b1 + m[0][2] * b2
        s1 = m[1][0] * b0 + m[1][1] * b1 + m[1][2] * b2
        s2 = m[2][0] * b0 + m[2][1] * b1 + m[2][2] * b2
        m = self._soft
        o = self._off
        nz = self.noise.take(1)[0].tolist()
        sig = cfg.noise_rms_T
        ys = (m[0][0] * s0 + m[0][1] * s1 + m[0][2] * s2 + o[0] + sig * nz[0],
              m[1][0] * s0 + m[1][1] * s1 + m[1][2] * s2 + o[1] + sig * nz[1],
              m[2][0] * s0 + m[2][1] * s1 + m[2][2] * s2 + o[2] + sig * nz[2])
        rng_, res, top = cfg.range_T, cfg.resolution_T, self._top
        clipped = False
        out = np.empty(3)
        for i, v in enumerate(ys):
            if abs(v) >= rng_:  # saturate_quantize, one value
                clipped = True
                out[i] = math.copysign(top, v)
            elif res > 0.0:
                q = math.floor(v / res + 0.5) * res if math.isfinite(v) else v
                out[i] = -top if q < -top else (top if q > top else q)
            else:
                out[i] = v
        return MagSample(t_us, cfg.instance, out, clipped)

    def measure(self, cols: dict) -> dict:
        """cols: ``t_us``, ``lat_rad``, ``lon_rad``, ``alt_m`` (N,), ``q_body_to_ned`` (N, 4).

        Returns ``t_us``, ``field_T`` (N, 3) sensor frame, ``clipped`` (N,), and ``field_true_T`` (N, 3),
        the error-free field in the sensor frame (for tests and truth logging).
        """
        cfg = self.cfg
        n = len(cols["t_us"])
        b_ned = self.wmm.field_ned_T(cols["lat_rad"] * (180.0 / math.pi), cols["lon_rad"] * (180.0 / math.pi), cols["alt_m"])
        b_ned = b_ned + self.anomaly_ned_T
        b_s = mat3_apply(self.c_s_b, rotate_ned_to_body(cols["q_body_to_ned"], b_ned))
        noise = self.noise.take(n)
        y = mat3_apply(self.soft, b_s) + self.offset + cfg.noise_rms_T * noise
        y, clipped = saturate_quantize(y, cfg.range_T, cfg.resolution_T)
        return {"t_us": np.asarray(cols["t_us"], dtype=np.int64), "field_T": y, "clipped": clipped, "field_true_T": b_s}
