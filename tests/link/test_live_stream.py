"""`rockethil emulate` over a real UDP socket to this process, decoded with pymavlink.

One run of the test rocket (0.5 s on the rail, then a 6 kN burn to well over 327.67 m/s), 3.3 s of
flight at up to 20x real time, recorded to a .tlog; the tests below check the stream against the
wire conventions of docs/ARCHITECTURE.md and against physics (g at rest, standard atmosphere, WMM).
"""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest

from livehelpers import decode_datagram, receive_stream

G_LOCAL = 9.8015  # normal gravity at 39 deg latitude, 100 m (WGS-84 Somigliana), m/s^2
DURATION_S = 3.3


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("live")
    tlog = d / "run.tlog"
    summary = d / "summary.json"
    datagrams, rc, err = receive_stream(["--speed", "20", "--duration", DURATION_S, "--seed", "3",
                                         "--tlog", tlog, "--summary-json", summary])
    assert rc == 0, err
    decoded = [decode_datagram(x) for x in datagrams]
    return {"datagrams": datagrams, "decoded": decoded, "stderr": err, "tlog": tlog,
            "summary": json.loads(summary.read_text())}


def msgs(run, typ, **match):
    out = []
    for dg in run["decoded"]:
        for m in dg:
            if m.get_type() == typ and all(getattr(m, k) == v for k, v in match.items()):
                out.append(m)
    return out


def test_no_bad_data_and_all_mavlink2_from_the_emulator(run):
    assert len(run["datagrams"]) > 1000
    for raw, dg in zip(run["datagrams"], run["decoded"]):
        assert raw[0] == 0xFD
        for m in dg:
            assert m.get_type() != "BAD_DATA", m
            assert (m.get_srcSystem(), m.get_srcComponent()) == (250, 51)  # [link] system_id: not PX4's 1
    hb = msgs(run, "HEARTBEAT")
    assert hb and all((h.type, h.autopilot) == (9, 8) for h in hb)


def test_rates_and_time_usec(run):
    s0 = msgs(run, "HIL_SENSOR", id=0)
    t = np.array([m.time_usec for m in s0])
    assert np.all(np.diff(t) == 1000)  # 1 kHz, integer us, strictly increasing, none lost
    assert len(s0) == int(DURATION_S * 1000)
    sim_s = DURATION_S
    assert len(msgs(run, "SIM_STATE")) == pytest.approx(50 * sim_s, abs=2)
    assert len(msgs(run, "HIL_GPS")) == pytest.approx(10 * sim_s, abs=2)
    assert len(msgs(run, "GPS_INPUT")) == len(msgs(run, "HIL_GPS"))
    assert len(msgs(run, "HEARTBEAT")) == pytest.approx(sim_s, abs=1.5)
    assert len(msgs(run, "SYSTEM_TIME")) == pytest.approx(sim_s, abs=1.5)
    assert not msgs(run, "HIL_STATE_QUATERNION")  # only on request


def test_fields_updated_masks(run):
    s0 = msgs(run, "HIL_SENSOR", id=0)
    bits = np.array([m.fields_updated for m in s0], dtype=np.int64)
    assert bits[0] & (1 << 31) and not np.any(bits[1:] & (1 << 31))  # RESET only on the first
    assert np.all(bits & 0x3F == 0x3F)
    mag = (bits & 0x1C0) == 0x1C0
    baro = (bits & 0x1A00) == 0x1A00
    assert np.all((bits & 0x1C0 == 0) | mag) and np.all((bits & 0x1A00 == 0) | baro)  # whole groups only
    assert mag.sum() == pytest.approx(100 * DURATION_S, abs=1)  # RM3100 at 100 Hz
    assert baro.sum() == pytest.approx(50 * DURATION_S, abs=1)  # MS5611 at 50 Hz
    # no mag values on ticks without a new sample
    assert all(m.xmag == 0 and m.abs_pressure == 0 for m, b in zip(s0, bits) if not b & 0x1C0 and not b & 0x200)
    # the accelerometer-only part (ADXL375, instance 1) carries no gyro bits
    s1 = msgs(run, "HIL_SENSOR", id=1)
    assert len(s1) == len(s0)
    assert all(m.fields_updated & 0x3F == 0x7 for m in s1)


def test_sim_state_rides_after_its_hil_sensor(run):
    n = 0
    for dg in run["decoded"]:
        types = [m.get_type() for m in dg]
        if "SIM_STATE" in types:
            i = types.index("SIM_STATE")
            assert "HIL_SENSOR" in types[:i]
            n += 1
    assert n == len(msgs(run, "SIM_STATE"))


def test_gps_time_of_validity_and_latency(run):
    lat = set()
    for dg in run["decoded"]:
        sensor = [m.time_usec for m in dg if m.get_type() == "HIL_SENSOR"]
        for m in dg:
            if m.get_type() == "HIL_GPS":
                assert sensor, "HIL_GPS rides with a HIL_SENSOR tick"
                lat.add(sensor[0] - m.time_usec)
                gi = [g for g in dg if g.get_type() == "GPS_INPUT"]
                assert gi and gi[0].time_usec == m.time_usec
    assert len(lat) == 1 and 0 <= lat.pop() <= 500_000  # one constant latency (u-blox preset: 100 ms)
    t = [m.time_usec for m in msgs(run, "HIL_GPS")]
    assert all(b > a for a, b in zip(t, t[1:]))


def _rest(run):
    # on the rail before ignition (t < 0.5 s), leave the first 50 ms out
    return [m for m in msgs(run, "HIL_SENSOR", id=0) if 50_000 <= m.time_usec < 450_000]


def test_specific_force_at_rest_is_g_pointing_up(run):
    rest = _rest(run)
    f_body = np.array([[m.xacc, m.yacc, m.zacc] for m in rest]).mean(axis=0)
    assert np.linalg.norm(f_body) == pytest.approx(G_LOCAL, abs=0.02)
    q = msgs(run, "SIM_STATE")[5]
    w, x, y, z = q.q1, q.q2, q.q3, q.q4
    # rotate body -> NED with the truth attitude (Hamilton, v_ned = q v_body q*)
    R = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])
    f_ned = R @ f_body
    up = np.array([0.0, 0.0, -1.0])
    angle = math.degrees(math.acos(np.dot(f_ned, up) / np.linalg.norm(f_ned)))
    # the rail is tilted 5 deg; the reading still points up, within the BMI088 unit's residual budget:
    # its cross-axis terms (0.5 % part-to-part, 0.29 deg per axis), temperature bias (0.2 mg/K over the bay's
    # 10 K from 25 degC: 0.1 deg), bias instability 40 ug, quantisation 0.7 mg (3 sigma of the first: 0.9 deg)
    assert angle < 1.0


def test_pressure_matches_standard_atmosphere(run):
    from ambiance import Atmosphere

    rest = [m for m in _rest(run) if m.fields_updated & 0x200]
    p_hpa = np.mean([m.abs_pressure for m in rest])
    alt = msgs(run, "SIM_STATE")[5].alt
    expect_hpa = float(Atmosphere(alt).pressure[0]) / 100.0
    assert p_hpa == pytest.approx(expect_hpa, abs=2.0)  # MS5611: +-1.5 mbar absolute accuracy
    assert np.mean([m.temperature for m in rest]) == pytest.approx(float(Atmosphere(alt).temperature_in_celsius[0]), abs=15)


def test_field_strength_matches_wmm(run):
    from pygeomag import GeoMag, decimal_year_from_date
    import datetime

    rest = [m for m in _rest(run) if m.fields_updated & 0x40]
    b_gauss = np.mean([math.sqrt(m.xmag**2 + m.ymag**2 + m.zmag**2) for m in rest])
    yr = decimal_year_from_date(datetime.date(2024, 6, 1))
    f_nt = GeoMag(base_year=2024).calculate(glat=39.0, glon=-8.0, alt=0.1, time=yr, allow_date_outside_lifespan=True).f
    assert b_gauss == pytest.approx(f_nt * 1e-5, rel=0.02)  # 1 gauss = 1e5 nT


def test_velocity_saturation_visible_at_high_speed(run):
    fast = 0
    for dg in run["decoded"]:
        for m in dg:
            if m.get_type() != "HIL_GPS" or m.fix_type < 3:
                continue
            gi = [g for g in dg if g.get_type() == "GPS_INPUT"][0]
            if abs(gi.vd) > 327.67:
                assert m.vd == -32767  # clipped marker, never a wrapped value
                fast += 1
            else:
                assert abs(m.vd) < 32767 and m.vd == pytest.approx(gi.vd * 100, abs=1)
            assert m.vn == pytest.approx(gi.vn * 100, abs=1) and m.ve == pytest.approx(gi.ve * 100, abs=1)
    assert fast >= 3  # the rocket passes 327.67 m/s at about t = 2.6 s
    top = max(-g.vd for g in msgs(run, "GPS_INPUT"))
    assert top > 380  # GPS_INPUT keeps the full range
    assert run["summary"]["saturated"]["HIL_GPS.vd"] == fast


def test_tlog_readable_by_mavutil_with_every_packet(run):
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(run["tlog"]))
    counts = {}
    while True:
        m = log.recv_match()
        if m is None:
            break
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    sent = run["summary"]["sent"]
    for typ, n in sent.items():
        assert counts.get(typ) == n, typ
    assert counts.get("BAD_DATA", 0) == 0


def test_summary_and_progress(run):
    s = run["summary"]
    assert s["sent"]["HIL_SENSOR"] == 2 * int(DURATION_S * 1000)
    assert s["pacing"]["ticks"] == s["datagrams_sent"]
    assert "pacing:" in run["stderr"] and "HIL_SENSOR" in run["stderr"]
    assert "t=" in run["stderr"] and "phase=" in run["stderr"]
