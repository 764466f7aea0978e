"""Configuration errors: one-line ConfigError naming the field and the value; CLI exit code 2."""

from __future__ import annotations

import subprocess
import sys

import pytest

from rockethil.config import load_config
from rockethil.errors import ConfigError
from sim.config import load_sim_config


def load(tmp_path, text: str, name: str = "bad.toml"):
    path = tmp_path / name
    path.write_text('base = "thesis"\n' + text)
    return load_sim_config(load_config(path))


@pytest.mark.parametrize("text,words", [
    ("[vehicle]\nmass_initial_kgg = 3.0\n", ["vehicle.mass_initial_kgg", "unknown"]),
    ("[aero]\ncm_qq = -3.0\n", ["aero.cm_qq"]),
    ("[vehicle]\nmass_initial_kg = -3.0\n", ["vehicle.mass_initial_kg", "-3.0", "> 0"]),
    ("[vehicle]\nmass_initial_kg = 0\n", ["vehicle.mass_initial_kg", "0"]),
    ("[vehicle]\nmass_final_kg = 40.0\n", ["vehicle.mass_final_kg", "40.0", "initial"]),
    ("[vehicle]\ninertia_final_kgm2 = [0.1, 0.0, 11.0]\n", ["vehicle.inertia_final_kgm2", "0.0", "> 0"]),
    ("[vehicle]\ninertia_final_kgm2 = [0.1, -2.0, 11.0]\n", ["vehicle.inertia_final_kgm2", "-2.0"]),
    ("[vehicle]\ninertia_final_kgm2 = [0.1, 11.0]\n", ["vehicle.inertia_final_kgm2", "3 numbers"]),
    ("[motor]\nthrust_n = nan\n", ["motor.thrust_n", "nan", "finite"]),
    ("[aero]\ncd = [0.4, nan, 0.45, 0.6, 0.58, 0.45, 0.38]\n", ["aero.cd", "nan"]),
    ("[aero]\ncd = [0.4, 0.5]\n", ["aero.cd", "7 numbers"]),
    ("[motor]\nkind = 'eng'\neng_file = 'missing.eng'\n", ["motor.eng_file", "missing.eng", "no such file"]),
    ("[motor]\nkind = 'rocket'\n", ["motor.kind", "'rocket'", "'constant'"]),
    ("[environment]\nearth_model = 'disc'\n", ["environment.earth_model", "'disc'", "'wgs84'"]),
    ("[launch]\nelevation_deg = 120.0\n", ["launch.elevation_deg", "120.0", "<= 90"]),
    ("[launch]\ndate = 'yesterday'\n", ["launch.date", "'yesterday'", "ISO date"]),
    ("[simulation]\ndt_us = 0\n", ["simulation.dt_us", "0"]),
    ("[simulation]\noutput_rate_hz = 33.0\n", ["simulation.output_rate_hz", "33.0", "divides", "1000 Hz"]),
    ("[simulation]\ndt_us = 100000\n", ["simulation.output_rate_hz", "100.0", "10 Hz"]),
    ("[launch]\nrail_length_m = 0.0\n", ["launch.rail_length_m", "0.0", "> 0"]),
    ("[recovery]\nenabled = true\ninflation_s = -1.0\n", ["recovery.inflation_s", "-1.0", ">= 0"]),
    ("[[fins.schedule]]\npitch_rad = 0.1\n", ["fins.schedule[0].t_start_s", "missing"]),
    ("[initial]\nlat_deg = 0.0\nlon_deg = 0.0\nalt_m = 0.0\n", ["[initial]", "[launch]"]),
])
def test_config_error_names_field_and_value(tmp_path, text, words):
    with pytest.raises(ConfigError) as info:
        load(tmp_path, text)
    msg = str(info.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, (w, msg)


def test_missing_required_field(tmp_path):
    path = tmp_path / "m.toml"
    path.write_text("[vehicle]\nmass_initial_kg = 2.0\n[aero]\nreference_area_m2 = 0.1\nreference_length_m = 0.1\n"
                    "[initial]\nlat_deg = 0.0\nlon_deg = 0.0\nalt_m = 100.0\n")
    with pytest.raises(ConfigError, match=r"vehicle\.inertia_final_kgm2: missing"):
        load_sim_config(load_config(path))


@pytest.mark.parametrize("content,words", [
    ("; only a comment\n", ["no thrust curve"]),
    ("RH 150 700 0 18.0\n0 0\n1 100\n", ["header", "expected 'name diameter_mm"]),
    ("RH 150 700 0 18.0 24.0 me\n0.0 0.0\n1.0 abc\n", ["line 3", "two numbers"]),
    ("RH 150 700 0 18.0 24.0 me\n0.0 0.0\n2.0 100\n1.0 50\n", ["times increasing"]),
    ("RH 150 700 0 18.0 24.0 me\n0.0 0.0\n1.0 -5\n", ["thrust >= 0"]),
])
def test_malformed_eng_file(tmp_path, content, words):
    eng = tmp_path / "bad.eng"
    eng.write_text(content)
    with pytest.raises(ConfigError) as info:
        load(tmp_path, "[motor]\nkind = 'eng'\neng_file = 'bad.eng'\n")
    msg = str(info.value)
    assert "motor.eng_file" in msg and "bad.eng" in msg and "\n" not in msg
    for w in words:
        assert w in msg, (w, msg)


def test_unreadable_eng_file(tmp_path):
    eng = tmp_path / "bin.eng"
    eng.write_bytes(b"\xff\xfe\x00\x81 binary")
    with pytest.raises(ConfigError, match=r"motor\.eng_file = .*bin\.eng.*unreadable"):
        load(tmp_path, "[motor]\nkind = 'eng'\neng_file = 'bin.eng'\n")
    (tmp_path / "dir.eng").mkdir()
    with pytest.raises(ConfigError, match=r"motor\.eng_file = .*dir\.eng.*unreadable"):
        load(tmp_path, "[motor]\nkind = 'eng'\neng_file = 'dir.eng'\n")


@pytest.mark.parametrize("text,words", [
    ("[vehicle]\nmass_initial_kg = -3.0\n", ["vehicle.mass_initial_kg = -3.0"]),
    ("[vehicle]\nmass_final_kg = nan\n", ["vehicle.mass_final_kg", "nan"]),
    ("[motor]\nkind = 'eng'\neng_file = 'nope.eng'\n", ["motor.eng_file", "nope.eng"]),
    # a table the simulator does not use is still checked by its owner's loader
    ("[sensors]\nbogus = 1\n", ["sensors.bogus", "unknown"]),
    ("[link]\nheartbeat_rate_hz = -1.0\n", ["link.heartbeat_rate_hz", "-1.0"]),
    ("[estimator]\nq = 1\n", ["'estimator'", "unknown top-level key"]),
])
def test_cli_exit_code_2_one_line(tmp_path, text, words):
    path = tmp_path / "bad.toml"
    path.write_text('base = "thesis"\n' + text)
    res = subprocess.run([sys.executable, "-m", "rockethil.cli", "simulate", "--config", str(path)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr
    for w in words:
        assert w in lines[0]


def test_cli_bad_rate_exit_code_2():
    res = subprocess.run([sys.executable, "-m", "rockethil.cli", "simulate", "--rate", "33"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1
    assert "--rate = 33 Hz" in res.stderr and "1000 Hz" in res.stderr


@pytest.mark.parametrize("text", ["[aero]\ncd = 1e12\n", "[environment]\nwind_ned_mps = [1e6, 0.0, 0.0]\n"],
                         ids=["cd", "wind"])
def test_cli_diverging_flight_is_a_one_line_error(tmp_path, text):
    """Magnitudes out of any physical range make the state NaN: an error naming the time, not a NaN summary."""
    path = tmp_path / "div.toml"
    path.write_text('base = "thesis"\n' + text)
    res = subprocess.run([sys.executable, "-m", "rockethil.cli", "simulate", "--config", str(path)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "not finite from t = " in lines[0] and "diverged" in lines[0]
    assert "nan" not in res.stdout.lower()
