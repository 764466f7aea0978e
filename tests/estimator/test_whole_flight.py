"""The whole thesis flight (launch to impact) through the estimator, to the last bit.

The emulator streams the default configuration's flight (seed 0) in process; the estimator replays it
with the surveyed pad and launcher of that seed and the configuration's sensor specification, with a Rerun
recording, as `rockethil run`'s offline path does. GIVEN that stream WHEN fed datagram by datagram
(`Estimator.feed`, the live path) and in batches (`Estimator.feed_many`, replays and Monte Carlo) THEN both
give the same state, summary, logged states and recording, bit for bit; and the batched results equal
the committed ones (tests/data/thesis_flight.expected.json): full-precision summary figures and SHA-256
digests of the per-truth-sample table, of every logged state and covariance, and of every entity's rows
in the recording. A deliberate change of the filter or of the emulator's stream changes them: regenerate
with ROCKETHIL_UPDATE_GOLDEN=1 and review the figures' diff.
"""

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import pytest

from estimator.outputs import Sink
from estimator.pipeline import Estimator, EstimatorOptions
from estimator.rerun_log import RerunSink

GOLDEN = Path(__file__).resolve().parent.parent / "data" / "thesis_flight.expected.json"
pytestmark = pytest.mark.slow


class StateLog(Sink):
    """Every logged estimate (time, state) and covariance, as bytes, in order."""

    def __init__(self):
        self.rows: list[bytes] = []

    def estimate(self, t_us, x, P):
        self.rows += [int(t_us).to_bytes(8, "little") + np.asarray(x).tobytes(), np.asarray(P).tobytes()]


@pytest.fixture(scope="module")
def flight():
    from emulator.sensors.config import load_sensor_config
    from rockethil.config import load_config
    from rockethil.offline import make_emulator
    from rockethil.survey import surveyed_site

    raw = load_config(None)
    site = surveyed_site(raw, 0)
    datagrams: list[bytes] = []
    make_emulator(raw, 0, datagrams.append).run()
    options = dict(pad=site.pad, launcher_deg=site.launcher, pad_sigma_ned_m=site.pad_sigma_ned_m,
                   launcher_sigma_deg=site.launcher_sigma_deg, sensor_spec=load_sensor_config(raw),
                   sensor_spec_source="thesis")
    return datagrams, options


def _digest(b: bytes) -> str:
    return hashlib.sha256(b).hexdigest()


def _recording_rows(path: Path) -> dict[str, str]:
    """{entity: digest of its temporal rows (time ns, values), sorted}; a 3-D path only its last row (the
    whole path, re-sent at each flush, and the flushes follow the wall clock)."""
    from rerun.chunk import RrdReader

    rows: dict[str, list] = {}
    for ch in RrdReader(str(path)).stream().filter(is_static=False).to_chunks():
        rb = ch.to_record_batch()
        t = rb.column("sim_time").cast("int64").to_pylist()
        cols = [n for n in rb.schema.names if n.endswith("scalars") or n.endswith("positions")
                or n.endswith("translation") or n.endswith("quaternion") or n.endswith("strips")]
        vals = [rb.column(c).to_pylist() for c in cols]
        rows.setdefault(ch.entity_path, []).extend((ti, json.dumps([v[i] for v in vals])) for i, ti in enumerate(t))
    out = {}
    for k, v in sorted(rows.items()):
        v = sorted(v)
        if k.endswith("/path"):
            v = [max(v, key=lambda r: r[0])[1]] if v else []
        out[k] = _digest(json.dumps(v).encode())
    return out


def _figures(summary: dict) -> dict[str, str]:
    """Every number of the summary (nested keys joined by '.'), as repr: exact."""
    out: dict[str, str] = {}

    def walk(prefix: str, v) -> None:
        if isinstance(v, dict):
            for k in sorted(v):
                walk(f"{prefix}.{k}" if prefix else str(k), v[k])
        elif isinstance(v, (list, tuple)):
            for i, x in enumerate(v):
                walk(f"{prefix}[{i}]", x)
        elif isinstance(v, (bool, int, float)) or v is None:
            out[prefix] = repr(v)

    walk("", summary)
    return out


def _replay(datagrams, options, tmp: Path, batched: bool):
    log = StateLog()
    est = Estimator(EstimatorOptions(**options), [RerunSink(str(tmp)), log])
    if batched:
        est.feed_many(datagrams)
    else:
        for d in datagrams:
            est.feed(d)
    return est, est.finish(), log, _recording_rows(tmp)


@pytest.fixture(scope="module")
def batched(flight, tmp_path_factory):
    datagrams, options = flight
    return _replay(datagrams, options, tmp_path_factory.mktemp("many") / "many.rrd", True)


def test_whole_flight_batched_equals_datagram_by_datagram(flight, batched, tmp_path):
    datagrams, options = flight
    e1, s1, log1, r1 = _replay(datagrams, options, tmp_path / "one.rrd", False)
    e2, s2, log2, r2 = batched
    assert s1["liftoff_s"] is not None and s1["link"]["sensor_received"] > 100_000  # launch to impact
    assert np.array_equal(e1.filt.x, e2.filt.x) and np.array_equal(e1.filt.P, e2.filt.P)
    assert json.dumps(s1, sort_keys=True, default=str) == json.dumps(s2, sort_keys=True, default=str)
    assert np.array_equal(e1.summary.table(), e2.summary.table())
    assert len(log1.rows) == len(log2.rows) > 20_000 and log1.rows == log2.rows
    assert set(r1) >= {"/raw/gyro", "/position/estimate", "/error/position/estimate", "/innovation/gps_pos"}
    assert r1 == r2


def test_whole_flight_equals_the_committed_results(batched):
    est, summary, log, rows = batched
    got = {"figures": _figures(summary), "table_sha256": _digest(est.summary.table().tobytes()),
           "logged_states": len(log.rows) // 2, "states_sha256": _digest(b"".join(log.rows)), "recording": rows}
    if os.environ.get("ROCKETHIL_UPDATE_GOLDEN"):
        GOLDEN.write_text(json.dumps(got, indent=1, sort_keys=True) + "\n")
    want = json.loads(GOLDEN.read_text())
    changed = sorted(k for k in set(want["figures"]) | set(got["figures"]) if want["figures"].get(k) != got["figures"].get(k))
    assert not changed, [(k, want["figures"].get(k), got["figures"].get(k)) for k in changed[:20]]
    assert got["logged_states"] == want["logged_states"]
    assert got["table_sha256"] == want["table_sha256"] and got["states_sha256"] == want["states_sha256"]
    assert got["recording"] == want["recording"]
    assert summary["position_rms_m"] < 2.0 and summary["alignment"] == "launcher"
