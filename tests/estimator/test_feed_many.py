"""`Estimator.feed_many` (the batched path of recordings and in-process runs) against `Estimator.feed`.

The batched path takes runs of plain IMU datagrams through one compiled loop (`estimator.fastpath`) and
leaves everything else to `feed`. GIVEN the same datagrams, WHEN fed one by one or in batches, THEN the
filter state, the summary and the Rerun recording are the same -- bit for bit, not approximately: the
batched path only does what `feed` would have done, with the same kernels in the same order.
"""

import json
import random
from pathlib import Path

import numpy as np
import pytest

from estimator import fastpath as FP
from estimator import tlog
from estimator.pipeline import Estimator, EstimatorOptions
from estimator.rerun_log import RerunSink

DATA = Path(__file__).resolve().parent.parent / "data"
TLOG = DATA / "thesis_first25s.tlog.gz"
OPTIONS = dict(pad=(38.60, 33.60, 930.0), launcher_deg=(87.0, 0.0, 0.0))


@pytest.fixture(scope="module")
def datagrams():
    return list(tlog.datagrams(TLOG))


def _both(datagrams, tmp_path=None, **opts):
    """(feed estimator, feed summary, feed_many estimator, feed_many summary), with .rrd files if tmp_path."""
    out = []
    for mode in ("one", "many"):
        sinks = [RerunSink(str(tmp_path / f"{mode}.rrd"))] if tmp_path is not None else []
        est = Estimator(EstimatorOptions(**{**OPTIONS, **opts}), sinks)
        if mode == "one":
            for d in datagrams:
                est.feed(d)
        else:
            est.feed_many(datagrams)
        out += [est, est.finish()]
    return out


def _same(s1: dict, s2: dict) -> None:
    assert json.dumps(s1, sort_keys=True, default=str) == json.dumps(s2, sort_keys=True, default=str)


def _rrd_rows(path: Path) -> dict[str, np.ndarray]:
    """{entity: all temporal (time, values) rows, sorted by time} of a recording, chunking aside."""
    from rerun.chunk import RrdReader

    rows: dict[str, list] = {}
    for ch in RrdReader(str(path)).stream().filter(is_static=False).to_chunks():
        rb = ch.to_record_batch()
        names = rb.schema.names
        t = rb.column("sim_time").cast("int64").to_pylist()
        cols = [n for n in names if n.endswith("scalars") or n.endswith("positions")]
        for i, ti in enumerate(t):
            rows.setdefault(ch.entity_path, []).append((ti, json.dumps([rb.column(c)[i].as_py() for c in cols])))
    return {k: sorted(v) for k, v in rows.items()}


def test_the_committed_recording_gives_the_same_state_summary_and_recording(datagrams, tmp_path):
    e1, s1, e2, s2 = _both(datagrams, tmp_path)
    assert np.array_equal(e1.filt.x, e2.filt.x) and np.array_equal(e1.filt.P, e2.filt.P)
    _same(s1, s2)
    assert s1["sensors"]["mag"]["fused"] > 1000 and s1["sensors"]["baro"]["fused"] > 500
    r1, r2 = _rrd_rows(tmp_path / "one.rrd"), _rrd_rows(tmp_path / "many.rrd")
    assert set(r1) == set(r2) and {"/raw/gyro", "/raw/mag", "/position/estimate", "/innovation/mag", "/test_ratio/baro"} <= set(r1)
    for k in r1:
        if k.endswith("/path"):  # the whole path so far, re-sent at each flush (a flush follows the wall clock)
            assert r1[k][-1][1] == r2[k][-1][1], k
        else:
            assert r1[k] == r2[k], k


def test_the_batched_path_takes_most_samples_and_leaves_the_rest_to_feed(datagrams):
    """GIVEN the recording WHEN fed in batches THEN the compiled loop takes the plain samples (not a path
    that never runs): fewer than a fifth of the datagrams reach `feed`."""
    est = Estimator(EstimatorOptions(**OPTIONS))
    calls = [0]
    feed = est.feed

    def counting(d, t=None):
        calls[0] += 1
        return feed(d, t)

    est.feed = counting
    est.feed_many(datagrams)
    assert calls[0] < len(datagrams) / 5


def test_a_faulty_stream_gives_the_same_results(datagrams):
    """Loss, duplicates, reordering, a corrupted frame, a gap and a sender restart (the recording again from
    its start): every branch that stops a batched run."""
    rnd = random.Random(7)
    d = list(datagrams[:14000])
    out = []
    for i, x in enumerate(d):
        u = rnd.random()
        if u < 0.01:
            continue  # lost
        if u < 0.02:
            out += [x, x]  # duplicated
        elif u < 0.03 and out:
            out.insert(len(out) - 1, x)  # late by one
        elif u < 0.032:
            b = bytearray(x)
            b[20] ^= 0x55  # corrupted: the CRC fails
            out.append(bytes(b))
        else:
            out.append(x)
    out = out[:9000] + out[9300:]  # a 0.3 s gap in the stream: coasted
    out += datagrams[:6000]  # the sender restarts
    e1, s1, e2, s2 = _both(out)
    assert s1["link"]["restarts"] == 1 and s1["link"]["sensor_lost"] > 100 and s1["link"]["malformed"] > 10
    assert s1["gaps"]["count"] >= 1
    _same(s1, s2)
    assert np.array_equal(e1.filt.x, e2.filt.x) and np.array_equal(e1.filt.P, e2.filt.P)


def test_a_recording_with_the_lockstep_replies_gives_the_same_results(datagrams):
    """A `rockethil run` recording holds the estimator's HIL_ACTUATOR_CONTROLS replies after each sample
    (another sender: counted as foreign and dropped); one of them corrupted is malformed instead."""
    from estimator.decode import mavlink

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    out = []
    for i, d in enumerate(datagrams[:8000]):
        reply = mavlink.MAVLink_hil_actuator_controls_message(i * 1000, [0.0] * 16, 0, 1).pack(mav)
        if i == 5000:
            reply = reply[:-1] + bytes([reply[-1] ^ 0xFF])
        out.append(d + reply)
    e1, s1, e2, s2 = _both(out)
    assert s1["link"]["foreign_sender"] == 7999 and s1["link"]["malformed"] == 1
    _same(s1, s2)
    assert np.array_equal(e1.filt.x, e2.filt.x) and np.array_equal(e1.filt.P, e2.filt.P)


def test_truth_samples_skipped_or_taken_and_implausible_ones_give_the_same_results(datagrams):
    """SIM_STATE after the HIL_SENSOR frames: the batched loop skips those whose truth is not due. Added
    to the recording's plain datagrams, with implausible ones (NaN quaternion, latitude, altitude,
    velocity out of range), float and integer positions, and one from another sender."""
    from estimator.decode import mavlink

    own = mavlink.MAVLink(None, srcSystem=1, srcComponent=51)
    other = mavlink.MAVLink(None, srcSystem=7, srcComponent=51)
    sc = FP.scan(datagrams[:9000], 0, 0, 0)
    out = []
    for i, d in enumerate(datagrams[:9000]):
        if not sc.plain[i] or sc.rows[i, FP.B_TAIL] >= 0 or i % 3:
            out.append(d)
            continue
        q = (float("nan"), 0.0, 0.0, 0.0) if i % 97 == 0 else (1.0, 0.0, 0.0, 0.0)
        lat_int = 950_000_000 if i % 89 == 0 else (0 if i % 2 else 386_000_000)
        lat = 100.0 if i % 83 == 0 else 38.6
        alt = 3.0e6 if i % 79 == 0 else 930.0
        vn = 2.0e4 if i % 73 == 0 else 0.0
        mav = other if i % 71 == 0 else own
        m = mavlink.MAVLink_sim_state_message(*q, 0, 0, 0, 0, 0, 0, 0, 0, 0, lat, 33.6, alt, 1, 1, vn, 0, 0,
                                              lat_int, 336_000_000 if lat_int else 0)
        out.append(d + m.pack(mav))
    e1, s1, e2, s2 = _both(out)
    assert s1["link"]["implausible"] > 20 and s1["link"]["foreign_sender"] > 5
    _same(s1, s2)
    assert np.array_equal(e1.filt.x, e2.filt.x) and np.array_equal(e1.filt.P, e2.filt.P)
    assert np.array_equal(e1.summary.table(), e2.summary.table(), equal_nan=True)


def test_without_magnetometer_or_barometer_the_same(datagrams):
    e1, s1, e2, s2 = _both(datagrams[:12000], use_mag=False, use_baro=False)
    _same(s1, s2)
    assert s1["sensors"]["mag"]["fused"] == 0


def test_the_rail_guidance_after_lift_off_the_same(datagrams):
    """The rail's guidance after lift-off (a 12 m rail) runs in `feed` only; the batched path resumes
    after the rail exit."""
    from estimator.fusion.rail import RailParams

    e1, s1, e2, s2 = _both(datagrams, rail=RailParams(rail_length_m=12.0))
    _same(s1, s2)
    assert s1["sensors"]["rail_guided"]["fused"] > 100
    np.testing.assert_array_equal(e1.filt.x, e2.filt.x)


def test_scan_leaves_every_datagram_it_cannot_vouch_for_to_the_decoder(datagrams):
    """GIVEN plain datagrams altered in each way the decoder checks WHEN scanned THEN none is plain; the
    unaltered ones are, with the fields the decoder gives."""
    from estimator.decode import ANY_SENDER, Decoder

    sc = FP.scan(datagrams[:200], 0, 0, 0)
    plain = [x for x, p, tail in zip(datagrams[:200], sc.plain, sc.rows[:, FP.B_TAIL]) if p and tail < 0]
    assert len(plain) > 150  # HIL_SENSOR frames only
    x = plain[0]
    b = bytearray(x)
    b[-1] ^= 1  # CRC
    bad_crc = bytes(b)
    b = bytearray(x)
    b[5] = 9  # another sender
    foreign = b
    # an implausible accelerometer (NaN), CRC recomputed: the decoder rejects it as HIL_SENSOR.accel
    from estimator.decode import mavlink

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=51)
    nan_acc = mavlink.MAVLink_hil_sensor_message(1000, float("nan"), 0, 0, 0, 0, 0, 0, 0, 0, 1000, 0, 0, 15, 0x1FFF,
                                                 0).pack(mav)
    ok_msg = mavlink.MAVLink_hil_sensor_message(1000, 0.5, 0, -9.8, 0, 0, 0, 0.2, 0, 0.4, 1000, 0, 0, 15, 0x1FFF,
                                                0).pack(mav)
    hb = mavlink.MAVLink_heartbeat_message(0, 0, 0, 0, 0, 3).pack(mav)
    # other messages after the HIL_SENSOR frames are a tail the decoder gets; a HIL_SENSOR among them, or
    # bytes that are no frame, leave the whole datagram to it
    sc = FP.scan([bad_crc, bytes(foreign), nan_acc, x + hb, x + b"\x00", x + hb + x, hb + x, ok_msg], 0, 1, 51)
    assert sc.plain == [False, False, False, True, False, False, False, True]
    assert sc.rows[3, FP.B_TAIL] == len(x) and sc.rows[7, FP.B_TAIL] == -1
    tk = Decoder(sender=ANY_SENDER).decode(ok_msg)[0]
    r = sc.rows[7]
    assert r[FP.B_T] == tk.t_us and tuple(r[FP.B_ACCEL:FP.B_ACCEL + 3]) == tk.accel_mps2
    assert tuple(r[FP.B_MAG:FP.B_MAG + 3]) == tk.mag_uT and r[FP.B_P] == tk.pressure_pa


def test_a_full_truth_buffer_leaves_the_comparison_to_feed(datagrams):
    """GIVEN room for one truth comparison per compiled run WHEN fed in batches THEN the comparisons that
    do not fit are made by the decoder's path (`_process`), with the same results; and the loop does make
    some itself (its buffer row is written)."""
    one = Estimator(EstimatorOptions(**OPTIONS))
    for d in datagrams[:8000]:
        one.feed(d)
    many = Estimator(EstimatorOptions(**OPTIONS))
    many._fp_truth = np.zeros((1, FP.T_LEN))  # the stream has no restart: the run keeps this buffer
    many.feed_many(datagrams[:8000])
    assert many._fp_truth[0, FP.T_T] > 0
    assert np.array_equal(one.filt.x, many.filt.x) and np.array_equal(one.filt.P, many.filt.P)
    _same(one.finish(), many.finish())


def test_before_alignment_the_rest_accumulator_and_its_stops_are_the_same(datagrams):
    """The loop before the filter starts (`fastpath.advance_static`): GIVEN no surveyed pad (the alignment
    waits for a GPS fix), a knock on the pad with no surveyed launcher (samples that do not look static
    restart nothing but are not accumulated; the heading comes from the mean field), or a start in flight
    (in-flight alignment) WHEN fed in batches THEN the same rest accumulator, alignment, state and summary
    as datagram by datagram."""
    from estimator.decode import mavlink

    knocked = list(datagrams[:9000])
    for i in range(700, 730):  # 30 samples of a knock on the pad: |f| 2 m/s^2 above g (not a lift-off) and
        parser = mavlink.MAVLink(None)  # 0.5 rad/s in turn; the recording's frames otherwise
        msgs = parser.parse_buffer(datagrams[i])
        out = b""
        for m in msgs:
            if m.id == 0 and i % 2:
                m.xacc += 2.0
            elif m.id == 0:
                m.xgyro = 0.5
            mav = mavlink.MAVLink(None, srcSystem=m.get_srcSystem(), srcComponent=m.get_srcComponent())
            mav.seq = m.get_seq()
            out += m.pack(mav)
        knocked[i] = out
    cases = [(datagrams[:9000], dict(pad=None)), (knocked, dict(launcher_deg=None)), (datagrams[11000:], {})]
    for out, opts in cases:
        e1, s1, e2, s2 = _both(out, **opts)
        assert s1["alignment"] is not None and s1["liftoff_s"] is None or s1["liftoff_s"] > 10.0
        _same(s1, s2)
        assert np.array_equal(e1.filt.x, e2.filt.x) and np.array_equal(e1.filt.P, e2.filt.P)
        a1, a2 = e1.static, e2.static
        assert (a1.n_imu, a1.n_mag, a1.t0_us) == (a2.n_imu, a2.n_mag, a2.t0_us)
        assert np.array_equal(np.r_[a1.f_sum, a1.w_sum, a1.m_sum], np.r_[a2.f_sum, a2.w_sum, a2.m_sum])
    assert s2["alignment"] == "in_flight"


def test_scan_crc_is_mavlinks_x25_on_any_length():
    """GIVEN random bytes WHEN the scan's sliced CRC (`fastpath._crc_x25`, eight bytes a step) checks spans of
    every length with a CRC_EXTRA byte THEN it equals MAVLink's byte-by-byte X.25 (`crc_accumulate`) and
    the decoder's (fastcrc's CRC-16/MCRF4XX)."""
    import numpy as np
    from fastcrc import crc16

    from estimator import fastpath as FP

    rng = np.random.default_rng(7)
    buf = rng.integers(0, 256, 4000).astype(np.uint8)
    for _ in range(2000):
        a = int(rng.integers(0, 3500))
        b = a + int(rng.integers(0, 300))
        extra = int(rng.integers(0, 256))
        crc = FP._crc_x25(buf, a, b, extra)
        assert crc == FP._crc_x25_bitwise(buf, a, b, extra) == crc16.mcrf4xx(bytes(buf[a:b]) + bytes([extra]))
