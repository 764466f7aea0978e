"""The biases' temperature dependence: datasheet coefficient -> consider states, the temperature reading rules,
and a synthetic stream whose gyro bias follows a temperature ramp (GIVEN/WHEN/THEN).

The filter carries the bias temperature coefficients as Schmidt consider states (`estimator.state`), driven
by the IMU temperature of HIL_SENSOR (`estimator.decode.SensorTick.imu_temperature_degc`); without a usable
temperature it falls back to the bias random walk with its temperature part (`estimator.spec`).
"""

import math

import numpy as np
import pytest

import synth
from estimator import ekf as E
from estimator import state as S
from estimator.decode import SensorTick, sensor_tick
from estimator.fusion.gps import GpsParams
from estimator.fusion.mag import MagParams
from estimator.pipeline import Estimator, EstimatorOptions, InitSigma
from estimator.spec import (ACCEL_BIAS_RW_FLOOR, GYRO_BIAS_RW_FLOOR, THERMAL_RATE_K_RTS, FilterModel, filter_model,
                            load_sensor_spec)

G0 = 9.80665
DPS = math.pi / 180.0
K_BMI088 = 0.015 * DPS  # BMI088 gyro offset TCO, (rad/s)/K (emulator/sensors/presets.py)


def _write(tmp_path, text: str) -> str:
    p = tmp_path / "run.toml"
    p.write_text('base = "thesis"\n' + text)
    return str(p)


# ------------------------------------------------------------------ datasheet -> filter
def test_the_datasheet_temperature_coefficients_are_the_consider_priors(tmp_path):
    """GIVEN the default suite (BMI088), an ICM-42688 and an ADIS16470 (no offset TCO in its preset) WHEN mapped
    THEN the consider states' prior 1 sigma is the datasheet's offset TCO, the built-in model is the default
    suite's, and the temperature part of the bias walk is TCO x THERMAL_RATE_K_RTS."""
    ref = filter_model(load_sensor_spec(_write(tmp_path, "")))
    assert ref.gyro_temp_bias_radps_per_k == pytest.approx(K_BMI088, rel=1e-12)
    assert ref.accel_temp_bias_mps2_per_k == pytest.approx(0.2e-3 * G0, rel=1e-12)
    b = FilterModel.builtin()
    assert b.gyro_temp_bias_radps_per_k == pytest.approx(ref.gyro_temp_bias_radps_per_k, rel=1e-12)
    assert b.accel_temp_bias_mps2_per_k == pytest.approx(ref.accel_temp_bias_mps2_per_k, rel=1e-12)
    assert ref.thermal_rw() == pytest.approx((K_BMI088 * THERMAL_RATE_K_RTS, 0.2e-3 * G0 * THERMAL_RATE_K_RTS))
    icm = filter_model(load_sensor_spec(_write(tmp_path, '[[sensors.imu]]\npreset = "icm42688"\n')))
    assert icm.gyro_temp_bias_radps_per_k == pytest.approx(0.005 * DPS, rel=1e-12)
    assert icm.accel_temp_bias_mps2_per_k == pytest.approx(0.15e-3 * G0, rel=1e-12)
    adis = filter_model(load_sensor_spec(_write(tmp_path, '[[sensors.imu]]\npreset = "adis16470"\n')))
    assert adis.gyro_temp_bias_radps_per_k == 0.0 and adis.thermal_rw() == (0.0, 0.0)
    # an override of the coefficient reaches the filter (largest axis): a unit's known value without spread,
    # and with the preset's part-to-part spread kept, the two in quadrature
    over = filter_model(load_sensor_spec(_write(tmp_path, '[[sensors.imu]]\npreset = "bmi088"\n'
                                                          '[sensors.imu.gyro]\ntemperature_bias = [1e-5, -4e-5, 2e-5]\n'
                                                          'temperature_bias_spread = 0.0\n')))
    assert over.gyro_temp_bias_radps_per_k == pytest.approx(4e-5)
    both = filter_model(load_sensor_spec(_write(tmp_path, '[[sensors.imu]]\npreset = "bmi088"\n'
                                                          '[sensors.imu.gyro]\ntemperature_bias = [1e-5, -4e-5, 2e-5]\n')))
    assert both.gyro_temp_bias_radps_per_k == pytest.approx(math.hypot(4e-5, K_BMI088))


def _static_stream(**kw):
    kw = {"imu_hz": 200.0, "rail_s": 4.0, "boost_s": 0.0, "coast_s": 0.0, **kw}
    return synth.generate(synth.SynthConfig(**kw))


def _estimator(s, **opt):
    c = s.cfg
    opt.setdefault("mag", MagParams(noise_uT=c.mag_sigma_uT))
    opt.setdefault("gps", GpsParams(pos_white_m=c.gps_white_m))
    return Estimator(EstimatorOptions(pad=(c.lat_deg, c.lon_deg, c.alt_m), launcher_deg=(80.0, 30.0, 0.0), **opt))


def test_the_filter_starts_with_the_consider_priors_and_splits_the_bias_walk(tmp_path):
    """GIVEN the ICM-42688 specification WHEN the filter starts THEN the consider states' variances are the
    TCO squared, uncorrelated; the bias walks lose their temperature part (kept apart, used only without
    a temperature), never below the model floor."""
    spec = load_sensor_spec(_write(tmp_path, '[[sensors.imu]]\npreset = "icm42688"\n'))
    m = filter_model(spec)
    est = _estimator(_static_stream(), sensor_spec=spec)
    est.feed_many(_static_stream().datagrams)
    f = est.filt
    d = np.diag(f.P)
    np.testing.assert_allclose(d[S.EGT:S.EGT + 3], m.gyro_temp_bias_radps_per_k**2, rtol=1e-12)
    np.testing.assert_allclose(d[S.EAT:S.EAT + 3], m.accel_temp_bias_mps2_per_k**2, rtol=1e-12)
    rw_g, rw_a = m.thermal_rw()
    assert f.qparams[E.Q_GYRO_BIAS_T] == pytest.approx(rw_g**2)
    assert f.qparams[E.Q_ACCEL_BIAS_T] == pytest.approx(rw_a**2)
    assert f.qparams[E.Q_GYRO_BIAS] == pytest.approx(max(m.gyro_bias_rw**2 - rw_g**2, GYRO_BIAS_RW_FLOOR**2))
    assert f.qparams[E.Q_ACCEL_BIAS] == pytest.approx(max(m.accel_bias_rw**2 - rw_a**2, ACCEL_BIAS_RW_FLOOR**2))
    assert f.qparams[E.Q_GYRO_BIAS] + f.qparams[E.Q_GYRO_BIAS_T] >= m.gyro_bias_rw**2 * (1 - 1e-12)
    # the scale-factor priors take the reported temperature (15 degC: 10 K from the coefficients' 25 degC)
    np.testing.assert_allclose(d[S.ESG:S.ESG + 3], math.hypot(m.gyro_scale_sigma, m.gyro_scale_tc_per_k * 10.0) ** 2, rtol=1e-3)
    np.testing.assert_allclose(d[S.ESA:S.ESA + 3], math.hypot(m.accel_scale_sigma, m.accel_scale_tc_per_k * 10.0) ** 2, rtol=1e-2)


# ------------------------------------------------------------------ the reading
def test_the_temperature_reading_rules():
    """GIVEN readings WHEN set THEN T_ref is the first usable one and dT follows the quantized reading; exactly
    0.0 (no sensor) holds everything; NaN, inf, out-of-range and a jump of more than TEMP_JUMP_K are not
    usable (dT held, the walk's temperature part counts again), and the reading after a jump is judged
    against the jump (a single glitch costs two samples, a real step one)."""
    acc = np.zeros(E.ACC_LEN)

    def step(t):
        E.set_temperature(acc, t)
        return acc[E.ACC_TEMP_OK], acc[E.ACC_TEMP_D]

    assert step(20.0) == (0.0, 0.0)  # nothing to compare with yet
    assert step(20.125) == (1.0, 0.0) and acc[E.ACC_TEMP_REF] == 20.125
    assert step(20.0) == (1.0, -0.125)  # the 0.125 K grid of the BMI088
    assert step(0.0) == (1.0, -0.125)  # a sender without a temperature: held
    assert step(19.0 + 1.0 / 132.48) == (1.0, pytest.approx(-1.125 + 1.0 / 132.48))
    for bad in (math.nan, math.inf, 250.0, -150.0):
        E.set_temperature(acc, 19.0)
        ok, d = step(bad)
        assert ok == 0.0 and d == pytest.approx(-1.125), bad
    E.set_temperature(acc, 19.0)
    assert step(30.0)[0] == 0.0  # a glitch ...
    assert step(19.0)[0] == 0.0  # ... and the sample after it
    assert step(19.0) == (1.0, pytest.approx(-1.125))
    # the interval bookkeeping: time without a usable temperature, and the integral of dT
    acc[:] = 0.0
    x = S.initial_nominal()
    hist = np.zeros((E.HIST_LEN, E.HIST_COLS))
    consts = np.zeros(E.C_WIE + 3)
    consts[E.C_R0] = 6.4e6
    consts[E.C_CNE:E.C_CNE + 9] = np.eye(3).ravel()
    g, a = np.zeros(3), np.array([0.0, 0.0, -9.8])
    E.imu_step(x, acc, hist, 0.0, g, a, 0.0, consts)
    for k, t in enumerate((25.0, 25.0, 26.0, math.nan, 26.5)):
        E.set_temperature(acc, t)
        E.imu_step(x, acc, hist, float(k + 1) * 1000.0, g, a, 1e-3, consts)
    assert acc[E.ACC_DT_NOTEMP] == pytest.approx(3e-3)  # the first reading, the NaN and the one after it
    assert acc[E.ACC_SDT] == pytest.approx((0 + 0 + 1 + 1 + 1) * 1e-3)  # dT held through them


def test_the_decoder_keeps_the_imu_temperature_apart_from_the_barometer():
    """GIVEN HIL_SENSOR ticks as the emulator sends them WHEN decoded THEN the temperature of a tick without
    a barometer sample is the IMU's; a tick with one carries the barometer's (not the IMU's); an implausible
    value in a tick without a barometer does not drop the frame (the field is not flagged there)."""
    from pymavlink.dialects.v20 import common as mavlink

    mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=51)
    out = []
    for t_us, temp, bits in ((1000, 17.125, 0x3F), (2000, 4.0, 0x3F | 0x1A00), (3000, math.nan, 0x3F)):
        m = mavlink.MAVLink_hil_sensor_message(t_us, 0, 0, -9.8, 0, 0, 0, 0, 0, 0,
                                               900.0 if bits & 0x200 else 0.0, 0, 0, temp, bits, 0)
        out.append(sensor_tick(mav.decode(bytearray(m.pack(mav)))))
    assert all(isinstance(o, SensorTick) for o in out)
    assert [(o.imu_temperature_degc, o.temperature_degc) for o in out[:2]] == [(17.125, None), (None, 4.0)]
    assert len(out) == 3 and math.isnan(out[2].imu_temperature_degc) and out[2].accel_mps2 is not None


# ------------------------------------------------------------------ the filter on a temperature ramp
def _ramp_run(reported: bool, feed_many: bool = True):
    """100 s at rest on the rail, no magnetometer (the heading is then unobservable and integrates the
    vertical gyro bias), the IMU cooling by 8 K (0.125 K steps) with the BMI088's gyro TCO on every axis
    (as the emulator applies it: the datasheet figure, the filter's 1 sigma)."""
    s = _static_stream(rail_s=100.0, gyro_sigma_radps=2e-4, gyro_temp_coeff=(K_BMI088,) * 3,
                       imu_temp_rate_k_per_s=-0.08, imu_temp_res_degc=0.125, imu_temp_reported=reported,
                       baro_temp_degc=5.0)
    # the rest data measure the bias to 1e-5 rad/s here; the g-sensitivity prior is made small so the
    # heading's uncertainty is the temperature's
    est = _estimator(s, use_mag=False, init=InitSigma(gyro_bias_radps=5e-5, gyro_gsens=1e-6))
    if feed_many:
        est.feed_many(s.datagrams)
    else:
        for d in s.datagrams:
            est.feed(d)
    tab = est.summary.table()
    return est, tab, est.finish()


@pytest.fixture(scope="module")
def ramp():
    return {rep: _ramp_run(rep) for rep in (True, False)}


def test_a_temperature_ramp_keeps_the_heading_inside_its_sigma_with_the_reading(ramp):
    """GIVEN the cooling IMU WHEN the filter reads its temperature THEN the heading error, which grows to
    several degrees, stays inside 1.5 sigma at every truth sample (the consider states carry k_T dT: the
    true coefficient is 1 sigma), and the consider states are unchanged by the 1000 rail updates."""
    est, tab, res = ramp[True]
    head, sig = np.degrees(tab[:, 10]), np.degrees(tab[:, 20])
    assert abs(head[-1]) > 3.0  # the ramp did move the heading
    assert np.all(np.abs(head) < 1.5 * sig)
    f = est.filt
    assert f.acc[E.ACC_TEMP_HAVE_REF] == 1.0 and f.acc[E.ACC_TEMP_D] == pytest.approx(-8.0, abs=0.2)
    c = S.CONSIDER_START
    np.testing.assert_array_equal(np.diag(f.P)[c:c + 3], np.full(3, K_BMI088**2))
    it = res["imu_temperature"]  # the summary says what the bias model ran on
    assert it["used"] and it["usable"] and it["change_k"] == pytest.approx(-8.0, abs=0.2)
    assert it["reference_degc"] == pytest.approx(15.0 - 0.08 * 2.0, abs=0.2)  # the filter starts after 2 s of rest


def test_without_the_reading_the_same_ramp_is_outside_three_sigma(ramp):
    """GIVEN the same stream with the temperature field 0 (no sensor) WHEN filtered THEN the filter falls back
    to the random walk, whose variance grows linearly instead of with dT^2: the heading ends outside 3 sigma
    (the case the consider states fix)."""
    _est, tab, res = ramp[False]
    assert res["imu_temperature"] == {"used": False, "reference_degc": None, "change_k": None, "usable": False}
    head, sig = np.degrees(tab[:, 10]), np.degrees(tab[:, 20])
    assert abs(head[-1]) > 3.0 * sig[-1]
    assert np.mean(np.abs(head) > 3 * sig) > 0.2
    est_t, tab_t, _ = ramp[True]
    assert abs(head[-1] - np.degrees(tab_t[-1, 10])) < 0.2 * abs(head[-1])  # same error, other sigma


def test_the_ramp_gives_the_same_filter_on_both_paths(ramp):
    """GIVEN the ramp stream WHEN fed datagram by datagram THEN state and covariance equal the batched path's
    bit for bit (the temperature is read in both, `fastpath.advance` and `Estimator._sensor`)."""
    e1, _t1, s1 = _ramp_run(True, feed_many=False)
    e2 = ramp[True][0]
    assert np.array_equal(e1.filt.x, e2.filt.x) and np.array_equal(e1.filt.P, e2.filt.P)
    assert np.array_equal(e1.filt.acc, e2.filt.acc)
