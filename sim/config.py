"""The simulator's configuration: tables vehicle, motor, aero, environment, launch, initial, simulation,
fins and recovery of a rockethil TOML file, read and validated into a `SimConfig`.

Every table is read through `rockethil.config.Section` and finished (unknown keys are errors); every
problem raises `rockethil.errors.ConfigError` with a one-line message naming the key, the value and
what was expected. Tables owned by other packages (sensors, link, servo, estimator, montecarlo) are
not touched. SI units throughout; angles in the file are in degrees where the key says ``_deg``.

Schema (defaults in brackets):

- ``[vehicle]`` length_m, diameter_m (optional, > 0 when given; required with [geometry]), mass_initial_kg, mass_final_kg (<= initial), cg_final_from_nose_m
  (dry CG), inertia_final_kgm2 = [Ixx, Iyy, Izz] (dry, about the dry CG, body axes).
- ``[motor]`` kind = "none" | "constant" | "eng" ["none"]; thrust_n, burn_time_s (constant); eng_file
  (RASP .eng, relative to the config file; thrust_n / burn_time_s are then ignored, so a file based on
  the thesis can switch kind); propellant_cg_from_nose_m, grain_length_m, grain_radius_m
  (the propellant grain, a solid cylinder). Propellant mass = mass_initial_kg - mass_final_kg.
  nozzle_from_nose_m [vehicle.length_m, or the grain's aft end when further aft] and nozzle_exit_radius_m [0]: the nozzle exit, for the jet
  damping of the burning motor; jet_damping [true] switches that variable-mass moment (sim.kernel.jet_damping).
- ``[aero]`` reference_area_m2 [pi d^2/4], reference_length_m [d], span_m / chord_m [reference
  length] (roll/yaw and pitch moment lengths), min_airspeed_mps [0.1524 = 0.5 ft/s], mach = [grid]
  (optional), and the coefficients cd, cl_alpha, cy_beta [-cl_alpha], cl_delta, cl_p, cm_alpha,
  cm_delta, cm_q, cn_beta, cn_delta, cn_r, cp_from_nose_m, cl_0 [0] (roll moment of fin cant),
  and for the all-angle model cn_alpha_reverse [cl_alpha], cp_reverse_from_nose_m [cp_from_nose_m]
  (tail-first flight), cn_crossflow [0], cp_crossflow_from_nose_m [cp_from_nose_m] (normal force at
  90 deg): each a number or a list over `mach`. model = "linear" | "all_angles" ["linear"; "all_angles"
  with [geometry]] selects the force model of `sim.kernel.forces` (linear: wind-axis lift linear in
  alpha, the NESC form; all_angles: sin-based normal force with cross-flow, valid to 180 deg).
  damping_cg_from_nose_m (optional): the CG that cm_q and cn_r are given about; the kernel then moves
  them to the current CG as the propellant burns (sim.kernel.forces). Without it they apply at every CG.
- ``[geometry]`` (optional; `sim.aero.geometry`): the rocket's shape. With it every coefficient not
  written in `[aero]` is derived (`sim.aero`) on `aero.mach` [sim.aero.DEFAULT_MACH], and the
  reference area and length must be the body's (the defaults). A file with `[geometry]` inherits no
  `[aero]` or `[geometry]` from its `base` (rockethil.config).
- ``[environment]`` earth_model = "wgs84" | "round_rotating" | "round" | "flat" ["wgs84"], gravity_mps2
  [9.80665] (flat only), sphere_radius_m [6371007.1809], wind_ned_mps [0,0,0] (air velocity, NED:
  a wind *from* the west is +east), wind_shear_ned_mps_per_m [0,0,0] (wind = wind_ned_mps + shear *
  (h - wind_shear_ref_alt_m)), wind_shear_ref_alt_m [0], ground_alt_m [launch height, or 0 with
  [initial]].
- ``[launch]`` lat_deg, lon_deg, alt_m, date (ISO), rail_length_m (> 0), elevation_deg [90], azimuth_deg
  [0], roll_deg [0], wait_s [0] (on the rail before ignition).
- ``[launch.survey]`` what the launch crew's survey of the pad and the launcher is worth, 1-sigma:
  pad_sigma_ned_m [0.05, 0.05, 0.10] (north, east, down), launcher_sigma_deg [0.1, 0.5, 0.5]
  (elevation, azimuth, roll); optional pad_error_ned_m / launcher_error_deg: a given survey error
  (surveyed minus true) instead of one drawn from the run seed (`rockethil.survey`).
- ``[initial]`` (instead of a rail launch: free flight from t = 0, as in the NESC check-cases)
  lat_deg, lon_deg, alt_m, date, v_ned_mps (relative to Earth), euler_deg = [roll, pitch, yaw]
  (3-2-1 from local NED), omega_body_degps, omega_relative_to = "ned" | "earth" | "inertial" ["ned"].
- ``[simulation]`` dt_us [1000], t_end_s [600; 3600 with a parachute], stop_at_impact [true],
  output_rate_hz [100, or the tick rate when 100 Hz does not divide it] (CSV; must divide the tick
  rate 1e6 / dt_us).
- ``[fins]`` time_reference = "ignition" | "start" ["ignition"], [[fins.schedule]] with t_start_s,
  duration_s, roll_rad [0], pitch_rad [0], yaw_rad [0] (deflections add where segments overlap).
- ``[recovery]`` enabled [false], drag_area_m2 (Cd*A), deploy_delay_s [1] after apogee,
  inflation_s [1] (the drag area grows linearly from 0 over this time after deployment)
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass, field
from pathlib import Path

from rockethil.config import RawConfig, Section
from rockethil.errors import ConfigError

from sim.layout import AERO_MODELS, COEF_NAMES

#: the Mach grid of a table derived from [geometry] (sim.aero.DEFAULT_MACH, repeated to keep this import light)
DEFAULT_MACH = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.95, 1.0, 1.05, 1.1, 1.2, 1.3, 1.5,
                1.75, 2.0, 2.5, 3.0, 4.0, 5.0)
EARTH_MODELS = ("wgs84", "round_rotating", "round", "flat")
NESC_SPHERE_RADIUS_M = 6371007.1809  # NESC TM-2015-218675 round Earth


@dataclass
class VehicleConfig:
    length_m: float
    diameter_m: float
    mass_initial_kg: float
    mass_final_kg: float
    cg_final_from_nose_m: float
    inertia_final_kgm2: tuple[float, float, float]


@dataclass
class MotorConfig:
    kind: str  # none | constant | eng
    thrust_t_s: list[float]  # thrust curve, time since ignition, s
    thrust_n: list[float]  # thrust at those times, N
    propellant_cg_from_nose_m: float
    grain_length_m: float
    grain_radius_m: float
    eng_file: Path | None = None
    eng_name: str = ""
    nozzle_from_nose_m: float = 0.0  # nozzle exit (jet damping lever arm)
    nozzle_exit_radius_m: float = 0.0
    jet_damping: bool = True  # the variable-mass moments of the burning motor (sim.kernel.jet_damping)

    @property
    def burn_time_s(self) -> float:
        return self.thrust_t_s[-1] if self.thrust_t_s else 0.0


@dataclass
class AeroConfig:
    reference_area_m2: float
    span_m: float
    chord_m: float
    min_airspeed_mps: float
    mach: list[float]
    coefficients: dict[str, list[float]]  # name (COEF_NAMES) -> values over `mach`
    model: str = "linear"  # "linear" | "all_angles" (sim.layout.AERO_MODELS)
    derived: set[str] = field(default_factory=set)  # coefficients derived from [geometry] (not given in [aero])
    damping_cg_from_nose_m: float | None = None  # CG that cm_q / cn_r are given about (None: any CG)


@dataclass
class EnvironmentConfig:
    earth_model: str
    gravity_mps2: float
    sphere_radius_m: float
    wind_ned_mps: tuple[float, float, float]
    wind_shear_ned_mps_per_m: tuple[float, float, float]
    wind_shear_ref_alt_m: float
    ground_alt_m: float


#: Default survey 1-sigmas of `[launch.survey]`, for a careful survey. Pad: an RTK GNSS fix on the pad
#: marker (u-blox ZED-F9P class: 0.01 m + 1 ppm CEP horizontal, about twice that vertical) plus taping
#: the vehicle's reference point from the marker on the rail: 5 cm north and east, 10 cm down (the
#: height also carries the antenna-height and datum bookkeeping). Launcher: rail elevation from a
#: digital inclinometer laid on the rail (0.1 deg class, e.g. a digital level's +-0.1 deg at 0/90 deg);
#: rail azimuth and the vehicle's roll on the rail (the direction of the rail's face) from a sighting
#: compass (+-0.5 deg, declination taken from the World Magnetic Model).
SURVEY_PAD_SIGMA_NED_M = (0.05, 0.05, 0.10)
SURVEY_LAUNCHER_SIGMA_DEG = (0.1, 0.5, 0.5)


@dataclass(frozen=True)
class SurveyConfig:
    """`[launch.survey]`: 1-sigma of the surveyed pad position (NED m) and launcher attitude (elevation,
    azimuth, roll deg); a given error (surveyed minus true) replaces the draw when not None."""

    pad_sigma_ned_m: tuple[float, float, float] = SURVEY_PAD_SIGMA_NED_M
    launcher_sigma_deg: tuple[float, float, float] = SURVEY_LAUNCHER_SIGMA_DEG
    pad_error_ned_m: tuple[float, float, float] | None = None
    launcher_error_deg: tuple[float, float, float] | None = None


@dataclass
class LaunchConfig:
    """Rail launch (rail is not None) or free-flight initial state (initial is not None)."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    date: str
    rail_length_m: float = 0.0
    elevation_deg: float = 90.0
    azimuth_deg: float = 0.0
    roll_deg: float = 0.0
    wait_s: float = 0.0
    free_flight: bool = False  # True: [initial]
    v_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    euler_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    omega_body_degps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    omega_relative_to: str = "ned"
    survey: SurveyConfig = field(default_factory=SurveyConfig)


@dataclass
class FinSegment:
    t_start_s: float  # run time (converted from the configured reference)
    t_end_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float


@dataclass
class RecoveryConfig:
    enabled: bool
    drag_area_m2: float
    deploy_delay_s: float
    inflation_s: float = 1.0


@dataclass
class SimulationConfig:
    dt_us: int
    t_end_s: float
    stop_at_impact: bool
    output_rate_hz: float


@dataclass
class SimConfig:
    vehicle: VehicleConfig
    motor: MotorConfig
    aero: AeroConfig
    environment: EnvironmentConfig
    launch: LaunchConfig
    simulation: SimulationConfig
    fins: list[FinSegment]
    recovery: RecoveryConfig
    geometry: object = None  # sim.aero.Geometry when the file has a [geometry] table
    name: str = ""
    source: str = ""
    extra: dict = field(default_factory=dict)


# ---------------------------------------------------------------------- .eng files
def read_eng(path: Path) -> tuple[str, float, list[float], list[float]]:
    """Parse a RASP .eng thrust curve: (motor name, propellant kg, times s, thrust N).

    Format: comment lines start with ';'; the header line is
    ``name diameter_mm length_mm delays propellant_kg total_kg manufacturer``; then ``t thrust`` pairs
    (time since ignition s, thrust N), times increasing, the last thrust normally 0. Only the first
    motor of a file is read. A point (0, 0) is prepended when the curve starts later.
    """
    key = "motor.eng_file"
    try:
        text = Path(path).read_text(encoding="utf-8", errors="strict")
    except FileNotFoundError:
        raise ConfigError(f"{key} = {str(path)!r}: no such file, expected a RASP .eng thrust curve") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{key} = {str(path)!r}: unreadable ({type(exc).__name__}), expected a RASP .eng text file") from None
    header = None
    ts: list[float] = []
    fs: list[float] = []
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.split(";", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if header is None:
            if len(parts) < 7:
                raise ConfigError(
                    f"{key} = {str(path)!r}: line {lineno}: header {line!r}: expected 'name diameter_mm length_mm "
                    "delays propellant_kg total_kg manufacturer'")
            try:
                prop = float(parts[4])
                float(parts[1]), float(parts[2]), float(parts[5])
            except ValueError:
                raise ConfigError(f"{key} = {str(path)!r}: line {lineno}: header {line!r}: expected numbers for "
                                  "diameter, length, propellant and total mass") from None
            header = (parts[0], prop)
            continue
        if len(parts) >= 7 and ts:  # the header of a second motor in the same file: stop
            break
        if len(parts) != 2:
            raise ConfigError(f"{key} = {str(path)!r}: line {lineno}: {line!r}: expected 'time thrust'")
        try:
            t, f = float(parts[0]), float(parts[1])
        except ValueError:
            raise ConfigError(f"{key} = {str(path)!r}: line {lineno}: {line!r}: expected two numbers 'time thrust'") from None
        if not (math.isfinite(t) and math.isfinite(f)) or f < 0 or t < 0:
            raise ConfigError(f"{key} = {str(path)!r}: line {lineno}: {line!r}: expected finite time >= 0 and thrust >= 0")
        if ts and t <= ts[-1]:
            raise ConfigError(f"{key} = {str(path)!r}: line {lineno}: time {t:g} s: expected times increasing")
        ts.append(t)
        fs.append(f)
    if header is None or len(ts) < 1:
        raise ConfigError(f"{key} = {str(path)!r}: no thrust curve found, expected a RASP .eng file")
    if ts[0] > 0.0:
        ts.insert(0, 0.0)
        fs.insert(0, 0.0)
    if len(ts) < 2 or max(fs) <= 0.0:
        raise ConfigError(f"{key} = {str(path)!r}: thrust curve has no positive thrust")
    return header[0], header[1], ts, fs


# ---------------------------------------------------------------------- readers
def _vec3(sec: Section, name: str, default=None) -> tuple[float, float, float]:
    return tuple(sec.floats(name, default, n=3))  # type: ignore[return-value]


def _check_nan_free(raw: RawConfig) -> None:
    """Reject NaN anywhere in the simulator's tables (TOML allows `nan`), naming the key."""

    def walk(value, key):
        if isinstance(value, float) and math.isnan(value):
            raise ConfigError(f"{key} = nan: expected a finite number")
        if isinstance(value, dict):
            for k, v in value.items():
                walk(v, f"{key}.{k}")
        elif isinstance(value, list):
            for i, v in enumerate(value):
                walk(v, f"{key}[{i}]" if isinstance(v, dict) else key)

    for name in ("vehicle", "motor", "aero", "geometry", "environment", "launch", "initial", "simulation", "fins",
                 "recovery"):
        if name in raw.data:
            walk(raw.data[name], name)


def _read_vehicle(sec: Section) -> VehicleConfig:
    # optional (the NESC cases give only reference areas), but when given a real size: 0 is refused
    length = sec.float("length_m", None, gt=0.0) or 0.0
    diameter = sec.float("diameter_m", None, gt=0.0) or 0.0
    if length and diameter and diameter >= length:
        raise sec.fail("diameter_m", diameter, f"a diameter below vehicle.length_m ({length:g} m)")
    m0 = sec.float("mass_initial_kg", gt=0.0)
    mf = sec.float("mass_final_kg", m0, gt=0.0)
    if mf > m0:
        raise sec.fail("mass_final_kg", mf, f"a number <= vehicle.mass_initial_kg ({m0:g}): the final mass cannot exceed the initial")
    cg = sec.float("cg_final_from_nose_m", 0.5 * length, ge=0.0)
    inertia = sec.floats("inertia_final_kgm2", n=3)
    if any(not i > 0 for i in inertia):
        raise sec.fail("inertia_final_kgm2", inertia, "3 moments of inertia, each > 0")
    ixx, iyy, izz = inertia
    if ixx > iyy + izz or iyy > ixx + izz or izz > ixx + iyy:
        raise sec.fail("inertia_final_kgm2", inertia, "moments satisfying the triangle inequality (a real body)")
    sec.finish()
    return VehicleConfig(length, diameter, m0, mf, cg, (ixx, iyy, izz))


def _read_motor(sec: Section, veh: VehicleConfig) -> MotorConfig:
    kind = sec.str("kind", "none", choices=("none", "constant", "eng"))
    prop_mass = veh.mass_initial_kg - veh.mass_final_kg
    cgp = sec.float("propellant_cg_from_nose_m", veh.cg_final_from_nose_m, ge=0.0)
    gl = sec.float("grain_length_m", 0.0, ge=0.0)
    gr = sec.float("grain_radius_m", 0.0, ge=0.0)
    eng_path = None
    name = ""
    if kind == "constant":
        thrust = sec.float("thrust_n", gt=0.0)
        tb = sec.float("burn_time_s", gt=0.0)
        ts, fs = [0.0, tb], [thrust, thrust]
    elif kind == "eng":
        eng_path = sec.path_value("eng_file")
        name, _prop_eng, ts, fs = read_eng(eng_path)
    if kind != "constant":
        # the constant motor's keys may remain from a base configuration: accepted, not used
        sec.raw("thrust_n", None)
        sec.raw("burn_time_s", None)
    if kind == "none":
        ts, fs = [], []
        if prop_mass > 0:
            raise ConfigError(
                f"motor.kind = 'none': expected 'constant' or 'eng' when vehicle.mass_initial_kg ({veh.mass_initial_kg:g}) "
                f"exceeds vehicle.mass_final_kg ({veh.mass_final_kg:g})")
    grain_aft = cgp + 0.5 * gl
    nozzle = sec.float("nozzle_from_nose_m", max(veh.length_m, grain_aft), ge=0.0)
    if kind != "none" and nozzle < grain_aft - 1e-9:
        raise sec.fail("nozzle_from_nose_m", nozzle, f"a position at or aft of the grain's aft end ({grain_aft:g} m)")
    r_exit = sec.float("nozzle_exit_radius_m", 0.0, ge=0.0)
    jet = sec.bool("jet_damping", True)
    sec.finish()
    return MotorConfig(kind, ts, fs, cgp, gl, gr, eng_path, name, nozzle, r_exit, jet)


def _read_aero(sec: Section, veh: VehicleConfig, derive=None) -> AeroConfig:
    """Read `[aero]`. `derive(mach) -> {name: values}` (a [geometry] table) supplies every coefficient
    the table does not give; each coefficient written in `[aero]` overrides the derived one."""
    d = veh.diameter_m
    s_default = math.pi * d * d / 4.0 if d > 0 else None
    sref = sec.float("reference_area_m2", s_default, gt=0.0)
    if sref is None:
        raise ConfigError("aero.reference_area_m2: missing, a value is required (or give vehicle.diameter_m)")
    lref = sec.float("reference_length_m", d if d > 0 else None, gt=0.0)
    if lref is None:
        raise ConfigError("aero.reference_length_m: missing, a value is required (or give vehicle.diameter_m)")
    if derive is not None:
        # the derived coefficients are on pi d^2/4 and d: another reference would silently rescale them
        for key, value, want in (("reference_area_m2", sref, s_default), ("reference_length_m", lref, d)):
            if abs(value - want) > 1e-9 * want:
                raise sec.fail(key, value, f"{want:.6g} (the body's, as the [geometry]-derived coefficients use), "
                               "or no [geometry] table")
    span = sec.float("span_m", lref, gt=0.0)
    chord = sec.float("chord_m", lref, gt=0.0)
    vmin = sec.float("min_airspeed_mps", 0.1524, gt=0.0)
    damping_cg = sec.float("damping_cg_from_nose_m", None, ge=0.0) if sec.has("damping_cg_from_nose_m") else None
    model = sec.str("model", "all_angles" if derive is not None else "linear", choices=tuple(AERO_MODELS))
    mach = sec.floats("mach", list(DEFAULT_MACH) if derive is not None else [0.0], ge=0.0)
    if any(b <= a for a, b in zip(mach, mach[1:])):
        raise sec.fail("mach", mach, "Mach numbers increasing")
    n = len(mach)
    coefs: dict[str, list[float]] = {}
    for cname in COEF_NAMES:
        if not sec.has(cname):
            continue
        value = sec.raw(cname)
        if isinstance(value, list):
            vals = sec.floats(cname, n=n)
        else:
            vals = [sec.float(cname)] * n
        coefs[cname] = vals
    derived: set[str] = set()
    if derive is not None:
        table = derive(mach)
        for cname in COEF_NAMES:
            if cname not in coefs:
                coefs[cname] = table[cname]
                derived.add(cname)
        if "cl_alpha" in coefs and "cy_beta" in derived:  # axisymmetric: the side-force slope follows a given cl_alpha
            coefs["cy_beta"] = [-v for v in coefs["cl_alpha"]]
    if "cy_beta" not in coefs:
        coefs["cy_beta"] = [-v for v in coefs.get("cl_alpha", [0.0] * n)]
    for cname in COEF_NAMES:
        if cname in ("cn_alpha_reverse", "cp_reverse_from_nose_m", "cp_crossflow_from_nose_m"):
            continue
        coefs.setdefault(cname, [0.0] * n)
    if "cp_from_nose_m" not in coefs:
        if any(v != 0 for v in coefs["cl_alpha"] + coefs["cy_beta"]):
            raise ConfigError("aero.cp_from_nose_m: missing, a value is required when cl_alpha or cy_beta is not 0")
        coefs["cp_from_nose_m"] = [veh.cg_final_from_nose_m] * n
    # all-angle terms without a geometry: tail-first as nose-first, cross-flow force at the CP
    coefs.setdefault("cn_alpha_reverse", list(coefs["cl_alpha"]))
    coefs.setdefault("cp_reverse_from_nose_m", list(coefs["cp_from_nose_m"]))
    coefs.setdefault("cp_crossflow_from_nose_m", list(coefs["cp_from_nose_m"]))
    if any(v < 0 for v in coefs["cd"]):
        raise sec.fail("cd", coefs["cd"], "drag coefficients >= 0")
    if any(v < 0 for v in coefs["cn_crossflow"]):
        raise sec.fail("cn_crossflow", coefs["cn_crossflow"], "cross-flow normal-force coefficients >= 0")
    sec.finish()
    return AeroConfig(sref, span, chord, vmin, mach, coefs, model, derived, damping_cg)


def _read_environment(sec: Section, ground_default: float) -> EnvironmentConfig:
    model = sec.str("earth_model", "wgs84", choices=EARTH_MODELS)
    g = sec.float("gravity_mps2", 9.80665, gt=0.0)
    radius = sec.float("sphere_radius_m", NESC_SPHERE_RADIUS_M, gt=1.0)
    wind = _vec3(sec, "wind_ned_mps", [0.0, 0.0, 0.0])
    shear = _vec3(sec, "wind_shear_ned_mps_per_m", [0.0, 0.0, 0.0])
    h0 = sec.float("wind_shear_ref_alt_m", 0.0)
    ground = sec.float("ground_alt_m", ground_default)
    sec.finish()
    return EnvironmentConfig(model, g, radius, wind, shear, h0, ground)


def _read_date(sec: Section) -> str:
    value = sec.raw("date", "2026-06-15")
    if isinstance(value, (_dt.date, _dt.datetime)):
        return value.isoformat()[:10]
    if isinstance(value, str):
        try:
            return _dt.date.fromisoformat(value).isoformat()
        except ValueError:
            pass
    raise sec.fail("date", value, "an ISO date such as 2026-06-15")


def _read_launch(sec: Section) -> LaunchConfig:
    lat = sec.float("lat_deg", ge=-90.0, le=90.0)
    lon = sec.float("lon_deg", ge=-180.0, le=360.0)
    alt = sec.float("alt_m", 0.0, ge=-1000.0, le=80000.0)
    date = _read_date(sec)
    rail = sec.float("rail_length_m", gt=0.0)
    el = sec.float("elevation_deg", 90.0, gt=0.0, le=90.0)
    az = sec.float("azimuth_deg", 0.0, ge=-360.0, le=360.0)
    roll = sec.float("roll_deg", 0.0, ge=-360.0, le=360.0)
    wait = sec.float("wait_s", 0.0, ge=0.0)
    survey = _read_survey(sec.section("survey", {}))
    sec.finish()
    return LaunchConfig(lat, lon, alt, date, rail, el, az, roll, wait, survey=survey)


def _read_survey(sec: Section) -> SurveyConfig:
    pad = tuple(sec.floats("pad_sigma_ned_m", list(SURVEY_PAD_SIGMA_NED_M), n=3, gt=0.0))
    launcher = tuple(sec.floats("launcher_sigma_deg", list(SURVEY_LAUNCHER_SIGMA_DEG), n=3, gt=0.0))
    pad_err = sec.floats("pad_error_ned_m", None, n=3)
    launcher_err = sec.floats("launcher_error_deg", None, n=3)
    if pad_err is not None and any(abs(v) > 1000.0 for v in pad_err):
        raise sec.fail("pad_error_ned_m", pad_err, "errors within 1000 m")
    if launcher_err is not None and any(abs(v) > 30.0 for v in launcher_err):
        raise sec.fail("launcher_error_deg", launcher_err, "errors within 30 deg")
    sec.finish()
    return SurveyConfig(pad, launcher, None if pad_err is None else tuple(pad_err),
                        None if launcher_err is None else tuple(launcher_err))


def _read_initial(sec: Section) -> LaunchConfig:
    lat = sec.float("lat_deg", ge=-90.0, le=90.0)
    lon = sec.float("lon_deg", ge=-180.0, le=360.0)
    alt = sec.float("alt_m", ge=-1000.0, le=80000.0)
    date = _read_date(sec)
    v = _vec3(sec, "v_ned_mps", [0.0, 0.0, 0.0])
    eul = _vec3(sec, "euler_deg", [0.0, 0.0, 0.0])
    if not -90.0 <= eul[1] <= 90.0:
        raise sec.fail("euler_deg", list(eul), "[roll, pitch, yaw] with pitch in [-90, 90]")
    w = _vec3(sec, "omega_body_degps", [0.0, 0.0, 0.0])
    rel = sec.str("omega_relative_to", "ned", choices=("ned", "earth", "inertial"))
    sec.finish()
    return LaunchConfig(lat, lon, alt, date, free_flight=True, v_ned_mps=v, euler_deg=eul, omega_body_degps=w,
                        omega_relative_to=rel)


def divides_tick_rate(tick_hz: float, rate_hz: float) -> bool:
    """True when output at rate_hz takes every n-th tick of tick_hz (n a whole number >= 1)."""
    every = tick_hz / rate_hz
    return every >= 1 - 1e-9 and abs(every - round(every)) <= 1e-6


def _read_simulation(sec: Section, t_end_default_s: float) -> SimulationConfig:
    dt_us = sec.int("dt_us", 1000, ge=1, le=100000)
    t_end = sec.float("t_end_s", t_end_default_s, gt=0.0, le=1.0e6)
    stop = sec.bool("stop_at_impact", True)
    tick_hz = 1e6 / dt_us
    rate = sec.float("output_rate_hz", 100.0 if divides_tick_rate(tick_hz, 100.0) else tick_hz, gt=0.0)
    if not divides_tick_rate(tick_hz, rate):
        raise sec.fail("output_rate_hz", rate, f"a rate that divides the tick rate 1e6 / dt_us = {tick_hz:g} Hz")
    sec.finish()
    return SimulationConfig(dt_us, t_end, stop, rate)


def _read_fins(sec: Section, t_ign: float) -> list[FinSegment]:
    ref = sec.str("time_reference", "ignition", choices=("ignition", "start"))
    offset = t_ign if ref == "ignition" else 0.0
    out = []
    for seg in sec.tables("schedule", []):
        t0 = seg.float("t_start_s")
        dur = seg.float("duration_s", gt=0.0)
        lim = dict(ge=-1.0, le=1.0)
        r = seg.float("roll_rad", 0.0, **lim)
        p = seg.float("pitch_rad", 0.0, **lim)
        y = seg.float("yaw_rad", 0.0, **lim)
        seg.finish()
        out.append(FinSegment(t0 + offset, t0 + offset + dur, r, p, y))
    sec.finish()
    return out


def _read_recovery(sec: Section) -> RecoveryConfig:
    enabled = sec.bool("enabled", False)
    cda = sec.float("drag_area_m2", 0.0 if not enabled else None, ge=0.0)
    if cda is None:
        raise ConfigError("recovery.drag_area_m2: missing, a value is required when recovery.enabled = true")
    delay = sec.float("deploy_delay_s", 1.0, ge=0.0)
    inflation = sec.float("inflation_s", 1.0, ge=0.0, le=60.0)
    sec.finish()
    return RecoveryConfig(enabled, cda, delay, inflation)


def load_sim_config(raw: RawConfig) -> SimConfig:
    """Read and validate the simulator's tables of a parsed configuration (see the module docstring)."""
    _check_nan_free(raw)
    veh = _read_vehicle(raw.section("vehicle"))
    motor = _read_motor(raw.section("motor"), veh)
    geometry = None
    derive = None
    if "geometry" in raw.data:
        from sim.aero import DEFAULT_MACH as _dm, derive_coefficients, read_geometry, reference_cg  # noqa: F401

        geometry = read_geometry(raw.section("geometry"), veh.length_m, veh.diameter_m)
        x_ref = reference_cg(geometry, veh.mass_initial_kg, veh.mass_final_kg, veh.cg_final_from_nose_m,
                             motor.propellant_cg_from_nose_m)

        def derive(mach):
            return derive_coefficients(geometry, mach, x_ref)
    aero = _read_aero(raw.section("aero"), veh, derive)
    has_launch = "launch" in raw.data
    has_initial = "initial" in raw.data
    if has_launch and has_initial:
        raise ConfigError("[initial] and [launch]: both given, expected one (a rail launch or a free-flight start)")
    if not has_launch and not has_initial:
        raise ConfigError("[launch]: missing, expected a [launch] table (rail launch) or an [initial] table")
    launch = _read_launch(raw.section("launch")) if has_launch else _read_initial(raw.section("initial"))
    if not launch.free_flight and motor.kind == "none":
        raise ConfigError("motor.kind = 'none': expected a motor for a rail launch (or use an [initial] table)")
    env = _read_environment(raw.section("environment"), 0.0 if launch.free_flight else launch.alt_m)
    rec = _read_recovery(raw.section("recovery"))
    # under a parachute the descent takes many minutes: the default end time lets it reach the ground
    sim = _read_simulation(raw.section("simulation"), 3600.0 if rec.enabled else 600.0)
    fins = _read_fins(raw.section("fins"), launch.wait_s)
    if motor.kind != "none":
        cgp = motor.propellant_cg_from_nose_m
        if veh.length_m > 0 and not 0 <= cgp <= veh.length_m:
            raise ConfigError(f"motor.propellant_cg_from_nose_m = {cgp!r}: expected a position within the vehicle (0..{veh.length_m:g} m)")
    name = raw.data.get("name", raw.path.stem if raw.path else "thesis")
    return SimConfig(veh, motor, aero, env, launch, sim, fins, rec, geometry=geometry, name=str(name),
                     source=str(raw.path) if raw.path else "built-in thesis")
