"""The open-loop emulator in bulk (`emulator.link.bulk.BulkEmulator`) against the per-tick `Emulator`:
the same datagrams, byte for byte and in the same order, the same truth rows and events, for the thesis
flight, the profile flights and configurations that exercise every branch of the tick encoder (two IMUs,
lone magnetometers and barometers, lever arms, GPS latency across chunk boundaries and high-g fix loss,
an invalid barometer, HIL_STATE_QUATERNION, odd schedules, a diverging flight)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from emulator.link.bulk import BulkEmulator, truth_at_point_rows
from emulator.link.emulator import Emulator, truth_at_point
from emulator.link.transport import CallbackTransport
from rockethil.config import load_config

ROOT = Path(__file__).resolve().parents[2]
PROFILES = sorted((ROOT / "configs" / "profiles").glob("*.toml"))


def per_tick(raw, seed):
    out: list[bytes] = []
    truths = []
    emu = Emulator(raw, seed=seed, transport=CallbackTransport(out.append), speed=None, lockstep=False,
                   truth_sink=truths.append)
    emu.run()
    return out, truths, emu


def bulk(raw, seed, chunk_ticks=4096):
    be = BulkEmulator(raw, seed=seed, chunk_ticks=chunk_ticks)
    out: list[bytes] = []
    rows = []
    for dgs, traj in be.chunks():
        out.extend(dgs)
        rows.append(traj)
    return out, rows, be


def assert_same_stream(raw, seed=4, chunk_ticks=4096):
    ref, truths, emu = per_tick(raw, seed)
    got, rows, be = bulk(raw, seed, chunk_ticks)
    assert len(got) == len(ref)
    first_bad = next((i for i, (a, b) in enumerate(zip(got, ref)) if a != b), None)
    assert first_bad is None, f"datagram {first_bad} differs: {got[first_bad]!r} != {ref[first_bad]!r}"
    assert be.ticks == emu.ticks == len(truths)
    assert be.bytes_sent == emu.bytes_sent and be.datagrams_sent == emu.datagrams_sent
    assert dict(be.counts) == dict(emu.packer.counts)
    assert [(e.name, e.t_s) for e in be.events] == [(e.name, e.t_s) for e in emu.sim.events]
    assert be.error == emu.error
    t_us = np.concatenate([r.t_us for r in rows])
    assert t_us.tolist() == [t.t_us for t in truths]
    last = rows[-1].row(len(rows[-1]) - 1)
    np.testing.assert_array_equal(last.v_ned_mps, truths[-1].v_ned_mps)
    return ref, be


def shortened(path, t_end_s, extra=None):
    """Configuration `path` (None: the built-in thesis) ending at `t_end_s`, with the overrides `extra`."""
    return load_config(path, overrides=_merge({"simulation": {"t_end_s": t_end_s}}, extra or {}))


def _merge(a, b):
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def test_thesis_flight_first_40_s_byte_for_byte():
    """Rail wait, ignition, rail exit, the fin manoeuvre at 30 s, GPS fixes, baro, mag; chunks of 4096 ticks."""
    ref, be = assert_same_stream(shortened(None, 40.0))
    assert be.counts["HIL_SENSOR"] == 40_000 * len(be._imus) and be.counts["SIM_STATE"] == 2001 and be.counts["HEARTBEAT"] == 41  # t = 1 ms, then every 20 ms / 1 s
    assert len(ref) == 40_000


@pytest.mark.parametrize("path", PROFILES, ids=[p.stem for p in PROFILES])
def test_profile_flights_byte_for_byte(path):
    """The profile flights' first 25 s: two IMUs and a lever-armed GPS (high-g, supersonic), a 40 Hz mag
    and 1 Hz GPS off the axis (hobby suite), a spinning high-latitude flight."""
    assert_same_stream(shortened(path, 25.0), seed=11, chunk_ticks=3001)


SUITE_EDGES = {
    "sensors": {
        "imu": [
            {"preset": "bmi088", "rate_hz": 500.0, "position_m": [0.9, 0.01, -0.02], "orientation_deg": [0, 0, 90]},
            {"preset": "adxl375", "rate_hz": 1000.0, "position_m": [1.2, 0.0, 0.0], "instance": 2},
        ],
        # instance 0 rides with IMU 0; instance 1 has no IMU: it rides with the tick's first HIL_SENSOR;
        # at 1 kHz the mags also sample at ticks without an IMU 0 sample
        "mag": [{"preset": "rm3100", "rate_hz": 1000.0, "instance": 1},
                {"preset": "lis3mdl", "rate_hz": 40.0, "instance": 0}],
        # instance 2 rides with IMU 2; this part reads nothing above 900 hPa: invalid on the pad, valid from about 60 m up
        "baro": [{"preset": "ms5611", "rate_hz": 100.0, "instance": 2, "position_m": [1.0, 0.0, 0.05],
                  "p_max_pa": 90000.0},
                 {"preset": "bmp388", "rate_hz": 50.0, "instance": 5}],
        # latencies that deliver across chunk boundaries; a high-g fix loss
        "gps": [{"preset": "ublox-m9", "rate_hz": 10.0, "latency_s": 0.0765, "max_accel_mps2": 5.0,
                 "reacquisition_s": 0.5, "position_m": [0.5, 0.0, 0.0]},
                {"preset": "matlab-gpssensor", "rate_hz": 5.0, "instance": 1, "latency_s": 0.2}],
    },
    "link": {"truth_rate_hz": 30.0, "state_quaternion_rate_hz": 7.0, "heartbeat_rate_hz": 3.0,
             "system_time_rate_hz": 0.5, "utc_start": "2026-08-25T09:30:00"},
}


def test_every_branch_of_the_tick_encoder_byte_for_byte():
    raw = shortened(None, 16.0, SUITE_EDGES)
    ref, be = assert_same_stream(raw, seed=5, chunk_ticks=777)
    for kind in ("HIL_STATE_QUATERNION", "HIL_GPS", "GPS_INPUT", "SYSTEM_TIME", "HEARTBEAT"):
        assert be.counts[kind] > 0, kind
    from emulator.link.mav import mavlink

    mav = mavlink.MAVLink(None)
    bits_seen = set()
    no_fix = baro2 = 0
    for dg in ref:
        for m in mav.parse_buffer(dg) or []:
            if m.get_type() == "HIL_SENSOR":
                bits_seen.add((m.id, m.fields_updated & 0x1FFF))
                baro2 += m.id == 2 and bool(m.fields_updated & 0x1A00)
            elif m.get_type() == "HIL_GPS" and m.fix_type == 0:
                no_fix += 1
    assert (2, 0x7) in bits_seen  # accelerometer only
    assert any(i == 0 and b & 0x1C0 for i, b in bits_seen) and any(b & 0x1A00 for _, b in bits_seen)
    assert no_fix > 0  # the high-g fix loss is in the stream
    assert 0 < baro2 < 1600  # of 16 s at 100 Hz: the barometer invalid on the pad, valid later


def test_no_gps_input_one_heartbeat_and_tiny_chunks():
    raw = shortened(None, 1.5, {"link": {"gps_input": False, "truth_rate_hz": 0.0, "system_time_rate_hz": 0.0}})
    _, be = assert_same_stream(raw, seed=2, chunk_ticks=1)
    assert "GPS_INPUT" not in be.counts and "SIM_STATE" not in be.counts and be.counts["HIL_GPS"] == 14  # 0.1 .. 1.4 s


def test_diverging_flight_ends_at_the_same_tick():
    raw = shortened(None, 12.0, {"aero": {"cd": 1e12}})
    _, be = assert_same_stream(raw, seed=1, chunk_ticks=5000)
    assert be.error and "not finite from t = 10.0" in be.error


def test_truth_at_point_rows_equals_the_one_tick_function():
    from sim.config import load_sim_config
    from sim.simulation import simulate

    traj = simulate(load_sim_config(shortened(None, 60.0)))
    rows = np.arange(0, len(traj.t_us), 97)
    for point in ((0.9, 0.01, -0.02), (1.3, 0.0, 0.0), None):
        got = truth_at_point_rows(traj, rows, point)
        for k, i in enumerate(rows.tolist()):
            ref = truth_at_point(traj.row(i), point)
            assert got["lat_rad"][k] == ref.lat_rad and got["lon_rad"][k] == ref.lon_rad
            assert got["alt_m"][k] == ref.alt_m
            assert got["v_ned_mps"][k].tolist() == ref.v_ned_mps.tolist()
            assert got["ned_m"][k].tolist() == ref.ned_m.tolist()


@pytest.mark.slow
def test_whole_thesis_flight_byte_for_byte():
    ref, be = assert_same_stream(load_config(None), seed=0)
    assert [e.name for e in be.events][-1] == "impact" and len(ref) > 100_000


@pytest.mark.slow
@pytest.mark.parametrize("path", PROFILES, ids=[p.stem for p in PROFILES])
def test_whole_profile_flights_byte_for_byte(path):
    assert_same_stream(load_config(path), seed=3)


def test_nan_free_figures_and_equal_run_flight_summaries():
    """`run_flight` in bulk and per tick: the same estimator summary and truth figures (the high-g profile:
    a GPS fix loss inside the flight, so the loss-window figures too)."""
    from rockethil.offline import run_flight

    raw = shortened(ROOT / "configs" / "profiles" / "highg_supersonic.toml", 20.0)
    a = run_flight(raw, 6, per_tick=True)
    b = run_flight(raw, 6)
    assert a[1].get("gps_accel_loss_s", 0) > 0
    for x, y in zip(a, b):
        assert x.keys() == y.keys()
        for k in x:
            same = x[k] == y[k] or (isinstance(x[k], float) and math.isnan(x[k]) and math.isnan(y[k]))
            assert same, (k, x[k], y[k])


def test_a_suite_without_imus_byte_for_byte():
    """No IMU: no HIL_SENSOR and so no SIM_STATE; the magnetometer and barometer samples have nothing to
    ride with (dropped, as per tick); GPS, HEARTBEAT, SYSTEM_TIME and HIL_STATE_QUATERNION still go."""
    raw = shortened(None, 3.0, {"sensors": {"imu": []}, "link": {"state_quaternion_rate_hz": 50.0}})
    _, be = assert_same_stream(raw, seed=9, chunk_ticks=1000)
    assert "HIL_SENSOR" not in be.counts and "SIM_STATE" not in be.counts
    assert be.counts["HIL_STATE_QUATERNION"] == 151 and be.counts["HIL_GPS"] == 29  # t = 1 ms, then every 20 ms
