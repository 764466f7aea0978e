"""PX4 SITL tests: the real firmware, when PX4_BUILD_DIR points at a built px4_sitl_default."""

from __future__ import annotations

import os
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def px4_build() -> Path:
    text = os.environ.get("PX4_BUILD_DIR")
    if not text:
        pytest.skip("PX4_BUILD_DIR is not set (point it at a built PX4-Autopilot build/px4_sitl_default)")
    build = Path(text).expanduser()
    if not (build / "bin" / "px4").is_file():
        pytest.skip(f"PX4_BUILD_DIR={text}: no bin/px4 there (build PX4 SITL first: make px4_sitl_default)")
    return build
