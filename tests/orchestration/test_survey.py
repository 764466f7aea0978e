"""`[launch.survey]`: the survey error drawn from the run seed on its own stream, handed to the estimator
(command line and offline) and recorded; the configuration table's checks."""

from __future__ import annotations

import argparse
import math
import json

import numpy as np
import pymap3d
import pytest

from rockethil.config import load_config
from rockethil.errors import ConfigError
from rockethil.survey import SURVEY_STREAM, draw_errors, surveyed_site
from sim.config import SURVEY_LAUNCHER_SIGMA_DEG, SURVEY_PAD_SIGMA_NED_M, SurveyConfig, load_sim_config


def _raw(tmp_path, text: str, name: str = "c.toml"):
    p = tmp_path / name
    p.write_text('base = "thesis"\n' + text)
    return load_config(p)


def test_defaults_and_table_read(tmp_path):
    assert load_sim_config(load_config(None)).launch.survey == SurveyConfig()
    assert SurveyConfig().pad_sigma_ned_m == SURVEY_PAD_SIGMA_NED_M == (0.05, 0.05, 0.10)
    assert SurveyConfig().launcher_sigma_deg == SURVEY_LAUNCHER_SIGMA_DEG == (0.1, 0.5, 0.5)
    raw = _raw(tmp_path, "[launch.survey]\npad_sigma_ned_m = [2, 2, 3]\nlauncher_sigma_deg = [0.2, 1, 1]\n"
               "pad_error_ned_m = [2.0, 0.0, -1.0]\n")
    s = load_sim_config(raw).launch.survey
    assert s.pad_sigma_ned_m == (2.0, 2.0, 3.0) and s.launcher_sigma_deg == (0.2, 1.0, 1.0)
    assert s.pad_error_ned_m == (2.0, 0.0, -1.0) and s.launcher_error_deg is None


@pytest.mark.parametrize("body, needle", [
    ("pad_sigma_ned_m = [0.1, -0.1, 0.1]", "launch.survey.pad_sigma_ned_m"),
    ("pad_sigma_ned_m = [0.1, 0.1]", "launch.survey.pad_sigma_ned_m"),
    ("launcher_sigma_deg = 'big'", "launch.survey.launcher_sigma_deg"),
    ("launcher_error_deg = [45, 0, 0]", "launch.survey.launcher_error_deg"),
    ("pad_sigma = [1, 1, 1]", "pad_sigma"),
])
def test_bad_survey_table_is_a_one_line_error(tmp_path, body, needle):
    with pytest.raises(ConfigError) as exc:
        load_sim_config(_raw(tmp_path, "[launch.survey]\n" + body + "\n"))
    assert needle in str(exc.value) and "\n" not in str(exc.value)


def test_draw_is_its_own_stream_and_has_the_configured_sigma():
    s = SurveyConfig(pad_sigma_ned_m=(0.5, 1.0, 2.0), launcher_sigma_deg=(0.1, 0.3, 0.6))
    pad, launcher, drawn = draw_errors(s, 7)
    z = np.random.Generator(np.random.PCG64(np.random.SeedSequence([7, SURVEY_STREAM]))).standard_normal(6)
    assert drawn and np.allclose(pad, np.array(s.pad_sigma_ned_m) * z[:3])
    assert np.allclose(launcher, np.array(s.launcher_sigma_deg) * z[3:])
    assert draw_errors(s, 7) == (pad, launcher, True)  # a function of the seed alone
    assert draw_errors(s, 8)[0] != pad
    # not any of the sensors' streams (SeedSequence([seed, kind * 100 + instance]))
    from emulator.sensors._util import sensor_streams

    for kind in ("imu", "mag", "baro", "gps"):
        on, _ = sensor_streams(7, kind, 0)
        assert not np.allclose(on.standard_normal(6), z)
    draws = np.array([sum(draw_errors(s, seed)[:2], ()) for seed in range(4000)])
    sig = np.array(s.pad_sigma_ned_m + s.launcher_sigma_deg)
    assert np.allclose(draws.std(axis=0) / sig, 1.0, atol=0.05)
    assert np.all(np.abs(draws.mean(axis=0)) < 4 * sig / np.sqrt(len(draws)))


def test_surveyed_site_is_truth_plus_the_error(tmp_path):
    raw = _raw(tmp_path, "[launch]\nlat_deg = -30.95\nlon_deg = 136.53\nalt_m = 170.0\n"
               "[launch.survey]\npad_sigma_ned_m = [2, 2, 2]\nlauncher_sigma_deg = [0.5, 1, 2]\n")
    site = surveyed_site(raw, 3)
    assert site.drawn
    # the true pad is the estimator's navigation point, the primary IMU (1.2 m aft of the nose) on the 89 deg
    # rail: 2.109 - 1.2 = 0.909 m up the rail from the centre of mass at ignition, the configured launch point
    up = pymap3d.geodetic2ned(*site.true_pad, -30.95, 136.53, 170.0)
    assert np.allclose(up, [0.909 * math.cos(math.radians(89.0)), 0.0, -0.909 * math.sin(math.radians(89.0))],
                       atol=2e-3)
    ned = pymap3d.geodetic2ned(*site.pad, *site.true_pad)
    assert np.allclose(ned, site.pad_error_ned_m, atol=1e-6)
    assert np.linalg.norm(site.pad_error_ned_m) > 0.1
    assert np.allclose(np.array(site.launcher) - np.array(site.true_launcher), site.launcher_error_deg)
    rec = site.record()
    assert rec["survey.pad_error_n_m"] == site.pad_error_ned_m[0] and rec["survey.pad_sigma_d_m"] == 2.0
    assert rec["survey.launcher_error_roll_deg"] == site.launcher_error_deg[2]
    json.dumps(site.as_dict())
    # a given error replaces the draw; the elevation of a vertical rail is at most 90
    raw = _raw(tmp_path, "[launch]\nelevation_deg = 90.0\n[launch.survey]\npad_error_ned_m = [2.0, 0.0, 0.0]\n"
               "launcher_error_deg = [0.3, 0.0, 1.0]\n", "d.toml")
    site = surveyed_site(raw, 3)
    assert not site.drawn and site.pad_error_ned_m == (2.0, 0.0, 0.0)
    assert site.launcher == (90.0, 0.0, 1.0) and site.launcher_error_deg == (0.0, 0.0, 1.0)
    assert pymap3d.geodetic2ned(*site.pad, *site.true_pad)[0] == pytest.approx(2.0, abs=1e-6)


def test_run_passes_surveyed_values_that_the_estimator_reads_back(tmp_path):
    """A southern pad on `rockethil estimate`'s real parser: --pad=-30.95,... is a value, not an option."""
    from estimator import cli as est_cli
    from rockethil.run import ESTIMATE_MODULE, build_commands, cli_options

    raw = _raw(tmp_path, "[launch]\nlat_deg = -30.95\nlon_deg = -70.5\nalt_m = 2400.0\n")
    site = surveyed_site(raw, 11)
    args = argparse.Namespace(config=str(tmp_path / "c.toml"), seed=11, speed=None, lockstep=False, duration=None)
    est_opts = cli_options(ESTIMATE_MODULE)
    est, _ = build_commands(args, tmp_path, 14550, set(), est_opts, site.pad, site.launcher,
                            pad_sigma=site.pad_sigma_ned_m, launcher_sigma=site.launcher_sigma_deg)
    parser = argparse.ArgumentParser()
    est_cli.add_arguments(parser)
    ns = parser.parse_args(est[est.index("estimate") + 1:])
    lat, lon, alt = (float(v) for v in ns.pad.split(","))
    assert (lat, lon) == pytest.approx(site.pad[:2], abs=1e-8) and alt == pytest.approx(site.pad[2], abs=1e-3)
    assert [float(v) for v in ns.launcher.split(",")] == pytest.approx(site.launcher, abs=1e-6)
    assert site.pad[0] < 0 and site.pad[1] < 0
    if "--pad-sigma" in est_opts:
        assert [float(v) for v in ns.pad_sigma.split(",")] == pytest.approx(site.pad_sigma_ned_m)
        assert [float(v) for v in ns.launcher_sigma.split(",")] == pytest.approx(site.launcher_sigma_deg)


def test_offline_flight_is_given_and_records_the_survey(tmp_path, short_config):
    """The offline path (and so the Monte Carlo and the benchmark) flies with the surveyed site of its
    seed and records the drawn error and the consistency figures."""
    from rockethil.offline import run_dispersed

    raw = load_config(short_config, overrides={"simulation": {"t_end_s": 6.0}})
    row = run_dispersed({**raw.data, "montecarlo": {"dispersions": {}}}, str(raw.directory), 5, 0)
    assert row["status"] == "ok", row.get("error")
    site = surveyed_site(load_config(short_config), row["seed"])
    assert row["survey.pad_error_e_m"] == pytest.approx(site.pad_error_ned_m[1])
    assert row["survey.launcher_error_az_deg"] == pytest.approx(site.launcher_error_deg[1])
    for k in ("outside3_pos_n", "outside3_vel_d", "outside3_att_e", "outside3_max"):
        assert 0.0 <= row[k] <= 1.0
