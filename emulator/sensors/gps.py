"""GNSS receiver model: geodetic position with Gauss-Markov error, white velocity error, fix logic.

Position error per local NED axis (metres), first-order Gauss-Markov with MATLAB gpsSensor DecayFactor
semantics (k = correlation of consecutive samples; reference/sensors.md):
    e_k = k e_{k-1} + sigma sqrt(1 - k^2) w_k,   e_0 ~ N(0, sigma^2)
so each axis is stationary with standard deviation sigma (N and E: `horizontal_accuracy_m`, per axis;
D: `vertical_accuracy_m`) and lag-1 autocorrelation k. k = `decay_factor` if given, else
exp(-1 / (rate_hz * correlation_time_s)). (MATLAB drives its recursion with sigma w_k unscaled; here the
accuracy parameters are the stationary 1-sigma errors, which is what eph/epv report.)
Velocity error: white, `velocity_accuracy_mps` per NED axis.

Antenna lever arm: the receiver reports the antenna's position and velocity. With the antenna at
`position_m` = [metres aft of the nose tip, right, down] and the centre of mass at `cg_from_nose_m`
(truth), the lever arm in body axes is r = [cg - x, y, z] and (rigid body, Titterton & Weston sec. 11.2.2)
    p_ant = p_cg + C r,    v_ant = v_cg + C (omega x r + r')       (C = C_body_to_ned)
with omega the truth's body rate (`omega_body_radps`, inertial; the Earth-rate part of omega x r is
below 0.1 mm/s for a lever arm of 1 m and is kept) and r' = [cg', 0, 0] the motion of the structure
relative to the burning vehicle's centre of mass (the truth's `cg_rate_mps`). `position_m` None: at the centre of mass (no lever
arm); the `[sensors]` reader puts a receiver without a position at the primary IMU (`config`).
The fix logic below uses the centre of mass's acceleration.

Reported position: lat/lon/height of truth + error, with the NED metres turned into geodetic increments
by the WGS84 radii of curvature (dlat = e_n / (M + h), dlon = e_e / ((N + h) cos lat), dh = -e_d).
The error keeps evolving during an outage (the receiver's error state is not reset).

Fix logic, evaluated at every measurement epoch: the fix is lost (fix_type 0, position/velocity NaN,
0 satellites) while the receiver's dynamic model is exceeded (|a| > max_accel_mps2 with a the
kinematic acceleration C(q) f_body + g_ned, horizontal speed > max_horizontal_speed_mps,
|v_down| > max_vertical_speed_mps, height > max_altitude_m) or the export limit applies (speed >
export_speed_mps AND (or OR, `export_logic`) height > export_altitude_m). Once every condition has been
clear for `reacquisition_s`, the fix returns (3D). Conditions between epochs are not seen.
Delivery: the fix measured at t_us is output at t_deliver_us = t_us + latency (latency on the tick grid).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from emulator.sensors._util import NormalStream, ar1, rotate_body_to_ned, sensor_streams
from emulator.sensors.samples import GpsSample

WGS84_A_M = 6378137.0
WGS84_E2 = 6.69437999014e-3


@dataclass(frozen=True)
class GpsConfig:
    """One GNSS receiver instance (SI)."""

    preset: str
    horizontal_accuracy_m: float  # stationary 1-sigma position error per horizontal axis
    vertical_accuracy_m: float
    velocity_accuracy_mps: float  # 1-sigma white velocity error per axis
    decay_factor: float | None = None  # per-sample Gauss-Markov correlation; None: from correlation_time_s
    correlation_time_s: float = 60.0
    rate_hz: float = 10.0
    latency_s: float = 0.0
    satellites: int = 14
    max_accel_mps2: float = math.inf
    max_horizontal_speed_mps: float = math.inf
    max_vertical_speed_mps: float = math.inf
    max_altitude_m: float = math.inf
    export_limit: bool = True
    export_speed_mps: float = 515.0
    export_altitude_m: float = 18000.0
    export_logic: str = "and"  # "and" | "or"
    reacquisition_s: float = 1.0
    instance: int = 0
    #: antenna position [m aft of the nose tip, m right, m down]; None: at the centre of mass
    position_m: tuple | None = None

    def k(self) -> float:
        """Per-sample decay factor."""
        if self.decay_factor is not None:
            return float(self.decay_factor)
        return math.exp(-1.0 / (self.rate_hz * self.correlation_time_s))


class GpsModel:
    """One receiver; `measure(cols)` turns N epochs (truth rows at measurement times) into N fixes."""

    kind = "gps"
    columns = 6  # [position GM drive N, E, D, velocity white N, E, D]

    def __init__(self, cfg: GpsConfig, seed: int, latency_us: int):
        self.cfg = cfg
        self.latency_us = int(latency_us)
        rng_on, self.rng = sensor_streams(seed, "gps", cfg.instance)
        self.sigma = np.array([cfg.horizontal_accuracy_m, cfg.horizontal_accuracy_m, cfg.vertical_accuracy_m])
        self.kf = cfg.k()
        self.err = self.sigma * rng_on.standard_normal(3)  # stationary start
        self.fixed = True
        self.clear_since_us: int | None = None
        self.noise = NormalStream(self.rng, self.columns)  # one row of 6 normals per epoch
        self._s_gm = tuple(float(x) for x in self.sigma * math.sqrt(1.0 - self.kf * self.kf))

    def _fix_state(self, bad: bool, t_us: int, reacq_us: int) -> bool:
        """One step of the fix state machine (see the module docstring)."""
        if bad:
            self.fixed = False
            self.clear_since_us = None
        elif not self.fixed:
            if self.clear_since_us is None:
                self.clear_since_us = t_us
            if t_us - self.clear_since_us >= reacq_us:
                self.fixed = True
                self.clear_since_us = None
        return self.fixed

    def tick(self, truth, t_us: int) -> GpsSample:
        """One epoch from one truth tick in scalar arithmetic: bit for bit the row `measure` gives."""
        cfg = self.cfg
        n0, n1, n2, n3, n4, n5 = self.noise.take(1)[0].tolist()
        k = self.kf
        e_prev = self.err.tolist()
        s0, s1, s2 = self._s_gm
        e0 = s0 * n0 + k * e_prev[0]  # ar1, one row: drive + a * y_prev
        e1 = s1 * n1 + k * e_prev[1]
        e2 = s2 * n2 + k * e_prev[2]
        self.err = np.array([e0, e1, e2])
        vt0, vt1, vt2 = truth.v_ned_mps.tolist()
        va = cfg.velocity_accuracy_mps
        w, x, y, z = truth.q_body_to_ned.tolist()
        o0 = o1 = o2 = 0.0
        if cfg.position_m is not None:  # antenna lever arm (module docstring), as `_lever` row by row
            r0 = float(truth.cg_from_nose_m) - float(cfg.position_m[0])
            r1, r2 = float(cfg.position_m[1]), float(cfg.position_m[2])
            p, q, rr = truth.omega_body_radps.tolist()
            c0, c1, c2 = q * r2 - rr * r1 + float(truth.cg_rate_mps), rr * r0 - p * r2, p * r1 - q * r0
            o0 = (w * w + x * x - y * y - z * z) * r0 + 2.0 * (x * y - w * z) * r1 + 2.0 * (x * z + w * y) * r2
            o1 = 2.0 * (x * y + w * z) * r0 + (w * w - x * x + y * y - z * z) * r1 + 2.0 * (y * z - w * x) * r2
            o2 = 2.0 * (x * z - w * y) * r0 + 2.0 * (y * z + w * x) * r1 + (w * w - x * x - y * y + z * z) * r2
            vt0 += (w * w + x * x - y * y - z * z) * c0 + 2.0 * (x * y - w * z) * c1 + 2.0 * (x * z + w * y) * c2
            vt1 += 2.0 * (x * y + w * z) * c0 + (w * w - x * x + y * y - z * z) * c1 + 2.0 * (y * z - w * x) * c2
            vt2 += 2.0 * (x * z - w * y) * c0 + 2.0 * (y * z + w * x) * c1 + (w * w - x * x - y * y + z * z) * c2
        v0, v1, v2 = vt0 + va * n3, vt1 + va * n4, vt2 + va * n5
        a, b, c = truth.f_body_mps2.tolist()
        g0, g1, g2 = truth.g_ned_mps2.tolist()
        a0 = (w * w + x * x - y * y - z * z) * a + 2.0 * (x * y - w * z) * b + 2.0 * (x * z + w * y) * c + g0
        a1 = 2.0 * (x * y + w * z) * a + (w * w - x * x + y * y - z * z) * b + 2.0 * (y * z - w * x) * c + g1
        a2 = 2.0 * (x * z - w * y) * a + 2.0 * (y * z + w * x) * b + (w * w - x * x - y * y + z * z) * c + g2
        a_mag = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        vt0, vt1, vt2 = truth.v_ned_mps.tolist()  # the fix logic: the centre of mass
        v_h = math.sqrt(vt0 * vt0 + vt1 * vt1)
        speed = math.sqrt(vt0 * vt0 + vt1 * vt1 + vt2 * vt2)
        alt = float(truth.alt_m)
        bad = (a_mag > cfg.max_accel_mps2) or (v_h > cfg.max_horizontal_speed_mps) or (abs(vt2) > cfg.max_vertical_speed_mps)
        bad = bad or alt > cfg.max_altitude_m
        if cfg.export_limit:
            if cfg.export_logic == "and":
                bad = bad or ((speed > cfg.export_speed_mps) and (alt > cfg.export_altitude_m))
            else:
                bad = bad or (speed > cfg.export_speed_mps) or (alt > cfg.export_altitude_m)
        fixed = self._fix_state(bad, int(t_us), int(round(cfg.reacquisition_s * 1e6)))
        lat = float(truth.lat_rad)
        sin_lat, cos_lat = math.sin(lat), math.cos(lat)
        den = 1.0 - WGS84_E2 * sin_lat * sin_lat
        r_n = WGS84_A_M / math.sqrt(den)
        r_m = r_n * (1.0 - WGS84_E2) / den
        lat_deg = (lat + (e0 + o0) / (r_m + alt)) * (180.0 / math.pi)
        lon_deg = (float(truth.lon_rad) + (e1 + o1) / ((r_n + alt) * cos_lat)) * (180.0 / math.pi)
        alt_m = alt - (e2 + o2)
        nan = 1.0 if fixed else math.nan
        return GpsSample(
            t_us=t_us, t_deliver_us=t_us + self.latency_us, instance=cfg.instance, fix_type=3 if fixed else 0,
            lat_deg=lat_deg * nan, lon_deg=lon_deg * nan, alt_m=alt_m * nan,
            v_ned_mps=np.array([v0 * nan, v1 * nan, v2 * nan]), eph_m=cfg.horizontal_accuracy_m * nan,
            epv_m=cfg.vertical_accuracy_m * nan, sacc_mps=cfg.velocity_accuracy_mps * nan,
            satellites=cfg.satellites if fixed else 0)

    def _lever(self, cols: dict, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(C r, C (omega x r + r')) per row (N, 3) in NED: the antenna's offset from the centre of mass
        and its velocity relative to it (zeros without an antenna position)."""
        pos = self.cfg.position_m
        if pos is None:
            return np.zeros((n, 3)), np.zeros((n, 3))
        r = np.empty((n, 3))
        r[:, 0] = np.asarray(cols["cg_from_nose_m"], float) - float(pos[0])
        r[:, 1] = float(pos[1])
        r[:, 2] = float(pos[2])
        w = np.asarray(cols["omega_body_radps"], float)
        cgr = np.asarray(cols["cg_rate_mps"], float) if "cg_rate_mps" in cols else 0.0
        wxr = np.stack([w[:, 1] * r[:, 2] - w[:, 2] * r[:, 1] + cgr, w[:, 2] * r[:, 0] - w[:, 0] * r[:, 2],
                        w[:, 0] * r[:, 1] - w[:, 1] * r[:, 0]], axis=1)
        q = np.asarray(cols["q_body_to_ned"], float)
        return rotate_body_to_ned(q, r), rotate_body_to_ned(q, wxr)

    def measure(self, cols: dict) -> dict:
        """cols: ``t_us``, ``lat_rad``, ``lon_rad``, ``alt_m`` (N,), ``v_ned_mps``, ``f_body_mps2``,
        ``g_ned_mps2`` (N, 3), ``q_body_to_ned`` (N, 4).

        Returns columns ``t_us``, ``t_deliver_us``, ``fix_type``, ``lat_deg``, ``lon_deg``, ``alt_m``,
        ``v_ned_mps`` (N, 3), ``eph_m``, ``epv_m``, ``sacc_mps``, ``satellites``, and ``pos_err_ned_m``
        (N, 3), the position error process (also while no fix).
        """
        cfg = self.cfg
        t_us = np.asarray(cols["t_us"], dtype=np.int64)
        n = len(t_us)
        noise = self.noise.take(n)
        k = self.kf
        err, self.err = ar1(self.sigma * math.sqrt(1.0 - k * k) * noise[:, 0:3], k, self.err)
        off, v_lever = self._lever(cols, n)
        v = (cols["v_ned_mps"] + v_lever) + cfg.velocity_accuracy_mps * noise[:, 3:6]
        # fix conditions
        a_ned = rotate_body_to_ned(cols["q_body_to_ned"], cols["f_body_mps2"]) + cols["g_ned_mps2"]
        vt = cols["v_ned_mps"]
        a_mag = np.sqrt(a_ned[:, 0] ** 2 + a_ned[:, 1] ** 2 + a_ned[:, 2] ** 2)
        v_h = np.sqrt(vt[:, 0] ** 2 + vt[:, 1] ** 2)
        speed = np.sqrt(vt[:, 0] ** 2 + vt[:, 1] ** 2 + vt[:, 2] ** 2)
        alt = np.asarray(cols["alt_m"], float)
        bad = (a_mag > cfg.max_accel_mps2) | (v_h > cfg.max_horizontal_speed_mps) | (np.abs(vt[:, 2]) > cfg.max_vertical_speed_mps)
        bad |= alt > cfg.max_altitude_m
        if cfg.export_limit:
            if cfg.export_logic == "and":
                bad |= (speed > cfg.export_speed_mps) & (alt > cfg.export_altitude_m)
            else:
                bad |= (speed > cfg.export_speed_mps) | (alt > cfg.export_altitude_m)
        reacq_us = int(round(cfg.reacquisition_s * 1e6))
        fixed = np.empty(n, bool)
        for i, (b, t) in enumerate(zip(bad.tolist(), t_us.tolist())):  # the fix state machine (booleans only)
            fixed[i] = self._fix_state(b, t, reacq_us)
        # NED error -> geodetic (per-sample math.* so one epoch and a batch compute identical values)
        lat = np.asarray(cols["lat_rad"], float)
        sin_lat = np.array([math.sin(x) for x in lat.tolist()])
        cos_lat = np.array([math.cos(x) for x in lat.tolist()])
        den = 1.0 - WGS84_E2 * sin_lat * sin_lat
        r_n = WGS84_A_M / np.sqrt(den)  # prime-vertical radius N
        r_m = r_n * (1.0 - WGS84_E2) / den  # meridian radius M
        pe = err + off
        lat_deg = (lat + pe[:, 0] / (r_m + alt)) * (180.0 / math.pi)
        lon_deg = (np.asarray(cols["lon_rad"], float) + pe[:, 1] / ((r_n + alt) * cos_lat)) * (180.0 / math.pi)
        alt_m = alt - pe[:, 2]
        nan = np.where(fixed, 1.0, np.nan)
        return {
            "t_us": t_us,
            "t_deliver_us": t_us + self.latency_us,
            "fix_type": np.where(fixed, 3, 0).astype(np.int64),
            "lat_deg": lat_deg * nan,
            "lon_deg": lon_deg * nan,
            "alt_m": alt_m * nan,
            "v_ned_mps": v * nan[:, None],
            "eph_m": np.full(n, cfg.horizontal_accuracy_m) * nan,
            "epv_m": np.full(n, cfg.vertical_accuracy_m) * nan,
            "sacc_mps": np.full(n, cfg.velocity_accuracy_mps) * nan,
            "satellites": np.where(fixed, cfg.satellites, 0).astype(np.int64),
            "pos_err_ned_m": err,
        }
