"""The simulator's Python shell: parameters for the compiled kernel, `Simulation` (tick by tick) and
`simulate` (the fast offline path). Both call the same compiled `sim.kernel.tick`, so they produce
bit-identical trajectories (tests/sim/test_simulation.py checks it).

Time: tick n is at t = n * dt_us microseconds since the start of the run (t = 0 is the start of the
wait on the rail; ignition is at `launch.wait_s`).
"""

from __future__ import annotations

import math

import numpy as np

from earthmodel import geodesy as geo
from earthmodel.geodesy import GM_M3PS2, J2_WGS84, OMEGA_EARTH_RADPS, WGS84_A_M, WGS84_F  # NESC / WGS-84
from rockethil.errors import UserError
from sim import kernel
from sim import layout as L
from sim.atmosphere import table as atmosphere_table
from sim.config import SimConfig, divides_tick_rate
from sim.truth import Event, Trajectory, Truth



# ---------------------------------------------------------------------- rotations (numpy, setup only)
def quat_from_euler321(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """Body-to-NED quaternion [w, x, y, z] of 3-2-1 Euler angles (yaw, then pitch, then roll)."""
    return np.array(geo.euler321_to_quat.py_func(roll_rad, pitch_rad, yaw_rad))


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b, [w, x, y, z]."""
    return np.array(geo.quat_mul(*a, *b))


def quat_to_dcm(q: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix of a unit quaternion: v_to = C @ v_from."""
    return np.array(geo.quat_to_dcm9(q[0], q[1], q[2], q[3])).reshape(3, 3)


def dcm_ned_to_ecef(lat_rad: float, lon_rad: float) -> np.ndarray:
    """(3, 3) matrix with the north, east, down unit vectors (ECEF) as columns."""
    sl, cl, so, co = math.sin(lat_rad), math.cos(lat_rad), math.sin(lon_rad), math.cos(lon_rad)
    return np.array(geo.c_ecef_to_ned9(sl, cl, so, co)).reshape(3, 3).T.copy()  # C order, as numpy matmul sums it


# ---------------------------------------------------------------------- parameters
def earth_constants(model: str, cfg: SimConfig) -> dict:
    """Earth-model constants: a (m), f, GM (m^3/s^2), J2, omega (rad/s), code."""
    env = cfg.environment
    if model == "wgs84":
        return dict(code=L.EARTH_WGS84, a=WGS84_A_M, f=WGS84_F, gm=GM_M3PS2, j2=J2_WGS84, omega=OMEGA_EARTH_RADPS)
    if model in ("round", "round_rotating"):
        return dict(code=L.EARTH_ROUND if model == "round" else L.EARTH_ROUND_ROTATING, a=env.sphere_radius_m, f=0.0,
                    gm=GM_M3PS2, j2=0.0, omega=0.0 if model == "round" else OMEGA_EARTH_RADPS)
    # flat: the WGS-84 ellipsoid only maps the launch tangent plane to latitude/longitude for output
    return dict(code=L.EARTH_FLAT, a=WGS84_A_M, f=WGS84_F, gm=GM_M3PS2, j2=0.0, omega=0.0)


def geodetic_to_ecef_m(P: np.ndarray, lat_rad: float, lon_rad: float, h_m: float) -> tuple[float, float, float]:
    """ECEF position (m) of a geodetic point on the model's ellipsoid (P_A, P_F; a sphere for the round
    Earths), through pymap3d. The set-up's conversions (launch point, initial state) go through here;
    the kernel's per-tick conversions are compiled (`kernel.geodetic_sc`, `kernel.ecef_to_geodetic`)
    and tested against pymap3d."""
    import pymap3d

    a = float(P[L.P_A])
    ell = pymap3d.Ellipsoid(a, a * (1.0 - float(P[L.P_F])), name="model")
    x, y, z = pymap3d.geodetic2ecef(lat_rad, lon_rad, h_m, ell=ell, deg=False)
    return float(x), float(y), float(z)


def build_params(cfg: SimConfig) -> tuple[np.ndarray, np.ndarray]:
    """Flat parameter and table arrays (sim.layout P_*, TB) for the kernel."""
    P = np.zeros(L.N_P)
    tables: list[np.ndarray] = []
    pos = 0

    def add(arr) -> int:
        nonlocal pos
        arr = np.asarray(arr, dtype=float).ravel()
        tables.append(arr)
        start = pos
        pos += arr.size
        return start

    env, veh, mot, aero, la = cfg.environment, cfg.vehicle, cfg.motor, cfg.aero, cfg.launch
    ec = earth_constants(env.earth_model, cfg)
    P[L.P_EARTH] = ec["code"]
    P[L.P_A] = ec["a"]
    P[L.P_F] = ec["f"]
    P[L.P_GM] = ec["gm"]
    P[L.P_J2] = ec["j2"]
    P[L.P_OMEGA] = ec["omega"]
    P[L.P_G0] = env.gravity_mps2
    lat0, lon0 = math.radians(la.lat_deg), math.radians(la.lon_deg)
    P[L.P_LAT0], P[L.P_LON0], P[L.P_ALT0] = lat0, lon0, la.alt_m
    P[L.P_SC0:L.P_SC0 + 4] = math.sin(lat0), math.cos(lat0), math.sin(lon0), math.cos(lon0)
    P[L.P_R0E:L.P_R0E + 3] = geodetic_to_ecef_m(P, lat0, lon0, la.alt_m)
    P[L.P_DT] = cfg.simulation.dt_us * 1e-6
    P[L.P_T_END] = cfg.simulation.t_end_s
    P[L.P_STOP_IMPACT] = 1.0 if cfg.simulation.stop_at_impact else 0.0
    P[L.P_GROUND_ALT] = env.ground_alt_m
    # mass properties
    P[L.P_M_DRY] = veh.mass_final_kg
    P[L.P_M_PROP] = veh.mass_initial_kg - veh.mass_final_kg
    P[L.P_CG_DRY] = veh.cg_final_from_nose_m
    P[L.P_I_DRY:L.P_I_DRY + 3] = veh.inertia_final_kgm2
    P[L.P_CG_PROP] = mot.propellant_cg_from_nose_m
    P[L.P_GRAIN_L] = mot.grain_length_m
    P[L.P_GRAIN_R] = mot.grain_radius_m
    P[L.P_NOZZLE_X] = mot.nozzle_from_nose_m
    P[L.P_NOZZLE_R] = mot.nozzle_exit_radius_m
    P[L.P_JET] = 1.0 if mot.jet_damping else 0.0
    P[L.P_DAMP_CG] = -1.0 if aero.damping_cg_from_nose_m is None else aero.damping_cg_from_nose_m
    # motor: thrust curve (t, F, cumulative impulse at the nodes, trapezoids)
    P[L.P_T_IGN] = 0.0 if la.free_flight else la.wait_s
    if mot.kind != "none":
        t = np.asarray(mot.thrust_t_s, float)
        f = np.asarray(mot.thrust_n, float)
        imp = np.concatenate([[0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(t))])
        P[L.P_T_BURN] = t[-1]
        P[L.P_I_TOTAL] = imp[-1]
        P[L.P_THR_OFF] = add(np.concatenate([t, f, imp]))
        P[L.P_THR_N] = t.size
    # aero
    P[L.P_SREF] = aero.reference_area_m2
    P[L.P_LREF_B] = aero.span_m
    P[L.P_LREF_C] = aero.chord_m
    P[L.P_VMIN] = aero.min_airspeed_mps
    rows = [aero.mach] + [aero.coefficients[name] for name in L.COEF_NAMES]
    P[L.P_AERO_OFF] = add(np.concatenate(rows))
    P[L.P_AERO_N] = len(aero.mach)
    P[L.P_AERO_MODEL] = L.AERO_MODELS[aero.model]
    P[L.P_WIND:L.P_WIND + 3] = env.wind_ned_mps
    P[L.P_SHEAR:L.P_SHEAR + 3] = env.wind_shear_ned_mps_per_m
    P[L.P_SHEAR_H0] = env.wind_shear_ref_alt_m
    # atmosphere
    atm, h0, dh = atmosphere_table()
    P[L.P_ATM_OFF] = add(atm)
    n_atm = atm.size // 3
    P[L.P_ATM_N] = n_atm
    add(np.exp(atm[:2 * n_atm]))  # node pressure and density (exp-free interpolation in the kernel)
    P[L.P_ATM_EXP] = 1.0
    P[L.P_ATM_H0] = h0
    P[L.P_ATM_DH] = dh
    # rail: direction and attitude, in NED (flat) or ECEF (round Earths)
    el, az = math.radians(la.elevation_deg), math.radians(la.azimuth_deg)
    u_ned = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), -math.sin(el)])
    q_b2n = quat_from_euler321(math.radians(la.roll_deg), el, az)
    if ec["code"] == L.EARTH_FLAT:
        u, q = u_ned, q_b2n
    else:
        u = dcm_ned_to_ecef(lat0, lon0) @ u_ned
        q = quat_mul(np.array(geo.q_ned_to_ecef(lat0, lon0)), q_b2n)
    P[L.P_RAIL_LEN] = la.rail_length_m
    P[L.P_RAIL_U:L.P_RAIL_U + 3] = u
    P[L.P_Q_RAIL:L.P_Q_RAIL + 4] = q / np.linalg.norm(q)
    # recovery
    P[L.P_CHUTE_ON] = 1.0 if cfg.recovery.enabled else 0.0
    P[L.P_CHUTE_CDA] = cfg.recovery.drag_area_m2
    P[L.P_CHUTE_DELAY] = cfg.recovery.deploy_delay_s
    P[L.P_CHUTE_INFL] = cfg.recovery.inflation_s
    # fins
    if cfg.fins:
        P[L.P_FIN_OFF] = add([[s.t_start_s, s.t_end_s, s.roll_rad, s.pitch_rad, s.yaw_rad] for s in cfg.fins])
    P[L.P_FIN_N] = len(cfg.fins)
    TB = np.concatenate(tables) if tables else np.zeros(1)
    return P, TB


def initial_state(cfg: SimConfig, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Initial inertial state X (sim.layout X_*) and event state EV."""
    X = np.zeros(L.N_X)
    EV = np.zeros(L.N_EV)
    EV[[L.E_T_RAIL_EXIT, L.E_V_RAIL_EXIT, L.E_T_APOGEE, L.E_ALT_APOGEE, L.E_T_IMPACT]] = np.nan
    EV[L.E_T_CHUTE] = math.inf
    la = cfg.launch
    if not la.free_flight:
        EV[L.E_MODE] = L.MODE_RAIL
        kernel.rail_state(P, 0.0, 0.0, 0.0, X, np.empty(9))
        return X, EV
    EV[L.E_MODE] = L.MODE_FREE
    lat, lon, h = math.radians(la.lat_deg), math.radians(la.lon_deg), la.alt_m
    roll, pitch, yaw = (math.radians(v) for v in la.euler_deg)
    q_b2n = quat_from_euler321(roll, pitch, yaw)
    C_bn = quat_to_dcm(q_b2n)
    v_ned = np.asarray(la.v_ned_mps, float)
    w_given = np.radians(np.asarray(la.omega_body_degps, float))
    w_e = P[L.P_OMEGA]
    if int(P[L.P_EARTH]) == L.EARTH_FLAT:
        X[L.X_R:L.X_R + 3] = 0.0
        X[L.X_V:L.X_V + 3] = v_ned
        X[L.X_Q:L.X_Q + 4] = q_b2n
        X[L.X_W:L.X_W + 3] = w_given
        return X, EV
    r_e = np.array(geodetic_to_ecef_m(P, lat, lon, h))
    C_ne = dcm_ned_to_ecef(lat, lon)
    w_ie_e = np.array([0.0, 0.0, w_e])
    X[L.X_R:L.X_R + 3] = r_e  # ECI = ECEF at t = 0
    X[L.X_V:L.X_V + 3] = C_ne @ v_ned + np.cross(w_ie_e, r_e)
    X[L.X_Q:L.X_Q + 4] = quat_mul(np.array(geo.q_ned_to_ecef(lat, lon)), q_b2n)
    w_ie_n = C_ne.T @ w_ie_e
    if la.omega_relative_to == "inertial":
        w_b = w_given
    elif la.omega_relative_to == "earth":
        w_b = w_given + C_bn.T @ w_ie_n
    else:  # relative to the local NED frame: add Earth rate and transport rate (NED frame's rotation)
        a, f = P[L.P_A], P[L.P_F]
        e2 = f * (2 - f)
        sl = math.sin(lat)
        rn, rm = geo.radii_of_curvature.py_func(a, e2, sl)
        w_en_n = np.array([v_ned[1] / (rn + h), -v_ned[0] / (rm + h), -v_ned[1] * math.tan(lat) / (rn + h)])
        w_b = w_given + C_bn.T @ (w_ie_n + w_en_n)
    X[L.X_W:L.X_W + 3] = w_b
    return X, EV


def make_meta(cfg: SimConfig, P: np.ndarray) -> dict:
    """Run-level facts for consumers (sim.truth.Trajectory.meta)."""
    la = cfg.launch
    return {
        "name": cfg.name,
        "source": cfg.source,
        "launch_lat_deg": la.lat_deg,
        "launch_lon_deg": la.lon_deg,
        "launch_alt_m": la.alt_m,
        "earth_model": cfg.environment.earth_model,
        "date": la.date,
        "dt_us": cfg.simulation.dt_us,
        "t_ignition_s": float(P[L.P_T_IGN]) if cfg.motor.kind != "none" else None,
        "burn_time_s": float(P[L.P_T_BURN]),
        "rail_length_m": la.rail_length_m,
        "rail_elevation_deg": la.elevation_deg,
        "rail_azimuth_deg": la.azimuth_deg,
        "ground_alt_m": cfg.environment.ground_alt_m,
        "t_end_s": cfg.simulation.t_end_s,
        "mass_initial_kg": cfg.vehicle.mass_initial_kg,
        "mass_final_kg": cfg.vehicle.mass_final_kg,
    }


def events_from_bits(bits: int, n_tick: int, EV: np.ndarray, P: np.ndarray) -> list[Event]:
    """Events signalled by a tick's bits (tick n_tick -> n_tick + 1), timed from the event state."""
    out = []
    for bit, name in L.EVENT_BITS:
        if not bits & bit:
            continue
        if bit == L.EV_IGNITION:
            t, detail = P[L.P_T_IGN], {}
        elif bit == L.EV_RAIL_EXIT:
            t, detail = EV[L.E_T_RAIL_EXIT], {"speed_mps": float(EV[L.E_V_RAIL_EXIT])}
        elif bit == L.EV_BURNOUT:
            t, detail = P[L.P_T_IGN] + P[L.P_T_BURN], {}
        elif bit == L.EV_APOGEE:
            t, detail = EV[L.E_T_APOGEE], {"alt_m": float(EV[L.E_ALT_APOGEE])}
        elif bit == L.EV_PARACHUTE:
            t, detail = EV[L.E_T_CHUTE], {}
        elif bit == L.EV_IMPACT:
            t, detail = EV[L.E_T_IMPACT], {}
        else:
            t, detail = (n_tick + 1) * P[L.P_DT], {}
        out.append(Event(name, float(t), detail))
    return out


_SLICES = (
    ("r_ecef_m", L.O_RE, 3), ("ned_m", L.O_NED, 3), ("v_ned_mps", L.O_VNED, 3), ("q_body_to_ned", L.O_Q, 4),
    ("omega_body_radps", L.O_W, 3), ("omega_dot_body_radps2", L.O_WDOT, 3), ("f_body_mps2", L.O_F, 3),
    ("g_ned_mps2", L.O_G, 3), ("fin_rad", L.O_FIN, 3),
)
_SCALARS = (
    ("lat_rad", L.O_LAT), ("lon_rad", L.O_LON), ("alt_m", L.O_ALT), ("cg_from_nose_m", L.O_CG), ("mass_kg", L.O_MASS),
    ("mach", L.O_MACH), ("alpha_rad", L.O_ALPHA), ("beta_rad", L.O_BETA), ("qbar_pa", L.O_QBAR),
    ("p_static_pa", L.O_PS), ("t_static_k", L.O_TS), ("rho_kgpm3", L.O_RHO), ("cg_rate_mps", L.O_CGDOT),
)
EXTRA_COLUMNS = {
    # name: (first OUT index, width)  -- columns beyond Truth, in Trajectory.extra
    "euler_rad": (L.O_EULER, 3),  # roll, pitch, yaw (3-2-1 from local NED)
    "thrust_n": (L.O_THRUST, 1),
    "airspeed_mps": (L.O_VAIR, 1),
    "speed_of_sound_mps": (L.O_SOUND, 1),
    "gravitation_mps2": (L.O_GRAVITATION, 1),  # |gravitation| without centrifugal (NESC localGravity)
    "r_inertial_m": (L.O_RI, 3),
    "v_inertial_mps": (L.O_VI, 3),
}


def truth_from_row(t_us: int, row: np.ndarray) -> Truth:
    """A `Truth` from one kernel output row (copied, so it stays valid)."""
    r = row.copy()
    v = r.tolist()
    return Truth(
        t_us, int(v[L.O_PHASE]), v[L.O_LAT], v[L.O_LON], v[L.O_ALT],
        r[L.O_RE:L.O_RE + 3], r[L.O_NED:L.O_NED + 3], r[L.O_VNED:L.O_VNED + 3], r[L.O_Q:L.O_Q + 4],
        r[L.O_W:L.O_W + 3], r[L.O_WDOT:L.O_WDOT + 3], r[L.O_F:L.O_F + 3], r[L.O_G:L.O_G + 3],
        v[L.O_CG], v[L.O_MASS], v[L.O_MACH], v[L.O_ALPHA], v[L.O_BETA], v[L.O_QBAR], v[L.O_PS], v[L.O_TS],
        v[L.O_RHO], r[L.O_FIN:L.O_FIN + 3], v[L.O_CGDOT],
    )


def trajectory_from_rows(t_us: np.ndarray, rows: np.ndarray, events: list[Event], meta: dict) -> Trajectory:
    """A `Trajectory` from kernel output rows (N, N_OUT) at ticks t_us (N,).

    The columns are views into `rows` (no copy; `rows` must not be reused by the caller).
    """
    cols = {name: rows[:, i:i + n] for name, i, n in _SLICES}
    for name, i in _SCALARS:
        cols[name] = rows[:, i]
    traj = Trajectory(t_us=np.asarray(t_us, dtype=np.int64), phase=rows[:, L.O_PHASE].astype(np.int64), **cols,
                      events=events, meta=meta)
    traj.extra = {name: (rows[:, i] if n == 1 else rows[:, i:i + n]) for name, (i, n) in EXTRA_COLUMNS.items()}
    return traj


# ---------------------------------------------------------------------- the stepping interface
_run = kernel.run_packed
_BLOCK_ROWS = 512  # output rows per block of `Simulation.step` truths
_STEP_N_MAX = 64  # most ticks per `Simulation.step_n` call
_MAX_BUFFER_ROWS = 1 << 20  # rows of one `simulate` output buffer (N_OUT float64 each: 450 MB of address space)


def _entry_point(*args):
    """The compiled `run_packed` for the argument types of `args` (as `Simulation.step` passes them:
    Python ints and bools, C-contiguous float64/int64 arrays), skipping the dispatcher's type
    resolution (~0.6 us per `step`); the dispatcher if that signature is not compiled."""
    from numba import typeof

    cres = _run.overloads.get(tuple(typeof(a) for a in args))
    return cres.entry_point if cres is not None else _run

class Simulation:
    """The 6-DOF flight, advanced one tick at a time (the real-time emulator's interface).

    Attributes: `dt_us` (int tick, us), `t_us` (current time), `done` (impact with stop-at-impact, or
    end time reached), `events` (list of `sim.truth.Event` so far), `meta` (run-level facts).
    `step()` costs a few microseconds: the physics is one call of the compiled kernel, and the
    returned `Truth`'s arrays are views of a preallocated block of rows (made up front, written once).
    `step_n(n)` runs n ticks with one command in one kernel call (same trajectory as n `step`s).
    """

    def __init__(self, cfg: SimConfig):
        self.cfg = cfg
        P, TB = build_params(cfg)
        X, EV = initial_state(cfg, P)
        # the kernel's arrays packed into two buffers (one call from Python unboxes 2 arrays, not 8);
        # the attributes below are views into them
        self._PT = np.concatenate([P, TB])
        self._np = P.size
        nx, nev, nout = L.N_X, L.N_EV, L.N_OUT
        self._S = np.zeros(nx + nev + 3 + nout + kernel.N_WK)
        S = self._S
        self.P, self.TB = self._PT[:self._np], self._PT[self._np:]
        self.X = S[:nx]
        self.EV = S[nx:nx + nev]
        self._cmd = S[nx + nev:nx + nev + 3]
        self._out = S[nx + nev + 3:nx + nev + 3 + nout]
        self._wk = S[nx + nev + 3 + nout:]
        self.X[:] = X
        self.EV[:] = EV
        self.dt_us = int(cfg.simulation.dt_us)
        self.meta = make_meta(cfg, self.P)
        self.events: list[Event] = []
        self.done = False
        self._diverged: SimulationDiverged | None = None  # the error of a flight that diverged (raised again)
        self._n = 0
        self._stop_at_impact = cfg.simulation.stop_at_impact
        self._no_rows = np.empty((0, L.N_OUT))
        self._bits = np.zeros(_STEP_N_MAX, dtype=np.int64)
        _run(0, 0, 1, self._S, self._PT, self._np, True, self._no_rows, 0, self._bits, False)  # t = 0 row
        self._step_run = _entry_point(0, 0, 1, self._S, self._PT, self._np, True, self._no_rows, 0, self._bits, False)
        self._truth: Truth | None = None
        self._blk = self._no_rows  # rows of the `Truth`s handed out by step (see _new_block)
        self._blk_views: list = []
        self._blk_j = _BLOCK_ROWS  # no block yet: the first step makes one

    @property
    def t_us(self) -> int:
        """Current simulation time, integer microseconds since the start of the run."""
        return self._n * self.dt_us

    @property
    def tick_index(self) -> int:
        return self._n

    def truth(self) -> Truth:
        """The truth at the current tick."""
        if self._truth is None:
            self._truth = truth_from_row(self._n * self.dt_us, self._out)
        return self._truth

    def output_row(self) -> np.ndarray:
        """The raw kernel output row of the current tick (sim.layout O_*), read-only view."""
        v = self._out.view()
        v.flags.writeable = False
        return v

    def _new_block(self) -> None:
        """A fresh block of output rows for `step`, with the `Truth` array fields of every row made
        up front (iterating a 2-D view makes the row views in C, ~10x cheaper than slicing per tick).
        Each row is written once, so a returned `Truth` stays a snapshot; a block lives as long as
        any `Truth` of it does."""
        blk = np.empty((_BLOCK_ROWS, L.N_OUT))
        self._blk = blk
        self._blk_views = [list(blk[:, i:i + n]) for _name, i, n in _SLICES]
        self._blk_j = 0

    def prefetch(self) -> None:
        """Make the next block of `step` rows now when the next `step` would have to: a caller with idle
        time (the real-time link, right after a send) spares that tick the work (~0.3 ms, 512 ticks apart).
        The trajectory does not change."""
        if self._blk_j >= _BLOCK_ROWS:
            self._new_block()

    def _truth_at(self, j: int, t_us: int, v: list) -> Truth:
        """The `Truth` of block row j (v: that row as a list of floats)."""
        re, ned, vned, q, w, wdot, f, g, fin = self._blk_views
        return Truth(
            t_us, int(v[L.O_PHASE]), v[L.O_LAT], v[L.O_LON], v[L.O_ALT],
            re[j], ned[j], vned[j], q[j], w[j], wdot[j], f[j], g[j],
            v[L.O_CG], v[L.O_MASS], v[L.O_MACH], v[L.O_ALPHA], v[L.O_BETA], v[L.O_QBAR], v[L.O_PS], v[L.O_TS],
            v[L.O_RHO], fin[j], v[L.O_CGDOT],
        )

    def step(self, fin_cmd_rad: np.ndarray | None = None) -> Truth:
        """Advance exactly one tick and return the new truth.

        fin_cmd_rad: (3,) roll, pitch, yaw fin deflection, rad, already through the servo model, held
        over the tick; None applies the configured fin schedule.
        """
        if self._diverged is not None:
            raise self._diverged
        j = self._blk_j
        if j >= _BLOCK_ROWS:
            self._new_block()
            j = 0
        if fin_cmd_rad is None:
            self._step_run(self._n, 1, 1, self._S, self._PT, self._np, True, self._blk, j, self._bits, False)
        else:
            cmd = self._cmd
            cmd[0], cmd[1], cmd[2] = fin_cmd_rad[0], fin_cmd_rad[1], fin_cmd_rad[2]
            self._step_run(self._n, 1, 1, self._S, self._PT, self._np, False, self._blk, j, self._bits, False)
        self._blk_j = j + 1
        self._n += 1
        bits = int(self._bits[0])
        if bits:
            self.events.extend(events_from_bits(bits, self._n - 1, self.EV, self.P))
            if bits & L.EV_END or (bits & L.EV_IMPACT and self._stop_at_impact):
                self.done = True
        v = self._out.tolist()
        if not math.isfinite(v[L.O_ALT]):  # NaN or inf reaches the altitude within a tick
            self._diverge(self._n * self.dt_us * 1e-6)
        self._truth = t = self._truth_at(j, self._n * self.dt_us, v)
        return t

    def _diverge(self, t_s: float) -> None:
        """The state stopped being finite at t_s: the run is over; this and any later step raise."""
        if self._diverged is None:
            self._diverged = SimulationDiverged(t_s)
            self.done = True
        raise self._diverged

    def step_n(self, n: int, fin_cmd_rad: np.ndarray | None = None) -> list[Truth]:
        """Advance n ticks (1 <= n <= 64) with the same fin command in one kernel call; return their
        truths. Same result as n calls of `step(fin_cmd_rad)` (bit for bit), cheaper per tick: e.g. the
        PX4 lockstep profile's 4 ticks per HIL_ACTUATOR_CONTROLS. Like `step`, it does not stop early
        when the run ends within the n ticks (`done` is set; later ticks stay on the ground)."""
        n = int(n)
        if not 1 <= n <= _STEP_N_MAX:
            raise ValueError(f"step_n: n = {n}: expected 1..{_STEP_N_MAX}")
        if self._diverged is not None:
            raise self._diverged
        j = self._blk_j
        if j + n > _BLOCK_ROWS:
            self._new_block()
            j = 0
        use_schedule = fin_cmd_rad is None
        if not use_schedule:
            cmd = self._cmd
            cmd[0], cmd[1], cmd[2] = fin_cmd_rad[0], fin_cmd_rad[1], fin_cmd_rad[2]
        n0 = self._n
        self._step_run(n0, n, 1, self._S, self._PT, self._np, use_schedule, self._blk, j, self._bits, False)
        self._blk_j = j + n
        self._n = n0 + n
        for i, bits in enumerate(self._bits[:n].tolist()):
            if bits:
                self.events.extend(events_from_bits(bits, n0 + i, self.EV, self.P))
                if bits & L.EV_END or (bits & L.EV_IMPACT and self._stop_at_impact):
                    self.done = True
        dt = self.dt_us
        rows = self._blk[j:j + n].tolist()
        for i in range(n):
            if not math.isfinite(rows[i][L.O_ALT]):
                self._diverge((n0 + i + 1) * dt * 1e-6)
        out = [self._truth_at(j + i, (n0 + i + 1) * dt, rows[i]) for i in range(n)]
        self._truth = out[-1]
        return out

    def event_time(self, name: str) -> float | None:
        for e in self.events:
            if e.name == name:
                return e.t_s
        return None


# ---------------------------------------------------------------------- the offline path
class SimulationDiverged(UserError):
    """The state stopped being finite at t_s: forces or moments out of any physical range (a
    configuration's magnitudes, e.g. an aerodynamic coefficient or a wind off by orders of magnitude)."""

    def __init__(self, t_s: float):
        super().__init__(
            f"simulation: the state is not finite from t = {t_s:.3f} s (the flight diverged): expected forces "
            f"and moments in a physical range; check the configuration's aero coefficients, wind, mass and inertia")


def decimation(cfg: SimConfig, rate_hz: float | None, what: str = "rate") -> int:
    """Ticks per output row for an output rate (None: every tick); the rate must divide the tick rate.
    `what` names the rate's source in the error (e.g. the command-line option)."""
    if rate_hz is None:
        return 1
    tick_hz = 1e6 / cfg.simulation.dt_us
    if not (rate_hz > 0 and math.isfinite(rate_hz)):
        raise UserError(f"{what} = {rate_hz!r}: expected an output rate > 0 Hz")
    if not divides_tick_rate(tick_hz, rate_hz):
        raise UserError(f"{what} = {rate_hz:g} Hz: expected a rate that divides the simulation tick rate {tick_hz:g} Hz "
                        f"(e.g. {tick_hz:g}, {tick_hz / 10:g}, {tick_hz / 20:g})")
    return int(round(tick_hz / rate_hz))


def simulate(cfg: SimConfig, rate_hz: float | None = None, chunk_ticks: int = 50_000) -> Trajectory:
    """Fly the whole run (to impact with stop-at-impact, else to the end time) in compiled loops.

    Returns the trajectory at `rate_hz` (None: every tick), including t = 0 and the last tick. Same
    kernel as `Simulation.step`, so rows equal the stepped ones bit for bit.
    """
    every = decimation(cfg, rate_hz)
    sim = Simulation(cfg)  # the same packed state and kernel entry point as stepping
    S, PT, n_p, P, EV = sim._S, sim._PT, sim._np, sim.P, sim.EV
    dt_us = cfg.simulation.dt_us
    n_total = int(math.ceil(cfg.simulation.t_end_s / (dt_us * 1e-6) - 1e-9))
    # the kernel writes its rows straight into one buffer sized for the whole run (only the pages it
    # writes are touched); a run longer than _MAX_BUFFER_ROWS rows continues in further buffers
    full: list[np.ndarray] = []  # filled buffers before the current one
    buf = np.empty((min(n_total // every + 2, _MAX_BUFFER_ROWS), L.N_OUT))
    buf[0] = sim._out
    k_buf = 1
    ticks = [np.array([0], dtype=np.int64)]
    events: list[Event] = []
    n = 0
    while True:
        n_run = min(chunk_ticks, max(n_total - n, 1))
        if buf.shape[0] - k_buf < n_run // every + 2:
            full.append(buf[:k_buf])
            buf = np.empty((max(buf.shape[0], n_run // every + 2), L.N_OUT))
            k_buf = 0
        evbits = np.zeros(n_run, dtype=np.int64)
        S_before = S.copy() if every > 1 else None  # to find a divergence's tick between output rows
        ran, k = _run(n, n_run, every, S, PT, n_p, True, buf, k_buf, evbits, True)
        alt = buf[k_buf:k_buf + k, L.O_ALT]
        k_buf += k
        idx = np.flatnonzero(evbits[:ran])
        for i in idx:
            events.extend(events_from_bits(int(evbits[i]), n + int(i), EV, P))
        tick_ids = np.arange(n + 1, n + ran + 1, dtype=np.int64)
        sel = tick_ids if every == 1 else tick_ids[(tick_ids % every) == 0]
        last_bits = int(evbits[ran - 1]) if ran else 0
        done = bool(last_bits & L.EV_END) or bool(last_bits & L.EV_IMPACT and cfg.simulation.stop_at_impact)
        if done and (sel.size == 0 or sel[-1] != n + ran):
            sel = np.append(sel, n + ran)
        ticks.append(sel[:k])
        if not (np.isfinite(alt).all() and np.isfinite(S[:L.N_X]).all()):
            if S_before is not None:  # fly the chunk again with every tick written, to name the first bad one
                rows = np.empty((ran + 1, L.N_OUT))
                _run(n, ran, 1, S_before, PT, n_p, True, rows, 0, np.zeros(ran, dtype=np.int64), True)
                alt, sel = rows[:ran, L.O_ALT], np.arange(n + 1, n + ran + 1)
            bad = np.flatnonzero(~np.isfinite(alt))
            raise SimulationDiverged((int(sel[bad[0]]) if bad.size else n + ran) * dt_us * 1e-6)
        n += ran
        if done or ran == 0:
            break
    meta = make_meta(cfg, P)
    allrows = np.concatenate(full + [buf[:k_buf]]) if full else buf[:k_buf]
    return trajectory_from_rows(np.concatenate(ticks) * dt_us, allrows, events, meta)
