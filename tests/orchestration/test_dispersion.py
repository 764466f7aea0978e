"""Dispersion sampling and the `[montecarlo]` table (pure functions, no simulator needed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rockethil import dispersion
from rockethil.config import RawConfig
from rockethil.errors import ConfigError


def raw(data: dict) -> RawConfig:
    return RawConfig(data=data, path=None, directory=Path.cwd())


BASE = {
    "motor": {"thrust_n": 600.0, "burn_time_s": 10.0},
    "launch": {"elevation_deg": 85.0, "azimuth_deg": 0.0},
    "environment": {"wind_ned_mps": [1.0, -2.0, 0.0]},
}


def study(table: dict, **mc) -> dispersion.MonteCarloConfig:
    return dispersion.load_montecarlo_config(raw({**BASE, "montecarlo": {**mc, "dispersions": table}}))


def test_normal_relative_statistics_match_sigma():
    mc = study({"motor.thrust_n": {"dist": "normal", "sigma": 0.02, "relative": True}})
    x = np.array([dispersion.sample_run(mc.dispersions, 7, i)["motor.thrust_n"] for i in range(4000)])
    # mean 600 within 4 standard errors, sigma 12 N within 4 standard errors of a std estimate
    assert abs(x.mean() - 600.0) < 4 * 12.0 / np.sqrt(len(x))
    assert abs(x.std(ddof=1) - 12.0) < 4 * 12.0 / np.sqrt(2 * len(x))


def test_uniform_half_width_stays_in_bounds_and_covers_them():
    mc = study({"launch.azimuth_deg": {"dist": "uniform", "half_width": 5.0}})
    x = np.array([dispersion.sample_run(mc.dispersions, 1, i)["launch.azimuth_deg"] for i in range(2000)])
    assert x.min() >= -5.0 and x.max() <= 5.0
    assert x.min() < -4.9 and x.max() > 4.9
    assert abs(x.mean()) < 4 * (10 / np.sqrt(12)) / np.sqrt(len(x))


def test_vector_key_and_clip():
    mc = study({"environment.wind_ned_mps": {"dist": "normal", "sigma": [3.0, 3.0, 0.0]},
                "launch.elevation_deg": {"dist": "normal", "sigma": 50.0, "max": 90.0}})
    for i in range(200):
        v = dispersion.sample_run(mc.dispersions, 3, i)
        assert v["environment.wind_ned_mps"][2] == 0.0  # sigma 0: the nominal
        assert v["launch.elevation_deg"] <= 90.0
    cols = dispersion.flat_inputs(mc.dispersions, v)
    assert set(cols) == {"in.environment.wind_ned_mps[0]", "in.environment.wind_ned_mps[1]",
                         "in.environment.wind_ned_mps[2]", "in.launch.elevation_deg"}


def test_element_path_and_absent_key_with_nominal():
    mc = study({"environment.wind_ned_mps[1]": {"dist": "uniform", "low": -1.0, "high": 1.0},
                "environment.wind_shear_per_m": {"dist": "normal", "sigma": 0.001, "nominal": 0.0}})
    v = dispersion.sample_run(mc.dispersions, 0, 5)
    data = dispersion.apply_values({**BASE, "montecarlo": {}}, mc.dispersions, v)
    assert data["environment"]["wind_ned_mps"][0] == 1.0 and data["environment"]["wind_ned_mps"][2] == 0.0
    assert -1.0 <= data["environment"]["wind_ned_mps"][1] <= 1.0
    assert data["environment"]["wind_shear_per_m"] == v["environment.wind_shear_per_m"]
    assert "montecarlo" not in data
    assert BASE["environment"]["wind_ned_mps"] == [1.0, -2.0, 0.0]  # the nominal is not modified


def test_draws_depend_only_on_base_index_and_key():
    a = study({"motor.thrust_n": {"dist": "normal", "sigma": 10.0}})
    b = study({"motor.burn_time_s": {"dist": "normal", "sigma": 0.1},
               "motor.thrust_n": {"dist": "normal", "sigma": 10.0}})
    for i in (0, 1, 17):
        assert dispersion.sample_run(a.dispersions, 5, i)["motor.thrust_n"] == \
            dispersion.sample_run(b.dispersions, 5, i)["motor.thrust_n"]
    assert dispersion.sample_run(a.dispersions, 5, 1) != dispersion.sample_run(a.dispersions, 5, 2)
    assert dispersion.sample_run(a.dispersions, 5, 1) != dispersion.sample_run(a.dispersions, 6, 1)
    assert dispersion.run_seed(5, 1) == dispersion.run_seed(5, 1)
    assert len({dispersion.run_seed(5, i) for i in range(1000)}) == 1000
    assert 0 <= dispersion.run_seed(2**40, 3) < 2**63


def test_default_study_skips_keys_the_configuration_does_not_have():
    mc = dispersion.load_montecarlo_config(raw(dict(BASE)))
    names = {d.name for d in mc.dispersions}
    assert {"motor.thrust_n", "motor.burn_time_s", "launch.elevation_deg", "launch.azimuth_deg",
            "environment.wind_ned_mps"} <= names
    assert "aero.cd" in mc.skipped


@pytest.mark.parametrize(
    "table, message",
    [
        ({"motor.thrust_n": {"dist": "gauss", "sigma": 1.0}}, "dist = 'gauss': expected one of 'normal', 'uniform'"),
        ({"motor.thrust_n": {"dist": "normal"}}, 'montecarlo.dispersions."motor.thrust_n".sigma: missing'),
        ({"motor.thrust_n": {"dist": "normal", "sigma": -1.0}}, "sigma = -1.0: expected a number >= 0"),
        ({"motor.thrust_n": {"dist": "normal", "sigma": 1.0, "sigmaa": 2}}, "unknown key"),
        ({"motor.thrust": {"dist": "normal", "sigma": 1.0}}, "'motor.thrust' is not in the configuration"),
        ({"motor..x": {"dist": "normal", "sigma": 1.0}}, "is not a key path"),
        ({"launch.azimuth_deg": {"dist": "normal", "sigma": 0.1, "relative": True}}, "needs a nonzero nominal"),
        ({"launch.azimuth_deg": {"dist": "uniform", "low": 2.0, "high": 1.0}}, "expected low <= high"),
        ({"launch.azimuth_deg": {"dist": "uniform"}}, "needs low and high, or half_width"),
        ({"environment.wind_ned_mps": {"dist": "normal", "sigma": [1.0, 2.0]}}, "a number or a list of 3"),
        ({"environment.wind_ned_mps[3]": {"dist": "normal", "sigma": 1.0}}, "out of range"),
        ({"motor.thrust_n[0]": {"dist": "normal", "sigma": 1.0}}, "is a number, not a list"),
        ({"motor": {"dist": "normal", "sigma": 1.0}}, "is a table"),
        ({"motor.thrust_n": 3.0}, "expected an inline table"),
    ],
)
def test_bad_entries_give_one_line_errors(table, message):
    with pytest.raises(ConfigError) as err:
        study(table)
    assert message in str(err.value)
    assert "\n" not in str(err.value)


def test_unknown_montecarlo_key():
    with pytest.raises(ConfigError, match="unknown key 'montecarlo.rnus'"):
        dispersion.load_montecarlo_config(raw({**BASE, "montecarlo": {"rnus": 3}}))


def test_common_scales_a_table_together():
    data = {**BASE, "aero": {"cd": [0.3, 0.4, 0.6]}}
    mc = dispersion.load_montecarlo_config(raw({**data, "montecarlo": {"dispersions": {
        "aero.cd": {"dist": "normal", "sigma": 0.05, "relative": True, "common": True}}}}))
    ratios = []
    for i in range(50):
        v = dispersion.sample_run(mc.dispersions, 0, i)["aero.cd"]
        r = [a / b for a, b in zip(v, [0.3, 0.4, 0.6])]
        assert max(r) - min(r) < 1e-12
        ratios.append(r[0])
    assert np.std(ratios) > 0.02
