"""Filter scenarios on synthetic flights (GIVEN a synthetic stream WHEN the estimator runs THEN ...).

The synthetic flight (tests/estimator/synth.py) is integrated independently of the estimator, on a
rotating WGS-84 Earth with J2, and encoded with real pymavlink messages.
"""

import functools

import numpy as np
import pytest

import synth
from estimator import state as S
from estimator.fusion.gps import GpsParams
from estimator.fusion.mag import MagParams
from estimator.pipeline import Estimator, EstimatorOptions


@functools.lru_cache(maxsize=None)
def flight(**kw):
    kw.setdefault("imu_hz", 250.0)
    return synth.generate(synth.SynthConfig(**kw))


def run(s, pad=True, **opt):
    c = s.cfg
    # the synthetic stream's magnetometer and receiver (tests/estimator/synth.py) are not the default suite's:
    # tell the filter their white noise, as a sensor specification would
    opt.setdefault("mag", MagParams(noise_uT=c.mag_sigma_uT))
    opt.setdefault("gps", GpsParams(pos_white_m=c.gps_white_m))
    est = Estimator(EstimatorOptions(pad=(c.lat_deg, c.lon_deg, c.alt_m) if pad else None, **opt))
    for d in s.datagrams:
        est.feed(d)
    tab = est.summary.table()
    return est, tab, est.finish()


def flight_time(s, tab):
    return tab[:, 0] - (s.t_liftoff_s + 1.0)  # synth streams start at t = 1 s


def test_static_alignment_on_the_rail():
    """GIVEN 10 s on an 80-degree rail WHEN aligned THEN the tilt error is what the (unobservable at rest)
    horizontal accelerometer bias implies (|b_a,horizontal| / g ~ 0.29 deg here), inside the filter's 3 sigma,
    and lift-off is detected at ignition."""
    s = flight()
    est, tab, res = run(s)
    t = flight_time(s, tab)
    rail = (t < -0.1) & (t > -2.0)
    tilt = np.degrees(np.linalg.norm(tab[rail, 8:10], axis=1))
    assert rail.sum() > 40  # truth compared at 25 Hz
    assert tilt.max() < 0.45
    sig_tilt = np.degrees(np.linalg.norm(tab[rail, 19:21], axis=1))
    assert np.all(tilt < 3 * sig_tilt)
    assert res["initialised_s"] == pytest.approx(3.0, abs=0.01)
    assert res["liftoff_s"] == pytest.approx(s.t_liftoff_s + 1.0 + 0.1, abs=0.05)  # thrust ramps over 0.25 s


def test_biases_converge_within_three_sigma():
    """GIVEN constant gyro/accel biases and a spinning flight WHEN the flight ends THEN each observable bias
    estimate is within 3 sigma of the truth and its sigma is well below the initial one."""
    s = flight()
    est, _, _ = run(s)
    x, P = est.filt.x, est.filt.P
    for blk, truth, sig0 in (("gyro_bias", s.cfg.gyro_bias_radps, 2e-3), ("accel_bias", s.cfg.accel_bias_mps2, 0.1)):
        sl = S.ERROR[blk].idx
        sig = np.sqrt(np.diag(P)[sl])
        err = np.asarray(truth) - x[S.NOMINAL[blk].idx]
        assert np.all(np.abs(err) < 3 * sig), (blk, err, sig)
        assert np.all(sig < 0.5 * sig0), (blk, sig)
    assert x[S.XBB] == pytest.approx(-s.cfg.baro_offset_m, abs=1.0)


def test_accuracy_and_consistency_on_the_nominal_synthetic_flight():
    s = flight()
    _, tab, res = run(s)
    assert res["position_rms_m"] < 0.5
    assert res["velocity_rms_mps"] < 0.1
    assert res["tilt_rms_deg"] < 0.5
    assert res["flight_heading_rms_deg"] < 2.0
    assert 2.0 < res["nees_mean"] < 20.0
    assert res["sensors"]["gps_pos"]["rejected"] == 0


def test_accel_cross_axis_misalignment_keeps_the_tilt_honest():
    """GIVEN an accelerometer whose x axis leaks 0.8 % into y and z (the thrust axis: indistinguishable from a
    0.46 deg tilt while thrusting) WHEN the filter flies THEN the tilt error stays inside 3 sigma of the
    misalignment-aware covariance and the mean NEES stays near its expectation."""
    s = flight(accel_misalign=(0.0, 0.0, 0.008, 0.0, -0.008, 0.0))
    _, tab, res = run(s)
    fl = tab[:, 1] > 0.5
    tilt = np.linalg.norm(tab[fl, 8:10], axis=1)
    sig = np.linalg.norm(tab[fl, 18:20], axis=1)
    assert np.mean(tilt < 3 * sig) > 0.95
    assert 2.0 < res["nees_mean"] < 20.0


def test_without_pad_the_gps_bias_is_honestly_unobservable():
    """GIVEN no surveyed pad WHEN the filter runs THEN the position error is the GPS Gauss-Markov error
    (metres) and the filter's position sigma says so (no overconfidence)."""
    s = flight()
    _, tab, res = run(s, pad=False)
    assert res["position_rms_m"] > 0.3
    ep = tab[:, 2:5]
    sig = tab[:, 12:15]
    assert np.mean(np.abs(ep) < 3 * sig) > 0.95


def test_gate_rejects_an_injected_gps_jump():
    """GIVEN one fix 30 m off in flight WHEN it arrives THEN the chi-square gate rejects it (counted) and the
    position error stays below 0.5 m."""
    s = flight(gps_jump=(5.0, 30.0))
    _, tab, res = run(s)
    assert res["sensors"]["gps_pos"]["rejected"] == 1
    assert res["position_max_m"] < 0.5


def test_outage_and_recovery():
    """GIVEN a 10 s GPS outage in the coast WHEN GPS returns THEN the error at the outage end is below 50 m and
    within 3 m 5 s later; the sigma grew during the outage."""
    s = flight(gps_outage=(4.0, 14.0), coast_s=20)
    _, tab, res = run(s)
    t = flight_time(s, tab)
    e = np.linalg.norm(tab[:, 2:5], axis=1)
    i_end = np.argmin(np.abs(t - 14.0))
    i_rec = np.argmin(np.abs(t - 19.0))
    i_before = np.argmin(np.abs(t - 3.9))
    assert e[i_end] < 50.0
    assert e[i_rec] < 3.0
    assert tab[i_end, 12] > 3 * tab[i_before, 12]


def test_clipped_gps_velocity_is_not_fused():
    """GIVEN HIL_GPS only (no GPS_INPUT) and velocities beyond the int16 range WHEN fused THEN clipped
    velocities are skipped, not fused."""
    s = flight(thrust_mps2=90.0, boost_s=5.0, coast_s=5.0, gps_input=False)
    est, _, res = run(s)
    assert res["sensors"]["gps_vel"]["skipped"] > 5
    assert res["velocity_rms_mps"] < 0.5
