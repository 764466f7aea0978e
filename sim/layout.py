"""Index layout of the flat arrays shared by the compiled kernel (`sim.kernel`) and its Python shell.

The kernel takes its inputs as flat float64 arrays (numba compiles tight code for them):

- ``P`` parameters (scalars, `P_*` indices below),
- ``TB`` tables (atmosphere, thrust curve, Mach-dependent coefficients, fin schedule), located by
  offsets stored in ``P``,
- ``X`` the 13-element free-flight state in the inertial frame (`X_*`),
- ``EV`` the discrete/event state (`E_*`): mode, rail coordinate, event times, current fin deflection,
- ``OUT`` one output row (`O_*`): every `sim.truth.Truth` field plus a few extras.

This module is the only place these indices are defined (STYLE: one state layout, indexed by name).

Inertial frame: for the flat Earth, the launch-point NED frame; for the round and WGS-84 Earths, an
Earth-centred inertial frame coinciding with ECEF at t = 0 (ECEF = Rz(omega t) ECI).
"""

# ---------------------------------------------------------------- earth models
EARTH_FLAT = 0  # flat, non-rotating, constant gravity (thesis section 2.1)
EARTH_ROUND = 1  # sphere, non-rotating, inverse-square gravitation
EARTH_ROUND_ROTATING = 2  # sphere, rotating, inverse-square gravitation
EARTH_WGS84 = 3  # WGS-84 ellipsoid, rotating, J2 gravitation
EARTH_NAMES = {"flat": EARTH_FLAT, "round": EARTH_ROUND, "round_rotating": EARTH_ROUND_ROTATING, "wgs84": EARTH_WGS84}

# ---------------------------------------------------------------- kernel modes (EV[E_MODE])
MODE_RAIL = 1  # constrained on the launch rail (waiting or thrusting)
MODE_FREE = 2  # free 6-DOF flight
MODE_LANDED = 3  # ground contact: fixed to the Earth

# ---------------------------------------------------------------- event bits (returned by the tick)
EV_IGNITION = 1
EV_RAIL_EXIT = 2
EV_BURNOUT = 4
EV_APOGEE = 8
EV_PARACHUTE = 16
EV_IMPACT = 32
EV_END = 64
EVENT_BITS = (
    (EV_IGNITION, "ignition"),
    (EV_RAIL_EXIT, "rail_exit"),
    (EV_BURNOUT, "burnout"),
    (EV_APOGEE, "apogee"),
    (EV_PARACHUTE, "parachute"),
    (EV_IMPACT, "impact"),
    (EV_END, "end"),
)

# ---------------------------------------------------------------- P: parameters
_i = iter(range(1000))
P_EARTH = next(_i)  # earth model code
P_A = next(_i)  # semi-major axis / sphere radius, m
P_F = next(_i)  # flattening (0 for the sphere)
P_GM = next(_i)  # gravitational parameter, m^3/s^2
P_J2 = next(_i)  # J2 (0 for inverse-square)
P_OMEGA = next(_i)  # Earth rotation rate, rad/s (0 when not rotating)
P_G0 = next(_i)  # flat-Earth gravity, m/s^2
P_LAT0 = next(_i)  # origin (launch point) geodetic latitude, rad
P_LON0 = next(_i)  # origin longitude, rad
P_ALT0 = next(_i)  # origin height, m
P_R0E = next(_i); next(_i); next(_i)  # noqa: E702  origin ECEF position (3), m
P_DT = next(_i)  # tick, s
P_T_END = next(_i)  # end time, s
P_STOP_IMPACT = next(_i)  # 1: stop (done) at impact
P_GROUND_ALT = next(_i)  # ground height for impact, m
# mass properties
P_M_DRY = next(_i)  # mass after burnout, kg
P_M_PROP = next(_i)  # propellant mass, kg
P_CG_DRY = next(_i)  # dry centre of mass, m aft of the nose
P_I_DRY = next(_i); next(_i); next(_i)  # noqa: E702  dry inertia about the dry CG, body axes, kg m^2
P_CG_PROP = next(_i)  # propellant grain centre, m aft of the nose
P_GRAIN_L = next(_i)  # grain length, m
P_GRAIN_R = next(_i)  # grain radius, m
P_NOZZLE_X = next(_i)  # nozzle exit, m aft of the nose
P_NOZZLE_R = next(_i)  # nozzle exit radius, m
P_JET = next(_i)  # 1: the burning motor's jet damping and inertia-change moment (sim.kernel.jet_damping)
P_DAMP_CG = next(_i)  # CG that cm_q / cn_r are given about, m aft of the nose; < 0: taken as given at every CG
# motor
P_T_IGN = next(_i)  # ignition time since run start, s
P_T_BURN = next(_i)  # burn duration, s
P_I_TOTAL = next(_i)  # total impulse, N s
P_THR_OFF = next(_i)  # TB offset of the thrust curve
P_THR_N = next(_i)  # number of thrust-curve points
# aero
P_SREF = next(_i)  # reference area, m^2
P_LREF_B = next(_i)  # reference length for roll and yaw moments (span / diameter), m
P_LREF_C = next(_i)  # reference length for pitch moments (chord / diameter), m
P_VMIN = next(_i)  # lower bound of airspeed in damping terms, m/s
P_AERO_OFF = next(_i)  # TB offset of the Mach grid (followed by N_COEF coefficient rows)
P_AERO_N = next(_i)  # number of Mach points
P_AERO_MODEL = next(_i)  # AERO_LINEAR or AERO_ALL_ANGLES (sim.kernel.forces)
P_WIND = next(_i); next(_i); next(_i)  # noqa: E702  steady wind (air velocity), NED, m/s
P_SHEAR = next(_i); next(_i); next(_i)  # noqa: E702  wind change per metre of height, NED, 1/s
P_SHEAR_H0 = next(_i)  # height where wind = P_WIND, m
# atmosphere table
P_ATM_OFF = next(_i)
P_ATM_N = next(_i)
P_ATM_H0 = next(_i)  # first height of the table, m
P_ATM_DH = next(_i)  # table step, m
P_ATM_EXP = next(_i)  # 1: the table is followed by exp(ln p) and exp(ln rho) at the nodes (sim.kernel.atmosphere)
# rail
P_RAIL_LEN = next(_i)  # distance the CG travels along the rail before leaving it, m
P_RAIL_U = next(_i); next(_i); next(_i)  # noqa: E702  rail direction (up the rail), Earth-fixed frame
P_Q_RAIL = next(_i); next(_i); next(_i); next(_i)  # noqa: E702  body-to-Earth-fixed quaternion on the rail
# recovery
P_CHUTE_ON = next(_i)
P_CHUTE_CDA = next(_i)  # drag area Cd*A, m^2
P_CHUTE_DELAY = next(_i)  # deploy delay after apogee, s
P_CHUTE_INFL = next(_i)  # inflation time, s: the drag area grows linearly from 0 over it
# fin schedule
P_FIN_OFF = next(_i)  # TB offset: rows of (t_start_s, t_end_s, roll, pitch, yaw), run time
P_FIN_N = next(_i)
P_SC0 = next(_i); next(_i); next(_i); next(_i)  # noqa: E702  sin lat0, cos lat0, sin lon0, cos lon0
N_P = next(_i)
del _i

# aerodynamic coefficient rows (each a table over the Mach grid)
C_CD = 0  # drag coefficient (wind axes)
C_CL_ALPHA = 1  # lift (normal-force) slope, 1/rad
C_CY_BETA = 2  # side-force slope, 1/rad
C_CL_DELTA = 3  # roll moment per roll-fin deflection, 1/rad
C_CL_P = 4  # roll damping, 1/rad
C_CM_ALPHA = 5  # extra pitching moment about the CP per alpha, 1/rad (0 when the CP offset models stability)
C_CM_DELTA = 6
C_CM_Q = 7
C_CN_BETA = 8
C_CN_DELTA = 9
C_CN_R = 10
C_CP = 11  # centre of pressure, m aft of the nose
C_CL0 = 12  # roll moment at zero deflection and roll rate (fin cant)
C_CN_REV = 13  # all-angle model: normal-force slope with the flow from the tail (alpha near 180 deg), 1/rad
C_CP_REV = 14  # all-angle model: its centre of pressure, m aft of the nose
C_CN_CROSS = 15  # all-angle model: cross-flow normal-force coefficient at alpha = 90 deg
C_CP_CROSS = 16  # all-angle model: where the cross-flow force acts, m aft of the nose
N_COEF = 17
COEF_NAMES = (
    "cd", "cl_alpha", "cy_beta", "cl_delta", "cl_p", "cm_alpha", "cm_delta", "cm_q", "cn_beta", "cn_delta",
    "cn_r", "cp_from_nose_m", "cl_0", "cn_alpha_reverse", "cp_reverse_from_nose_m", "cn_crossflow",
    "cp_crossflow_from_nose_m",
)

# aerodynamic models (P[P_AERO_MODEL])
AERO_LINEAR = 0  # wind-axis drag, lift linear in alpha and side force linear in beta (small angles; the NESC form)
AERO_ALL_ANGLES = 1  # body-axis normal force sin-based with cross-flow, axial force turning with the flow
AERO_MODELS = {"linear": AERO_LINEAR, "all_angles": AERO_ALL_ANGLES}

# ---------------------------------------------------------------- X: free-flight state (inertial)
X_R = 0  # position (3), inertial frame, m
X_V = 3  # velocity (3), inertial frame, m/s
X_Q = 6  # attitude body-to-inertial (4), Hamilton [w, x, y, z]
X_W = 10  # body rate relative to inertial (3), body axes, rad/s
N_X = 13

# ---------------------------------------------------------------- EV: discrete state
_i = iter(range(1000))
E_MODE = next(_i)
E_FLAGS = next(_i)  # event bits that have happened
E_S = next(_i)  # distance along the rail, m
E_SDOT = next(_i)  # speed along the rail, m/s
E_T_RAIL_EXIT = next(_i)
E_V_RAIL_EXIT = next(_i)
E_T_APOGEE = next(_i)
E_ALT_APOGEE = next(_i)
E_T_CHUTE = next(_i)  # parachute deploy time (inf until scheduled)
E_T_IMPACT = next(_i)
E_PREV_VD = next(_i)  # previous tick's down velocity relative to Earth, m/s
E_PREV_ALT = next(_i)
E_FIN = next(_i); next(_i); next(_i)  # noqa: E702  fin deflection applied in the last tick, rad
E_LAND_RE = next(_i); next(_i); next(_i)  # noqa: E702  landed ECEF position
E_LAND_Q = next(_i); next(_i); next(_i); next(_i)  # noqa: E702  landed body-to-ECEF quaternion
N_EV = next(_i)
del _i

# ---------------------------------------------------------------- OUT: one output row
_i = iter(range(1000))
O_PHASE = next(_i)
O_LAT = next(_i)
O_LON = next(_i)
O_ALT = next(_i)
O_RE = next(_i); next(_i); next(_i)  # noqa: E702
O_NED = next(_i); next(_i); next(_i)  # noqa: E702
O_VNED = next(_i); next(_i); next(_i)  # noqa: E702
O_Q = next(_i); next(_i); next(_i); next(_i)  # noqa: E702
O_W = next(_i); next(_i); next(_i)  # noqa: E702
O_WDOT = next(_i); next(_i); next(_i)  # noqa: E702
O_F = next(_i); next(_i); next(_i)  # noqa: E702
O_G = next(_i); next(_i); next(_i)  # noqa: E702
O_CG = next(_i)
O_MASS = next(_i)
O_MACH = next(_i)
O_ALPHA = next(_i)
O_BETA = next(_i)
O_QBAR = next(_i)
O_PS = next(_i)
O_TS = next(_i)
O_RHO = next(_i)
O_FIN = next(_i); next(_i); next(_i)  # noqa: E702
# extras (not in Truth)
O_EULER = next(_i); next(_i); next(_i)  # noqa: E702  roll, pitch, yaw (3-2-1 from local NED), rad
O_THRUST = next(_i)  # N
O_VAIR = next(_i)  # airspeed, m/s
O_GRAVITATION = next(_i)  # magnitude of gravitation (no centrifugal), m/s^2
O_RI = next(_i); next(_i); next(_i)  # noqa: E702  inertial position
O_VI = next(_i); next(_i); next(_i)  # noqa: E702  inertial velocity
O_SOUND = next(_i)  # speed of sound, m/s
O_CGDOT = next(_i)  # rate of the CG position, m/s aft of the nose (Truth.cg_rate_mps)
N_OUT = next(_i)
del _i
