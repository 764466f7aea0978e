"""The ``[sensors]`` configuration table: presets by name plus per-parameter overrides.

Schema (every key optional; a missing kind keeps the default suite's sensors of that kind, an empty
list ``imu = []`` removes them; unknown keys, unknown presets, negative noise, rate 0 ... are one-line
`ConfigError`s)::

    [sensors]
    profile = "default"            # or "px4": IMUs at 250 Hz, instance 0 within +-16 g / +-2000 deg/s
    field_anomaly_sigma_ned_uT = [0.137, 0.089, 0.141]  # the local field's departure from the WMM, 1 sigma,
                                   # drawn per run; default: the WMM's own error model at the site and date

    [[sensors.imu]]                # one table per IMU instance (instance = order, or `instance = N`)
    preset = "bmi088"              # bmi088 | icm42688 | adxl375 | adis16470 | px4-gazebo
    rate_hz = 1000.0               # must divide the simulation tick rate
    position_m = [0.9, 0.0, 0.0]   # [m aft of the nose tip, m right, m down] (CG from truth)
    orientation_deg = [0, 0, 0]    # mounting roll, pitch, yaw body -> sensor (ZYX)
    self_heating_degc = 5.0
    thermal_tau_s = 1800.0
    temperature_resolution_degc = 0.125
    [sensors.imu.accel]            # any emulator.sensors.imu.InertialParams field, SI units
    noise_density = 1.7e-3         # m/s^2/sqrt(Hz), one-sided
    [sensors.imu.gyro]
    bias_instability = 1e-5        # rad/s (IEEE-952 B)

    [sensors.mag]                  # a table or an array of tables; MagConfig fields
    preset = "rm3100"              # rm3100 | lis3mdl | px4-gazebo
    [sensors.baro]                 # BaroConfig fields
    preset = "ms5611"              # ms5611 | bmp388 | px4-gazebo
    [sensors.gps]                  # GpsConfig fields
    preset = "ublox-m9"            # ublox-m9 | matlab-gpssensor | px4-gazebo
    position_m = [1.0, 0.0, 0.0]   # antenna [m aft of the nose tip, right, down]; default: at IMU
                                   # instance 0 (the receiver on the flight computer), or the CG without an IMU

Vector parameters take a number (all axes) or a list of 3; matrices a 3x3 list of lists
(`misalignment_pct` also a number: every off-diagonal term).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

from emulator.sensors._util import DEG, G0_MPS2
from emulator.sensors.barometer import BaroConfig
from emulator.sensors.gps import GpsConfig
from emulator.sensors.imu import ImuConfig, InertialParams
from emulator.sensors.magnetometer import MagConfig
from emulator.sensors.presets import DEFAULT_SUITE, PRESETS
from rockethil.config import RawConfig, Section
from rockethil.errors import ConfigError


@dataclass(frozen=True)
class SensorSuiteConfig:
    """All sensors of a run (each list ordered by instance)."""

    imu: tuple[ImuConfig, ...] = ()
    mag: tuple[MagConfig, ...] = ()
    baro: tuple[BaroConfig, ...] = ()
    gps: tuple[GpsConfig, ...] = ()
    profile: str = "default"
    #: 1 sigma (north, east, down, uT) of the local field's departure from the World Magnetic Model (the
    #: crustal field and the model's own error), drawn once per run; None: the model's published error
    #: model at the launch point and date (`emulator.sensors.magnetometer.WmmField.error_sigma_ned_T`)
    field_anomaly_sigma_ned_uT: tuple[float, float, float] | None = None

    def all(self) -> list:
        return [*self.imu, *self.mag, *self.baro, *self.gps]


# --------------------------------------------------------------- field readers
_NONNEG = {
    "resolution", "noise_density", "bias_instability", "random_walk", "turn_on_bias",
    "resolution_T", "noise_rms_T", "turn_on_offset_T", "resolution_pa", "noise_rms_pa", "turn_on_offset_pa",
    "drift_rw_pa_per_sqrt_s", "temperature_resolution_degc", "horizontal_accuracy_m", "vertical_accuracy_m",
    "velocity_accuracy_mps", "latency_s", "reacquisition_s", "p_min_pa",
    "scale_factor_spread_pct", "misalignment_spread_pct", "temperature_bias_spread",
    "temperature_scale_factor_spread_pct", "g_sensitivity_spread",
}
_POSITIVE = {"measurement_range", "bias_instability_tau_s", "range_T", "thermal_tau_s", "correlation_time_s",
             "max_accel_mps2", "max_horizontal_speed_mps", "max_vertical_speed_mps", "max_altitude_m",
             "export_speed_mps", "p_max_pa"}
_VEC3 = {"constant_bias", "turn_on_bias", "scale_factor_pct", "temperature_bias", "temperature_scale_factor_pct",
         "g_sensitivity", "hard_iron_T", "position_m", "orientation_deg", "scale_factor_spread_pct",
         "temperature_bias_spread", "temperature_scale_factor_spread_pct", "g_sensitivity_spread"}
_MAT3 = {"misalignment_pct", "misalignment_spread_pct", "soft_iron"}
_CROSS_AXIS = {"misalignment_pct", "misalignment_spread_pct"}
_SKIP = {"preset"}


def _read_value(sec: Section, name: str, current):
    """Read key `name` of `sec` with the type and bounds its dataclass field implies."""
    if name in _VEC3:
        v = sec.raw(name)
        ge = 0.0 if name in _NONNEG else None
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            x = sec.float(name, ge=ge)
            return (x, x, x)
        return tuple(sec.floats(name, n=3, ge=ge))
    if name in _MAT3:
        v = sec.raw(name)
        if name in _CROSS_AXIS and isinstance(v, (int, float)) and not isinstance(v, bool):
            x = sec.float(name, ge=0.0 if name in _NONNEG else None)
            return ((0.0, x, x), (x, 0.0, x), (x, x, 0.0))
        m = sec.matrix(name, rows=3, cols=3)
        if name in _CROSS_AXIS and any(m[i][i] != 0.0 for i in range(3)):
            raise sec.fail(name, v, "a 3x3 matrix with a zero diagonal (scale errors go in scale_factor_pct)")
        if name in _NONNEG and any(x < 0.0 for r in m for x in r):
            raise sec.fail(name, v, "1-sigma spreads >= 0")
        return tuple(tuple(r) for r in m)
    if isinstance(current, bool):
        return sec.bool(name)
    if isinstance(current, int) and not isinstance(current, bool):
        return sec.int(name, ge=1 if name == "bias_update_divider" else 0)
    if isinstance(current, str):
        return sec.str(name, choices=("and", "or")) if name == "export_logic" else sec.str(name)
    if name == "decay_factor":
        return sec.float(name, ge=0.0, lt=1.0)
    if name in _POSITIVE:
        v = sec.raw(name)
        if v == "inf":
            sec.str(name)
            return math.inf
        return sec.float(name, gt=0.0)
    if name in _NONNEG:
        return sec.float(name, ge=0.0)
    return sec.float(name)


def _apply_overrides(sec: Section, base, skip: set[str]):
    """A copy of dataclass `base` with every key present in `sec` (except `skip`) read and replaced."""
    changes = {}
    for f in fields(base):
        if f.name in skip or f.name in _SKIP or f.name == "extra":
            continue
        if sec.has(f.name):
            changes[f.name] = _read_value(sec, f.name, getattr(base, f.name))
    return replace(base, **changes) if changes else base


def _entries(sec: Section, kind: str) -> list[Section]:
    value = sec.raw(kind)
    if isinstance(value, dict):
        return [sec.section(kind)]
    if isinstance(value, list) and not value:
        return []
    return sec.tables(kind)


def _preset(e: Section, kind: str):
    names = tuple(PRESETS[kind])
    return PRESETS[kind][e.str("preset", choices=names)]


def _check_rate(e: Section, kind: str, rate: float) -> None:
    if kind == "gps" and not 1.0 <= rate <= 25.0:
        raise e.fail("rate_hz", rate, "a GNSS update rate from 1 to 25 Hz")


def _read_imu(e: Section, index: int) -> ImuConfig:
    base: ImuConfig = _preset(e, "imu")
    cfg = _apply_overrides(e, base, skip={"accel", "gyro", "instance", "rate_hz"})
    rate = e.float("rate_hz", base.rate_hz, gt=0.0)
    inst = e.int("instance", index, ge=0)
    acc_sec = e.section("accel", {})
    accel = _apply_overrides(acc_sec, base.accel, {"g_sensitivity", "g_sensitivity_spread"})
    acc_sec.finish()
    if base.gyro is None:
        if e.has("gyro"):
            raise e.fail("gyro", e.raw("gyro"), f"no gyro table: preset {base.preset!r} is an accelerometer only")
        gyro = None
    else:
        gyr_sec = e.section("gyro", {})
        gyro = _apply_overrides(gyr_sec, base.gyro, set())
        gyr_sec.finish()
    _check_triad(e, "accel", accel)
    if gyro is not None:
        _check_triad(e, "gyro", gyro)
    return replace(cfg, accel=accel, gyro=gyro, rate_hz=rate, instance=inst)


def _check_triad(e: Section, which: str, p: InertialParams) -> None:
    if p.resolution > p.measurement_range:
        raise ConfigError(f"{e.key(which)}.resolution = {p.resolution!r}: expected at most measurement_range "
                          f"({p.measurement_range!r})")


def _read_simple(e: Section, kind: str, index: int):
    base = _preset(e, kind)
    cfg = _apply_overrides(e, base, skip={"instance", "rate_hz"})
    rate = e.float("rate_hz", base.rate_hz, gt=0.0)
    _check_rate(e, kind, rate)
    inst = e.int("instance", index, ge=0)
    cfg = replace(cfg, rate_hz=rate, instance=inst)
    if kind == "baro" and not cfg.p_min_pa < cfg.p_max_pa:
        raise e.fail("p_min_pa", cfg.p_min_pa, f"a pressure below p_max_pa ({cfg.p_max_pa!r})")
    if kind == "mag" and cfg.resolution_T > cfg.range_T:
        raise e.fail("resolution_T", cfg.resolution_T, f"at most range_T ({cfg.range_T!r})")
    return cfg


def _default(kind: str) -> list:
    out = []
    for i, (name, over) in enumerate(DEFAULT_SUITE[kind]):
        out.append(replace(PRESETS[kind][name], instance=i, **over))
    return out


def _gps_at_imu(cfg: SensorSuiteConfig) -> SensorSuiteConfig:
    """Receivers without an antenna position get the primary IMU's (instance 0, else the first; none
    without an IMU: at the centre of mass)."""
    if not cfg.imu or all(g.position_m is not None for g in cfg.gps):
        return cfg
    imu = next((c for c in cfg.imu if c.instance == 0), cfg.imu[0])
    pos = tuple(float(v) for v in imu.position_m)
    return replace(cfg, gps=tuple(g if g.position_m is not None else replace(g, position_m=pos) for g in cfg.gps))


def default_suite_config() -> SensorSuiteConfig:
    """The thesis rocket's suite: BMI088 (imu 0) and ADXL375 (imu 1) at 1 kHz, RM3100 at 100 Hz,
    MS5611 at 50 Hz, u-blox M9-class GNSS at 10 Hz with its antenna at the avionics bay (see
    `presets.DEFAULT_SUITE`)."""
    return _gps_at_imu(SensorSuiteConfig(imu=tuple(_default("imu")), mag=tuple(_default("mag")),
                                         baro=tuple(_default("baro")), gps=tuple(_default("gps"))))


def load_sensor_config(raw: RawConfig) -> SensorSuiteConfig:
    """Read the ``[sensors]`` table of `raw` (absent: `default_suite_config()`); see the module docstring."""
    if "sensors" not in raw.data:
        return default_suite_config()
    sec = raw.section("sensors")
    profile = sec.str("profile", "default", choices=("default", "px4"))
    anomaly = (tuple(sec.floats("field_anomaly_sigma_ned_uT", n=3, ge=0.0))
               if sec.has("field_anomaly_sigma_ned_uT") else None)
    out = {}
    for kind in ("imu", "mag", "baro", "gps"):
        if not sec.has(kind):
            out[kind] = _default(kind)
            continue
        items = []
        for i, e in enumerate(_entries(sec, kind)):
            items.append(_read_imu(e, i) if kind == "imu" else _read_simple(e, kind, i))
            e.finish()
        seen = set()
        for c in items:
            if c.instance in seen:
                raise ConfigError(f"sensors.{kind}: instance {c.instance} appears twice: expected distinct instances")
            seen.add(c.instance)
        out[kind] = sorted(items, key=lambda c: c.instance)
    sec.finish()
    cfg = _gps_at_imu(SensorSuiteConfig(imu=tuple(out["imu"]), mag=tuple(out["mag"]), baro=tuple(out["baro"]),
                                        gps=tuple(out["gps"]), profile=profile,
                                        field_anomaly_sigma_ned_uT=anomaly))
    return px4_profile(cfg) if profile == "px4" else cfg


def override_imu(cfg: SensorSuiteConfig, *, rate_hz: float | None = None, accel_range_mps2: float | None = None,
                 gyro_range_radps: float | None = None, instances: tuple[int, ...] | None = None) -> SensorSuiteConfig:
    """A copy of `cfg` with the IMU rate and/or ranges replaced (ranges only lowered, never raised)
    on the given IMU instances (None: all)."""
    new = []
    for c in cfg.imu:
        if instances is not None and c.instance not in instances:
            new.append(c)
            continue
        acc, gyr = c.accel, c.gyro
        if accel_range_mps2 is not None:
            acc = replace(acc, measurement_range=min(acc.measurement_range, accel_range_mps2))
        if gyro_range_radps is not None and gyr is not None:
            gyr = replace(gyr, measurement_range=min(gyr.measurement_range, gyro_range_radps))
        new.append(replace(c, accel=acc, gyro=gyr, rate_hz=c.rate_hz if rate_hz is None else float(rate_hz)))
    return replace(cfg, imu=tuple(new))


def px4_profile(cfg: SensorSuiteConfig, imu_rate_hz: float = 250.0) -> SensorSuiteConfig:
    """The PX4-friendly variant of `cfg`: every IMU at `imu_rate_hz` (PX4's 250 Hz lockstep step) and IMU
    instance 0 within +-16 g and +-2000 deg/s (PX4 passes id 0 through an int16 FIFO that clips there)."""
    out = override_imu(cfg, rate_hz=imu_rate_hz)
    out = override_imu(out, accel_range_mps2=16 * G0_MPS2, gyro_range_radps=2000 * DEG, instances=(0,))
    return replace(out, profile="px4")
