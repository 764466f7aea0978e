"""`rockethil run` tells the estimator the launch rail's length (its --rail-length), as it tells it the
surveyed launcher: the rail guides the vehicle after lift-off (`estimator.fusion.rail`)."""

from pathlib import Path

from rockethil.run import ESTIMATE_MODULE, _rail_length_of, cli_options, site_args

ROOT = Path(__file__).resolve().parents[2]


def test_the_configured_rail_length_reaches_the_estimator_command_line():
    """GIVEN the high-g profile (a 6 m rail) WHEN the estimator's arguments are built THEN --rail-length=6.000
    is among them, the estimator accepts the option, and a free-flight start (no launcher) gets none."""
    length = _rail_length_of(str(ROOT / "configs" / "profiles" / "highg_supersonic.toml"))
    assert length == 6.0
    opts = cli_options(ESTIMATE_MODULE)
    assert "--rail-length" in opts
    args = site_args((-30.95, 136.53, 170.0), (86.0, 340.0, 0.0), opts, rail_length=length)
    assert "--rail-length=6.000" in args
    assert not any(a.startswith("--rail-length") for a in site_args((-30.95, 136.53, 170.0), None, opts,
                                                                    rail_length=length))
