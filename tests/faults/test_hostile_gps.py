"""Hostile GPS on a real emulator stream: a 1 km jump and a slow spoofing ramp."""

from __future__ import annotations

import numpy as np
import pytest

import harness

JUMP_T_S = 12.0  # stream time of the falsified fix (8 s after ignition)
SPOOF_START_S = 7.0
SPOOF_RATE_MPS = 1.0  # the reported position drifts east at 1 m/s (velocity untouched): a slow ramp


def _first_fix_after(datagrams, t_s):
    import faultproxy as fp

    times = sorted({t for d in datagrams for _m, t, _e in fp.gps_keys(d)})
    return next(t for t in times if t * 1e-6 >= t_s) * 1e-6


def test_one_kilometre_jump_is_rejected_by_the_gate(captured, clean_run):
    datagrams, _ = captured
    _e0, s0 = clean_run
    t_jump = _first_fix_after(datagrams, JUMP_T_S)
    bad, touched = harness.rewrite_gps(datagrams, lambda t: (1000.0, 0.0, 0.0, 0.0) if abs(t - t_jump) < 1e-7 else None)
    assert touched == 2  # HIL_GPS and GPS_INPUT of that fix
    rec = harness.innovation_recorder()
    est, s = harness.feed(bad, sinks=[rec])
    at_jump = [r for r in rec.records if r.sensor == "gps_pos" and abs(r.t_us * 1e-6 - t_jump) < 1e-7]
    assert len(at_jump) == 1 and not at_jump[0].fused and at_jump[0].test_ratio > 100
    assert s["sensors"]["gps_pos"]["rejected"] == s0["sensors"]["gps_pos"]["rejected"] + 1
    # the estimate never follows it
    t, err, _sig = harness.error_series(est)
    assert err.max() <= max(5.0, 1.2 * harness.error_series(_e0)[1].max())
    assert s["runs"] == 1
    assert _first_flag(s) is None  # one rejected outlier is not an integrity alarm


def test_persistent_one_kilometre_jump_stays_rejected(captured, clean_run):
    """A spoofer that moves the reported position by 1 km and keeps it there: rejected for good."""
    datagrams, _ = captured
    t_jump = _first_fix_after(datagrams, JUMP_T_S)
    bad, touched = harness.rewrite_gps(datagrams, lambda t: (1000.0, 0.0, 0.0, 0.0) if t >= t_jump - 1e-7 else None)
    assert touched > 60
    est, s = harness.feed(bad)
    t, err, _sig = harness.error_series(est)
    assert err.max() <= 10.0, (err.max(), s["sensors"]["gps_pos"])
    assert s["sensors"]["gps_pos"]["rejected"] >= touched // 2 - 2
    # and the integrity monitor says so within the window (2 s of fixes) of the jump
    assert t_jump <= _first_flag(s) <= t_jump + 3.0, s["gps_integrity"]


def _first_flag(summary: dict) -> float | None:
    """Stream time (s) at which the estimator's GPS integrity monitor first raised its flag, or None."""
    return summary["gps_integrity"]["first_flag_s"]


def _spoof(t_s):
    if t_s < SPOOF_START_S:
        return None
    return 0.0, SPOOF_RATE_MPS * (t_s - SPOOF_START_S), 0.0, 0.0


def test_slow_spoofing_ramp_is_flagged_before_50_m(captured, clean_run):
    datagrams, _ = captured
    _e0, s0 = clean_run
    assert _first_flag(s0) is None, ("false alarm on the clean stream", s0["gps_integrity"])
    bad, touched = harness.rewrite_gps(datagrams, _spoof)
    assert touched > 100
    est, s = harness.feed(bad)
    t, err, _sig = harness.error_series(est)
    over = np.nonzero(err > 50.0)[0]
    t_50 = t[over[0]] if len(over) else t[-1]
    t_flag = _first_flag(s)
    assert t_flag is not None, ("no integrity flag", s["gps_integrity"])
    assert SPOOF_START_S <= t_flag < t_50, (t_flag, t_50, s["gps_integrity"])
    assert s["gps_integrity"]["first_reason"] == "gps_error"  # absorbed by the GPS-error state, caught there


@pytest.mark.slow
def test_slow_spoofing_ramp_whole_flight_flagged_before_50_m(captured_flight):
    """The whole default flight; the ramp starts 10 s after ignition and runs to impact (> 100 m)."""
    datagrams, _ = captured_flight
    start = 20.0

    def ramp(t_s):
        return None if t_s < start else (0.0, SPOOF_RATE_MPS * (t_s - start), 0.0, 0.0)

    est, s = harness.feed(harness.rewrite_gps(datagrams, ramp)[0])
    t, err, _sig = harness.error_series(est)
    over = np.nonzero(err > 50.0)[0]
    t_50 = t[over[0]] if len(over) else t[-1]
    t_flag = _first_flag(s)
    assert t_flag is not None, f"no flag; max error {err.max():.1f} m"
    assert start <= t_flag < t_50
