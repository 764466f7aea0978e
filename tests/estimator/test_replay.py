"""Deterministic replay of a committed recording against a committed rounded output.

tests/data/thesis_first25s.tlog.gz: the first 25 s (10 s on the rail, 15 s of boost) of the default thesis
flight as streamed by `rockethil emulate --speed max --tlog ...` (seed 0), cut after 25 s of simulation time.
tests/data/thesis_first25s.expected.json: the rounded estimator output. A behaviour change shows as a diff;
regenerate deliberately with ROCKETHIL_UPDATE_GOLDEN=1 and review the diff.
"""

import json
import os
from pathlib import Path

import numpy as np

from estimator import tlog
from estimator.pipeline import Estimator, EstimatorOptions
from estimator.rerun_log import RerunSink

DATA = Path(__file__).resolve().parent.parent / "data"
TLOG = DATA / "thesis_first25s.tlog.gz"
GOLDEN = DATA / "thesis_first25s.expected.json"
PAD = (38.60, 33.60, 930.0)
#: the rail of the recording (elevation, azimuth, roll, deg): recorded when the thesis rail stood at 87 deg
LAUNCHER = (87.0, 0.0, 0.0)


def rounded_output(est: Estimator, summary: dict) -> dict:
    tab = est.summary.table()
    t = tab[:, 0]
    rows = []
    for ts in np.arange(3.0, t[-1] + 1e-9, 1.0):  # one row per second of simulation time
        i = int(np.argmin(np.abs(t - ts)))
        r = tab[i]
        rows.append({"t_s": round(float(r[0]), 3), "err_pos_ned_m": [round(float(v), 2) for v in r[2:5]],
                     "err_vel_ned_mps": [round(float(v), 3) for v in r[5:8]],
                     "err_att_ned_deg": [round(float(np.degrees(v)), 2) for v in r[8:11]],
                     "sig3_pos_ned_m": [round(3 * float(v), 2) for v in r[12:15]]})
    keys = ("position_rms_m", "position_max_m", "velocity_rms_mps", "tilt_rms_deg", "heading_rms_deg", "nees_mean")
    return {"summary": {k: round(summary[k], 2) for k in keys}, "sensors": summary["sensors"],
            "initialised_s": summary["initialised_s"], "liftoff_s": summary["liftoff_s"], "rows": rows}


def test_replay_matches_the_committed_rounded_output(tmp_path):
    """GIVEN the committed recording WHEN replayed with the surveyed pad and launcher (as `rockethil run`
    gives them) THEN the rounded output is unchanged, the accuracy is at the target level, and the .rrd
    holds truth and estimate."""
    rrd = tmp_path / "replay.rrd"
    est = Estimator(EstimatorOptions(pad=PAD, launcher_deg=LAUNCHER), [RerunSink(str(rrd))])
    for d in tlog.datagrams(TLOG):
        est.feed(d)
    summary = est.finish()
    out = rounded_output(est, summary)
    if os.environ.get("ROCKETHIL_UPDATE_GOLDEN"):
        GOLDEN.write_text(json.dumps(out, indent=1) + "\n")
    expected = json.loads(GOLDEN.read_text())
    assert out == expected
    assert summary["position_rms_m"] < 2.0 and summary["velocity_rms_mps"] < 0.15
    assert summary["alignment"] == "launcher" and summary["launcher_check"]["used"]
    assert summary["tilt_rms_deg"] < 0.5 and summary["heading_rms_deg"] < 1.0
    assert summary["link"]["malformed"] == 0 and summary["link"]["sensor_lost"] == 0
    assert rrd.stat().st_size > 100_000


def test_a_launcher_that_is_not_this_rail_is_refused():
    """GIVEN the recording (rail at 87 deg) and a launcher given as 80 deg (another rail, a typo) WHEN
    replayed THEN the accelerometer check refuses it: the alignment levels the accelerometer instead, the
    summary says so, and the attitude is not 7 deg off; the launcher given right is used and beats levelling."""
    def replay(launcher):
        est = Estimator(EstimatorOptions(pad=PAD, launcher_deg=launcher))
        for d in tlog.datagrams(TLOG):
            est.feed(d)
        return est.finish()

    wrong = replay((80.0, 0.0, 0.0))
    assert wrong["alignment"] == "static"
    assert not wrong["launcher_check"]["used"] and wrong["launcher_check"]["tilt_difference_deg"] > 6.0
    assert wrong["tilt_max_deg"] < 2.0
    right = replay(LAUNCHER)
    level = replay(None)
    assert right["alignment"] == "launcher" and level["alignment"] == "static" and level["launcher_check"] is None
    assert right["tilt_rms_deg"] < 0.5 * level["tilt_rms_deg"]
