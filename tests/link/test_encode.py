"""Encoders: SI -> MAVLink units, bit masks, saturation visibility (decoded back with pymavlink)."""

import math

import numpy as np
import pytest

from emulator.link import encode as enc
from emulator.link.mav import BARO_BITS, MAG_BITS, RESET_BIT, new_mav

from linkhelpers import baro, decode_all, gps, imu, mag


def roundtrip(msg):
    packer = enc.Packer(new_mav(1, 51))
    out = decode_all(packer.pack(msg))
    assert len(out) == 1
    return out[0]


def test_int16_clip_rules():
    sat = enc.Saturation()
    assert enc.clip_int16(32767.0, "f", sat) == 32766  # merely rounds to the limit
    assert enc.clip_int16(32766.6, "f", sat) == 32766
    assert sat["f"] == 0
    assert enc.clip_int16(32767.01, "f", sat) == 32767  # beyond: clipped, visible
    assert enc.clip_int16(-1e9, "f", sat) == -32767
    assert sat["f"] == 2
    assert enc.clip_int16(-123.4, "g", sat) == -123
    with pytest.raises(ValueError):
        enc.clip_int16(float("nan"), "f", sat)


def test_uint16_vel_saturates_at_65534():
    sat = enc.Saturation()
    assert enc.clip_uint16(70000.0, "vel", sat) == 65534
    assert enc.clip_uint16(65534.4, "vel", sat) == 65534
    assert sat["vel"] == 1


def test_hil_sensor_units_and_bits():
    m = roundtrip(enc.hil_sensor(imu(), mag(), baro(), reset=True, sat=enc.Saturation()))
    assert m.get_type() == "HIL_SENSOR"
    assert m.time_usec == 4000
    assert (m.xacc, m.yacc) == pytest.approx((0.1, -0.2), abs=1e-6)
    assert m.zacc == pytest.approx(-9.81, rel=1e-6)
    assert m.zgyro == pytest.approx(-0.03, rel=1e-6)
    assert (m.xmag, m.ymag, m.zmag) == pytest.approx((0.2, -0.01, 0.45), rel=1e-6)  # tesla -> gauss
    assert m.abs_pressure == pytest.approx(950.0, rel=1e-6)  # Pa -> hPa
    assert m.temperature == pytest.approx(21.5)
    # pressure altitude of 950 hPa in the standard atmosphere: 540.3 m (US 1976 tables)
    assert m.pressure_alt == pytest.approx(540.3, abs=1.0)
    assert m.fields_updated == 0x7 | 0x38 | MAG_BITS | BARO_BITS | RESET_BIT
    assert m.id == 0


def test_hil_sensor_bits_without_new_mag_and_invalid_baro():
    m = roundtrip(enc.hil_sensor(imu(instance=2), None, baro(valid=False), reset=False, sat=enc.Saturation()))
    assert m.fields_updated == 0x3F
    assert m.abs_pressure == 0.0
    assert m.id == 2


def test_hil_sensor_accel_only_part_has_no_gyro_bits():
    s = imu(gyro=(math.nan,) * 3)
    s.has_gyro = False
    m = roundtrip(enc.hil_sensor(s, None, None, reset=False, sat=enc.Saturation()))
    assert m.fields_updated == 0x7
    assert (m.xgyro, m.ygyro, m.zgyro) == (0.0, 0.0, 0.0)
    s.has_gyro = True  # a NaN reading is never sent as a valid gyro either
    assert roundtrip(enc.hil_sensor(s, None, None, reset=False, sat=enc.Saturation())).fields_updated == 0x7


def test_hil_gps_units():
    sat = enc.Saturation()
    m = roundtrip(enc.hil_gps(gps(), sat=sat))
    assert m.time_usec == 100_000  # time of validity
    assert (m.lat, m.lon, m.alt) == (391234567, -87654321, 123456)
    assert (m.vn, m.ve, m.vd) == (1000, -500, -200)
    assert m.vel == round(math.hypot(10, 5) * 100)
    assert (m.eph, m.epv) == (150, 325)  # 1-sigma accuracy in cm
    assert m.cog == round((math.degrees(math.atan2(-5, 10)) % 360) * 100)
    assert (m.fix_type, m.satellites_visible) == (3, 12)
    assert not sat


def test_hil_gps_saturates_visibly_and_gps_input_keeps_full_range():
    sat = enc.Saturation()
    g = gps(v=(50.0, 20.0, -800.0))
    m = roundtrip(enc.hil_gps(g, sat=sat))
    assert m.vd == -32767  # clipped marker
    assert (m.vn, m.ve) == (5000, 2000)
    assert sat["HIL_GPS.vd"] == 1
    fast = gps(v=(700.0, 0.0, 0.0))
    m2 = roundtrip(enc.hil_gps(fast, sat=sat))
    assert (m2.vn, m2.vel) == (32767, 65534)
    start = enc.parse_utc("2024-06-01")
    gi = roundtrip(enc.gps_input(g, start, sat=sat))
    assert gi.get_type() == "GPS_INPUT"
    assert gi.vd == pytest.approx(-800.0)
    assert gi.time_usec == g.t_us
    assert gi.horiz_accuracy == pytest.approx(1.5) and gi.vert_accuracy == pytest.approx(3.25)
    # 2024-06-01 12:00:00.1 UTC is GPS week 2316 (Sunday 2024-05-26 start), day 6 of the week
    assert gi.time_week == 2316
    assert gi.time_week_ms == (6 * 86400 + 12 * 3600 + 18) * 1000 + 100


def test_hil_gps_no_fix():
    m = roundtrip(enc.hil_gps(gps(fix=0), sat=enc.Saturation()))
    assert m.fix_type == 0
    assert (m.eph, m.epv, m.vel, m.cog) == (65535, 65535, 65535, 65535)


class _Truth:
    t_us = 20000
    phase = 2
    lat_rad = math.radians(39.5)
    lon_rad = math.radians(-8.25)
    alt_m = 1500.0
    v_ned_mps = np.array([12.0, -3.0, -400.0])
    q_body_to_ned = np.array([math.cos(0.25), 0.0, math.sin(0.25), 0.0])  # pitch 0.5 rad
    omega_body_radps = np.array([0.1, 0.2, 0.3])
    f_body_mps2 = np.array([400.0, 0.0, -1.0])
    rho_kgpm3 = 1.0
    qbar_pa = 0.5 * 1.0 * 400.0**2


def test_sim_state_full_range_floats():
    m = roundtrip(enc.sim_state(_Truth))
    assert m.vd == pytest.approx(-400.0)
    assert m.pitch == pytest.approx(0.5, abs=1e-6)
    assert m.roll == pytest.approx(0.0, abs=1e-6)
    assert m.lat_int == round(39.5e7) and m.lon_int == round(-8.25e7)
    assert m.xacc == pytest.approx(400.0)
    assert m.q1 == pytest.approx(math.cos(0.25))


def test_hil_state_quaternion_clips_velocity_and_acceleration():
    sat = enc.Saturation()
    m = roundtrip(enc.hil_state_quaternion(_Truth, sat=sat))
    assert m.vz == -32767 and m.vx == 1200
    assert m.xacc == 32767  # 400 m/s^2 = 40.8 g > 32.7 g
    assert m.zacc == round(-1000 / 9.80665)
    assert m.true_airspeed == 40000
    assert sat["HIL_STATE_QUATERNION.vz"] == 1 and sat["HIL_STATE_QUATERNION.xacc"] == 1


def test_packets_are_mavlink2_with_sequence():
    packer = enc.Packer(new_mav(1, 51))
    a = packer.pack(enc.heartbeat())
    b = packer.pack(enc.heartbeat())
    assert a[0] == 0xFD and b[0] == 0xFD
    assert (a[4], b[4]) == (0, 1)
    hb = decode_all(a)[0]
    assert (hb.type, hb.autopilot) == (9, 8)
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 51)


def test_payload_and_bulk_framing_equal_pymavlink_frames():
    """`encode.payload` (constructor-order fields -> wire order) framed by the bulk framer
    (`emulator.link.bulk._write_frames`: MAVLink 2 header, truncation, X.25 CRC) gives pymavlink's frames."""
    from emulator.link import bulk

    start = enc.parse_utc("2024-06-01")
    sat = enc.Saturation()
    msgs = [(enc.HIL_GPS, enc.hil_gps_fields(gps(), sat=sat)), (enc.HIL_GPS, enc.hil_gps_fields(gps(fix=0), sat=sat)),
            (enc.GPS_INPUT, enc.gps_input_fields(gps(v=(50.0, 20.0, -800.0)), start, sat=sat)),
            (enc.GPS_INPUT, enc.gps_input_fields(gps(fix=0), start, sat=sat)),
            (enc.HEARTBEAT, enc.HEARTBEAT_FIELDS), (enc.SYSTEM_TIME, enc.system_time_fields(start, 123_456_789))]
    mav = new_mav(250, 51)
    mav.seq = 254  # the sequence number wraps
    ref = enc.Packer(mav)
    want = [ref.pack(cls(*fields)) for cls, fields in msgs]
    pays = [enc.payload(cls, fields) for cls, fields in msgs]
    plen = np.array([len(p.rstrip(b"\0")) or 1 for p in pays], np.int64)
    assert (plen < np.array([len(p) for p in pays])).any()  # some payloads are truncated
    flat_start = np.concatenate([[0], np.cumsum([len(p) for p in pays])]).astype(np.int64)
    n = len(msgs)
    starts = np.concatenate([[0], np.cumsum(plen + 12)]).astype(np.int64)
    out = np.zeros(int(starts[-1]), np.uint8)
    empty = np.zeros((0, 1), np.uint8)
    bulk._write_frames(out, starts, np.full(n, bulk.K_PAYLOAD, np.int64), np.arange(n, dtype=np.int64),
                       (254 + np.arange(n, dtype=np.int64)) % 256, plen,
                       np.array([c.id for c, _ in msgs], np.int64), np.array([c.crc_extra for c, _ in msgs], np.int64),
                       empty, empty, np.frombuffer(b"".join(pays), np.uint8), flat_start, 250, 51, bulk._X25)
    got = [out[a:b].tobytes() for a, b in zip(starts[:-1], starts[1:])]
    assert got == want
