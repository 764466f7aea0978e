"""Loss, duplicates, reordering, bursts and gaps on a real emulator stream, into the estimator.

The stream is captured once per session from a real `rockethil emulate` process over UDP (the default
flight with 4 s on the rail, 20 s in all); the faults are applied by the proxy's own model (`FaultModel`, the
code the UDP proxy runs) in stream time, and the result is fed to the in-process estimator -- the
same `Estimator.feed` the UDP listener calls. The counts the estimator reports are checked against
what the fault model did (`harness.reference_counts`), not against hard-coded numbers. End-to-end
variants through real processes and the UDP proxy are in test_processes.py.
"""

from __future__ import annotations

import numpy as np
import pytest

import faultproxy as fp
import harness

RMS_LIMIT_M = 5.0


def _summary_numbers(s: dict) -> dict:
    return {k: v for k, v in s.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}


def test_clean_stream_baseline(captured, clean_run):
    _est, s = clean_run
    assert s["runs"] == 1
    assert s["position_rms_m"] <= RMS_LIMIT_M
    link = s["link"]
    assert link["sensor_lost"] == link["sensor_duplicates"] == link["sensor_late"] == 0
    assert link["datagrams"] == len(captured[0])


def test_loss_duplicates_reordering_stay_converged_and_are_counted(captured, clean_run):
    datagrams, _emu = captured
    spec = fp.FaultSpec(drop=0.20, duplicate=0.02, reorder=0.05, reorder_window_s=0.020)
    out, model = fp.apply_offline(datagrams, spec, seed=20)
    est, s = harness.feed(out)
    ref = harness.reference_counts(harness.arrivals(datagrams), harness.arrivals(out))
    link = s["link"]
    # converged: 3D position RMS against SIM_STATE truth, over the whole stream and in flight
    assert s["runs"] == 1
    assert s["position_rms_m"] <= RMS_LIMIT_M, s["position_rms_m"]
    assert s["flight_position_rms_m"] <= RMS_LIMIT_M
    # the proxy's own accounting agrees with what arrived (instance-0 IMU samples, one per datagram)
    assert ref["never_delivered"] == sum(1 for i, _t in model.lost_sensor if i == 0)
    assert ref["copies_ontime"] + ref["copies_late"] == model.counts["duplicated"]
    # every arriving HIL_SENSOR tick reached the stream tracker ...
    assert link["sensor_received"] == ref["arrived"]
    # ... duplicates are counted as such (a duplicated *late* sample may count as late instead) ...
    assert ref["copies_ontime"] <= link["sensor_duplicates"] <= ref["copies_ontime"] + ref["copies_late"]
    # ... exactly the usable samples were used (so nothing was fused twice or out of order) ...
    used = link["sensor_received"] - link["sensor_duplicates"] - link["sensor_late"]
    assert used == ref["used"]
    # ... and the loss it reports is the real loss: never delivered, plus delivered too late to use
    assert abs(link["sensor_lost"] - (ref["never_delivered"] + ref["late_unique"])) <= 2, (link, ref)
    # GPS fixes: each fix time handled at most once
    gps_times = {t for d in out for _m, t, _e in fp.gps_keys(d)}
    g = s["sensors"]["gps_pos"]
    assert g["fused"] + g["rejected"] + g["skipped"] <= len(gps_times)
    assert g["fused"] > 0.5 * len(gps_times)


def test_duplicating_every_datagram_changes_nothing(captured, clean_run):
    """Never fuse a sample twice: the same stream with every datagram sent twice gives the same filter."""
    datagrams, _ = captured
    _e0, s0 = clean_run
    doubled = [d for d in datagrams for _ in range(2)]
    _e1, s1 = harness.feed(doubled)
    assert s1["sensors"] == s0["sensors"]  # fused / rejected / skipped per sensor: identical
    assert s1["position_rms_m"] == pytest.approx(s0["position_rms_m"], rel=1e-12, abs=1e-12)
    assert s1["link"]["sensor_duplicates"] == s0["link"]["sensor_received"]
    assert s1["link"]["sensor_lost"] == 0


def test_loss_bursts_stay_converged(captured):
    datagrams, _ = captured
    spec = fp.FaultSpec(burst=0.002, burst_len=(20, 200))
    out, model = fp.apply_offline(datagrams, spec, seed=3)
    assert model.counts["bursts"] >= 20
    est, s = harness.feed(out)
    ref = harness.reference_counts(harness.arrivals(datagrams), harness.arrivals(out))
    assert s["runs"] == 1
    assert s["position_rms_m"] <= RMS_LIMIT_M
    assert abs(s["link"]["sensor_lost"] - ref["never_delivered"]) <= 200  # a burst at either end is invisible


GAP = (10.0, 2.0)  # stream time: 6 s after ignition, in the boost


def test_two_second_gap_coasts_reports_and_reconverges(captured, clean_run):
    datagrams, _ = captured
    out, model = fp.apply_offline(datagrams, fp.FaultSpec(gaps=(GAP,)), seed=1)
    assert model.counts["dropped_gap"] == 2000
    est, s = harness.feed(out)
    t, err, sig = harness.error_series(est)
    t_back = GAP[0] + GAP[1]
    assert s["runs"] == 1, "a gap is not a restart"
    # reports the gap: the samples lost, and a gap entry of about 2 s
    assert 1990 <= s["link"]["sensor_lost"] <= 2010
    gaps = s["gaps"]
    assert gaps["count"] == 1, gaps
    g = gaps["list"][0]
    assert g["action"] == "coasted"
    assert 1.99 <= g["duration_s"] <= 2.01 and abs(g["start_s"] - GAP[0]) < 0.01, g
    # coasts: the first estimate after the gap is near the truth and within its own 3 sigma
    k = int(np.searchsorted(t, t_back))
    assert err[k] <= 50.0 and err[k] <= 3.0 * sig[k], (t[k], err[k], sig[k])
    # reconverges within 5 s of the stream returning, and stays converged
    after = t >= t_back + 5.0
    assert after.sum() > 50
    assert err[after].max() <= RMS_LIMIT_M, err[after].max()


@pytest.mark.slow
def test_whole_default_flight_loss_duplicates_reordering(captured_flight):
    """The whole default flight (133 s) with 20 % loss, 2 % duplicates, reordering within 20 ms."""
    datagrams, _ = captured_flight
    out, model = fp.apply_offline(datagrams, fp.FaultSpec(drop=0.20, duplicate=0.02, reorder=0.05,
                                                          reorder_window_s=0.020), seed=21)
    est, s = harness.feed(out)
    ref = harness.reference_counts(harness.arrivals(datagrams), harness.arrivals(out))
    assert s["runs"] == 1
    assert s["position_rms_m"] <= RMS_LIMIT_M, s["position_rms_m"]
    assert abs(s["link"]["sensor_lost"] - (ref["never_delivered"] + ref["late_unique"])) <= 2


@pytest.mark.slow
def test_whole_default_flight_gap_at_40s(captured_flight):
    datagrams, _ = captured_flight
    out, _model = fp.apply_offline(datagrams, fp.FaultSpec(gaps=((40.0, 2.0),)), seed=1)
    est, s = harness.feed(out)
    t, err, _sig = harness.error_series(est)
    assert s["runs"] == 1
    assert s["gaps"]["count"] == 1 and s["gaps"]["list"][0]["action"] == "coasted"
    assert err[t >= 47.0].max() <= RMS_LIMIT_M
