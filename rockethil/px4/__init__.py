"""The rocket setup for PX4 SITL, shipped with rockethil.

- ``airframes/22100_rockethil_rocket``: the airframe script (three single-axis fin servos on PX4's
  fixed-wing control allocation; outputs 1-3 = HIL_ACTUATOR_CONTROLS.controls[0..2] = roll, pitch and
  yaw fins, the default ``[servo]`` mapping);
- ``px4-rc.params``: the ``param set`` lines rcS sources after the airframe (arming without RC or a
  ground station, the land detector, EKF2 matched to the emulated sensors), one reason per line;
- ``px4-rc.mavlink``: PX4's MAVLink start-up with the ground-station link only.

`make_data_dir` builds a PX4 data directory of our own from a copy of a PX4 build's ``etc/`` with the
two files added; ``bin/px4 -d DATA/etc -w DATA/rootfs`` then starts PX4 with it (see `rockethil.px4run`).
"""

from __future__ import annotations

import shutil
from importlib import resources
from pathlib import Path

from rockethil.errors import UserError

#: SYS_AUTOSTART of the rocket airframe (a number no PX4 airframe uses)
AUTOSTART = 22100
AIRFRAME = f"{AUTOSTART}_rockethil_rocket"
PARAMS = "px4-rc.params"
#: our start-up of PX4's MAVLink links (the ground-station link only), in place of the build's
MAVLINK = "px4-rc.mavlink"


def setup_file(name: str) -> str:
    """The text of one of the setup's files (``AIRFRAME`` or ``PARAMS``)."""
    base = resources.files(__package__)
    path = base / "airframes" / name if name == AIRFRAME else base / name
    return path.read_text()


def params() -> dict[str, str]:
    """NAME -> value of every ``param set`` line of the setup (airframe defaults and px4-rc.params)."""
    out: dict[str, str] = {}
    for name in (AIRFRAME, PARAMS):
        for line in setup_file(name).splitlines():
            words = line.split("#", 1)[0].split()
            if len(words) == 4 and words[0] == "param" and words[1] in ("set", "set-default"):
                out[words[2]] = words[3]
    return out


def check_build(build_dir) -> Path:
    """The PX4 build directory (``.../build/px4_sitl_default``) after checking it holds a built PX4."""
    b = Path(build_dir).expanduser()
    if not (b / "bin" / "px4").is_file():
        raise UserError(f"--px4 {build_dir}: no bin/px4 there (expected a built PX4-Autopilot "
                        f"build/px4_sitl_default directory)")
    if not (b / "etc" / "init.d-posix" / "rcS").is_file():
        raise UserError(f"--px4 {build_dir}: no etc/init.d-posix/rcS there (not a PX4 SITL build directory)")
    return b.resolve()


def parse_param(text: str) -> tuple[str, str]:
    """'NAME=VALUE' (a PX4 parameter and a number) -> (NAME, VALUE); UserError otherwise."""
    name, sep, value = text.partition("=")
    name, value = name.strip(), value.strip()
    if not sep or not name or not all(c.isupper() or c.isdigit() or c == "_" for c in name) or len(name) > 16:
        raise UserError(f"--px4-param {text!r}: expected NAME=VALUE with a PX4 parameter name such as EKF2_GPS_DELAY")
    try:
        float(value)
    except ValueError:
        raise UserError(f"--px4-param {text!r}: value {value!r} is not a number") from None
    return name, value


def make_data_dir(build_dir, dest, extra: dict[str, str] | None = None) -> Path:
    """A fresh PX4 data directory at `dest`: ``etc/`` copied from the build with the rocket airframe and
    our ``px4-rc.params`` added (plus the `extra` NAME -> value settings after it), and an empty ``rootfs/`` (PX4's working directory: parameters, log/).
    Each run gets its own, so no run sees another's parameters*.bson. Returns `dest`."""
    b = check_build(build_dir)
    d = Path(dest)
    if d.exists():
        shutil.rmtree(d)
    (d / "rootfs").mkdir(parents=True)
    shutil.copytree(b / "etc", d / "etc", symlinks=True)
    (d / "etc" / "init.d-posix" / "airframes" / AIRFRAME).write_text(setup_file(AIRFRAME))
    text = setup_file(PARAMS)
    if extra:
        text += "\n# --- given on the command line (--px4-param)\n"
        text += "".join(f"param set {k} {v}\n" for k, v in extra.items())
    (d / "etc" / "init.d-posix" / PARAMS).write_text(text)
    (d / "etc" / "init.d-posix" / MAVLINK).write_text(setup_file(MAVLINK))
    for stale in (d / "rootfs").glob("parameters*.bson"):
        stale.unlink()
    return d
