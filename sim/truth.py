"""The simulator's truth record: what `sim` hands to everything downstream.

`Truth` is one tick (scalars and small arrays); `Trajectory` is many ticks in columns (a leading axis
of length N on every field). Both carry the same field names, so a consumer written for a batch also
works on one tick (`Truth.as_batch()`), and a batch row is a `Truth` (`Trajectory.row(i)`).

Frames and units (SI throughout):
- NED: local north-east-down at the launch point (the origin of `ned_m`), for a flat Earth the
  inertial frame; for round Earths the velocity `v_ned_mps` is relative to the Earth, resolved in the
  local NED frame at the vehicle's current position.
- body: x forward along the rocket's axis (towards the nose), y right, z down (FRD).
- `q_body_to_ned`: Hamilton quaternion [w, x, y, z] with v_ned = q * v_body * q^-1, NED at the vehicle.
- `omega_body_radps`: body angular rate relative to the inertial frame, in body axes (what a gyro
  senses; includes Earth rotation when the Earth model rotates).
- `f_body_mps2`: specific force at the centre of mass in body axes (non-gravitational acceleration,
  what an ideal accelerometer at the CG reads: +g along -z_ned at rest, i.e. about +9.81 on body x
  for a vertical rocket).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from enum import IntEnum

import numpy as np


class FlightPhase(IntEnum):
    """Flight phase at a tick (the events between phases are in `Trajectory.events`)."""

    RAIL_WAIT = 0  # on the rail before ignition
    RAIL = 1  # thrusting, still constrained by the rail
    POWERED = 2  # free flight, motor burning
    COAST = 3  # motor burnt out, ascending
    DESCENT = 4  # after apogee (parachute may be out)
    LANDED = 5  # ground contact


@dataclass(slots=True)
class Truth:
    """The vehicle's true state at one tick. See the module docstring for frames."""

    t_us: int  # simulation time, integer microseconds since the start of the run
    phase: int  # FlightPhase
    lat_rad: float  # geodetic latitude
    lon_rad: float  # longitude
    alt_m: float  # geodetic height above the ellipsoid (sphere radius for round Earths)
    r_ecef_m: np.ndarray  # (3,) Earth-fixed position
    ned_m: np.ndarray  # (3,) position in the launch-point NED frame
    v_ned_mps: np.ndarray  # (3,) velocity relative to the Earth, local NED
    q_body_to_ned: np.ndarray  # (4,) [w, x, y, z]
    omega_body_radps: np.ndarray  # (3,) body rate relative to inertial, body axes
    omega_dot_body_radps2: np.ndarray  # (3,) its time derivative (for IMU lever arms)
    f_body_mps2: np.ndarray  # (3,) specific force at the centre of mass, body axes
    g_ned_mps2: np.ndarray  # (3,) gravity (gravitation + centrifugal for rotating Earths), local NED
    cg_from_nose_m: float  # centre-of-mass position, metres aft of the nose tip
    mass_kg: float
    mach: float
    alpha_rad: float  # angle of attack
    beta_rad: float  # sideslip angle
    qbar_pa: float  # dynamic pressure
    p_static_pa: float  # ambient static pressure at the vehicle (US Standard Atmosphere 1976)
    t_static_k: float  # ambient temperature at the vehicle
    rho_kgpm3: float  # ambient density
    fin_rad: np.ndarray  # (3,) fin deflection actually applied: roll, pitch, yaw
    #: rate of `cg_from_nose_m`, m/s (negative while the CG moves forward as the propellant burns): a
    #: point of the structure, at r = [cg - x, y, z] from the centre of mass, moves at dr/dt = [cg_rate_mps, 0, 0]
    cg_rate_mps: float = 0.0

    @property
    def t_s(self) -> float:
        return self.t_us * 1e-6

    def as_batch(self) -> "Trajectory":
        """This tick as a one-row `Trajectory`."""
        cols = {}
        for f in fields(self):
            v = getattr(self, f.name)
            cols[f.name] = np.asarray(v)[None, ...] if isinstance(v, np.ndarray) else np.asarray([v])
        return Trajectory(**cols)


@dataclass
class Event:
    """A flight event: name in {ignition, rail_exit, burnout, apogee, parachute, impact, end}."""

    name: str
    t_s: float
    detail: dict = field(default_factory=dict)


@dataclass
class Trajectory:
    """Many ticks of `Truth` in columns (each array has a leading axis of length N).

    `events` lists flight events in time order; `meta` carries run-level facts consumers need:
    ``launch_lat_deg``, ``launch_lon_deg``, ``launch_alt_m``, ``earth_model``, ``date``
    (ISO date of the flight, for the World Magnetic Model), ``dt_us`` (integrator tick).
    """

    t_us: np.ndarray
    phase: np.ndarray
    lat_rad: np.ndarray
    lon_rad: np.ndarray
    alt_m: np.ndarray
    r_ecef_m: np.ndarray
    ned_m: np.ndarray
    v_ned_mps: np.ndarray
    q_body_to_ned: np.ndarray
    omega_body_radps: np.ndarray
    omega_dot_body_radps2: np.ndarray
    f_body_mps2: np.ndarray
    g_ned_mps2: np.ndarray
    cg_from_nose_m: np.ndarray
    mass_kg: np.ndarray
    mach: np.ndarray
    alpha_rad: np.ndarray
    beta_rad: np.ndarray
    qbar_pa: np.ndarray
    p_static_pa: np.ndarray
    t_static_k: np.ndarray
    rho_kgpm3: np.ndarray
    fin_rad: np.ndarray
    cg_rate_mps: np.ndarray | None = None  # (N,) see `Truth.cg_rate_mps`; None: zeros (a fixed CG)
    events: list[Event] = field(default_factory=list)
    meta: dict = field(default_factory=dict)
    #: optional columns beyond `Truth` (leading axis N), e.g. ``euler_rad`` (N, 3) roll/pitch/yaw 3-2-1
    #: from local NED, ``thrust_n``, ``airspeed_mps``, ``speed_of_sound_mps``, ``gravitation_mps2``
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.cg_rate_mps is None:
            self.cg_rate_mps = np.zeros(len(self.t_us))

    def __len__(self) -> int:
        return len(self.t_us)

    @property
    def t_s(self) -> np.ndarray:
        return self.t_us * 1e-6

    @staticmethod
    def column_names() -> list[str]:
        return [f.name for f in fields(Truth)]

    def row(self, i: int) -> Truth:
        """Tick `i` as a `Truth`."""
        kw = {}
        for name in self.column_names():
            v = getattr(self, name)[i]
            kw[name] = v.copy() if isinstance(v, np.ndarray) else v.item()
        return Truth(**kw)

    def slice(self, sl: slice) -> "Trajectory":
        """Rows `sl` as a new `Trajectory` (views, not copies); events and meta are kept."""
        cols = {name: getattr(self, name)[sl] for name in self.column_names()}
        extra = {k: v[sl] for k, v in self.extra.items()}
        return Trajectory(**cols, events=list(self.events), meta=dict(self.meta), extra=extra)

    @classmethod
    def from_truths(cls, rows: list[Truth], events: list[Event] | None = None, meta: dict | None = None) -> "Trajectory":
        """Stack `Truth` ticks into columns."""
        cols = {}
        for name in cls.column_names():
            vals = [getattr(r, name) for r in rows]
            cols[name] = np.asarray(vals, dtype=np.int64 if name in ("t_us", "phase") else float)
        return cls(**cols, events=list(events or []), meta=dict(meta or {}))

    def event_time(self, name: str) -> float | None:
        """Time of the first event called `name`, or None."""
        for e in self.events:
            if e.name == name:
                return e.t_s
        return None
