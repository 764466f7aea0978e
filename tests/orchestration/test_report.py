"""`rockethil report`: the thesis's Figures 3.1-3.8 from a run folder; missing inputs are one-line errors."""

from __future__ import annotations

import shutil

import pytest

from rockethil import report

STEMS = sorted(report.FIGURES)


def test_report_makes_every_figure_from_a_run(run_folder, tmp_path, cli):
    out, proc = run_folder
    assert proc.returncode == 0, proc.stderr[-2000:]
    figs = tmp_path / "figs"
    res = cli("report", str(out), "--out", str(figs), timeout=180)
    assert res.returncode == 0, res.stderr
    made = sorted(p.stem for p in figs.glob("*.png"))
    assert made == STEMS
    for p in figs.glob("*.png"):
        data = p.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 15_000, p.name


def test_report_reads_truth_from_the_tlog_when_there_is_no_csv(run_folder, tmp_path):
    out, proc = run_folder
    assert proc.returncode == 0
    folder = tmp_path / "tlog-only"
    folder.mkdir()
    shutil.copy(out / "flight.tlog", folder)
    shutil.copy(out / "estimates.csv", folder)
    truth_tlog, est = report.load_run(folder)
    assert truth_tlog["source"].endswith("flight.tlog")
    if (out / "truth.csv").exists():
        # the two truth sources agree (SIM_STATE floats against the simulator's CSV)
        import numpy as np

        truth_csv = report.read_truth_csv(out / "truth.csv")
        t = truth_tlog["t_s"]
        for i in range(3):
            ref = np.interp(t, truth_csv["t_s"], truth_csv["ned_m"][:, i])
            assert np.max(np.abs(truth_tlog["ned_m"][:, i] - ref)) < 0.5
    paths = report.make_figures(truth_tlog, est, folder / "figures")
    assert sorted(p.stem for p in paths) == STEMS


@pytest.mark.parametrize("present, missing", [((), "truth.csv"), (("flight.tlog",), "estimates.csv")])
def test_report_missing_input_is_one_line_naming_the_file(tmp_path, cli, run_folder, present, missing):
    out, _ = run_folder
    folder = tmp_path / "partial"
    folder.mkdir()
    for name in present:
        shutil.copy(out / name, folder)
    res = cli("report", str(folder), timeout=60)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and missing in lines[0], res.stderr


def test_report_on_a_missing_folder(tmp_path, cli):
    res = cli("report", str(tmp_path / "nowhere"), timeout=60)
    assert res.returncode == 2 and "nowhere" in res.stderr and len(res.stderr.strip().splitlines()) == 1
