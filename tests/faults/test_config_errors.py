"""A catalogue of malformed configurations and command lines, run through the real CLI.

Each case must end with exit code 2 and exactly one line on stderr that names the problem (the field,
option or file) -- never a traceback, never a multi-line dump. Cases run `rockethil` as a subprocess,
as a user would.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROCKETHIL = [sys.executable, "-m", "rockethil.cli"]
GOOD_ENG = """; a small test motor
T600 75 500 0 18.0 20.0 Test
0.0 600
39.9 600
40.0 0
"""


@dataclass
class Case:
    id: str
    argv: list[str]  # {cfg} = the config file, {tmp} = the case folder, {busy} = a UDP port held by the test
    expect: list[str]  # substrings the one error line must contain (case-insensitive)
    toml: str | None = None  # the config file's text ({cfg})
    files: dict[str, bytes] = field(default_factory=dict)  # extra files in {tmp}
    slow: bool = False  # the default run keeps one case or two of each kind; the rest run with -m slow
    xfail: str | None = None  # a known bug (strict xfail with this reason)


def toml_case(id_, toml, expect, cmd="simulate", extra=(), files=None, slow=False):
    return Case(id_, [cmd, "--config", "{cfg}", *extra], expect, toml=toml, files=files or {}, slow=slow)


OVER = 'base = "thesis"\n'

CASES = [
    # --- the file itself
    Case("missing-file", ["simulate", "--config", "{tmp}/nope.toml"], ["nope.toml", "no such file"]),
    Case("directory-as-config", ["simulate", "--config", "{tmp}"], ["is a directory"], slow=True),
    Case("not-utf8", ["simulate", "--config", "{tmp}/bin.toml"], ["bin.toml", "utf-8"],
         files={"bin.toml": b"\xff\xfe\x00name = 3\n\x80\x81"}),
    toml_case("invalid-toml", 'base = "thesis"\n[vehicle\nmass_initial_kg = 3\n', ["invalid toml"]),
    toml_case("base-missing", 'base = "no_such_rocket"\n', ["base", "no_such_rocket"]),
    toml_case("base-self", 'base = "cfg.toml"\n', ["base", "includes itself"]),
    toml_case("base-wrong-type", "base = 3\n", ["base"], slow=True),
    # --- top level and sections
    toml_case("unknown-top-level", OVER + "[vehical]\nmass_kg = 3\n", ["vehical"]),
    toml_case("unknown-key", OVER + "[vehicle]\nmas_initial_kg = 33.0\n", ["vehicle.mas_initial_kg"]),
    toml_case("section-not-table", OVER.replace("thesis", "thesis") + "vehicle = 3\n", ["vehicle"], slow=True),
    toml_case("missing-section", '[motor]\nkind = "none"\n', ["vehicle"]),
    toml_case("missing-field", "[vehicle]\nlength_m = 3.0\ndiameter_m = 0.15\ninertia_final_kgm2 = [0.1, 11, 11]\n",
              ["vehicle.mass_initial_kg", "missing"]),
    # --- types, ranges, NaN/inf
    toml_case("wrong-type-string", OVER + '[vehicle]\nmass_initial_kg = "heavy"\n', ["vehicle.mass_initial_kg", "number"]),
    toml_case("wrong-type-bool", OVER + "[motor]\nthrust_n = true\n", ["motor.thrust_n"], slow=True),
    toml_case("negative-mass", OVER + "[vehicle]\nmass_initial_kg = -3.0\n", ["vehicle.mass_initial_kg"]),
    toml_case("nan-mass", OVER + "[vehicle]\nmass_initial_kg = nan\n", ["vehicle.mass_initial_kg", "nan"]),
    toml_case("inf-thrust", OVER + "[motor]\nthrust_n = inf\n", ["motor.thrust_n"], slow=True),
    toml_case("latitude-range", OVER + "[launch]\nlat_deg = 123.0\n", ["launch.lat_deg"]),
    toml_case("elevation-range", OVER + "[launch]\nelevation_deg = 120.0\n", ["launch.elevation_deg"], slow=True),
    toml_case("inertia-shape", OVER + "[vehicle]\ninertia_final_kgm2 = [1.0, 2.0]\n", ["vehicle.inertia_final_kgm2"], slow=True),
    toml_case("final-mass-above-initial", OVER + "[vehicle]\nmass_final_kg = 40.0\n", ["vehicle.mass_final_kg"], slow=True),
    toml_case("motor-kind", OVER + '[motor]\nkind = "rocket"\n', ["motor.kind"]),
    toml_case("sim-dt-zero", OVER + "[simulation]\ndt_us = 0\n", ["simulation.dt_us"], slow=True),
    # --- .eng motor files
    toml_case("eng-missing", OVER + '[motor]\nkind = "eng"\neng_file = "nothere.eng"\n', ["motor.eng_file", "nothere.eng"]),
    toml_case("eng-garbage", OVER + '[motor]\nkind = "eng"\neng_file = "bad.eng"\n', ["motor.eng_file", "bad.eng"],
              files={"bad.eng": b"this is not a thrust curve\n1 2 3\n"}),
    toml_case("eng-time-backwards", OVER + '[motor]\nkind = "eng"\neng_file = "back.eng"\n', ["motor.eng_file", "back.eng"],
              files={"back.eng": GOOD_ENG.replace("39.9 600", "39.9 600\n20.0 300").encode()}, slow=True),
    toml_case("eng-binary", OVER + '[motor]\nkind = "eng"\neng_file = "bin.eng"\n', ["motor.eng_file", "bin.eng"],
              files={"bin.eng": bytes(range(256))}, slow=True),
    # --- sensors
    toml_case("sensor-rate-not-dividing", OVER + '[[sensors.imu]]\npreset = "bmi088"\nrate_hz = 333.0\n', ["sensors.imu", "rate_hz"],
              cmd="sensors", extra=["--out", "{tmp}/s.npz", "--duration", "1"]),
    toml_case("gps-rate-range", OVER + '[[sensors.gps]]\npreset = "ublox-m9"\nrate_hz = 100.0\n', ["sensors.gps", "rate_hz"],
              cmd="sensors", extra=["--out", "{tmp}/s.npz", "--duration", "1"], slow=True),
    toml_case("sensor-unknown-preset", OVER + '[[sensors.imu]]\npreset = "NOPE9000"\n', ["sensors.imu", "NOPE9000"],
              cmd="sensors", extra=["--out", "{tmp}/s.npz", "--duration", "1"], slow=True),
    # --- link (emulate)
    toml_case("link-sysid-range", OVER + "[link]\ncommand_system_id = 300\n", ["link.command_system_id"], cmd="emulate",
              extra=["--duration", "0.1", "--quiet"]),
    toml_case("link-unknown-key", OVER + "[link]\ntargett = 'udp:127.0.0.1:9'\n", ["link.targett"], cmd="emulate",
              extra=["--duration", "0.1", "--quiet"], slow=True),
    toml_case("servo-channels", OVER + "[servo]\nchannels = [0, 1, 99]\n", ["servo.channels"], cmd="emulate",
              extra=["--duration", "0.1", "--quiet"]),
    toml_case("link-utc-start", OVER + "[link]\nutc_start = 'yesterday'\n", ["link.utc_start"], cmd="emulate",
              extra=["--duration", "0.1", "--quiet"], slow=True),
    # --- command lines
    Case("target-port-text", ["emulate", "--target", "udp:127.0.0.1:notaport", "--duration", "0.1", "--quiet"], ["--target", "notaport"]),
    Case("target-port-range", ["emulate", "--target", "udp:127.0.0.1:70000", "--duration", "0.1", "--quiet"], ["--target", "70000"], slow=True),
    Case("target-unreachable", ["emulate", "--target", "udp:127.0.0.1:0", "--duration", "0.5", "--quiet"], ["target", "127.0.0.1"]),
    Case("listen-port-in-use", ["emulate", "--target", "udp:127.0.0.1:9", "--listen", "127.0.0.1:{busy}", "--duration", "0.1",
                                "--quiet"], ["{busy}", "in use"]),
    Case("speed-negative", ["emulate", "--speed", "-3"], ["--speed"]),
    Case("duration-negative", ["emulate", "--duration", "-1", "--quiet"], ["--duration"], slow=True),
    Case("seed-text", ["emulate", "--seed", "abc"], ["--seed"], slow=True),
    Case("signing-key-missing", ["emulate", "--signing-key", "{tmp}/nokey", "--duration", "0.1", "--quiet"], ["--signing-key", "nokey"]),
    Case("signing-key-empty", ["emulate", "--signing-key", "{tmp}/empty.key", "--duration", "0.1", "--quiet"],
         ["--signing-key", "empty"], files={"empty.key": b""}, slow=True),
    Case("command-sysid-range", ["emulate", "--command-sysid", "256", "--duration", "0.1", "--quiet"], ["--command-sysid"]),
    Case("simulate-rate", ["simulate", "--rate", "7", "--out", "{tmp}/t.csv"], ["rate", "7"]),
    Case("simulate-out-unwritable", ["simulate", "--out", "{tmp}/no/such/dir/t.csv"], ["t.csv"], slow=True),
    Case("unknown-command", ["simulatee"], ["simulatee"]),
    # --- estimate
    Case("estimate-listen-in-use", ["estimate", "--listen", "udp:127.0.0.1:{busy}", "--no-rrd"], ["--listen", "{busy}", "in use"]),
    Case("estimate-listen-port-range", ["estimate", "--listen", "udp:127.0.0.1:99999", "--no-rrd"], ["--listen", "99999"], slow=True),
    Case("estimate-pad", ["estimate", "--pad", "1,2", "--no-rrd", "--listen", "udp:127.0.0.1:0"], ["--pad", "1,2"]),
    Case("estimate-launcher-fields", ["estimate", "--launcher", "89,0", "--no-rrd", "--listen", "udp:127.0.0.1:0"],
         ["--launcher", "89,0", "EL,AZ,ROLL"]),
    Case("estimate-launcher-elevation", ["estimate", "--launcher", "95,0,0", "--no-rrd", "--listen",
                                         "udp:127.0.0.1:0"], ["--launcher", "95,0,0", "elevation"], slow=True),
    Case("estimate-signing-key-missing", ["estimate", "--signing-key", "{tmp}/nokey", "--no-rrd"], ["--signing-key", "nokey"],
         slow=True),
    Case("estimate-replay-missing", ["estimate", "--replay", "{tmp}/no.tlog", "--no-rrd"], ["--replay", "no.tlog"]),
    Case("estimate-rrd-unwritable", ["estimate", "--rrd", "{tmp}/no/such/dir/x.rrd", "--listen", "udp:127.0.0.1:0",
                                     "--duration", "0.1", "--idle-timeout", "0.5"], ["--rrd", "x.rrd"]),
    Case("estimate-rrd-directory", ["estimate", "--rrd", "{tmp}", "--listen", "udp:127.0.0.1:0", "--duration", "0.1",
                                    "--idle-timeout", "0.5"], ["--rrd", "is a directory"], slow=True),
    # the summary is written at the end of the run: its path is checked before the run starts
    Case("estimate-summary-unwritable", ["estimate", "--summary", "{tmp}/no/such/dir/s.json", "--no-rrd", "--listen",
                                         "udp:127.0.0.1:0", "--duration", "0.1", "--idle-timeout", "0.5"],
         ["--summary", "s.json"]),
    Case("estimate-estimates-unwritable", ["estimate", "--estimates", "{tmp}/no/such/dir/e.csv", "--no-rrd", "--listen",
                                           "udp:127.0.0.1:0", "--duration", "0.1", "--idle-timeout", "0.5"],
         ["--estimates", "e.csv"], slow=True),
    Case("estimate-viewer-url", ["estimate", "--viewer", "notaurl", "--listen", "udp:127.0.0.1:0", "--duration", "0.1",
                                 "--idle-timeout", "0.5"], ["--viewer", "notaurl"], slow=True),
    Case("estimate-sysid-range", ["estimate", "--sysid", "256", "--no-rrd", "--listen", "udp:127.0.0.1:0"], ["--sysid", "256"]),
]


@pytest.fixture(scope="module")
def busy_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    yield s.getsockname()[1]
    s.close()


def _module_available(name: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(name) is not None


COMMAND_MODULE = {"simulate": "sim.cli", "sensors": "emulator.sensors.cli", "emulate": "emulator.link.cli",
                  "estimate": "estimator.cli", "run": "rockethil.run", "montecarlo": "rockethil.montecarlo"}


def test_catalogue_is_large_enough():
    assert len(CASES) >= 20
    assert len({c.id for c in CASES}) == len(CASES)


def _marks(c: Case) -> list:
    marks = [pytest.mark.slow] if c.slow else []
    if c.xfail:
        marks.append(pytest.mark.xfail(strict=True, reason=c.xfail))
    return marks


@pytest.mark.parametrize("case", [pytest.param(c, id=c.id, marks=_marks(c)) for c in CASES])
def test_malformed_input_gives_one_line_and_exit_2(case: Case, tmp_path: Path, busy_port: int):
    module = COMMAND_MODULE.get(case.argv[0])
    if module is not None and not _module_available(module):
        pytest.skip(f"{case.argv[0]} not built yet ({module})")
    for name, data in case.files.items():
        (tmp_path / name).write_bytes(data)
    cfg = tmp_path / "cfg.toml"
    if case.toml is not None:
        cfg.write_text(case.toml)
    subst = {"{cfg}": str(cfg), "{tmp}": str(tmp_path), "{busy}": str(busy_port)}

    def fill(s: str) -> str:
        for k, v in subst.items():
            s = s.replace(k, v)
        return s

    argv = [fill(a) for a in case.argv]
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    proc = subprocess.run([*ROCKETHIL, *argv], capture_output=True, text=True, timeout=120, cwd=tmp_path, env=env)
    err = proc.stderr.strip()
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    lines = err.splitlines()
    assert len(lines) == 1, f"expected one line on stderr, got {len(lines)}:\n{err[-2000:]}"
    for want in case.expect:
        assert fill(want).lower() in lines[0].lower(), (want, lines[0])
