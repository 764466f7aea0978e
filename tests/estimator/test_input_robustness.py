"""Hostile and absurd input to the estimator's receive side (GIVEN/WHEN/THEN): framing, plausibility limits,
sender filtering, and the stream tracker's confirmation of new timelines. Every frame is counted, nothing
raises, nothing absurd reaches the filter."""

import math
import os

import numpy as np
import pytest

import synth
from estimator.decode import ANY_SENDER, LIMITS, Decoder, GpsFix, SensorTick, UtcTime
from rockethil.signing_rules import now_timestamp
from estimator.pipeline import Estimator, EstimatorOptions
from estimator.stream import DUPLICATE, HELD, LATE, OK, RESTART, StreamTracker

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402
from pymavlink.generator.mavcrc import x25crc  # noqa: E402

NAN, INF = float("nan"), float("inf")
ALL_BITS = 0x1FFF


def _mav(sys_id=1, comp=51):
    return mavlink.MAVLink(None, sys_id, comp)


def _sensor(t_us, acc=(0.1, 0.2, -9.8), gyr=(0.01, 0.02, 0.03), mag=(0.2, 0.01, 0.4), p_hpa=1013.25, temp=15.0,
            fu=ALL_BITS, inst=0):
    return mavlink.MAVLink_hil_sensor_message(t_us, *acc, *gyr, *mag, p_hpa, 0.0, 0.0, temp, fu, inst)


def _hil_gps(t_us, lat=386000000, lon=336000000, alt=930000, eph=150, epv=300, v=(10, 20, -30)):
    return mavlink.MAVLink_hil_gps_message(t_us, 3, lat, lon, alt, eph, epv, 65535, *v, 65535, 255, 0, 0)


def _gps_input(t_us, alt=930.0, v=(0.1, 0.2, -0.3), hdop=0.8, vdop=1.2, acc=(0.1, 1.5, 3.0), ignore=0):
    return mavlink.MAVLink_gps_input_message(t_us, 0, ignore, 0, 0, 3, 386000000, 336000000, alt, hdop, vdop, *v,
                                             *acc, 12, 0)


def _pack(msg, mav=None) -> bytes:
    return bytes(msg.pack(mav or _mav()))


def _relength(frame: bytes, payload: bytes) -> bytes:
    """The MAVLink 2 frame with another payload, length byte and CRC made consistent (well-formed)."""
    hdr = bytearray(frame[:10])
    hdr[1] = len(payload)
    body = bytes(hdr) + payload
    msgid = frame[7] | frame[8] << 8 | frame[9] << 16
    crc = x25crc(body[1:])
    crc.accumulate(bytes([mavlink.mavlink_map[msgid].crc_extra]))
    return body + crc.crc.to_bytes(2, "little")


def _rejected(d: Decoder) -> dict:
    return d.c.as_dict()["implausible_by_reason"]


# ----------------------------------------------------------------------------------------------- framing
def test_oversized_hil_sensor_payload_is_read_as_extensions_not_a_crash():
    """GIVEN a CRC-valid HIL_SENSOR whose payload is longer than the 65 bytes of its known fields WHEN decoded
    THEN the extra bytes are ignored (MAVLink 2: a newer dialect's extensions), as pymavlink does."""
    frame = _pack(_sensor(5000))
    payload = frame[10:-2]
    long = _relength(frame, payload + bytes(65 - len(payload)) + b"\x07" * 40)
    d = Decoder(sender=ANY_SENDER)
    (tk,) = d.decode(long)
    assert isinstance(tk, SensorTick) and tk.t_us == 5000 and tk.instance == 0
    assert d.c.messages == 1 and d.c.malformed == 0
    # the same through the pymavlink path (a MAVLink 1 byte before it sends the rest there)
    (tk2,) = Decoder(sender=ANY_SENDER).decode(b"\x00" + long)
    assert tk2.t_us == 5000


def test_unknown_message_ids_and_unknown_flags_are_counted():
    d = Decoder(sender=ANY_SENDER)
    frame = bytes([0xFD, 4, 0, 0, 0, 1, 51, 0x21, 0x43, 0x65]) + b"abcd" + b"\x00\x00"  # id 0x654321
    assert d.decode(frame) == []
    assert d.c.unknown_msg == 1
    assert d.decode(b"\x00" + frame) == []  # via pymavlink: MAVLink_unknown
    assert d.c.unknown_msg == 2
    flagged = bytearray(_pack(_sensor(1000)))
    flagged[2] = 0x02  # an incompatibility flag nobody defined
    assert d.decode(bytes(flagged)) == []
    assert d.c.malformed >= 1
    c = d.c.as_dict()
    assert sum(v for k, v in c.items() if k not in ("datagrams", "by_type") and isinstance(v, int)) >= 3


# ------------------------------------------------------------------------------------- plausibility
@pytest.mark.parametrize("field,value,reason", [
    ("acc", (NAN, 0.0, -9.8), "HIL_SENSOR.accel"),
    ("acc", (0.0, INF, -9.8), "HIL_SENSOR.accel"),
    ("acc", (0.0, 0.0, -3.4e38), "HIL_SENSOR.accel"),
    ("gyr", (0.0, 1e30, 0.0), "HIL_SENSOR.gyro"),
    ("mag", (NAN, 0.0, 0.4), "HIL_SENSOR.mag"),
    ("p_hpa", 0.0, "HIL_SENSOR.abs_pressure"),
    ("p_hpa", -5.0, "HIL_SENSOR.abs_pressure"),
    ("p_hpa", INF, "HIL_SENSOR.abs_pressure"),
    ("temp", NAN, "HIL_SENSOR.temperature"),
])
def test_absurd_sensor_values_are_rejected_by_reason(field, value, reason):
    d = Decoder(sender=ANY_SENDER)
    for path in (b"", b"\x00"):  # fast path and pymavlink path
        assert d.decode(path + _pack(_sensor(1000, **{field: value}))) == []
    assert _rejected(d) == {reason: 2} and d.c.implausible == 2 and d.c.messages == 0


def test_limits_pass_what_real_sensors_report():
    """GIVEN readings at the edge of real sensors (ADXL375 +-200 g saturated, 4000 deg/s, 16 gauss, 10 hPa near
    apogee, -40 degC) WHEN decoded THEN they pass; fields of groups whose bits are not set are not checked."""
    d = Decoder(sender=ANY_SENDER)
    ticks = d.decode(_pack(_sensor(1000, acc=(-1961.3, 1961.3, 0.0), gyr=(69.8, -69.8, 0.0), mag=(16.0, -16.0, 8.0),
                                   p_hpa=10.0, temp=-40.0)))
    assert len(ticks) == 1 and ticks[0].accel_mps2[0] == pytest.approx(-1961.3, rel=1e-6)
    (tk,) = d.decode(_pack(_sensor(2000, mag=(NAN, NAN, NAN), p_hpa=NAN, fu=0x3F)))  # mag/baro bits not set
    assert tk.mag_uT is None and tk.pressure_pa is None
    assert d.c.implausible == 0
    assert LIMITS.accel_mps2 >= 200 * 9.80665


def test_absurd_times_are_rejected_by_the_decoder():
    d = Decoder(sender=ANY_SENDER)
    for msg in (_sensor(2**64 - 1), _sensor(2**63), _hil_gps(2**60), _gps_input(2**53)):
        assert d.decode(_pack(msg)) == []
    assert d.c.implausible == 4
    (tk,) = d.decode(_pack(_sensor(1_700_000_000_000_000)))  # a UNIX-epoch clock (HITL) is fine
    assert tk.t_us == 1_700_000_000_000_000
    assert d.decode(_pack(mavlink.MAVLink_system_time_message(2**63, 0))) == []
    (u,) = d.decode(_pack(mavlink.MAVLink_system_time_message(0, 0)))  # 0 = unknown: not an error
    assert isinstance(u, UtcTime) and u.time_unix_us == 0
    assert _rejected(d)["SYSTEM_TIME.time_unix_usec"] == 1


@pytest.mark.parametrize("kw,reason", [
    ({"lat": 900_000_001}, "HIL_GPS.lat"),
    ({"lat": -(2**31)}, "HIL_GPS.lat"),
    ({"lon": -1_800_000_001}, "HIL_GPS.lon"),
    ({"alt": 2**31 - 1}, "HIL_GPS.alt"),
    ({"alt": -(2**31)}, "HIL_GPS.alt"),
])
def test_absurd_hil_gps_is_rejected(kw, reason):
    d = Decoder(sender=ANY_SENDER)
    assert d.decode(_pack(_hil_gps(1000, **kw))) == []
    assert _rejected(d) == {reason: 1}


def test_hil_gps_sentinels_mean_unknown_not_error():
    """UINT16_MAX eph/epv/vel/cog and 255 satellites are 'unknown' (MAVLink), 0 eph an impossible zero error:
    not reported; int16 velocities at +-32767 are clipped (not fused), not absurd."""
    d = Decoder(sender=ANY_SENDER)
    (fix,) = d.decode(_pack(_hil_gps(1000, eph=65535, epv=0, v=(32767, 0, -32767))))
    assert isinstance(fix, GpsFix) and fix.eph_m is None and fix.epv_m is None
    assert fix.vel_clipped and fix.v_ned_mps is None
    assert d.c.implausible == 0


@pytest.mark.parametrize("kw,reason", [
    ({"alt": NAN}, "GPS_INPUT.alt"),
    ({"alt": 1e30}, "GPS_INPUT.alt"),
    ({"v": (0.0, INF, 0.0)}, "GPS_INPUT.vel"),
    ({"v": (-3.4e38, 0.0, 0.0)}, "GPS_INPUT.vel"),
    ({"hdop": NAN}, "GPS_INPUT.hdop"),
    ({"vdop": 1e20}, "GPS_INPUT.vdop"),
    ({"acc": (INF, 1.0, 1.0)}, "GPS_INPUT.speed_accuracy"),
    ({"acc": (0.1, -1.0, 1.0)}, "GPS_INPUT.horiz_accuracy"),
    ({"acc": (0.1, 1.0, 3.4e38)}, "GPS_INPUT.vert_accuracy"),
])
def test_absurd_gps_input_is_rejected(kw, reason):
    d = Decoder(sender=ANY_SENDER)
    assert d.decode(_pack(_gps_input(1000, **kw))) == []
    assert _rejected(d) == {reason: 1}


def test_gps_input_ignored_fields_are_not_checked():
    d = Decoder(sender=ANY_SENDER)
    ign = 8 | 16 | 32 | 2 | 4  # velocities, speed accuracy, hdop, vdop ignored
    (fix,) = d.decode(_pack(_gps_input(1000, v=(NAN, NAN, NAN), hdop=NAN, vdop=INF, acc=(NAN, 1.5, 3.0), ignore=ign)))
    assert fix.v_ned_mps is None and fix.sacc_mps is None and fix.eph_m == 1.5
    (fix,) = d.decode(_pack(_gps_input(2000, hdop=65535.0, vdop=65535.0)))  # UINT16_MAX: unknown
    assert fix.v_ned_mps is not None
    assert d.c.implausible == 0


def test_absurd_truth_is_rejected():
    d = Decoder(sender=ANY_SENDER)
    bad_q = mavlink.MAVLink_sim_state_message(NAN, 0, 0, 0, 0, 0, 0, 0, 0, -9.8, 0, 0, 0, 38.6, 33.6, 930.0, 1, 1,
                                              0, 0, 0, 386000000, 336000000)
    bad_v = mavlink.MAVLink_sim_state_message(1, 0, 0, 0, 0, 0, 0, 0, 0, -9.8, 0, 0, 0, 38.6, 33.6, 930.0, 1, 1,
                                              INF, 0, 0, 386000000, 336000000)
    assert d.decode(_pack(bad_q) + _pack(bad_v)) == []
    assert _rejected(d) == {"SIM_STATE.q": 1, "SIM_STATE.vel": 1}


# ------------------------------------------------------------------------------------------- sender
def _vet_until_locked(d: Decoder, mav, t0_us: int = 0, step_us: int = 1000, limit: int = 100) -> int:
    """Feed one sample per datagram from `mav` until the decoder trusts a sender; return how many it took."""
    for k in range(limit):
        d.decode(_pack(_sensor(t0_us + k * step_us), mav))
        if not d.vetting:
            return k + 1
    return limit


def test_decoder_trusts_a_sender_only_once_its_stream_proves_itself():
    """GIVEN no pinned sender WHEN one plausible HIL_SENSOR from system 42 arrives before the emulator's
    stream THEN nothing is locked onto it: the emulator (1/51) is trusted after VET_SAMPLES samples on a
    grid, every held datagram of it is released in order, and system 42's frames count as foreign."""
    from estimator.decode import VET_SAMPLES

    d = Decoder()
    other = _mav(42, 51)
    assert d.decode(_pack(_hil_gps(500), other)) == []  # held: no sender is trusted yet
    assert d.decode(_pack(_sensor(1000, acc=(NAN, 0, 0)), other)) == []  # implausible: rejected
    assert d.decode(_pack(_sensor(2_000_000), other)) == []  # plausible, held
    assert d.c.sender is None and d.vetting
    assert _vet_until_locked(d, _mav()) == VET_SAMPLES
    assert d.c.sender == (1, 51)
    released = d.take_released()
    assert [g[0].t_us for g in released] == [k * 1000 for k in range(VET_SAMPLES)]  # nothing of it lost
    assert d.c.foreign_sender == 2  # system 42's fix and sample, dropped when 1/51 was trusted
    for m in (_sensor(99_000), _hil_gps(99_000), mavlink.MAVLink_heartbeat_message(9, 8, 0, 0, 4, 3)):
        assert d.decode(_pack(m, other)) == []
    assert d.decode(_pack(_sensor(99_000), _mav(1, 52))) == []  # same system, another component
    assert d.c.foreign_sender == 6
    assert len(d.decode(_pack(_sensor(100_000)))) == 1
    c = d.counters()
    assert c["sender"] == [1, 51] and c["messages"] == VET_SAMPLES + 1 and c["by_type"] == {"HIL_SENSOR": VET_SAMPLES + 1}


def test_decoder_vetting_needs_a_time_consistent_run_from_distinct_datagrams():
    """Samples that jump about in time, or many in one datagram, prove nothing; an unproven sender's frames
    are reported as unproven_sender, not as data."""
    from estimator.decode import VET_SAMPLES

    d = Decoder()
    other = _mav(99, 1)
    d.decode(b"".join(_pack(_sensor(1000 * k), other) for k in range(3 * VET_SAMPLES)))  # one datagram
    assert d.vetting
    for k in range(3 * VET_SAMPLES):  # steps alternating 1 ms and 7.5 ms: off any grid
        d.decode(_pack(_sensor(10_000_000 + k * 4250 + (k % 2) * 3250), other))
    assert d.vetting and d.c.sender is None
    c = d.counters()
    assert c["unproven_sender"] == 6 * VET_SAMPLES and c["messages"] == 0 and c["foreign_sender"] == 0
    # a stream losing samples (steps of 1 and 2 periods) still proves itself
    for k in range(VET_SAMPLES * 2):
        d.decode(_pack(_sensor(50_000_000 + 1000 * (k + k // 3))))
        if not d.vetting:
            break
    assert d.c.sender == (1, 51)


def test_decoder_replaces_a_trusted_sender_that_fell_silent():
    """A short forged burst that proved itself before the real stream: once the trusted sender is silent for
    RELOCK_SILENCE datagrams, the stream that proves itself meanwhile is trusted (sender_switches)."""
    from estimator.decode import RELOCK_SILENCE, VET_SAMPLES

    d = Decoder()
    _vet_until_locked(d, _mav(99, 1), t0_us=5_000_000)
    assert d.c.sender == (99, 1)
    d.take_released()
    taken = 0
    for k in range(RELOCK_SILENCE + 2 * VET_SAMPLES):
        taken += len(d.decode(_pack(_sensor(1000 * k))))
    assert d.c.sender == (1, 51) and d.c.sender_switches == 1
    assert 0 < taken <= 2 * VET_SAMPLES  # the stream after the switch, less what the switch took


def test_decoder_pinned_and_wildcard_senders():
    pinned = Decoder(sender=(42, 0))  # system 42, any component
    assert pinned.decode(_pack(_sensor(1000))) == [] and pinned.c.foreign_sender == 1
    assert len(pinned.decode(_pack(_sensor(1000), _mav(42, 7)))) == 1
    anyone = Decoder(sender=(0, 0))
    for k, mav in enumerate((_mav(1, 51), _mav(42, 1), _mav(255, 190))):
        assert len(anyone.decode(_pack(_sensor(1000 * (k + 1)), mav))) == 1
    assert anyone.c.foreign_sender == 0
    with pytest.raises(ValueError):
        Decoder(sender=(256, 0))


def test_signed_link_locks_only_onto_a_correctly_signed_sender():
    key = bytes(range(32))
    good = _mav(1, 51)
    good.signing.secret_key, good.signing.sign_outgoing, good.signing.timestamp = key, True, now_timestamp()
    d = Decoder(signing_key=key)
    assert d.decode(_pack(_sensor(1000), _mav(42, 51))) == []  # unsigned: rejected, no lock
    assert d.c.unsigned_rejected == 1 and d.c.sender is None
    _vet_until_locked(d, good)
    assert d.c.sender == (1, 51)


# ------------------------------------------------------------------------------------- stream tracker
def _stream(st: StreamTracker, times, reset_at=()):
    return [st.accept(t, t in reset_at) for t in times]


def _grid(n, t0=0, step=1000):
    return [t0 + k * step for k in range(n)]


def test_a_lone_outlier_time_is_held_then_counted_not_a_restart():
    for bad in (0, 1, 10**15, 3_600_000_000 + 100_000, 10**9):
        st = StreamTracker()
        good = _grid(100, t0=5_000_000)
        v = _stream(st, good[:50]) + [st.accept(bad, False)] + _stream(st, good[50:])
        assert v[50] == HELD and all(x == OK for i, x in enumerate(v) if i != 50), (bad, v)
        d = st.as_dict()
        assert d["restarts"] == 0 and d["sensor_implausible_time"] == 1 and d["sensor_lost"] == 0
        assert st.last_t_us == good[-1]


def test_a_sample_between_two_ticks_is_held_off_the_grid():
    """GIVEN a 1 kHz stream on an exact grid WHEN a well-formed sample arrives 501 us after a tick THEN it is
    not used (an IMU cannot sample between its own ticks), and the next tick is."""
    st = StreamTracker()
    _stream(st, _grid(40))
    assert st.nominal_step_us == 1000 and st.grid.tol_us == 5
    assert st.accept(39_501, False) == HELD
    assert st.accept(40_000, False) == OK
    assert st.accept(40_997, False) == OK  # within the tolerance: taken
    assert st.accept(42_000, False) == OK
    assert st.as_dict()["sensor_implausible_time"] == 1


def test_a_jittery_sender_learns_a_wider_tolerance():
    rng = np.random.default_rng(1)
    times = [int(k * 4000 + rng.integers(-300, 301)) for k in range(200)]  # 250 Hz, +-300 us jitter
    st = StreamTracker()
    v = _stream(st, times)
    assert st.grid.tol_us is not None and st.grid.tol_us >= 300
    assert v.count(OK) >= 198 and st.restarts == 0


def test_a_real_restart_is_confirmed_within_three_samples():
    st = StreamTracker()
    _stream(st, _grid(8000))  # 8 s
    v = _stream(st, _grid(10), reset_at={0})
    assert v == [HELD, HELD, RESTART] + [OK] * 7
    d = st.as_dict()
    assert d["restarts"] == 1 and d["sensor_held"] == 2 and d["sensor_implausible_time"] == 0
    # without the RESET bit (its datagram lost): time back by more than restart_back_s, also confirmed
    v = _stream(st, _grid(5, t0=0) + _grid(5, t0=5000))[:4]
    assert v == [DUPLICATE] * 4  # ... but a copy of samples already used is a duplicate
    st2 = StreamTracker()
    _stream(st2, _grid(8000))
    assert _stream(st2, _grid(4, t0=1000)) == [HELD, HELD, RESTART, OK]


def test_a_forged_reset_bit_does_not_reinitialise():
    st = StreamTracker()
    _stream(st, _grid(2000))
    assert st.accept(2_000_000, True) == OK  # RESET on the next tick: ignored, the sample used
    assert st.accept(5_000, True) == HELD  # RESET far back, alone: a candidate ...
    assert _stream(st, _grid(10, t0=2_001_000)) == [OK] * 10  # ... that the live stream discards
    d = st.as_dict()
    assert d["restarts"] == 0 and d["reset_ignored"] == 1 and d["sensor_implausible_time"] == 1


def test_a_long_gap_is_confirmed_and_counted_as_loss():
    st = StreamTracker()
    _stream(st, _grid(1000))
    v = _stream(st, _grid(10, t0=3_000_000))  # 2 s without samples
    assert v == [HELD, HELD, OK] + [OK] * 7
    d = st.as_dict()
    assert d["time_jumps"] == 1 and d["restarts"] == 0 and d["sensor_held"] == 2
    assert d["sensor_lost"] == 3_000_000 // 1000 - 1000  # the never-delivered ones, not the held ones


def test_short_loss_and_reordering_are_unchanged():
    st = StreamTracker()
    times = _grid(100)
    del times[50:60]  # 10 lost
    times[70], times[71] = times[71], times[70]  # reordered
    v = _stream(st, times + [times[20]])
    assert v.count(LATE) == 1 and v[-1] == DUPLICATE and HELD not in v
    assert st.lost == 10 + 1  # the late one counts as lost too (never used)


def test_loss_while_the_grid_is_learned_counts():
    """Samples missing among the first ones, from which the tracker learns the stream's period, are
    counted once the period is known, as later losses are."""
    st = StreamTracker()
    times = _grid(100)
    del times[10:13]  # 3 lost, and 2 right at the start: both among the 16 steps the period is learned from
    del times[2:4]
    v = _stream(st, times)
    assert set(v) == {OK}
    assert st.lost == 5 and st.nominal_step_us == 1000


def test_gps_time_gate():
    st = StreamTracker()
    assert not st.gps_time_ok(0)  # no sensor time yet
    for k, t in enumerate(_grid(3000)):
        st.accept(t, False)
        if t % 100_000 == 0 and t >= 100_000:
            assert st.gps_time_ok(t - 100_000)  # 10 Hz fixes, 100 ms latency
    last, newest_fix = st.last_t_us, st.gps_last_t_us
    assert newest_fix == 2_800_000 and st.gps_grid.period_us == 100_000
    assert st.gps_time_ok(newest_fix - 200_000)  # on the grid, older: the pipeline counts it as a duplicate
    assert not st.gps_time_ok(last + 3_600_000_000)  # far future
    assert not st.gps_time_ok(last - 10**9)  # far past
    assert not st.gps_time_ok(newest_fix + 100_000 + 501)  # between two epochs of the receiver
    assert st.gps_time_ok(newest_fix + 100_000)
    assert st.as_dict()["gps_implausible_time"] == 4


# ------------------------------------------------------------------------------------------ end to end
@pytest.fixture(scope="module")
def flight():
    return synth.generate(synth.SynthConfig(rail_s=4.0, boost_s=3.0, coast_s=3.0, imu_hz=250.0))


def _opts(s):
    return EstimatorOptions(pad=(s.cfg.lat_deg, s.cfg.lon_deg, s.cfg.alt_m))


def test_estimator_survives_absurd_values_and_times_in_flight(flight):
    """GIVEN the synthetic flight WHEN, after lift-off, every 10th datagram is followed by a NaN / huge /
    absurd-time message from the same sender THEN nothing raises, nothing re-initialises, and the filter
    is exactly the one without them."""
    s = flight
    mav = _mav()
    est0 = Estimator(_opts(s))
    for d in s.datagrams:
        est0.feed(d)
    r0 = est0.finish()
    est = Estimator(_opts(s))
    hostile = [
        lambda t: _sensor(t + 1000, acc=(NAN, 0.0, 0.0)), lambda t: _sensor(t + 1000, gyr=(0.0, 1e30, 0.0)),
        lambda t: _sensor(0), lambda t: _sensor(t + 10**12), lambda t: _sensor(t - 10**9 if t > 10**9 else 1),
        lambda t: _sensor(t + 1001), lambda t: _hil_gps(t + 3_600_000_000), lambda t: _hil_gps(t, lat=2**31 - 1),
        lambda t: _gps_input(t - 50_001, v=(INF, 0, 0)), lambda t: _gps_input(t + 50_001),
        lambda t: mavlink.MAVLink_system_time_message(2**63, 0),
    ]
    n = 0
    for k, d in enumerate(s.datagrams):
        est.feed(d)
        if k > 6 * 250 and k % 10 == 0:
            est.feed(_pack(hostile[n % len(hostile)](est.t_us), mav))
            n += 1
    r = est.finish()
    assert r["runs"] == 1 and r["link"]["restarts"] == 0
    assert r["sensors"] == r0["sensors"]
    assert r["position_rms_m"] == pytest.approx(r0["position_rms_m"], abs=1e-12)
    link = r["link"]
    assert link["implausible"] + link["sensor_implausible_time"] + link["gps_implausible_time"] == n
    assert math.isfinite(r["position_rms_m"])


def test_estimator_restart_with_a_forged_lone_reset_in_between(flight):
    s = flight
    est = Estimator(_opts(s))
    for d in s.datagrams:
        est.feed(d)
    est.feed(_pack(_sensor(4000, fu=ALL_BITS | (1 << 31))))  # a forged RESET, alone
    t_end = est.t_us
    est.feed(_pack(_sensor(t_end + 4000)))  # the stream goes on (same grid)
    assert est.summary_dict()["runs"] == 1
    for d in s.datagrams[:1500]:  # the sender really restarts
        est.feed(d)
    r = est.finish()
    assert r["runs"] == 2 and r["link"]["restarts"] == 1 and r["link"]["sensor_held"] == 2
    assert r["initialised_s"] is not None
