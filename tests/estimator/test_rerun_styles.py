"""The series styles of a recording (`rerun_log._style`: names, colours, widths of each plot's lines) are
converted to rerun's component batches once per process and kept. GIVEN two recordings written one after
the other in one process, the first with an empty cache, WHEN read back with `rerun.chunk.RrdReader` THEN
both carry the same styles, entity by entity, and the second one's came from the cache."""

from pathlib import Path

from estimator import rerun_log as RL
from test_rerun_layout import _series, _write


def test_the_styles_of_a_second_recording_are_those_of_the_first(tmp_path: Path, monkeypatch):
    monkeypatch.setattr(RL, "_STYLES", {})
    _write(tmp_path / "first.rrd", duration_s=12.0)
    kept = dict(RL._STYLES)
    assert len(kept) >= 20  # every state, error, bound, innovation and raw series of the synthetic flight
    built = []
    orig = RL.rr.SeriesLines

    def counting(*a, **k):
        built.append(k.get("names"))
        return orig(*a, **k)

    monkeypatch.setattr(RL.rr, "SeriesLines", counting)
    _write(tmp_path / "second.rrd", duration_s=12.0)
    assert built == [] and RL._STYLES == kept  # the second recording converted none
    s1, s2 = _series(tmp_path / "first.rrd"), _series(tmp_path / "second.rrd")
    assert len(s1) >= 20 and s1 == s2
    assert s1["/position/estimate"]["names"] == ["estimate N", "estimate E", "estimate D"]
