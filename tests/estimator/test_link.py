"""Decoding, stream handling and signing with real pymavlink packets (GIVEN/WHEN/THEN)."""

import hashlib
import os

import numpy as np

import synth
from estimator.decode import ANY_SENDER, Decoder, GpsFix, SensorTick, load_signing_key
from rockethil.signing_rules import now_timestamp
from estimator.pipeline import Estimator, EstimatorOptions

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402


def _sensor(t_us, fu=0x3F | 0x1C0 | 0x1A00, inst=0):
    return mavlink.MAVLink_hil_sensor_message(t_us, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0.2, 0.01, 0.4, 1013.25, 0, 0,
                                              15.0, fu, inst)


def test_units_are_converted_to_si():
    mav = mavlink.MAVLink(None, 1, 51)
    d = Decoder(sender=ANY_SENDER)
    (tk,) = d.decode(_sensor(5000).pack(mav))
    assert isinstance(tk, SensorTick)
    assert tk.t_us == 5000 and tk.instance == 0
    np.testing.assert_allclose(tk.mag_uT, (20.0, 1.0, 40.0), rtol=1e-6)  # gauss -> uT
    assert abs(tk.pressure_pa - 101325.0) < 1e-2  # hPa -> Pa
    (tk,) = d.decode(_sensor(6000, fu=0x3F).pack(mav))
    assert tk.mag_uT is None and tk.pressure_pa is None  # bits not set: no sample


def test_clipped_hil_gps_velocity_is_marked_and_gps_input_is_full_range():
    mav = mavlink.MAVLink(None, 1, 51)
    hg = mavlink.MAVLink_hil_gps_message(1000, 3, 386000000, 336000000, 930000, 127, 250, 65534, 32767, 100, -32767,
                                         65535, 12, 0, 0)
    gi = mavlink.MAVLink_gps_input_message(1000, 0, 0, 0, 0, 3, 386000000, 336000000, 930.0, 1, 1, 400.0, 1.0, -350.0,
                                           0.05, 1.27, 2.5, 12, 0)
    a, b = Decoder(sender=ANY_SENDER).decode(hg.pack(mav) + gi.pack(mav))
    assert isinstance(a, GpsFix) and a.vel_clipped and a.v_ned_mps is None
    assert a.eph_m == 1.27 and a.alt_m == 930.0
    assert b.v_ned_mps == (400.0, 1.0, -350.0) and abs(b.sacc_mps - 0.05) < 1e-6


def test_malformed_datagrams_are_counted_and_do_not_swallow_the_next():
    mav = mavlink.MAVLink(None, 1, 51)
    good = _sensor(1000).pack(mav)
    d = Decoder(sender=ANY_SENDER)
    assert d.decode(good[:20]) == []  # truncated
    bad_crc = bytearray(good)
    bad_crc[15] ^= 0xFF
    assert d.decode(bytes(bad_crc)) == []
    assert d.decode(b"\x00garbage\xff" * 3) == []
    (tk,) = d.decode(_sensor(2000).pack(mav))
    assert tk.t_us == 2000
    assert d.c.malformed >= 3


def _signed_sender(key):
    mav = mavlink.MAVLink(None, 1, 51)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = now_timestamp()  # a fresh stream (an old one is refused: test_signing_ages)
    return mav


def test_signing_rejects_unsigned_wrong_key_and_replays(tmp_path):
    (tmp_path / "k.txt").write_text("secret passphrase\n")
    key = load_signing_key(tmp_path / "k.txt")
    assert key == hashlib.sha256(b"secret passphrase").digest()
    (tmp_path / "raw.key").write_bytes(bytes(range(32)))
    assert load_signing_key(tmp_path / "raw.key") == bytes(range(32))
    d = Decoder(signing_key=key, sender=ANY_SENDER)
    good = _sensor(1000).pack(_signed_sender(key))
    assert len(d.decode(good)) == 1
    assert d.decode(good) == []  # replayed (same timestamp)
    assert d.decode(_sensor(2000).pack(mavlink.MAVLink(None, 1, 51))) == []  # unsigned
    assert d.decode(_sensor(3000).pack(_signed_sender(b"x" * 32))) == []  # wrong key
    c = d.c
    assert (c.replayed, c.unsigned_rejected, c.bad_signature) == (1, 1, 1)


def _short_flight():
    return synth.generate(synth.SynthConfig(rail_s=4.0, boost_s=3.0, coast_s=3.0, imu_hz=250.0))


def test_duplicates_reordering_loss_and_restart_are_handled():
    """GIVEN a stream with every 7th datagram duplicated, pairs swapped and 2 % lost, then the run restarted
    WHEN fed THEN no sample is fused twice, counters match, the estimate stays good and a second run begins."""
    s = _short_flight()
    rng = np.random.default_rng(0)
    dg = list(s.datagrams)
    out = []
    i = 0
    lost = 0
    while i < len(dg):
        if i > 10 and rng.random() < 0.02:
            lost += 1
            i += 1
            continue
        if i % 50 == 25 and i + 1 < len(dg):
            out += [dg[i + 1], dg[i]]  # reordered: dg[i] arrives late
            i += 2
            continue
        out.append(dg[i])
        if i % 7 == 0:
            out.append(dg[i])
        i += 1
    est = Estimator(EstimatorOptions(pad=(s.cfg.lat_deg, s.cfg.lon_deg, s.cfg.alt_m)))
    used = sum(est.feed(d) for d in out)
    r = est.summary_dict()
    link = r["link"]
    assert link["sensor_duplicates"] > 0.9 * len(dg) / 7 * 0.95
    assert link["sensor_late"] > 0
    assert used == link["sensor_received"] - link["sensor_duplicates"] - link["sensor_late"]
    assert link["sensor_lost"] >= lost
    assert r["position_rms_m"] < 1.0
    assert r["runs"] == 1
    for d in s.datagrams[:2000]:  # the sender restarts (RESET bit, time back to the start)
        est.feed(d)
    r = est.finish()
    assert r["runs"] == 2 and r["link"]["restarts"] == 1


def test_importing_and_running_the_estimator_never_imports_sim(tmp_path):
    import subprocess
    import sys

    code = (
        "import sys, estimator.cli, estimator.pipeline, estimator.rerun_log\n"
        "from estimator.pipeline import Estimator\n"
        "from estimator import tlog\n"
        "e = Estimator()\n"
        "for d in tlog.datagrams(sys.argv[1]):\n"
        "    e.feed(d)\n"
        "e.finish()\n"
        "bad = [m for m in sys.modules if m == 'sim' or m.startswith('sim.') or m.startswith('emulator')]\n"
        "assert not bad, bad\n"
        "assert e.summary.rows, 'no truth compared'\n"
    )
    tl = os.path.join(os.path.dirname(__file__), "..", "data", "thesis_first25s.tlog.gz")
    res = subprocess.run([sys.executable, "-c", code, tl], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
