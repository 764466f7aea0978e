"""The orchestration commands' modules import only the standard library at module level (fast CLI)."""

from __future__ import annotations

import subprocess
import sys


def test_command_modules_import_no_heavy_packages():
    code = (
        "import sys, argparse\n"
        "import rockethil.run, rockethil.montecarlo, rockethil.report\n"
        "for m in (rockethil.run, rockethil.montecarlo, rockethil.report):\n"
        "    m.add_arguments(argparse.ArgumentParser())\n"
        "heavy = sorted(k for k in ('numpy', 'scipy', 'matplotlib', 'distributed', 'dask', 'pyarrow', 'pymavlink',\n"
        "                           'rerun', 'sim', 'estimator', 'emulator') if k in sys.modules)\n"
        "print(','.join(heavy))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == ""


def test_montecarlo_usage_errors_are_one_line(tmp_path):
    for args, text in ((["--runs", "0", "--out", str(tmp_path)], "--runs 0"),
                       (["--runs", "2", "--workers", "0", "--out", str(tmp_path)], "--workers 0"),
                       (["--runs", "2", "--config", str(tmp_path / "none.toml"), "--out", str(tmp_path)], "none.toml")):
        p = subprocess.run([sys.executable, "-m", "rockethil.cli", "montecarlo", *args], capture_output=True, text=True,
                           timeout=60)
        assert p.returncode == 2 and text in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
