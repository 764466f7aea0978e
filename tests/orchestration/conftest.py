"""Shared fixtures of the orchestration tests: a short flight configuration and one real run folder."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

#: A short flight of the thesis rocket: 3 s on the rail (the estimator aligns in 2 s), then powered
#: flight, stopped at 14 s of simulation time. Every test that flies uses it, so the default suite
#: stays within its time budget.
SHORT_TOML = """\
base = "thesis"

[launch]
wait_s = 3.0

[simulation]
t_end_s = 14.0
"""

SHORT_DURATION_S = 14.0


def rockethil(*args: str, timeout: float = 300, cwd: Path | None = None, env: dict | None = None) -> subprocess.CompletedProcess:
    """Run `python -m rockethil.cli ARGS` to completion (text output captured)."""
    return subprocess.run([sys.executable, "-m", "rockethil.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd, env={**os.environ, **(env or {})})


@pytest.fixture(scope="session")
def cli():
    """`cli("run", ...)` runs the rockethil command line in a subprocess."""
    return rockethil


@pytest.fixture(scope="session")
def short_duration() -> float:
    return SHORT_DURATION_S


@pytest.fixture(scope="session")
def short_config(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("config") / "short.toml"
    path.write_text(SHORT_TOML)
    return path


@pytest.fixture(scope="session")
def run_folder(tmp_path_factory, short_config) -> tuple[Path, subprocess.CompletedProcess]:
    """One `rockethil run --lockstep` of the short flight (shared by the run and report tests)."""
    out = tmp_path_factory.mktemp("run") / "flight"
    proc = rockethil("run", "--config", str(short_config), "--out", str(out), "--lockstep", "--seed", "3", timeout=400)
    return out, proc
