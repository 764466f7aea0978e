"""The compiled 6-DOF kernel: forces, derivative, RK4 tick, events and output row (numba).

Everything the simulator does per tick happens here, in one compiled function `tick`, called both by
`sim.simulation.Simulation.step` (one tick from Python) and by `run_packed` (many ticks in a compiled
loop for the offline path), so both produce bit-identical trajectories.

Array layouts are in `sim.layout`. Frames: body FRD (x towards the nose), NED at the vehicle, ECEF,
and the inertial frame (launch NED for the flat Earth; ECI = ECEF at t = 0 for round Earths).

Modules: `workspace` (compile options, scratch layouts), `environment` (geodesy, gravitation,
atmosphere at the vehicle), `vehicle` (motor, mass properties, jet damping), `aero` (coefficient
tables, fin schedule), `forces` (forces, moments, derivative; the equations and where the thesis
slips), `rail_ground` (rail and ground constraints), `events` (`post`, the physics at the end of a
tick, and the events found from it), `integration` (`tick`: RK4 on the rail or in free flight),
`output` (output row, `run_packed`). The names are re-exported here: `sim.kernel.tick` etc.
"""

from __future__ import annotations

from earthmodel.geodesy import dcm_to_quat, q_ned_to_ecef, q_ned_to_ecef_sc, quat_mul, quat_to_dcm
from sim.kernel.workspace import (
    _kernel, A_FB, A_MB, A_GI, A_M, A_CG, A_I, A_MACH, A_ALPHA, A_BETA, A_QBAR, A_PS, A_TS, A_RHO, A_ALT, A_VNED,
    A_THRUST, A_VAIR, A_SOUND, A_CBN, A_RE, A_CBI, A_DX, A_FE, A_XR, A_C9, A_SC, A_GREF, A_GREF_OK, A_DXS, A_TH,
    A_REST, A_RFIN, N_AUX, LIN_R2_POST, W_K1, W_K2, W_K3, W_K4, W_XT, W_AUX, W_CACHE, W_CFIN, N_WK,
)
from sim.kernel.environment import (
    geodetic_sc, geodetic_ref, geodetic_lin, ecef_to_geodetic, gravitation, atmosphere,
)
from sim.kernel.vehicle import motor, mass_properties, jet_damping
from sim.kernel.aero import mach_index, coef_at, coef, fin_schedule
from sim.kernel.forces import forces, deriv
from sim.kernel.rail_ground import rail_state, rail_accel, _land, _landed_state
from sim.kernel.events import post, ignition_event, flight_events
from sim.kernel.integration import tick
from sim.kernel.output import output, initial_output, run_packed

__all__ = [
    "dcm_to_quat", "q_ned_to_ecef", "q_ned_to_ecef_sc", "quat_mul", "quat_to_dcm", "_kernel", "A_FB", "A_MB",
    "A_GI", "A_M", "A_CG", "A_I", "A_MACH", "A_ALPHA", "A_BETA", "A_QBAR",
    "A_PS", "A_TS", "A_RHO", "A_ALT", "A_VNED", "A_THRUST", "A_VAIR", "A_SOUND",
    "A_CBN", "A_RE", "A_CBI", "A_DX", "A_FE", "A_XR", "A_C9", "A_SC",
    "A_GREF", "A_GREF_OK", "A_DXS", "A_TH", "A_REST", "A_RFIN", "N_AUX", "LIN_R2_POST",
    "W_K1", "W_K2", "W_K3", "W_K4", "W_XT", "W_AUX", "W_CACHE", "W_CFIN",
    "N_WK", "geodetic_sc", "geodetic_ref", "geodetic_lin", "ecef_to_geodetic", "gravitation", "atmosphere", "motor",
    "mass_properties", "jet_damping", "mach_index", "coef_at", "coef", "fin_schedule", "forces", "deriv",
    "rail_state", "rail_accel", "_land", "_landed_state", "post", "ignition_event", "flight_events", "tick", "output", "initial_output",
    "run_packed",
]
