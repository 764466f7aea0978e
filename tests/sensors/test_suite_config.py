"""Suite determinism (tick == batch, bit for bit), stream independence, timing; the [sensors] table."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from emulator.sensors._util import G0_MPS2
from emulator.sensors.config import default_suite_config, load_sensor_config, override_imu, px4_profile
from emulator.sensors.samples import BaroSample, GpsSample, ImuSample, MagSample
from emulator.sensors.suite import SensorSuite
from rockethil.config import RawConfig
from rockethil.errors import ConfigError

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sensors_truth import META, make_traj  # noqa: E402


def moving_traj(n: int):
    """Rotating, accelerating, climbing truth so every model path is exercised."""
    traj = make_traj(n)
    t = traj.t_us * 1e-6
    traj.omega_body_radps[:] = np.stack([0.5 * np.sin(t), 0.2 * np.cos(3 * t), 0.1 + 0 * t], axis=1)
    traj.omega_dot_body_radps2[:] = np.stack([0.5 * np.cos(t), -0.6 * np.sin(3 * t), 0 * t], axis=1)
    traj.f_body_mps2[:, 0] = 9.8 + 30 * np.sin(t)
    traj.alt_m[:] = 930.0 + 100 * t
    traj.v_ned_mps[:, 2] = -100.0
    traj.p_static_pa[:] = 91000.0 - 1000 * t
    ang = 0.1 * t
    traj.q_body_to_ned[:] = np.stack([np.cos(ang), 0 * t, np.sin(ang), 0 * t], axis=1)
    return traj


def tick_records(suite: SensorSuite, traj) -> dict:
    out: dict[str, list] = {}
    for i in range(len(traj)):
        for s in suite.step(traj.row(i)):
            kind = {ImuSample: "imu", MagSample: "mag", BaroSample: "baro", GpsSample: "gps"}[type(s)]
            out.setdefault(f"{kind}{s.instance}", []).append(s)
    return out


def test_tick_and_batch_identical_bit_for_bit():
    traj = moving_traj(3001)
    cfg = default_suite_config()
    b = SensorSuite(cfg, 42, META, 1000).batch(traj)
    t = tick_records(SensorSuite(cfg, 42, META, 1000), traj)
    assert set(b) == set(t) == {"imu0", "imu1", "mag0", "baro0", "gps0"}
    for name in ("imu0", "imu1"):
        np.testing.assert_array_equal(np.array([s.accel_mps2 for s in t[name]]), b[name]["accel_mps2"])
        np.testing.assert_array_equal(np.array([s.gyro_radps for s in t[name]]), b[name]["gyro_radps"])
        np.testing.assert_array_equal(np.array([s.temperature_degc for s in t[name]]), b[name]["temperature_degc"])
        np.testing.assert_array_equal(np.array([s.t_us for s in t[name]]), b[name]["t_us"])
    np.testing.assert_array_equal(np.array([s.field_T for s in t["mag0"]]), b["mag0"]["field_T"])
    np.testing.assert_array_equal(np.array([s.pressure_pa for s in t["baro0"]]), b["baro0"]["pressure_pa"])
    for col in ("lat_deg", "lon_deg", "alt_m", "t_us", "t_deliver_us", "fix_type"):
        np.testing.assert_array_equal(np.array([getattr(s, col) for s in t["gps0"]]), b["gps0"][col])
    np.testing.assert_array_equal(np.array([s.v_ned_mps for s in t["gps0"]]), b["gps0"]["v_ned_mps"])
    # rates: 1 kHz, 100 Hz, 50 Hz, 10 Hz over 3 s (GPS fixes delivered 0.1 s later, the last ones dropped)
    assert [len(b[k]["t_us"]) for k in ("imu0", "mag0", "baro0", "gps0")] == [3001, 301, 151, 30]


def test_batch_in_chunks_equals_one_batch(monkeypatch):
    import emulator.sensors.suite as suite_mod

    traj = moving_traj(2500)
    cfg = default_suite_config()
    one = SensorSuite(cfg, 9, META, 1000).batch(traj)
    monkeypatch.setattr(suite_mod, "BATCH_CHUNK_ROWS", 333)
    many = SensorSuite(cfg, 9, META, 1000).batch(traj)
    for name in one:
        for col in one[name]:
            np.testing.assert_array_equal(one[name][col], many[name][col])


def test_seeds_and_stream_independence():
    traj = make_traj(500)
    cfg = default_suite_config()
    a = SensorSuite(cfg, 1, META, 1000).batch(traj)
    b = SensorSuite(cfg, 2, META, 1000).batch(traj)
    assert not np.array_equal(a["imu0"]["accel_mps2"], b["imu0"]["accel_mps2"])
    # removing the ADXL375 and the GPS does not change the other sensors' readings
    from dataclasses import replace

    c = SensorSuite(replace(cfg, imu=cfg.imu[:1], gps=()), 1, META, 1000).batch(traj)
    np.testing.assert_array_equal(a["imu0"]["accel_mps2"], c["imu0"]["accel_mps2"])
    np.testing.assert_array_equal(a["mag0"]["field_T"], c["mag0"]["field_T"])
    # the global RNG is never used
    np.random.seed(0)
    state = np.random.get_state()[1].copy()
    SensorSuite(cfg, 1, META, 1000).batch(traj)
    assert np.array_equal(np.random.get_state()[1], state)


def test_rate_must_divide_tick_rate():
    cfg = override_imu(default_suite_config(), rate_hz=300.0)
    with pytest.raises(ConfigError, match=r"sensors\.imu\[0\]\.rate_hz = 300.0: expected a rate that divides"):
        SensorSuite(cfg, 1, META, 1000)
    with pytest.raises(ConfigError, match="divides the simulation tick rate 250 Hz"):
        SensorSuite(default_suite_config(), 1, META, 4000)  # 1 kHz IMU on a 250 Hz tick


def raw(data: dict) -> RawConfig:
    return RawConfig(data=data, path=None, directory=Path.cwd())


def test_default_suite_when_no_sensors_table():
    cfg = load_sensor_config(raw({}))
    assert [c.preset for c in cfg.imu] == ["bmi088", "adxl375"] and [c.instance for c in cfg.imu] == [0, 1]
    assert [c.rate_hz for c in cfg.all()] == [1000.0, 1000.0, 100.0, 50.0, 10.0]
    assert (cfg.mag[0].preset, cfg.baro[0].preset, cfg.gps[0].preset) == ("rm3100", "ms5611", "ublox-m9")


def test_overrides_and_profiles():
    cfg = load_sensor_config(raw({"sensors": {
        "imu": [{"preset": "icm42688", "rate_hz": 500, "position_m": [0.9, 0, 0.01], "accel": {"noise_density": 1e-3},
                 "gyro": {"bias_instability": 2e-5, "misalignment_pct": 0.3}}],
        "gps": {"preset": "matlab-gpssensor", "rate_hz": 5, "latency_s": 0.1},
        "baro": [],
    }}))
    assert len(cfg.imu) == 1 and cfg.imu[0].rate_hz == 500.0 and cfg.imu[0].position_m == (0.9, 0.0, 0.01)
    assert cfg.imu[0].accel.noise_density == 1e-3 and cfg.imu[0].gyro.bias_instability == 2e-5
    assert cfg.imu[0].gyro.misalignment_pct[0] == (0.0, 0.3, 0.3)
    spread = load_sensor_config(raw({"sensors": {"field_anomaly_sigma_ned_uT": [0.1, 0.2, 0.3], "imu": [
        {"preset": "bmi088", "gyro": {"misalignment_spread_pct": 0.2, "g_sensitivity_spread": [1e-4, 0, 0]}}]}}))
    assert spread.imu[0].gyro.misalignment_spread_pct[2] == (0.2, 0.2, 0.0)
    assert spread.imu[0].gyro.g_sensitivity_spread == (1e-4, 0.0, 0.0) and spread.field_anomaly_sigma_ned_uT == (0.1, 0.2, 0.3)
    assert cfg.gps[0].rate_hz == 5.0 and cfg.gps[0].decay_factor == 0.999 and cfg.baro == ()
    assert cfg.mag[0].preset == "rm3100"  # untouched kind keeps the default
    px4 = px4_profile(default_suite_config())
    assert all(c.rate_hz == 250.0 for c in px4.imu)
    assert px4.imu[0].accel.measurement_range == 16 * G0_MPS2 and px4.imu[1].accel.measurement_range == 200 * G0_MPS2
    assert load_sensor_config(raw({"sensors": {"profile": "px4"}})).imu[0].rate_hz == 250.0


@pytest.mark.parametrize("data, message", [
    ({"imu": [{"preset": "bmi999"}]}, r"sensors\.imu\[0\]\.preset = 'bmi999': expected one of 'bmi088'"),
    ({"imu": [{"preset": "bmi088", "accel": {"noise_density": -1.0}}]},
     r"sensors\.imu\[0\]\.accel\.noise_density = -1.0: expected a number >= 0"),
    ({"imu": [{"preset": "bmi088", "rate_hz": 0}]}, r"sensors\.imu\[0\]\.rate_hz = 0.0: expected a number > 0"),
    ({"imu": [{"preset": "bmi088", "gyro": {"noise_densty": 1.0}}]}, r"unknown key 'sensors\.imu\[0\]\.gyro\.noise_densty'"),
    ({"imu": [{"preset": "adxl375", "gyro": {"noise_density": 1.0}}]}, r"accelerometer only"),
    ({"mag": {"preset": "rm3100", "noise_rms_T": -1e-9}}, r"sensors\.mag\.noise_rms_T = -1e-09: expected a number >= 0"),
    ({"gps": {"preset": "ublox-m9", "rate_hz": 30}}, r"sensors\.gps\.rate_hz = 30.0: expected a GNSS update rate from 1 to 25 Hz"),
    ({"gps": {"preset": "ublox-m9", "decay_factor": 1.0}}, r"sensors\.gps\.decay_factor = 1.0: expected a number < 1"),
    ({"baro": {"preset": "ms5611", "p_min_pa": 2e5}}, r"sensors\.baro\.p_min_pa = 200000.0: expected a pressure below"),
    ({"imu": [{"preset": "bmi088"}, {"preset": "bmi088", "instance": 0}]}, r"instance 0 appears twice"),
    ({"imu": [{"preset": "bmi088", "bias_update_divider": 0}]}, r"bias_update_divider = 0: expected an integer >= 1"),
    ({"baro": {"preset": "bmp388", "p_min_pa": -5}}, r"sensors\.baro\.p_min_pa = -5.0: expected a number >= 0"),
    ({"imu": [{"preset": "bmi088", "accel": {"g_sensitivity": 1.0}}]}, r"unknown key 'sensors\.imu\[0\]\.accel\.g_sensitivity'"),
    ({"imu": [{"preset": "bmi088", "accel": {"g_sensitivity_spread": 1.0}}]},
     r"unknown key 'sensors\.imu\[0\]\.accel\.g_sensitivity_spread'"),
    ({"imu": [{"preset": "bmi088", "gyro": {"misalignment_spread_pct": -0.5}}]},
     r"sensors\.imu\[0\]\.gyro\.misalignment_spread_pct = -0.5: expected a number >= 0"),
    ({"imu": [{"preset": "bmi088", "gyro": {"scale_factor_spread_pct": [0.1, -0.1, 0.1]}}]}, r"scale_factor_spread_pct"),
    ({"field_anomaly_sigma_ned_uT": [0.1, -0.1, 0.1]}, r"sensors\.field_anomaly_sigma_ned_uT"),
    ({"profile": "ardupilot"}, r"sensors\.profile = 'ardupilot': expected one of 'default', 'px4'"),
    ({"imu": [{"preset": "bmi088", "position_m": [1, 2]}]}, r"sensors\.imu\[0\]\.position_m = \[1, 2\]: expected a list of 3"),
])
def test_invalid_parameters_give_one_line_errors(data, message):
    with pytest.raises(ConfigError, match=message) as exc:
        load_sensor_config(raw({"sensors": data}))
    assert "\n" not in str(exc.value)


def test_px4_profile_clips_instance0_at_16g_exactly():
    cfg = px4_profile(default_suite_config())
    traj = make_traj(40, dt_us=1000, f_body_mps2=[20 * G0_MPS2, 0.0, 0.0])
    r = SensorSuite(cfg, 1, META, 1000).batch(traj)
    assert len(r["imu0"]["t_us"]) == 10  # 250 Hz on a 1 kHz tick
    assert np.all(r["imu0"]["accel_mps2"][:, 0] == 16 * G0_MPS2) and r["imu0"]["accel_clipped"].all()
    assert not r["imu1"]["accel_clipped"].any()  # the ADXL375 (+-200 g) still reads 20 g


def test_cli_module_imports_only_stdlib():
    import subprocess

    code = ("import sys, emulator.sensors.cli, emulator.sensors; "
            "bad = [m for m in ('numpy', 'scipy', 'numba', 'sim', 'pygeomag') if m in sys.modules]; "
            "sys.exit(1 if bad else 0)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
