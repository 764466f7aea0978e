"""The rocket setup for PX4 (rockethil/px4): its files, its reasons, its fin signs, its parameters."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from rockethil import px4 as setup
from rockethil.errors import UserError


def _lines(name):
    return [ln for ln in setup.setup_file(name).splitlines() if ln.split()[:1] == ["param"]]


def test_every_parameter_carries_a_reason():
    for name in (setup.AIRFRAME, setup.PARAMS):
        for line in _lines(name):
            code, sep, reason = line.partition("#")
            assert sep and len(reason.strip()) >= 8, f"{name}: no reason on: {line!r}"
            assert len(code.split()) == 4, f"{name}: not 'param set NAME VALUE': {line!r}"


def test_settings_that_make_ekf2_track_a_rocket():
    p = setup.params()
    assert float(p["EKF2_VEL_LIM"]) >= 400.0  # above the flight's 362 m/s
    assert p["EKF2_GPS_DELAY"] == "100"  # the emulated receiver's latency
    assert p["COM_RC_IN_MODE"] == "4" and p["COM_DISARM_PRFLT"] == "-1"
    assert p["FD_FAIL_P"] == "0"  # the rail's 89 deg would trip the attitude failure detector


def test_fin_outputs_and_signs_match_the_simulator_and_servo_defaults():
    """controls[0..2] = roll, pitch, yaw; PX4's +torque must become a +moment in the simulator."""
    from emulator.link.servo import ServoConfig
    from rockethil.config import load_config
    from sim.config import load_sim_config

    p = setup.params()
    servo = ServoConfig()
    assert servo.channels == (0, 1, 2) and servo.signs == (1.0, 1.0, 1.0)
    # output k+1 (controls[k]) carries servo k+1 = control surface k
    assert [p[f"PWM_MAIN_FUNC{k + 1}"] for k in range(3)] == ["201", "202", "203"]
    trq = [[float(p[f"CA_SV_CS{k}_TRQ_{ax}"]) for ax in "RPY"] for k in range(3)]
    assert trq == [[1, 0, 0], [0, -1, 0], [0, 0, -1]] or all(trq[k][j] == 0 for k in range(3) for j in range(3) if j != k)
    aero = load_sim_config(load_config(None)).aero
    # moment per unit fin deflection of each axis, at some Mach number (sign constant over the table)
    eff = []
    for name in ("cl_delta", "cm_delta", "cn_delta"):
        v = list(aero.coefficients[name])
        assert len({x > 0 for x in v}) == 1
        eff.append(v[0])
    for k in range(3):
        # PX4 output u_k = torque_k / TRQ_k; fin_k = sign_k * u_k * max; moment_k = eff_k * fin_k
        assert trq[k][k] * servo.signs[k] * eff[k] > 0, f"axis {k}: PX4's positive torque gives a negative moment"


def test_data_dir_from_a_build(tmp_path):
    etc = tmp_path / "build" / "etc" / "init.d-posix"
    (etc / "airframes").mkdir(parents=True)
    (etc / "rcS").write_text("# rcS\n")
    (etc / "px4-rc.params").write_text("")
    (tmp_path / "build" / "bin").mkdir()
    (tmp_path / "build" / "bin" / "px4").write_text("")
    d = setup.make_data_dir(tmp_path / "build", tmp_path / "data", {"EKF2_GPS_DELAY": "120"})
    assert (d / "etc" / "init.d-posix" / "airframes" / setup.AIRFRAME).read_text() == setup.setup_file(setup.AIRFRAME)
    text = (d / "etc" / "init.d-posix" / "px4-rc.params").read_text()
    assert text.startswith(setup.setup_file(setup.PARAMS)) and text.endswith("param set EKF2_GPS_DELAY 120\n")
    assert (d / "rootfs").is_dir() and not list((d / "rootfs").iterdir())


@pytest.mark.parametrize("text", ["EKF2_GPS_DELAY", "ekf2_gps_delay=1", "EKF2_GPS_DELAY=abc"])
def test_bad_px4_param_is_a_one_line_error(text):
    with pytest.raises(UserError, match="--px4-param"):
        setup.parse_param(text)


def test_run_px4_without_a_build_exits_2(tmp_path):
    r = subprocess.run([sys.executable, "-m", "rockethil.cli", "run", "--px4", str(tmp_path), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert "no bin/px4" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.px4
def test_every_parameter_exists_in_the_firmware_within_its_range(px4_build):
    meta = {x["name"]: x for x in json.loads((px4_build / "parameters.json").read_text())["parameters"]}
    for name, value in setup.params().items():
        assert name in meta, f"{name}: not a parameter of this PX4 build"
        m, v = meta[name], float(value)
        assert m.get("min") is None or v >= m["min"], f"{name} {value} < min {m['min']}"
        assert m.get("max") is None or v <= m["max"], f"{name} {value} > max {m['max']}"
        if "values" in m:
            assert any(float(o["value"]) == v for o in m["values"]), f"{name} {value}: not one of its values"
