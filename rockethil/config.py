"""Reading and validating TOML configuration.

One configuration file describes a whole run. Its top-level tables are owned by the packages that
use them (see `SECTIONS`); each owner reads its tables through `Section`, which checks types and
ranges and, on `finish()`, rejects any key it did not read. Every error is a `ConfigError` with a
one-line message of the form::

    vehicle.mass_initial_kg = -3.0: expected a number > 0

The built-in default (the thesis rocket) is `rockethil/configs/thesis.toml`; `load_config(None)`
returns it. A user file may name `base = "thesis"` (or a path) to start from another file and
override only some keys (tables are merged key by key). One exception: a file with a `[geometry]`
table inherits neither the `[geometry]` nor the `[aero]` table of its base (`_without_inherited_aero`):
its aerodynamics are derived from its own geometry, and only coefficients written in `[aero]` of that
file (or of files based on it) override the derived ones.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from rockethil.errors import ConfigError

#: Top-level tables and the package that reads each. Anything else at the top level is an error.
SECTIONS = {
    "base": "rockethil.config",
    "name": "rockethil.config",
    "description": "rockethil.config",
    "vehicle": "sim",
    "motor": "sim",
    "aero": "sim",
    "geometry": "sim",
    "environment": "sim",
    "launch": "sim",
    "simulation": "sim",
    "fins": "sim",
    "recovery": "sim",
    "initial": "sim",
    "sensors": "emulator.sensors",
    "link": "emulator.link",
    "servo": "emulator.link",
    "montecarlo": "rockethil.montecarlo",
}

_MISSING = object()


def builtin_config_path(name: str = "thesis") -> Path:
    """Path of a configuration shipped in the package (``rockethil/configs/NAME.toml``)."""
    return Path(str(resources.files("rockethil") / "configs" / f"{name}.toml"))


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"config file {str(path)!r}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"config file {str(path)!r}: is a directory, expected a TOML file") from None
    except PermissionError:
        raise ConfigError(f"config file {str(path)!r}: permission denied") from None
    except UnicodeDecodeError:
        raise ConfigError(f"config file {str(path)!r}: not UTF-8 text, expected a TOML file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {str(path)!r}: invalid TOML: {exc}") from None


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def _without_inherited_aero(base: dict[str, Any]) -> dict[str, Any]:
    """The base a file with a `[geometry]` table inherits: without the base's `[geometry]` and `[aero]`.

    A `[geometry]` table means "derive the aerodynamics from this shape": the geometry replaces the
    base's whole (no nose or tail of the base survives a key-by-key merge), and of `[aero]` only what
    the geometry file itself (or a file based on it) writes applies, each such coefficient overriding
    the derived one. Without this, `base = "thesis"` would carry the thesis's hand-derived
    coefficients over every derived value.
    """
    return {k: v for k, v in base.items() if k not in ("geometry", "aero")}


@dataclass
class RawConfig:
    """A parsed TOML configuration, with where it came from.

    `data` holds the merged tables; `path` the file (None for the built-in default); `directory`
    the folder relative paths in the file (a `.eng` motor file, say) are resolved against.
    """

    data: dict[str, Any]
    path: Path | None
    directory: Path

    def section(self, name: str) -> "Section":
        """The top-level table `name` as a `Section` (an empty one if absent)."""
        value = self.data.get(name, {})
        if not isinstance(value, dict):
            raise ConfigError(f"{name} = {value!r}: expected a table [{name}]")
        return Section(value, name, self.directory)

    def resolve(self, relative: str) -> Path:
        """Resolve a path written in the configuration against the file's folder."""
        p = Path(relative).expanduser()
        return p if p.is_absolute() else (self.directory / p)


def load_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> RawConfig:
    """Read a configuration file (None: the built-in thesis rocket) and check its top-level tables.

    `base = "NAME"` (a built-in configuration) or `base = "path.toml"` (relative to the file) makes
    the file an override of that base. `overrides` (nested dict) is merged on top last.
    """
    if path is None:
        path = builtin_config_path("thesis")
        user = False
    else:
        path = Path(path)
        user = True
    data = _read_toml(path)
    directory = path.resolve().parent
    seen = {path.resolve()}
    while "base" in data:
        base = data.pop("base")
        if not isinstance(base, str):
            raise ConfigError(f"base = {base!r}: expected a built-in name such as 'thesis' or a path")
        candidate = builtin_config_path(base) if "/" not in base and not base.endswith(".toml") else None
        if candidate is None or not candidate.exists():
            candidate = Path(base) if Path(base).is_absolute() else directory / base
        if not candidate.exists():
            raise ConfigError(f"base = {base!r}: no built-in configuration or file of that name")
        if candidate.resolve() in seen:
            raise ConfigError(f"base = {base!r}: configuration includes itself")
        seen.add(candidate.resolve())
        base_data = _read_toml(candidate)
        if "geometry" in data:
            base_data = _without_inherited_aero(base_data)
        data = _merge(base_data, data)
    if overrides:
        data = _merge(data, overrides)
    for key in data:
        if key not in SECTIONS:
            known = ", ".join(sorted(k for k in SECTIONS if k not in ("base",)))
            raise ConfigError(f"unknown top-level key {key!r}: expected one of {known}")
    return RawConfig(data=data, path=path if user else None, directory=directory)


#: the loader of each package's tables (module, function), as `SECTIONS` names the owners
LOADERS = (("sim.config", "load_sim_config"), ("emulator.sensors.config", "load_sensor_config"),
           ("emulator.link.config", "load_link_config"), ("rockethil.dispersion", "load_montecarlo_config"))


def check_config(raw: RawConfig) -> None:
    """Read every table of `raw` with its owner's loader (those installed), so that a mistake in any
    table is a one-line ConfigError whichever command reads the file, not only the command that uses it."""
    import importlib
    import importlib.util

    for module_name, fn in LOADERS:
        if importlib.util.find_spec(module_name.split(".")[0]) is None:
            continue  # that package is not installed (a real import error of an installed one is raised)
        getattr(importlib.import_module(module_name), fn)(raw)


#: a value in an error message is cut to about this many characters (a 200,000-value list stays one line)
FMT_MAX_CHARS = 80


def _fmt(value: Any, limit: int = FMT_MAX_CHARS) -> str:
    """repr(value) for an error message, cut to about `limit` characters: a long list shows its first
    items and its length, a long string its start and its length."""
    text = repr(value)
    if len(text) <= limit:
        return text
    if isinstance(value, (list, tuple)):
        head, shown = "", 0
        for item in value:
            part = _fmt(item, limit // 4)
            if len(head) + len(part) + 2 > limit - 20 and shown:
                break
            head += (", " if shown else "") + part
            shown += 1
        return f"[{head}, ...] ({len(value)} values)"
    if isinstance(value, str):
        return repr(value[: limit - 20]) + f"... ({len(value)} characters)"
    if isinstance(value, dict):
        keys = ", ".join(repr(k) for k in list(value)[:3])
        return f"{{{keys}, ...}} ({len(value)} keys)"
    return text[: limit - 3] + "..."


@dataclass
class Section:
    """One TOML table being read, tracking which keys were used.

    Every reader names the full dotted key in its error message. Call `finish()` when done: any key
    not read is reported as unknown (typos never pass silently).
    """

    data: dict[str, Any]
    path: str
    directory: Path = field(default_factory=Path.cwd)
    _used: set[str] = field(default_factory=set)

    # ---------------------------------------------------------------- helpers
    def key(self, name: str) -> str:
        """Full dotted name of a key of this table."""
        return f"{self.path}.{name}" if self.path else name

    def has(self, name: str) -> bool:
        return name in self.data

    def _get(self, name: str, default: Any) -> Any:
        self._used.add(name)
        if name in self.data:
            return self.data[name]
        if default is _MISSING:
            raise ConfigError(f"{self.key(name)}: missing, a value is required")
        return default

    def fail(self, name: str, value: Any, expected: str) -> ConfigError:
        """Build the standard error for key `name` having `value` where `expected` was wanted."""
        return ConfigError(f"{self.key(name)} = {_fmt(value)}: expected {expected}")

    # ---------------------------------------------------------------- typed readers
    def float(
        self,
        name: str,
        default: Any = _MISSING,
        *,
        gt: float | None = None,
        ge: float | None = None,
        lt: float | None = None,
        le: float | None = None,
    ) -> float:
        """A finite real number, optionally bounded (gt/ge/lt/le). Integers are accepted."""
        value = self._get(name, default)
        if value is None and default is None:
            return None  # type: ignore[return-value]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(name, value, "a number")
        value = float(value)
        if not math.isfinite(value):
            raise self.fail(name, value, "a finite number")
        for bound, ok, word in (
            (gt, lambda b: value > b, ">"),
            (ge, lambda b: value >= b, ">="),
            (lt, lambda b: value < b, "<"),
            (le, lambda b: value <= b, "<="),
        ):
            if bound is not None and not ok(bound):
                raise self.fail(name, value, f"a number {word} {bound:g}")
        return value

    def int(self, name: str, default: Any = _MISSING, *, ge: int | None = None, le: int | None = None) -> int:
        """An integer, optionally bounded."""
        value = self._get(name, default)
        if value is None and default is None:
            return None  # type: ignore[return-value]
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(name, value, "an integer")
        if ge is not None and value < ge:
            raise self.fail(name, value, f"an integer >= {ge}")
        if le is not None and value > le:
            raise self.fail(name, value, f"an integer <= {le}")
        return value

    def bool(self, name: str, default: Any = _MISSING) -> bool:
        value = self._get(name, default)
        if not isinstance(value, bool):
            raise self.fail(name, value, "true or false")
        return value

    def str(self, name: str, default: Any = _MISSING, *, choices: tuple[str, ...] | list[str] | None = None) -> str:
        value = self._get(name, default)
        if value is None and default is None:
            return None  # type: ignore[return-value]
        if not isinstance(value, str):
            raise self.fail(name, value, "a string")
        if choices is not None and value not in choices:
            raise self.fail(name, value, "one of " + ", ".join(repr(c) for c in choices))
        return value

    def floats(
        self,
        name: str,
        default: Any = _MISSING,
        *,
        n: int | None = None,
        gt: float | None = None,
        ge: float | None = None,
    ) -> list[float]:
        """A list of finite numbers (exactly `n` of them if given), each optionally bounded below."""
        value = self._get(name, default)
        if value is None and default is None:
            return None  # type: ignore[return-value]
        what = f"a list of {n} numbers" if n is not None else "a list of numbers"
        if not isinstance(value, (list, tuple)):
            raise self.fail(name, value, what)
        if n is not None and len(value) != n:
            raise self.fail(name, value, what)
        out = []
        for item in value:
            if isinstance(item, bool) or not isinstance(item, (int, float)) or not math.isfinite(float(item)):
                raise self.fail(name, value, what + " (finite)")
            if gt is not None and not item > gt:
                raise self.fail(name, value, f"{what}, each > {gt:g}")
            if ge is not None and not item >= ge:
                raise self.fail(name, value, f"{what}, each >= {ge:g}")
            out.append(float(item))
        return out

    def matrix(self, name: str, default: Any = _MISSING, *, rows: int, cols: int) -> list[list[float]]:
        """A rows x cols nested list of finite numbers."""
        value = self._get(name, default)
        what = f"a {rows}x{cols} list of lists of numbers"
        if not isinstance(value, (list, tuple)) or len(value) != rows:
            raise self.fail(name, value, what)
        out = []
        for row in value:
            if not isinstance(row, (list, tuple)) or len(row) != cols:
                raise self.fail(name, value, what)
            for item in row:
                if isinstance(item, bool) or not isinstance(item, (int, float)) or not math.isfinite(float(item)):
                    raise self.fail(name, value, what + " (finite)")
            out.append([float(x) for x in row])
        return out

    def path_value(self, name: str, default: Any = _MISSING) -> Path | None:
        """A file path, resolved against the configuration file's folder (existence not checked)."""
        value = self.str(name, default)
        if value is None:
            return None
        p = Path(value).expanduser()
        return p if p.is_absolute() else self.directory / p

    def section(self, name: str, default: Any = _MISSING) -> "Section":
        """A nested table as a `Section` (`default` {} makes it optional)."""
        value = self._get(name, default)
        if not isinstance(value, dict):
            raise self.fail(name, value, "a table")
        return Section(value, self.key(name), self.directory)

    def tables(self, name: str, default: Any = _MISSING) -> list["Section"]:
        """An array of tables (``[[x.y]]``) as a list of `Section`s."""
        value = self._get(name, default)
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise self.fail(name, value, "an array of tables")
        return [Section(v, f"{self.key(name)}[{i}]", self.directory) for i, v in enumerate(value)]

    def raw(self, name: str, default: Any = _MISSING) -> Any:
        """The value as TOML gave it, marked as used (for callers that validate it themselves)."""
        return self._get(name, default)

    def keys(self) -> list[str]:
        return list(self.data.keys())

    def finish(self) -> None:
        """Raise on the first key of this table that no reader asked for."""
        for name in self.data:
            if name not in self._used:
                expected = ", ".join(sorted(self._used)) or "no keys"
                raise ConfigError(f"unknown key {self.key(name)!r}: expected one of {expected}")
