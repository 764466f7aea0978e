"""MAVLink 2 signing with a key on both ends: unsigned, wrongly signed, tampered and replayed packets are
all rejected (and counted), packets from an unexpected system id are ignored, and nothing but the
expected peer commands the fins.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import time

import pytest

import harness

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402
from pymavlink.generator.mavcrc import x25crc  # noqa: E402

KEY = hashlib.sha256(b"rockethil fault tests").digest()
WRONG_KEY = hashlib.sha256(b"somebody else").digest()
SIGNING_EPOCH = 1420070400


def signer(key: bytes | None, system: int, component: int, link_id: int = 0):
    m = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
    if key is not None:
        m.signing.secret_key = key
        m.signing.sign_outgoing = True
        m.signing.link_id = link_id
        m.signing.timestamp = int((time.time() - SIGNING_EPOCH) * 100_000)
    return m


def parse(datagram: bytes) -> list:
    m = mavlink.MAVLink(None)
    m.robust_parsing = True
    return [x for x in (m.parse_buffer(datagram) or []) if x.get_type() != "BAD_DATA"]


class SignedCapture(list):
    """Signed datagrams and `t_unix_s`, the time they were signed: the local clock of an estimator that
    takes them as a live stream (`clocked`). A signed capture replayed more than a minute after it was
    made opens no new stream (the signing specification's rule, tests/faults/test_hostile_use.py)."""

    t_unix_s: float = 0.0


def resign(datagrams: list[bytes], key: bytes) -> SignedCapture:
    """The captured stream re-packed as the emulator would send it with a key (its system and component)."""
    t = time.time()
    mav = signer(key, *harness.EMULATOR_ID)
    out = SignedCapture(b"".join(bytes(msg.pack(mav)) for msg in parse(d)) for d in datagrams)
    out.t_unix_s = t
    return out


def clocked(est, stream):
    """The estimator with its signing clock at the time `stream` was signed (if it is a SignedCapture)."""
    est.decoder.clock_unix_s = getattr(stream, "t_unix_s", None)
    return est


def tamper(frame: bytes) -> bytes:
    """Change one payload byte of a signed frame and fix the CRC: well-formed, signature now wrong."""
    b = bytearray(frame)
    plen = b[1]
    b[10 + plen // 2] ^= 0x40
    crc = x25crc(bytes(b[1:10 + plen]))
    crc.accumulate(bytes([mavlink.mavlink_map[b[7] | b[8] << 8 | b[9] << 16].crc_extra]))
    b[10 + plen:12 + plen] = crc.crc.to_bytes(2, "little")
    return bytes(b)


def first_frame(datagram: bytes) -> bytes:
    import faultproxy as fp

    _m, _s, _c, _p, a, e = next(fp.walk_frames(datagram))
    return datagram[a:e]


def sensor_msg(t_us: int):
    return mavlink.MAVLink_hil_sensor_message(t_us, 30.0, 5.0, -40.0, 1.0, 1.0, 1.0, 0.2, 0.0, 0.4, 905.0, 0.0, 930.0,
                                              21.0, 0x1FFF, 0)


def frames(datagram: bytes) -> int:
    import faultproxy as fp

    return sum(1 for _ in fp.walk_frames(datagram))


@pytest.fixture(scope="module")
def signed_stream(captured):
    return resign(captured[0], KEY)


@pytest.fixture(scope="module")
def signed_clean(signed_stream):
    from estimator.pipeline import EstimatorOptions

    opts = harness.default_options()
    return harness.feed(signed_stream, EstimatorOptions(pad=opts.pad, signing_key=KEY),
                        clock_unix_s=signed_stream.t_unix_s)


def test_estimator_rejects_unsigned_forged_tampered_replayed(signed_stream, signed_clean):
    from estimator.pipeline import Estimator, EstimatorOptions

    _e0, s0 = signed_clean
    assert s0["link"]["unsigned_rejected"] == s0["link"]["bad_signature"] == s0["link"]["replayed"] == 0
    unsigned, forger = signer(None, *harness.EMULATOR_ID), signer(WRONG_KEY, *harness.EMULATOR_ID)
    est = clocked(Estimator(EstimatorOptions(pad=harness.default_options().pad, signing_key=KEY)), signed_stream)
    want = {"unsigned_rejected": 0, "bad_signature": 0, "replayed": 0}
    for k, d in enumerate(signed_stream):
        est.feed(d)
        if k < 3000 or k % 10:
            continue
        t = (est.t_us or 0) + 501
        hostile = [("unsigned_rejected", bytes(sensor_msg(t).pack(unsigned))),
                   ("bad_signature", bytes(sensor_msg(t).pack(forger))),
                   ("bad_signature", tamper(first_frame(d))),  # the frame just accepted, one byte changed
                   ("replayed", signed_stream[k - 2500])]  # 2.5 s old, correctly signed
        for counter, bad in hostile:
            n = frames(bad) if counter == "replayed" else 1
            want[counter] += n
            est.feed(bad)
    s = est.finish()
    for counter, n in want.items():
        assert s["link"][counter] == n, (counter, s["link"][counter], n)
    assert want["replayed"] > 1000
    # what got through is exactly the good stream: the same filter, bit for bit
    assert s["sensors"] == s0["sensors"]
    assert s["position_rms_m"] == pytest.approx(s0["position_rms_m"], abs=1e-9)
    assert s["runs"] == 1


@pytest.mark.parametrize("with_key", [False, True], ids=["unsigned-link", "signed-link"])
def test_estimator_ignores_unexpected_system_id(captured, signed_stream, with_key):
    """The estimator locks onto the sender of the first HIL_SENSOR (the emulator, 250/51): a well-formed (and,
    with a key, correctly signed) HIL_SENSOR from system 42 is counted as foreign and ignored."""
    from estimator.pipeline import Estimator, EstimatorOptions

    stream = signed_stream if with_key else captured[0]
    other = signer(KEY if with_key else None, 42, 51)
    pad = harness.default_options().pad
    est = clocked(Estimator(EstimatorOptions(pad=pad, signing_key=KEY if with_key else None)), stream)
    sent = 0
    for k, d in enumerate(stream):
        est.feed(d)
        if k >= 3000 and k % 10 == 0:
            est.feed(bytes(sensor_msg((est.t_us or 0) + 501).pack(other)))
            sent += 1
    s = est.finish()
    _e, s0 = harness.feed(stream, EstimatorOptions(pad=pad, signing_key=KEY if with_key else None),
                          clock_unix_s=getattr(stream, "t_unix_s", None))
    assert s["link"]["sensor_received"] == s0["link"]["sensor_received"], "system 42's samples were taken"
    assert s["link"]["foreign_sender"] == sent > 1000 and s0["link"]["foreign_sender"] == 0
    assert s["link"]["sender"] == list(harness.EMULATOR_ID)
    assert s["link"]["unsigned_rejected"] == s["link"]["bad_signature"] == s["link"]["replayed"] == 0
    assert s["sensors"] == s0["sensors"]
    assert s["position_rms_m"] == pytest.approx(s0["position_rms_m"], abs=1e-9)  # the same filter, bit for bit


def test_estimator_pinned_sender_ignores_everyone_else(captured):
    """With the sender pinned (`rockethil estimate --sysid 42 --compid 51`), the emulator's own stream is
    foreign: nothing is fused, everything is counted."""
    from estimator.pipeline import Estimator

    est = Estimator(harness.default_options())
    est.decoder.expect_sender((42, 51))
    for d in captured[0][:3000]:
        est.feed(d)
    s = est.finish()
    assert s["link"]["sensor_received"] == 0 and s["link"]["messages"] == 0
    assert s["link"]["foreign_sender"] == sum(frames(d) for d in captured[0][:3000])
    assert s["link"]["sender"] == [42, 51]


def test_emulator_receiver_rejects_all_but_the_signed_peer():
    """The emulator's command receive path with a key: exact accounting per kind of hostile packet."""
    from emulator.link.mav import new_mav
    from emulator.link.receive import Receiver
    from emulator.link.signing import setup

    mav = new_mav(1, 51)
    setup(mav, KEY)
    rx = Receiver(mav, key=KEY, accept_system=1, own=(1, 51))
    peer, unsigned, forger, foreign = signer(KEY, 1, 1), signer(None, 1, 1), signer(WRONG_KEY, 1, 1), signer(KEY, 42, 1)
    accepted = 0
    last_good = None
    for k in range(2000):
        ok = mavlink.MAVLink_hil_actuator_controls_message(k, [0.5] * 16, 129, 1)
        evil = mavlink.MAVLink_hil_actuator_controls_message(k, [-1.0] * 16, 129, 1)
        good = bytes(ok.pack(peer))
        accepted += len(rx.feed(good))
        for bad in (bytes(evil.pack(unsigned)), bytes(evil.pack(forger)), tamper(good), bytes(evil.pack(foreign))):
            assert rx.feed(bad) == []
        if last_good is not None:
            assert rx.feed(last_good) == []  # replayed
        last_good = good
    st = rx.stats.summary()
    assert accepted == 2000
    assert st["rejected"] == {"unsigned": 2000, "bad_signature": 4000, "replayed": 1999, "foreign_system": 2000}


def test_signed_emulator_and_estimator_processes_under_attack(tmp_path):
    """Real processes, both with the key: the test is the autopilot (system 1) and the attacker at once.

    Legitimate: signed armed HIL_ACTUATOR_CONTROLS (pitch +0.5). Hostile, to the emulator's command port:
    unsigned, wrongly signed, tampered, replayed, and correctly signed from system 42; to the estimator:
    unsigned and wrongly signed HIL_SENSOR (tampered / replayed / system 42 there: the in-process tests)."""
    keyfile = tmp_path / "key.bin"
    keyfile.write_bytes(KEY)
    est_port, cmd_port = harness.free_udp_port(), harness.free_udp_port()
    est = harness.Estimate(tmp_path, est_port, rrd=False, idle_timeout=3.0, extra=["--signing-key", str(keyfile)])
    emu = None
    tap = harness.udp_socket()
    try:
        est.wait_ready()
        argv = harness.emulate_argv(est_port, duration=10.0, speed="2", summary=tmp_path / "emu.json",
                                    extra=["--listen", f"127.0.0.1:{cmd_port}", "--signing-key", str(keyfile),
                                           "--config", str(harness.QUICK_CONFIG), "--tlog", str(tmp_path / "emu.tlog")])
        emu = harness.start(argv)
        peer, unsigned, forger = signer(KEY, 1, 1), signer(None, 1, 1), signer(WRONG_KEY, 1, 1)
        foreign = signer(KEY, 42, 1)
        est_unsigned, est_forger = signer(None, *harness.EMULATOR_ID), signer(WRONG_KEY, *harness.EMULATOR_ID)
        n = {"legit": 0, "emu_hostile": 0, "est_hostile": 0}
        last = None
        time.sleep(4.0)  # the emulator is up and streaming by now (it exits on its own at 10 s of flight)
        t_end = time.monotonic() + 60
        while emu.poll() is None and n["legit"] < 400 and time.monotonic() < t_end:
            k = n["legit"]
            good = bytes(mavlink.MAVLink_hil_actuator_controls_message(k, [0.0, 0.5] + [0.0] * 14, 129, 1).pack(peer))
            evil = mavlink.MAVLink_hil_actuator_controls_message(k, [-1.0] * 16, 129, 1)
            tap.sendto(good, ("127.0.0.1", cmd_port))
            n["legit"] += 1
            for bad in (bytes(evil.pack(unsigned)), bytes(evil.pack(forger)), tamper(good), bytes(evil.pack(foreign))):
                tap.sendto(bad, ("127.0.0.1", cmd_port))
                n["emu_hostile"] += 1
            if last is not None:
                tap.sendto(last, ("127.0.0.1", cmd_port))
                n["emu_hostile"] += 1
            last = good
            t_fake = int(time.monotonic() * 1e6)
            for bad in (bytes(sensor_msg(t_fake).pack(est_unsigned)), bytes(sensor_msg(t_fake).pack(est_forger))):
                tap.sendto(bad, ("127.0.0.1", est_port))
                n["est_hostile"] += 1
            time.sleep(0.005)
        _o, err = harness.communicate(emu, 120)
        assert emu.returncode == 0, err[-2000:]
        assert est.wait(60) == 0, est.stderr[-2000:]
    finally:
        tap.close()
        if emu is not None:
            harness.stop(emu)
        est.kill()
    assert n["legit"] >= 100
    e = json.loads((tmp_path / "emu.json").read_text())
    rej = e["received"]["rejected"]
    assert e["commands"]["received"] == n["legit"]  # only the peer's commands reached the fins
    assert e["commands"]["applied"] == n["legit"]
    assert rej["unsigned"] == rej["foreign_system"] == n["legit"]
    assert rej["bad_signature"] == 2 * n["legit"]
    assert rej["replayed"] == n["legit"] - 1
    s = json.loads(est.summary.read_text())
    link = s["link"]
    assert link["unsigned_rejected"] == n["legit"]
    assert link["bad_signature"] == n["legit"]
    assert s["runs"] == 1 and s["position_rms_m"] <= 5.0
    assert link["sensor_received"] == e["ticks"]  # the emulator's samples, and nothing else
