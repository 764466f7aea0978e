"""tests/faults: the fault-injection harness (tools/faultproxy.py) and the scenarios of the fault table (docs/faults.md).

The proxy and the benchmark live in tools/ (a folder of scripts, not a package): put it on sys.path,
and this folder too, for the shared helpers (`harness.py`); pytest runs with --import-mode=importlib.
"""

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent.parent / "tools"))
sys.path.insert(0, str(HERE))

import pytest  # noqa: E402

#: the quick scenarios share one captured stream: the default flight with 4 s on the rail
#: (data/quick.toml), 4 s at rest then 16 s of powered flight
QUICK_CONFIG = HERE / "data" / "quick.toml"
QUICK_STREAM_S = 20.0


@pytest.fixture(scope="session")
def captured(tmp_path_factory):
    """(datagrams, emulator summary) of one real `rockethil emulate` run (seed 0, as fast as possible)
    into a UDP socket of the test, shared by the in-process scenarios."""
    import harness

    return harness.capture_stream(QUICK_STREAM_S, tmp_path_factory.mktemp("capture"), seed=0,
                                  extra=["--config", str(QUICK_CONFIG)])


@pytest.fixture(scope="session")
def clean_run(captured):
    """(Estimator, summary) of the captured stream fed unaltered (the baseline)."""
    import harness

    return harness.feed(captured[0])


@pytest.fixture(scope="session")
def captured_flight(tmp_path_factory):
    """(datagrams, emulator summary) of the whole default flight (133 s), for the slow scenarios."""
    import harness

    return harness.capture_stream(None, tmp_path_factory.mktemp("flight"), seed=0, timeout=900)
