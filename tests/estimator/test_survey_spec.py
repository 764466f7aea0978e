"""The survey as a measurement, the datasheet-to-filter mapping, the GPS lever arm, the consistency report."""

import math
from pathlib import Path

import numpy as np
import pytest

from estimator import ekf as E
from estimator import state as S
from estimator import tlog
from estimator.decode import GpsFix
from estimator.earth import LocalFrame
from estimator.fusion.gps import GpsFusion
from estimator.pipeline import Estimator, EstimatorOptions
from estimator.spec import ACCEL_MODEL_ND, GYRO_MODEL_ND, MAG_MODEL_UT, FilterModel, filter_model, load_sensor_spec

ROOT = Path(__file__).resolve().parents[2]
TLOG = ROOT / "tests" / "data" / "thesis_first25s.tlog.gz"
PAD = (38.60, 33.60, 930.0)
LAUNCHER = (87.0, 0.0, 0.0)
G0 = 9.80665


def _write(tmp_path, text: str) -> str:
    p = tmp_path / "run.toml"
    p.write_text('base = "thesis"\n' + text)
    return str(p)


# ------------------------------------------------------------------ datasheet -> filter
def test_the_filter_model_comes_from_the_presets_and_changes_with_them(tmp_path):
    """GIVEN the default suite and a hobby suite (ICM-42688 16 g, LIS3MDL, BMP388, MATLAB 1 Hz GNSS)
    WHEN mapped THEN each figure is the datasheet's (plus the documented model term), and the estimator
    built with the hobby specification runs on those numbers, not on the default's."""
    ref = filter_model(load_sensor_spec(_write(tmp_path, "")))
    assert ref.imu_preset == "bmi088" and ref.accel_range_mps2 == pytest.approx(0.995 * 24 * G0)
    assert ref.gyro_nd_radps_rthz == pytest.approx(math.hypot(0.014 * math.pi / 180, GYRO_MODEL_ND))
    assert ref.gps_tau_s == pytest.approx(100.0) and ref.gps_sigma_h_m == pytest.approx(1.27)
    hobby = load_sensor_spec(_write(tmp_path, """
[[sensors.imu]]
preset = "icm42688"
position_m = [0.9, 0.02, 0.0]
[[sensors.mag]]
preset = "lis3mdl"
rate_hz = 40.0
[[sensors.baro]]
preset = "bmp388"
[[sensors.gps]]
preset = "matlab-gpssensor"
rate_hz = 1.0
"""))
    m = filter_model(hobby)
    assert m.imu_preset == "icm42688" and m.accel_range_mps2 == pytest.approx(0.995 * 16 * G0)
    assert m.accel_nd_mps2_rthz == pytest.approx(math.hypot(70e-6 * G0, ACCEL_MODEL_ND))
    res_uT = 1e-4 / 6842.0 * 1e6
    assert m.mag_noise_uT == pytest.approx(math.sqrt(0.32**2 + res_uT**2 / 12 + MAG_MODEL_UT**2))
    assert m.mag_rate_hz == 40.0 and m.gps_rate_hz == 1.0
    # MATLAB's DecayFactor 0.999 at 1 Hz is a correlation time of -1 / ln(0.999) = 999.5 s
    assert m.gps_tau_s == pytest.approx(-1.0 / math.log(0.999))
    assert m.gps_sigma_h_m == 1.6 and m.gps_sigma_v_m == 3.0
    assert m.accel_misalign == pytest.approx(0.01)  # ICM-42688 cross-axis 1 %
    assert m.imu_position_m == (0.9, 0.02, 0.0)
    est = Estimator(EstimatorOptions(pad=PAD, sensor_spec=hobby, sensor_spec_source="test"))
    assert est.opt.accel_range_mps2 == pytest.approx(m.accel_range_mps2)
    assert est.opt.mag.noise_uT == pytest.approx(m.mag_noise_uT) and est.opt.mag_rate_hz == 40.0
    assert est.opt.noise.gps_gm_tau_s == pytest.approx(m.gps_tau_s)
    assert est.opt.noise.accel_nd_mps2_rthz != Estimator(EstimatorOptions()).opt.noise.accel_nd_mps2_rthz
    told = est.told()["sensor_model"]
    assert told["source"] == "test" and told["imu_preset"] == "icm42688"
    # without a specification: the built-in model, and the summary says so
    assert Estimator(EstimatorOptions()).told()["sensor_model"]["source"] == "built-in defaults"
    assert FilterModel.builtin().accel_range_mps2 == pytest.approx(0.995 * 24 * G0)


def test_a_bad_sensor_table_is_a_one_line_config_error(tmp_path):
    from rockethil.errors import ConfigError

    with pytest.raises(ConfigError, match="preset"):
        load_sensor_spec(_write(tmp_path, '[[sensors.imu]]\npreset = "nope"\n'))


# ------------------------------------------------------------------ launcher survey covariance
@pytest.mark.parametrize("az_deg", [0.0, 90.0])
def test_launcher_sigmas_map_to_the_attitude_covariance_by_the_euler_jacobian(az_deg):
    """GIVEN a horizontal launcher (elevation 0) at azimuth 0 or 90 deg and sigmas (el, az, roll) = (1, 2, 3)
    deg WHEN mapped THEN (hand-computed): at azimuth 0 the roll error is about north, the elevation error
    about east, the azimuth error about down; at azimuth 90 roll is about east and elevation about -north."""
    est = Estimator(EstimatorOptions(pad=PAD, launcher_deg=(1e-9, az_deg, 0.0), launcher_sigma_deg=(1.0, 2.0, 3.0)))
    el, az, roll = (math.radians(v) ** 2 for v in (1.0, 2.0, 3.0))
    from estimator.align import euler_to_quat

    P = est._launcher_cov(euler_to_quat(0.0, 1e-9, math.radians(az_deg)))
    want = np.diag([roll, el, az]) if az_deg == 0.0 else np.diag([el, roll, az])
    np.testing.assert_allclose(P, want, atol=1e-12)


# ------------------------------------------------------------------ GPS antenna lever arm
def test_gps_lever_arm_prediction_matches_a_hand_computed_case():
    """GIVEN the vehicle heading east (yaw 90 deg), yawing at 0.5 rad/s, the antenna 1 m ahead of the IMU
    WHEN a fix exactly at the antenna's position and velocity arrives THEN its innovations are zero: the
    antenna is 1 m east of the IMU and moves at omega x r = 0.5 m/s to body +y, which is south (hand
    computation: C r = (0, 1, 0) m, C (omega x r) = (-0.5, 0, 0) m/s); the same fix without the lever
    is 1 m and 0.5 m/s off."""
    frame = LocalFrame(*PAD)
    from estimator.align import euler_to_quat

    x = S.initial_nominal()
    x[S.NOMINAL["q"].idx] = euler_to_quat(0.0, 0.0, math.pi / 2)
    x[S.NOMINAL["vel"].idx] = [3.0, 0.0, 0.0]
    P = np.eye(S.NE) * 1e-2
    qp = np.zeros(E.Q_LEN)
    qp[E.Q_GPS_SIG_H] = qp[E.Q_GPS_SIG_V] = 1.0
    qp[E.Q_GPS_TAU] = 100.0
    f = E.Ekf(frame.consts(), qp, x, P)
    f.imu(1_000_000, np.zeros(3), np.zeros(3), 0.0)
    p_ant = np.array([0.0, 1.0, 0.0])
    v_ant = np.array([3.0 - 0.5, 0.0, 0.0])
    lat, lon, alt = frame.n0_to_geodetic(p_ant)
    fix = GpsFix(t_us=1_000_000, lat_deg=lat, lon_deg=lon, alt_m=alt, fix_type=3, eph_m=1.0, epv_m=1.0,
                 v_ned_mps=tuple(frame.c_ned_n0(lat, lon) @ v_ant), sacc_mps=0.1, source="GPS_INPUT")
    lever = np.array([1.0, 0.0, 0.0])
    omega = np.array([0.0, 0.0, 0.5])
    out = GpsFusion(frame).fuse(f, fix, 1_000_000, lever, omega)
    np.testing.assert_allclose(out[0].innovation, 0.0, atol=1e-6)
    np.testing.assert_allclose(out[1].innovation, 0.0, atol=1e-6)
    f2 = E.Ekf(frame.consts(), qp, x, P)
    f2.imu(1_000_000, np.zeros(3), np.zeros(3), 0.0)
    out2 = GpsFusion(frame).fuse(f2, fix, 1_000_000)
    np.testing.assert_allclose(out2[0].innovation, p_ant, atol=1e-6)
    np.testing.assert_allclose(out2[1].innovation, [-0.5, 0.0, 0.0], atol=1e-6)


def test_truth_at_the_imu_is_the_rigid_body_point_hand_computed():
    """GIVEN a truth at the centre of mass (2.0 m aft of the nose), nose up (pitch 90 deg), pitching at
    0.2 rad/s WHEN moved to an IMU 1.2 m aft of the nose THEN it is 0.8 m higher and moves at
    omega x r = (0, 0.2, 0) x (0.8, 0, 0) = (0, 0, -0.16) m/s in body axes, i.e. 0.16 m/s south
    (body z is north when the nose points up: a pitch-up rate tips the nose to body -z)."""
    from emulator.link.emulator import truth_at_point

    # a Truth-like record (dataclasses.replace needs a dataclass: use sim's)
    from sim.truth import Truth

    fields = {f: None for f in Truth.__dataclass_fields__}
    c = math.cos(math.pi / 4)
    fields.update(t_us=0, phase=0, lat_rad=math.radians(38.6), lon_rad=math.radians(33.6), alt_m=930.0,
                  r_ecef_m=np.zeros(3), ned_m=np.zeros(3), v_ned_mps=np.zeros(3),
                  q_body_to_ned=np.array([c, 0.0, c, 0.0]), omega_body_radps=np.array([0.0, 0.2, 0.0]),
                  cg_from_nose_m=2.0, cg_rate_mps=0.0)
    tr = Truth(**fields)
    out = truth_at_point(tr, (1.2, 0.0, 0.0))
    assert out.alt_m == pytest.approx(930.8, abs=1e-9)
    np.testing.assert_allclose(out.v_ned_mps, [-0.16, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(out.ned_m, [0.0, 0.0, -0.8], atol=1e-12)
    assert out.lat_rad == pytest.approx(tr.lat_rad, abs=1e-12)
    assert truth_at_point(tr, None) is tr


# ------------------------------------------------------------------ survey as a measurement
def _replay(**kw):
    est = Estimator(EstimatorOptions(launcher_deg=LAUNCHER, **kw))
    est.feed_many(list(tlog.datagrams(str(TLOG))))
    return est, est.finish()


def _north(pad, metres):
    return (pad[0] + math.degrees(metres / 6_363_000.0), pad[1], pad[2])


def test_a_2m_pad_survey_error_with_a_2m_sigma_is_consistent():
    """GIVEN the committed recording with the pad surveyed 2 m north of the truth WHEN told its sigma is
    2 m THEN the position error stays within the survey error plus the GPS's (2 m + 3 x 1.27 m) and inside
    3 sigma on every sample (the survey is one measurement, fused once); told 5 cm (the pad trusted as
    exact) the same error is far outside its 3 sigma. The summary says what the filter was told."""
    est, s = _replay(pad=_north(PAD, 2.0), pad_sigma_ned_m=(2.0, 2.0, 2.0))
    tab = est.summary.table()
    err_n, sig_n = np.abs(tab[:, 2]), tab[:, 12]
    assert np.max(err_n) <= 2.0 + 3 * 1.27
    assert np.mean(err_n > 3 * sig_n) < 0.01
    assert s["consistency"]["position_outside_3sigma"][0] < 0.01
    assert s["survey"]["pad_sigma_ned_m"] == [2.0, 2.0, 2.0] and s["survey"]["pad_sigma_given"]
    est2, s2 = _replay(pad=_north(PAD, 2.0), pad_sigma_ned_m=(0.05, 0.05, 0.05))
    tab2 = est2.summary.table()
    assert np.mean(np.abs(tab2[:, 2]) > 3 * tab2[:, 12]) > 0.5
    assert s2["nees_mean"] > 5 * s["nees_mean"]


def test_the_summary_reports_consistency():
    """GIVEN the committed recording replayed WHEN summarised THEN it carries the NEES band test, the share
    of samples outside +-3 sigma per axis and the NIS per sensor with its band, and on this flight they
    say consistent."""
    _est, s = _replay(pad=PAD)
    c = s["consistency"]
    lo, hi = c["nees_band_95"]
    assert lo == pytest.approx(2.7004, abs=1e-3) and hi == pytest.approx(19.0228, abs=1e-3)  # chi2(9)
    assert c["nees_in_band"] is (lo <= s["nees_mean"] <= hi)
    for k in ("position", "velocity", "attitude"):
        assert len(c[f"{k}_outside_3sigma"]) == 3 and max(c[f"{k}_outside_3sigma"]) < 0.05
    assert set(c["nis"]) >= {"gps_pos", "gps_vel", "mag", "baro"}
    g = c["nis"]["gps_pos"]
    assert g["dof"] == 3 and g["band_95"][0] < 3.0 < g["band_95"][1]


# ------------------------------------------------------------------ command line
def test_estimate_options_parse_and_refuse_bad_values(tmp_path, capsys):
    """GIVEN --pad-sigma / --launcher-sigma / --config values WHEN parsed THEN good ones come through, a
    non-positive sigma or a missing file is a one-line UserError naming the option, and no --config says
    on stderr that the built-in model is used."""
    from estimator.cli import _parse_sigmas, _sensor_spec
    from rockethil.errors import UserError

    assert _parse_sigmas("--pad-sigma", "1,2,3", "N,E,D (m)") == (1.0, 2.0, 3.0)
    assert _parse_sigmas("--pad-sigma", None, "N,E,D (m)") is None
    for bad in ("1,-1,1", "1,2", "a,b,c", "0,1,1", "nan,1,1"):
        with pytest.raises(UserError, match="--launcher-sigma"):
            _parse_sigmas("--launcher-sigma", bad, "EL,AZ,ROLL (deg)")
    with pytest.raises(UserError, match="--config .*no such file"):
        _sensor_spec(str(tmp_path / "missing.toml"), quiet=True)
    assert _sensor_spec(None, quiet=False) == (None, None)
    from types import SimpleNamespace

    from estimator.cli import _note_builtin_model

    _note_builtin_model(SimpleNamespace(config=None, quiet=False))
    assert "built-in sensor model" in capsys.readouterr().err
    _note_builtin_model(SimpleNamespace(config="run.toml", quiet=False))
    assert capsys.readouterr().err == ""
    spec, source = _sensor_spec(_write(tmp_path, '[[sensors.imu]]\npreset = "adis16470"\n'), quiet=True)
    assert spec.imu[0].preset == "adis16470" and source.startswith("configuration ")
