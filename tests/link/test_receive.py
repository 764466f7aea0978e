"""Robust reception and signing: malformed datagrams, per-datagram parser reset, signed commands."""

import hashlib

from emulator.link import signing
from emulator.link.mav import new_mav
from emulator.link.receive import Receiver

from linkhelpers import mavlink


def autopilot(sysid=1, compid=1, key=None, link_id=0):
    m = mavlink.MAVLink(None, sysid, compid)
    if key is not None:
        signing.setup(m, key, link_id)
    return m


def actuator(ap, t=1000, armed=True):
    msg = mavlink.MAVLink_hil_actuator_controls_message(t, [0.5] + [0.0] * 15, 129 if armed else 1, 1)
    buf = msg.pack(ap)
    ap.seq = (ap.seq + 1) % 256
    return buf


def receiver(key=None, accept=1):
    return Receiver(new_mav(1, 51), key=key, accept_system=accept, own=(1, 51))


def test_garbage_truncated_badcrc_unknown_do_not_corrupt_next_packet():
    rx = receiver()
    ap = autopilot()
    good = actuator(ap)
    assert len(rx.feed(good)) == 1
    assert rx.feed(b"\x00\x01garbage\xff" * 5) == []
    assert rx.feed(good[:-7]) == []  # truncated
    bad = bytearray(actuator(ap))
    bad[12] ^= 0xFF
    assert rx.feed(bytes(bad)) == []  # bad CRC
    # a well-formed packet with a message id outside the dialect (id 0xABCDE)
    unk = bytearray(actuator(ap))
    unk[7:10] = bytes([0xDE, 0xBC, 0x0A])
    assert rx.feed(bytes(unk)) == []
    assert rx.feed(b"\xfd\x30") == []  # a start marker and half a header
    got = rx.feed(actuator(ap, t=2000))  # the next good packet survives all of that
    assert len(got) == 1 and got[0].time_usec == 2000
    st = rx.stats
    assert st.truncated >= 2 and st.bad_crc == 1 and st.unknown_msg == 1 and st.garbage >= 1
    assert st.accepted["HIL_ACTUATOR_CONTROLS"] == 2


def test_truncated_then_good_in_stream_mode_resyncs():
    rx = receiver()
    ap = autopilot()
    data = actuator(ap, 1)[:-5] + actuator(ap, 2) + actuator(ap, 3)
    got = rx.feed(data, stream=True)
    # the truncated packet swallows the start of the next one at most; the last always gets through
    assert [m.time_usec for m in got][-1] == 3


def test_foreign_system_and_own_echo_ignored():
    rx = receiver(accept=1)
    assert rx.feed(actuator(autopilot(sysid=7))) == []
    assert rx.feed(actuator(autopilot(sysid=1, compid=51))) == []
    assert rx.stats.foreign_system == 1 and rx.stats.own_echo == 1
    assert len(receiver(accept=0).feed(actuator(autopilot(sysid=7)))) == 1


def test_signing_accepts_good_rejects_unsigned_wrong_key_and_replay():
    key = signing.passphrase_key("rocket")
    rx = receiver(key=key)
    good_ap = autopilot(key=key)
    p1 = actuator(good_ap, 1)
    assert len(rx.feed(p1)) == 1
    assert rx.feed(actuator(autopilot(), 2)) == []  # unsigned
    assert rx.feed(actuator(autopilot(key=hashlib.sha256(b"other").digest()), 3)) == []  # wrong key
    assert rx.feed(p1) == []  # replay of a good packet
    assert len(rx.feed(actuator(good_ap, 4))) == 1
    st = rx.stats
    assert (st.unsigned_rejected, st.badsig_rejected, st.replay_rejected) == (1, 1, 1)
    assert st.accepted["HIL_ACTUATOR_CONTROLS"] == 2


def test_forged_future_timestamp_does_not_lock_out_the_peer():
    key = signing.passphrase_key("rocket")
    rx = receiver(key=key)
    ap = autopilot(key=key)
    assert len(rx.feed(actuator(ap, 1))) == 1
    forger = autopilot(key=b"\x01" * 32)
    forger.signing.timestamp = ap.signing.timestamp + 10**9  # far future, same stream (link 0, 1/1)
    assert rx.feed(actuator(forger, 2)) == []
    assert len(rx.feed(actuator(ap, 3))) == 1  # the real autopilot still gets in


def test_key_file_raw_and_passphrase(tmp_path):
    raw = bytes(range(32))
    (tmp_path / "k.bin").write_bytes(raw)
    assert signing.load_key(tmp_path / "k.bin") == raw
    (tmp_path / "k.txt").write_text("my secret\n")
    assert signing.load_key(tmp_path / "k.txt") == hashlib.sha256(b"my secret").digest()


def test_outgoing_is_signed_and_verifiable():
    key = signing.passphrase_key("rocket")
    m = new_mav(1, 51)
    signing.setup(m, key)
    buf = mavlink.MAVLink_heartbeat_message(9, 8, 0, 0, 4, 3).pack(m)
    assert buf[2] & 1
    assert signing.signature_valid(key, buf)
    gcs = mavlink.MAVLink(None, 255, 190)
    signing.setup(gcs, key)
    gcs.robust_parsing = True
    assert [x.get_type() for x in gcs.parse_buffer(buf)] == ["HEARTBEAT"]
