"""The compile options of the kernel functions and the layout of their scratch arrays: the aux record
that `forces` fills and the tick work array (the state, parameter and output layouts are `sim.layout`)."""

from __future__ import annotations

from functools import partial

from numba import njit


# Every kernel function is compiled by `_kernel`: cached, numpy's error model, and numba's reference
# counting off (`_nrt=False`). None of them allocates an array; they only read and write the arrays
# `run_packed` receives and views of them. With reference counting on, each call of a compiled
# function that passes arrays, and each slice, made atomic increments and decrements of the arrays'
# reference counts: four derivative evaluations per tick with six arrays each. perf puts 14 % of the
# offline flight in numba's NRT_incref/NRT_decref; without them the flight runs about 20 % faster in
# paired runs, with a bit-identical trajectory. A function that allocates fails to
# compile under this flag (a typing error), it does not misbehave.
_kernel = partial(njit, cache=True, error_model="numpy", _nrt=False)


# Working arrays of the aux record filled by `forces` (indices into a small float array)
A_FB = 0  # (3) specific force from thrust + aero + chute, body, m/s^2
A_MB = 3  # (3) moment about the CG, body, N m
A_GI = 6  # (3) gravitation, inertial frame, m/s^2
A_M = 9  # mass, kg
A_CG = 10
A_CGDOT = 21  # rate of the CG position, m/s aft of the nose (see `forces`)
A_I = 11  # (3) principal inertia, kg m^2
A_MACH = 14
A_ALPHA = 15
A_BETA = 16
A_QBAR = 17
A_PS = 18
A_TS = 19
A_RHO = 20
A_ALT = 23  # geodetic height (22 unused)
A_VNED = 24  # (3) velocity relative to Earth, NED
A_THRUST = 27
A_VAIR = 28
A_SOUND = 29
A_CBN = 30  # (9) body-to-NED DCM, row-major
A_RE = 39  # (3) ECEF position
A_CBI = 42  # (9) body-to-inertial DCM, row-major
A_DX = 51  # (13) state derivative at the tick (for omega_dot)
A_FE = 64  # (3) specific force including any rail/ground reaction, body axes
A_XR = 67  # (13) scratch state (rail)
A_C9 = 80  # (9) scratch DCM
A_SC = 89  # (4) sin lat, cos lat, sin lon, cos lon (geodetic, at the vehicle)
# reference point of the linearised geodetic conversion (`forces` with lin=1 or 2), written by every
# exact evaluation (lin=0, or 2 beyond 0.5 m): ECEF position (3), h, sin/cos lat/lon (4), 1/(M+h), 1/((N+h) cos lat),
# -tan(lat) / (2 (M+h) (N+h))
A_GREF = 93
A_GREF_OK = 104  # 1.0 when the reference is usable (|latitude| < 84 deg)
A_DXS = 105  # (13) scratch derivative (rail and ground: `forces` is reached only through `deriv`)
A_TH = 118  # (4) Earth rotation angle omega t, its cosine and sine, 1.0 when valid: RK4 stages 2 and 3
# share their time, and so do stage 4 and the tick's final evaluation, so each pair calls sincos once
A_REST = 122  # 1.0 when `post` found the vehicle held at rest on the rail before ignition (see `tick`)
A_RFIN = 123  # (3) the fin deflection of that evaluation
N_AUX = 126
LIN_R2_POST = 0.25  # m^2: `forces` with lin=2 uses the geodetic expansion within 0.5 m of its reference
# tick work array: RK4 stages, trial state, aux
W_K1 = 0
W_K2 = 13
W_K3 = 26
W_K4 = 39
W_XT = 52
W_AUX = 65
W_CACHE = W_AUX + N_AUX  # 1: aux[A_DX] holds the derivative at the current state for fin W_CFIN
W_CFIN = W_CACHE + 1  # (3)
N_WK = W_CFIN + 3
