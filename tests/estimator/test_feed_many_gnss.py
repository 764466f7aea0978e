"""`Estimator.feed_many` on the datagrams that carry a GNSS fix: HIL_SENSOR frames, a SIM_STATE, then
HIL_GPS / GPS_INPUT (and now and then HEARTBEAT, SYSTEM_TIME). The compiled loop takes the samples and the
leading SIM_STATE (`fastpath.B_REST`: the frames after it go to the decoder), and the results stay those of
`Estimator.feed`, to the last bit, also when that SIM_STATE is implausible (the decoder then takes the whole
tail and rejects it)."""

from pathlib import Path

import numpy as np
import pytest
from fastcrc import crc16

from estimator import fastpath as FP
from estimator import tlog
from estimator.decode import MSG_SIM_STATE, mavlink
from estimator.pipeline import Estimator, EstimatorOptions

TLOG = Path(__file__).resolve().parent.parent / "data" / "thesis_first25s.tlog.gz"
OPTIONS = dict(pad=(38.60, 33.60, 930.0), launcher_deg=(87.0, 0.0, 0.0))
MSG_HIL_GPS = mavlink.MAVLINK_MSG_ID_HIL_GPS


def _frames(d: bytes) -> list[tuple[int, int, int]]:
    """(offset, length, message id) of each MAVLink 2 frame of a datagram."""
    out, i = [], 0
    while i < len(d):
        ln = 12 + d[i + 1] + (13 if d[i + 2] & 1 else 0)
        out.append((i, ln, d[i + 7] | (d[i + 8] << 8) | (d[i + 9] << 16)))
        i += ln
    return out


@pytest.fixture(scope="module")
def datagrams():
    return list(tlog.datagrams(TLOG))


def _gnss(datagrams) -> list[int]:
    return [k for k, d in enumerate(datagrams) if any(m == MSG_HIL_GPS for _, _, m in _frames(d))]


def test_the_scan_marks_the_frames_after_a_gnss_datagrams_sim_state(datagrams):
    """GIVEN a datagram HIL_SENSOR x2, SIM_STATE, HIL_GPS, GPS_INPUT and one with a SIM_STATE only WHEN
    scanned THEN both are plain with the SIM_STATE taken (B_SIM); the first has the offset of its HIL_GPS as
    B_REST, the second none."""
    k = _gnss(datagrams)[0]
    only_sim = next(d for d in datagrams if [m for _, _, m in _frames(d)][2:] == [MSG_SIM_STATE])
    sc = FP.scan([datagrams[k], only_sim], 0, 0, 0)
    fr = _frames(datagrams[k])
    assert [m for _, _, m in fr][2:4] == [MSG_SIM_STATE, MSG_HIL_GPS]
    assert sc.plain == [True, True]
    assert sc.rows[0, FP.B_SIM] == 1.0 and sc.rows[1, FP.B_SIM] == 1.0
    assert sc.rows[0, FP.B_TAIL] == fr[2][0] and sc.rows[0, FP.B_REST] == fr[3][0]
    assert sc.rows[1, FP.B_REST] == -1


def test_the_loop_compares_with_the_gnss_datagrams_truth_and_the_results_are_feeds(datagrams, monkeypatch):
    """GIVEN the recording WHEN fed one by one and in batches THEN the same state and summary; and in batches
    the truth comparisons of the GNSS datagrams are the compiled loop's (`Estimator._truth`, the decoder's
    path, makes next to none of them)."""
    calls = {"n": 0}
    orig = Estimator._truth

    def counted(self, tr):
        calls["n"] += 1
        return orig(self, tr)

    monkeypatch.setattr(Estimator, "_truth", counted)
    one = Estimator(EstimatorOptions(**OPTIONS))
    for d in datagrams:
        one.feed(d)
    n_one, calls["n"] = calls["n"], 0
    many = Estimator(EstimatorOptions(**OPTIONS))
    many.feed_many(datagrams)
    # (before the loop took them: 125 of the 625 here; what is left are the comparisons before the alignment)
    assert n_one > 600 and calls["n"] <= 12
    assert np.array_equal(one.filt.x, many.filt.x) and np.array_equal(one.filt.P, many.filt.P)
    assert one.finish() == many.finish()


def test_an_implausible_sim_state_before_a_fix_goes_to_the_decoder(datagrams):
    """GIVEN the recording with the SIM_STATE of every other GNSS datagram made implausible (a zero
    quaternion, CRC recomputed) WHEN fed one by one and in batches THEN the same state and summary, the
    rejections counted alike."""
    bad = list(datagrams)
    extra = bytes([mavlink.MAVLink_sim_state_message.crc_extra])
    for k in _gnss(datagrams)[::2]:
        d = bytearray(bad[k])
        off, ln, _ = next(f for f in _frames(bytes(d)) if f[2] == MSG_SIM_STATE)
        plen = d[off + 1]
        d[off + 10:off + 10 + min(16, plen)] = bytes(min(16, plen))  # q1..q4 = 0
        crc = crc16.mcrf4xx(bytes(d[off + 1:off + 10 + plen]) + extra)
        d[off + 10 + plen], d[off + 11 + plen] = crc & 0xFF, crc >> 8
        bad[k] = bytes(d)
    one = Estimator(EstimatorOptions(**OPTIONS))
    for d in bad:
        one.feed(d)
    many = Estimator(EstimatorOptions(**OPTIONS))
    many.feed_many(bad)
    s1, s2 = one.finish(), many.finish()
    assert s1["link"]["implausible_by_reason"].get("SIM_STATE.q", 0) > 100
    assert np.array_equal(one.filt.x, many.filt.x) and np.array_equal(one.filt.P, many.filt.P)
    assert s1 == s2
