"""The `rockethil` command line.

Each subcommand lives in the package that owns it, in a light `cli` module (stdlib imports only at
module level) exposing ``add_arguments(parser)`` and ``main(args) -> int``. Only the chosen
subcommand's module is imported, so ``rockethil estimate`` never imports `sim`.

User mistakes (`rockethil.errors.UserError`) print one line and exit with code 2.
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys

from rockethil.errors import UserError

#: subcommand -> (module holding add_arguments/main, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("sim.cli", "fly the 6-DOF simulator offline and write the truth trajectory (CSV)"),
    "sensors": ("emulator.sensors.cli", "record virtual sensor readings for a flight or at rest"),
    "emulate": ("emulator.link.cli", "stream the flight as MAVLink HIL over UDP or to PX4 SITL (lockstep)"),
    "estimate": ("estimator.cli", "run the error-state EKF on a MAVLink stream or a .tlog; log to Rerun"),
    "run": ("rockethil.run", "emulator + estimator as two processes over UDP (the main job)"),
    "montecarlo": ("rockethil.montecarlo", "dispersed offline runs on dask; tables, summary and plots"),
    "report": ("rockethil.report", "thesis-style PNG figures of one run's output folder"),
    "import": ("rockethil.openrocket", "read an OpenRocket design (.ork) into a rockethil TOML configuration"),
}


def _top_help() -> str:
    width = max(len(c) for c in COMMANDS)
    lines = [
        "usage: rockethil COMMAND [options]   (rockethil COMMAND --help for its options)",
        "",
        "Hardware-in-the-loop telemetry emulator for sounding rockets.",
        "",
        "commands:",
    ]
    lines += [f"  {name.ljust(width)}  {help_}" for name, (_, help_) in COMMANDS.items()]
    return "\n".join(lines)


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error and exit code 2 (argparse's own convention)."""

    def error(self, message: str) -> None:  # noqa: D401
        self.exit(2, f"{self.prog}: error: {message}\n")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_top_help())
        return 0 if argv else 2
    if argv[0] == "--version":
        from rockethil import __version__

        print(f"rockethil {__version__}")
        return 0
    command, rest = argv[0], argv[1:]
    if command not in COMMANDS:
        print(f"rockethil: error: unknown command {command!r}: expected one of {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    module_name, help_ = COMMANDS[command]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name and module_name.startswith(exc.name):
            print(f"rockethil {command}: error: this command is not available in this build", file=sys.stderr)
            return 2
        raise
    parser = _Parser(prog=f"rockethil {command}", description=help_)
    module.add_arguments(parser)
    args = parser.parse_args(rest)
    try:
        return int(module.main(args) or 0)
    except UserError as exc:
        print(f"rockethil {command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"rockethil {command}: interrupted", file=sys.stderr)
        return 128 + signal.SIGINT


if __name__ == "__main__":
    sys.exit(main())
