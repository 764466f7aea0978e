"""Barometer model: static pressure and temperature of the standard atmosphere at the sensor.

True pressure at the sensor: the truth's `p_static_pa` (US Standard Atmosphere 1976 at the CG)
corrected hydrostatically for the sensor's height offset from the CG,
    p_s = p_cg + rho g0 d_down,   d_down = NED-down component of the lever arm r = C_body_to_ned r_body
(exact to <0.01 Pa for offsets of metres). The port sits in a vented bay, so no dynamic-pressure error is
modelled (static-port position errors are a known omission).

Reading, in order: p = p_s + turn-on offset + drift_k + noise_k, drift a random walk
(drift_k = drift_{k-1} + drift_rw sqrt(dt) w_k, unit Pa/sqrt(s)), then the pressure range: outside
[p_min, p_max] the reading is saturated at the violated limit and `valid` is False (the part returns
nothing useful there; never extrapolated), then quantization to resolution_pa. Temperature: the
ambient static temperature plus self-heating, quantized to temperature_resolution_degc.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from emulator.sensors._util import G0_MPS2, NormalStream, ar1, rotate_body_to_ned, sensor_streams
from emulator.sensors.samples import BaroSample


def _clip(v: float, lo: float, hi: float) -> float:
    """np.clip of one float (NaN stays NaN)."""
    return lo if v < lo else (hi if v > hi else v)


@dataclass(frozen=True)
class BaroConfig:
    """One barometer instance (pascal, degC)."""

    preset: str
    p_min_pa: float
    p_max_pa: float
    resolution_pa: float = 0.0
    noise_rms_pa: float = 0.0  # white noise per sample at the configured rate
    turn_on_offset_pa: float = 0.0  # 1-sigma absolute-accuracy offset drawn per run
    drift_rw_pa_per_sqrt_s: float = 0.0
    temperature_resolution_degc: float = 0.01
    self_heating_degc: float = 0.0
    rate_hz: float = 50.0
    instance: int = 0
    position_m: tuple = (0.0, 0.0, 0.0)  # [aft of nose, y right, z down], m


class BaroModel:
    """One barometer instance; `measure(cols)` turns N truth rows into N readings (stateful)."""

    kind = "baro"
    columns = 2  # [white noise, drift drive]

    def __init__(self, cfg: BaroConfig, seed: int, dt_s: float):
        self.cfg = cfg
        rng_on, self.rng = sensor_streams(seed, "baro", cfg.instance)
        self.offset = cfg.turn_on_offset_pa * float(rng_on.standard_normal())
        self.s_drift = cfg.drift_rw_pa_per_sqrt_s * math.sqrt(dt_s)
        self.drift = 0.0
        self.noise = NormalStream(self.rng, self.columns)  # one row [white, drift drive] per sample

    def tick(self, truth, t_us: int) -> BaroSample:
        """One sample from one truth tick in scalar arithmetic: bit for bit the row `measure` gives."""
        cfg = self.cfg
        w, x, y, z = truth.q_body_to_ned.tolist()
        a = float(truth.cg_from_nose_m) - cfg.position_m[0]
        b = float(cfg.position_m[1])
        c = float(cfg.position_m[2])
        d_down = 2.0 * (x * z - w * y) * a + 2.0 * (y * z + w * x) * b + (w * w - x * x - y * y + z * z) * c
        p_true = float(truth.p_static_pa) + float(truth.rho_kgpm3) * G0_MPS2 * d_down
        n0, n1 = self.noise.take(1)[0].tolist()
        self.drift = self.s_drift * n1 + 1.0 * self.drift  # ar1 with a = 1, one row
        p = p_true + self.offset + self.drift + cfg.noise_rms_pa * n0
        lo, hi = cfg.p_min_pa, cfg.p_max_pa
        valid = p >= lo and p <= hi
        p = _clip(p, lo, hi)
        if cfg.resolution_pa > 0:
            v = p / cfg.resolution_pa + 0.5
            p = _clip(math.floor(v) * cfg.resolution_pa if math.isfinite(v) else v * cfg.resolution_pa, lo, hi)
        temp = float(truth.t_static_k) - 273.15 + cfg.self_heating_degc
        res = cfg.temperature_resolution_degc
        if res > 0:
            v = temp / res + 0.5
            temp = math.floor(v) * res if math.isfinite(v) else v * res
        return BaroSample(t_us, cfg.instance, p, temp, valid)

    def measure(self, cols: dict) -> dict:
        """cols: ``t_us``, ``p_static_pa``, ``t_static_k``, ``rho_kgpm3``, ``cg_from_nose_m`` (N,),
        ``q_body_to_ned`` (N, 4). Returns ``t_us``, ``pressure_pa``, ``temperature_degc``, ``valid`` (N,),
        ``pressure_true_pa`` (N,) (the error-free pressure at the sensor)."""
        cfg = self.cfg
        n = len(cols["t_us"])
        r_body = np.stack(
            [cols["cg_from_nose_m"] - cfg.position_m[0], np.full(n, float(cfg.position_m[1])), np.full(n, float(cfg.position_m[2]))],
            axis=1,
        )
        d_down = rotate_body_to_ned(cols["q_body_to_ned"], r_body)[:, 2]
        p_true = cols["p_static_pa"] + cols["rho_kgpm3"] * G0_MPS2 * d_down
        noise = self.noise.take(n)
        drift, self.drift = ar1(self.s_drift * noise[:, 1], 1.0, self.drift)
        p = p_true + self.offset + drift + cfg.noise_rms_pa * noise[:, 0]
        valid = (p >= cfg.p_min_pa) & (p <= cfg.p_max_pa)
        p = np.clip(p, cfg.p_min_pa, cfg.p_max_pa)
        if cfg.resolution_pa > 0:
            p = np.clip(np.floor(p / cfg.resolution_pa + 0.5) * cfg.resolution_pa, cfg.p_min_pa, cfg.p_max_pa)
        temp = cols["t_static_k"] - 273.15 + cfg.self_heating_degc
        res = cfg.temperature_resolution_degc
        if res > 0:
            temp = np.floor(temp / res + 0.5) * res
        return {"t_us": np.asarray(cols["t_us"], dtype=np.int64), "pressure_pa": p, "temperature_degc": temp,
                "valid": valid, "pressure_true_pa": p_true}
