"""Fin servo model: HIL_ACTUATOR_CONTROLS.controls[] -> roll/pitch/yaw fin deflection (rad).

Mapping: ``target_i = sign_i * clip(controls[channel_i], -1, 1) * max_deflection_rad`` for i in
(roll, pitch, yaw). Dynamics per axis, each tick of length dt: a first-order lag with time constant
tau, ``d += (target - d) * (1 - exp(-dt / tau))`` (exact discretisation of dd/dt = (target - d)/tau;
tau = 0 follows the target), then the step is limited to ``rate_limit_radps * dt`` and the result to
``+-max_deflection_rad``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ServoConfig:
    channels: tuple[int, int, int] = (0, 1, 2)  # controls[] index for roll, pitch, yaw
    signs: tuple[float, float, float] = (1.0, 1.0, 1.0)
    max_deflection_rad: float = math.radians(25.0)  # covers the thesis manoeuvre (0.4 rad = 22.9 deg)
    rate_limit_radps: float = math.radians(300.0)
    tau_s: float = 0.02


class Servo:
    """Three fin servos. `state_rad` (3,) is the deflection now (roll, pitch, yaw)."""

    def __init__(self, cfg: ServoConfig):
        self.cfg = cfg
        self.state_rad = np.zeros(3)
        self.target_rad: np.ndarray | None = None
        self._idx = np.asarray(cfg.channels, dtype=int)
        self._sign = np.asarray(cfg.signs, dtype=float)

    def target_from_controls(self, controls) -> np.ndarray | None:
        """Fin targets (rad) from a controls[16] array; None if a used channel is not finite."""
        c = np.asarray(controls, dtype=float)
        if c.shape[0] <= int(self._idx.max()):
            return None
        u = c[self._idx]
        if not np.all(np.isfinite(u)):
            return None
        return self._sign * np.clip(u, -1.0, 1.0) * self.cfg.max_deflection_rad

    def command(self, controls) -> bool:
        """Set the target from controls[]; False (target unchanged) if the command is invalid."""
        t = self.target_from_controls(controls)
        if t is None:
            return False
        self.target_rad = t
        return True

    def release(self, current_rad) -> None:
        """Stop commanding (disarmed): track the deflection the simulator applies."""
        self.target_rad = None
        self.state_rad = np.asarray(current_rad, dtype=float).copy()

    def step(self, dt_s: float) -> np.ndarray:
        """Advance dt_s seconds toward the target; return the deflection (rad, (3,))."""
        if self.target_rad is None:
            return self.state_rad
        cfg = self.cfg
        alpha = 1.0 if cfg.tau_s <= 0 else 1.0 - math.exp(-dt_s / cfg.tau_s)
        delta = (self.target_rad - self.state_rad) * alpha
        lim = cfg.rate_limit_radps * dt_s
        delta = np.clip(delta, -lim, lim)
        self.state_rad = np.clip(self.state_rad + delta, -cfg.max_deflection_rad, cfg.max_deflection_rad)
        return self.state_rad
