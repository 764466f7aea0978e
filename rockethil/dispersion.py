"""Monte Carlo dispersions: the `[montecarlo]` configuration table and per-run sampling.

A study perturbs the nominal configuration once per run. Each entry of `[montecarlo.dispersions]`
names a configuration key by its dotted path and the distribution of its value::

    [montecarlo]
    runs = 50          # default of `rockethil montecarlo --runs`
    seed = 1           # default base seed (`--seed`)

    [montecarlo.dispersions]
    "motor.thrust_n"        = { dist = "normal", sigma = 0.03, relative = true }   # 3 % 1-sigma
    "launch.elevation_deg"  = { dist = "normal", sigma = 0.5 }                     # absolute, degrees
    "launch.azimuth_deg"    = { dist = "uniform", half_width = 3.0 }               # nominal +- 3
    "environment.wind_ned_mps" = { dist = "normal", sigma = [3.0, 3.0, 0.0], nominal = [0.0, 0.0, 0.0] }
    "vehicle.cg_final_from_nose_m" = { dist = "uniform", low = 1.45, high = 1.55 }

Fields of an entry:
- ``dist``: ``"normal"`` (needs ``sigma``) or ``"uniform"`` (needs ``low`` and ``high``, or ``half_width``
  around the nominal).
- ``relative``: sigma / half_width (and low / high) are fractions of the nominal value (default false:
  same unit as the key).
- ``nominal``: the value to disperse around when the key is absent from the configuration (a key
  the owner package defaults, such as the wind); otherwise the configured value is the nominal.
- ``min`` / ``max``: clip the drawn value (keep a mass positive, a coefficient's sign).
- ``integer``: round the drawn value to an integer.
- ``common``: for a list (a coefficient tabulated over Mach), draw one variate for all elements, so
  the whole table moves together (a scale factor) instead of element by element.

A key whose nominal is a list (a vector such as the wind) is dispersed element by element; sigma,
half_width, low and high may then be a number (the same for every element) or a list of the same
length. A path may address one list element: ``"environment.wind_ned_mps[0]"``.

Reproducibility: run `index` of a study with base seed `base` draws entry `key` from the stream
``SeedSequence([base, index, 1, crc32(key)])`` and gets its sensor seed from
``SeedSequence([base, index])``. Every draw is a function of (base, index, key) only: a run is the
same on any worker, in any order, and adding an entry to the table leaves the other draws unchanged.
"""

from __future__ import annotations

import copy
import math
import re
import zlib
from dataclasses import dataclass
from typing import Any

from rockethil.config import RawConfig, Section
from rockethil.errors import ConfigError

_PATH_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_\-]*(\.[A-Za-z_][A-Za-z0-9_\-]*)*(\[\d+\])?$")
_DISTS = ("normal", "uniform")
_NUMBER = (int, float)

#: The study run when the configuration has no `[montecarlo.dispersions]` table: the thesis rocket's
#: vehicle and world uncertainties. An entry whose key is absent from the configuration (and has no
#: `nominal`) is skipped, so this default adapts to whatever the simulator's configuration names.
DEFAULT_DISPERSIONS: dict[str, dict[str, Any]] = {
    # motor: thrust level and burn time, 2 % 1-sigma (lot-to-lot scatter of solid motors)
    "motor.thrust_n": {"dist": "normal", "sigma": 0.02, "relative": True, "common": True},
    "motor.burn_time_s": {"dist": "normal", "sigma": 0.02, "relative": True},
    # masses 1 %, centres of mass 1 cm
    "vehicle.mass_initial_kg": {"dist": "normal", "sigma": 0.01, "relative": True},
    "vehicle.mass_final_kg": {"dist": "normal", "sigma": 0.01, "relative": True},
    "vehicle.cg_final_from_nose_m": {"dist": "normal", "sigma": 0.01},
    "motor.propellant_cg_from_nose_m": {"dist": "normal", "sigma": 0.01},
    # aerodynamics: 5 % on drag, normal force and the pitch moment derivatives (one factor per
    # coefficient for a whole Mach table), centre of pressure 2 cm
    "aero.cd": {"dist": "normal", "sigma": 0.05, "relative": True, "common": True, "min": 0.0},
    "aero.cl_alpha": {"dist": "normal", "sigma": 0.05, "relative": True, "common": True},
    "aero.cm_alpha": {"dist": "normal", "sigma": 0.05, "relative": True, "common": True},
    "aero.cm_q": {"dist": "normal", "sigma": 0.05, "relative": True, "common": True},
    "aero.cp_from_nose_m": {"dist": "normal", "sigma": 0.02, "common": True},
    # launch: rail elevation 0.5 deg 1-sigma, azimuth uniform +- 5 deg
    "launch.elevation_deg": {"dist": "normal", "sigma": 0.5, "max": 90.0},
    "launch.azimuth_deg": {"dist": "uniform", "half_width": 5.0},
    # wind: 3 m/s 1-sigma per horizontal axis around the configured (or zero) wind
    "environment.wind_ned_mps": {"dist": "normal", "sigma": [3.0, 3.0, 0.0], "nominal": [0.0, 0.0, 0.0]},
}


@dataclass(frozen=True)
class Dispersion:
    """One dispersed configuration key.

    `path` is the dotted key (``motor.thrust_n``), `index` the list element it addresses (or None),
    `nominal` the value dispersed around (a float or a list of floats), and the distribution
    parameters in absolute units (relative ones already multiplied by the nominal).
    """

    path: str
    index: int | None
    nominal: Any
    dist: str
    sigma: Any = None  # normal: float or list
    low: Any = None  # uniform bounds: float or list
    high: Any = None
    clip_min: float | None = None
    clip_max: float | None = None
    integer: bool = False
    common: bool = False  # a vector drawn with one shared standard variate (a scale factor on a table)

    @property
    def name(self) -> str:
        """The key as written in the table (with its ``[i]`` element index, if any)."""
        return self.path if self.index is None else f"{self.path}[{self.index}]"

    @property
    def columns(self) -> list[str]:
        """Result-table column names of the drawn value (one per element for a vector)."""
        if isinstance(self.nominal, list):
            return [f"in.{self.name}[{i}]" for i in range(len(self.nominal))]
        return [f"in.{self.name}"]

    def draw(self, rng) -> Any:
        """Draw one value with `rng` (a `numpy.random.Generator`): a float, an int or a list."""
        if isinstance(self.nominal, list):
            n = len(self.nominal)
            if self.dist == "normal":
                z = [float(rng.standard_normal())] * n if self.common else [float(rng.standard_normal()) for _ in range(n)]
                vals = [self.nominal[i] + _elem(self.sigma, i) * z[i] for i in range(n)]
            else:
                u = [float(rng.random())] * n if self.common else [float(rng.random()) for _ in range(n)]
                vals = [_elem(self.low, i) + (_elem(self.high, i) - _elem(self.low, i)) * u[i] for i in range(n)]
            return [self._finish(v) for v in vals]
        if self.dist == "normal":
            value = self.nominal + self.sigma * float(rng.standard_normal())
        else:
            value = self.low + (self.high - self.low) * float(rng.random())
        return self._finish(value)

    def _finish(self, value: float) -> Any:
        if self.clip_min is not None:
            value = max(value, self.clip_min)
        if self.clip_max is not None:
            value = min(value, self.clip_max)
        return int(round(value)) if self.integer else float(value)


def _elem(value: Any, i: int) -> float:
    return float(value[i]) if isinstance(value, list) else float(value)


@dataclass(frozen=True)
class MonteCarloConfig:
    """The `[montecarlo]` table, read and checked."""

    runs: int | None
    seed: int
    dispersions: tuple[Dispersion, ...]
    skipped: tuple[str, ...]  # default entries whose key the configuration does not have


# ---------------------------------------------------------------------------- config paths
def split_path(text: str, where: str) -> tuple[list[str], int | None]:
    """``"a.b[2]"`` -> (["a", "b"], 2). `where` names the entry in error messages."""
    if not isinstance(text, str) or not _PATH_RE.match(text):
        raise ConfigError(f"{where}: {text!r} is not a key path: expected dotted names like 'motor.thrust_n' or 'environment.wind_ned_mps[0]'")
    index = None
    if text.endswith("]"):
        text, _, idx = text[:-1].rpartition("[")
        index = int(idx)
    return text.split("."), index


def get_path(data: dict[str, Any], parts: list[str]) -> Any:
    """The value at `parts` in nested dict `data`, or KeyError."""
    node: Any = data
    for part in parts:
        if not isinstance(node, dict) or part not in node:
            raise KeyError(".".join(parts))
        node = node[part]
    return node


def set_path(data: dict[str, Any], parts: list[str], value: Any, index: int | None = None, nominal: Any = None) -> None:
    """Set the value at `parts` (element `index` of a list) in `data`, creating tables as needed.

    When an element of an absent list is set, the list is created from `nominal`.
    """
    node = data
    for part in parts[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigError(f"{'.'.join(parts)}: {part!r} is not a table in the configuration")
    last = parts[-1]
    if index is None:
        node[last] = value
    else:
        current = node.get(last, nominal)
        current = list(current)
        current[index] = value
        node[last] = current


# ---------------------------------------------------------------------------- reading the table
def _number_or_list(sec: Section, name: str, n: int | None, *, ge: float | None = None) -> Any:
    """A number, or (for a vector key of length n) a number or a list of n numbers."""
    value = sec.raw(name)
    if isinstance(value, list):
        if n is None:
            raise sec.fail(name, value, "a number (the key is a scalar)")
        if len(value) != n or any(isinstance(v, bool) or not isinstance(v, _NUMBER) or not math.isfinite(v) for v in value):
            raise sec.fail(name, value, f"a number or a list of {n} finite numbers")
        if ge is not None and any(v < ge for v in value):
            raise sec.fail(name, value, f"numbers >= {ge:g}")
        return [float(v) for v in value]
    if isinstance(value, bool) or not isinstance(value, _NUMBER) or not math.isfinite(value):
        raise sec.fail(name, value, "a finite number" + (f" or a list of {n}" if n is not None else ""))
    if ge is not None and value < ge:
        raise sec.fail(name, value, f"a number >= {ge:g}")
    return float(value)


def _scale(value: Any, nominal: Any) -> Any:
    """Relative -> absolute: value * |nominal| (element-wise for lists)."""
    if isinstance(nominal, list):
        return [_elem(value, i) * abs(nominal[i]) for i in range(len(nominal))]
    return value * abs(nominal)


def _check_nominal(where: str, value: Any) -> Any:
    """The nominal as a float or a list of floats (what can be dispersed)."""
    if isinstance(value, bool):
        raise ConfigError(f"{where} = {value!r}: a boolean cannot be dispersed, expected a number or a list of numbers")
    if isinstance(value, _NUMBER) and math.isfinite(value):
        return float(value)
    if isinstance(value, list) and value and all(isinstance(v, _NUMBER) and not isinstance(v, bool) for v in value):
        return [float(v) for v in value]
    raise ConfigError(f"{where} = {value!r}: expected a number or a list of numbers to disperse")


def _read_entry(raw: RawConfig, sec: Section, key: str, spec: Any, *, optional: bool) -> Dispersion | None:
    where = f'montecarlo.dispersions."{key}"'
    parts, index = split_path(key, where)
    if parts[0] == "montecarlo":
        raise ConfigError(f"{where}: the montecarlo table itself cannot be dispersed")
    if not isinstance(spec, dict):
        raise ConfigError(f"{where} = {spec!r}: expected an inline table such as {{ dist = \"normal\", sigma = 0.05 }}")
    entry = Section(spec, where, raw.directory)
    dist = entry.str("dist", choices=_DISTS)
    relative = entry.bool("relative", False)
    try:
        nominal = get_path(raw.data, parts)
        nominal_where = ".".join(parts)
        if entry.has("nominal"):
            entry.raw("nominal")  # allowed (a default for configurations without the key); the configured value wins
    except KeyError:
        if not entry.has("nominal"):
            if optional:
                return None
            raise ConfigError(
                f"{where}: key {'.'.join(parts)!r} is not in the configuration: add it there or give nominal = VALUE"
            ) from None
        if index is not None:
            raise ConfigError(f"{where}: {'.'.join(parts)!r} is not in the configuration: disperse the whole "
                              f"vector with nominal = [...] instead of element [{index}]")
        nominal = entry.raw("nominal")
        nominal_where = f"{where}.nominal"
    if isinstance(nominal, dict):
        raise ConfigError(f"{where}: {nominal_where!r} is a table, expected a number or a list of numbers")
    nominal = _check_nominal(nominal_where, nominal)
    if index is not None:
        if not isinstance(nominal, list):
            raise ConfigError(f"{where}: {'.'.join(parts)!r} is a number, not a list: remove [{index}]")
        if index >= len(nominal):
            raise ConfigError(f"{where}: element [{index}] is out of range, {'.'.join(parts)!r} has {len(nominal)} elements")
        nominal = nominal[index]
    n = len(nominal) if isinstance(nominal, list) else None

    if relative:
        zero = (all(v == 0.0 for v in nominal) if n else nominal == 0.0)
        if zero:
            if optional:  # a built-in default on a coefficient this configuration sets to zero
                return None
            raise ConfigError(f"{where}: relative = true needs a nonzero nominal, {'.'.join(parts)} = {nominal!r}")

    sigma = low = high = None
    if dist == "normal":
        sigma = _number_or_list(entry, "sigma", n, ge=0.0)
        if relative:
            sigma = _scale(sigma, nominal)
    else:
        if entry.has("half_width"):
            if entry.has("low") or entry.has("high"):
                raise ConfigError(f"{where}: give either half_width or low and high, not both")
            hw = _number_or_list(entry, "half_width", n, ge=0.0)
            if relative:
                hw = _scale(hw, nominal)
            if n:
                low = [nominal[i] - _elem(hw, i) for i in range(n)]
                high = [nominal[i] + _elem(hw, i) for i in range(n)]
            else:
                low, high = nominal - hw, nominal + hw
        else:
            if not (entry.has("low") and entry.has("high")):
                raise ConfigError(f"{where}: dist = 'uniform' needs low and high, or half_width")
            low = _number_or_list(entry, "low", n)
            high = _number_or_list(entry, "high", n)
            if relative:  # fractions of the nominal: low = nominal * (1 + low)
                low = [nominal[i] * (1.0 + _elem(low, i)) for i in range(n)] if n else nominal * (1.0 + low)
                high = [nominal[i] * (1.0 + _elem(high, i)) for i in range(n)] if n else nominal * (1.0 + high)
            lows = low if isinstance(low, list) else [low] * (n or 1)
            highs = high if isinstance(high, list) else [high] * (n or 1)
            if any(lo > hi for lo, hi in zip(lows, highs)):
                raise ConfigError(f"{where}: low = {entry.raw('low')!r} above high = {entry.raw('high')!r}: expected low <= high")
    clip_min = entry.float("min", None)
    clip_max = entry.float("max", None)
    if clip_min is not None and clip_max is not None and clip_min > clip_max:
        raise ConfigError(f"{where}: min = {clip_min!r} above max = {clip_max!r}")
    integer = entry.bool("integer", False)
    common = entry.bool("common", False)
    entry.finish()
    return Dispersion(
        path=".".join(parts),
        index=index,
        nominal=nominal,
        dist=dist,
        sigma=sigma,
        low=low,
        high=high,
        clip_min=clip_min,
        clip_max=clip_max,
        integer=integer,
        common=common,
    )


def load_montecarlo_config(raw: RawConfig) -> MonteCarloConfig:
    """Read `[montecarlo]` of a configuration (the built-in default study if it has no dispersions)."""
    sec = raw.section("montecarlo")
    runs = sec.int("runs", None, ge=1)
    seed = sec.int("seed", 0, ge=0)
    dispersions: list[Dispersion] = []
    skipped: list[str] = []
    if sec.has("dispersions"):
        table = sec.section("dispersions")
        for key in table.keys():
            table.raw(key)
            d = _read_entry(raw, table, key, table.data[key], optional=False)
            dispersions.append(d)  # type: ignore[arg-type]
        table.finish()
    else:
        for key, spec in DEFAULT_DISPERSIONS.items():
            d = _read_entry(raw, sec, key, spec, optional=True)
            if d is None:
                skipped.append(key)
            else:
                dispersions.append(d)
    sec.finish()
    names = [d.name for d in dispersions]
    for d in dispersions:  # a whole vector and one of its elements cannot both be dispersed
        if d.index is not None and d.path in names:
            raise ConfigError(f'montecarlo.dispersions."{d.name}": {d.path!r} is dispersed as a whole too')
    return MonteCarloConfig(runs=runs, seed=seed, dispersions=tuple(dispersions), skipped=tuple(skipped))


# ---------------------------------------------------------------------------- sampling
def run_seed(base: int, index: int) -> int:
    """The sensor (and estimator) seed of run `index`: from ``SeedSequence([base, index])``, < 2**63."""
    import numpy as np

    state = np.random.SeedSequence([int(base), int(index)]).generate_state(2, np.uint32)
    return int((int(state[0]) << 31) ^ int(state[1])) & ((1 << 63) - 1)


def _stream(base: int, index: int, key: str):
    import numpy as np

    return np.random.default_rng(np.random.SeedSequence([int(base), int(index), 1, zlib.crc32(key.encode())]))


def sample_run(dispersions: tuple[Dispersion, ...] | list[Dispersion], base: int, index: int) -> dict[str, Any]:
    """The drawn values of run `index`: {dispersion name: value}. Pure function of (base, index)."""
    return {d.name: d.draw(_stream(base, index, d.name)) for d in dispersions}


def apply_values(data: dict[str, Any], dispersions, values: dict[str, Any]) -> dict[str, Any]:
    """A deep copy of configuration `data` with the drawn `values` written at their key paths."""
    out = copy.deepcopy(data)
    for d in dispersions:
        parts = d.path.split(".")
        set_path(out, parts, values[d.name], d.index, nominal=_nominal_list(data, parts, d))
    out.pop("montecarlo", None)
    return out


def _nominal_list(data: dict[str, Any], parts: list[str], d: Dispersion) -> Any:
    if d.index is None:
        return None
    try:
        return get_path(data, parts)
    except KeyError:
        raise ConfigError(f"montecarlo.dispersions.\"{d.name}\": element of an absent list: give the whole vector") from None


def flat_inputs(dispersions, values: dict[str, Any]) -> dict[str, float]:
    """Drawn values as flat result-table columns (``in.KEY`` or ``in.KEY[i]``)."""
    row: dict[str, float] = {}
    for d in dispersions:
        v = values[d.name]
        cols = d.columns
        if isinstance(v, list):
            row.update({c: float(x) for c, x in zip(cols, v)})
        else:
            row[cols[0]] = float(v)
    return row
