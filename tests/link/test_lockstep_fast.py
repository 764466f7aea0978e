"""The unpaced lockstep loop (`Emulator._run_lockstep`) against the tick-by-tick path (`Emulator.step`): the
same bytes on the wire, datagram for datagram, for the same seed and the same autopilot answers; its reply
decoder (`lockstep.whole_replies`, `lockstep.ReplyFeed`) against pymavlink's; the benchmark autopilot's reply
frames against pymavlink's; the TCP transport's reads."""

from __future__ import annotations

import hashlib
import random
import socket
import struct
import sys
import threading
import time
from pathlib import Path

import pytest

from emulator.link.emulator import Emulator
from emulator.link.lockstep import ReplyFeed, whole_replies
from emulator.link.mav import new_mav
from emulator.link.receive import Receiver
from emulator.link.transport import LinkClosed, TcpServerTransport, Transport
from rockethil.config import load_config

from linkhelpers import mavlink
from livehelpers import CONFIG

ROOT = Path(__file__).resolve().parents[2]
EMU_ID = (250, 51)  # the emulator's default system / component id (LinkConfig)


class ScriptedAutopilot(Transport):
    """PX4's side of lockstep, in this process and deterministic: it decodes what the emulator sends with
    pymavlink (a stream parser for a stream link, one per datagram otherwise) and answers every id-0
    HIL_SENSOR after the first `silent` (PX4's start-up) with one HIL_ACTUATOR_CONTROLS stamped with that
    sensor time, ready at the emulator's next read. The answers arm at `arm_us`, command fins that change
    every 40 ms and disarm at `disarm_us`; along the way come a SET_MESSAGE_INTERVAL for
    HIL_STATE_QUATERNION, heartbeats, garbage, a frame with a bad CRC, a foreign system's frame, an answer
    split over two reads, and two answers in one read."""

    name = "scripted autopilot"

    def __init__(self, stream: bool, silent: int = 6, arm_us: int = 600_000, disarm_us: int = 1_800_000,
                 stop_after: int | None = None):
        self.stream = stream
        self.silent, self.arm_us, self.disarm_us, self.stop_after = silent, arm_us, disarm_us, stop_after
        self.mav = mavlink.MAVLink(None, 1, 1)
        self.foreign = mavlink.MAVLink(None, 7, 1)
        self.parser = mavlink.MAVLink(None, 255, 190)
        self.parser.robust_parsing = True
        self.sensors = 0
        self.replies = 0
        self.sent: list[bytes] = []  # what the emulator sent, one entry per send
        self.queue: list[bytes] = []  # chunks for the emulator's next read
        self.carry = b""  # the second half of a split answer, for the read after next

    def _pack(self, msg, mav=None) -> bytes:
        mav = mav or self.mav
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return buf

    def _answer(self, t_us: int) -> list[bytes]:
        armed = self.arm_us <= t_us < self.disarm_us
        k = t_us // 40_000
        controls = [0.3 * (k % 5 - 2) / 2, 0.8 * ((k % 3) - 1), -0.4 + 0.1 * (k % 7)] + [0.0] * 13
        reply = self._pack(mavlink.MAVLink_hil_actuator_controls_message(t_us, controls, 129 if armed else 1, 1))
        n = self.replies = self.replies + 1
        out = [reply]
        if n == 3:
            # HIL_STATE_QUATERNION every 7 ms: due at ticks that carry no sensor sample (PX4 profile: IMU every 4 ms)
            out.insert(0, self._pack(mavlink.MAVLink_command_long_message(EMU_ID[0], EMU_ID[1], 511, 0, 115, 7000,
                                                                         0, 0, 0, 0, 0)))
        if n % 50 == 0:
            out.append(self._pack(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)))
        if n % 97 == 0:
            out.insert(0, b"\x01\x02garbage\x00")
        if n % 89 == 0:  # a copy of the answer with its CRC broken, then the answer
            bad = bytearray(reply)
            bad[-1] ^= 0x5A
            out.insert(0, bytes(bad))
        if n % 83 == 0:
            out.append(self._pack(mavlink.MAVLink_hil_actuator_controls_message(t_us, [1.0] * 16, 129, 1), self.foreign))
        return out

    def send(self, data: bytes) -> None:
        self.sent.append(bytes(data))
        if not self.stream:
            self.parser.buf, self.parser.buf_index = bytearray(), 0
        for m in self.parser.parse_buffer(data) or []:
            if m.get_type() != "HIL_SENSOR" or m.id != 0:
                continue
            self.sensors += 1
            if self.sensors <= self.silent or (self.stop_after is not None and self.replies >= self.stop_after):
                continue
            frames = self._answer(m.time_usec)
            n = self.replies
            if self.stream and n % 61 == 0:  # an answer split over two reads
                whole = b"".join(frames)
                self.queue.append(whole[:17])
                self.carry = whole[17:]
            elif self.stream and n % 67 == 1 and self.queue:  # two answers in one read
                self.queue[-1] += b"".join(frames)
            elif self.stream:
                self.queue.append(b"".join(frames))
            else:
                self.queue.extend(frames)

    def recv(self, timeout: float = 0.0) -> list[bytes]:
        out, self.queue = self.queue, []
        if self.carry:
            self.queue.append(self.carry)
            self.carry = b""
        if not out and timeout > 0:
            time.sleep(min(timeout, 0.001))
        return out


#: heartbeats and SYSTEM_TIME off the 4 ms grid of the PX4 profile's IMU too (the defaults, 1 Hz, fall on it)
OFF_GRID = {"link": {"heartbeat_rate_hz": 3.0, "system_time_rate_hz": 3.0}}


def lockstep_run(fast: bool, stream: bool, duration_s: float = 2.4, **kw):
    ap = ScriptedAutopilot(stream, **kw)
    emu = Emulator(load_config(CONFIG, overrides=OFF_GRID), seed=3, transport=ap, speed=None, lockstep=True, px4=stream,
                   duration_s=duration_s)
    emu.fast_lockstep = fast
    s = emu.run()
    return ap, emu, s


#: summary entries that are wall-clock measurements, not results
_CLOCK = ("wall_time_s", "cpu_time_s", "cpu_share", "rate_wall_hz", "tick_thread", "drain")


def comparable(s: dict) -> dict:
    s = {k: v for k, v in s.items() if k not in _CLOCK}
    s["lockstep"] = {k: v for k, v in s["lockstep"].items() if k != "wait_s"}
    return s


@pytest.mark.parametrize("stream, disarm_us", [(True, 1_800_000), (False, 10**9)],
                         ids=["px4-stream-disarms", "rockethil-datagrams-armed-to-the-end"])
def test_fast_lockstep_sends_the_same_bytes_as_the_tick_path(stream, disarm_us):
    ap_tick, emu_tick, s_tick = lockstep_run(False, stream, disarm_us=disarm_us)
    ap_fast, emu_fast, s_fast = lockstep_run(True, stream, disarm_us=disarm_us)
    # what the scripted autopilot did is what the test means: armed fins, requests, junk, all read
    assert s_tick["commands"]["applied"] > 100 and s_tick["commands"]["disarmed"] > 100
    assert s_tick["sent"]["HIL_STATE_QUATERNION"] > 300 and s_tick["commands"]["command_long"] == 1
    assert s_tick["sent"]["HEARTBEAT"] >= 7
    rx = s_tick["received"]
    assert rx["malformed"]["bad_crc"] >= 1 and rx["malformed"]["garbage"] >= 1
    assert rx["rejected"]["foreign_system"] >= 1 and s_tick["peer_heartbeats"] >= 1
    assert s_tick["lockstep"]["free_run_steps"] == ap_tick.silent + 1
    assert ap_tick.replies == s_tick["lockstep"]["replies"]  # the run's end read the last answers too
    # the same datagrams, in the same order (the byte stream, and where each send cuts it)
    n_fast, n_tick = len(ap_fast.sent), len(ap_tick.sent)
    assert n_fast == n_tick > 500
    tick = [hashlib.sha256(d).hexdigest() for d in ap_tick.sent]
    fast = [hashlib.sha256(d).hexdigest() for d in ap_fast.sent]
    first_difference = next((i for i, (a, b) in enumerate(zip(fast, tick)) if a != b), None)
    assert first_difference is None
    assert comparable(s_fast) == comparable(s_tick)
    assert (emu_fast.servo.state_rad == emu_tick.servo.state_rad).all() and emu_fast.armed == (disarm_us > 2_400_000)
    assert emu_fast._reply_feed.fast_chunks > 0.9 * s_fast["lockstep"]["replies"]  # the decoder's short cut ran
    assert emu_tick._reply_feed.fast_chunks == 0


def test_fast_lockstep_on_a_different_seed_differs():
    """The comparison above can fail: another seed's stream is not the same."""
    ap, _, _ = lockstep_run(True, True, duration_s=0.2)
    emu = Emulator(load_config(CONFIG), seed=4, transport=(ap4 := ScriptedAutopilot(True)), speed=None, lockstep=True,
                   px4=True, duration_s=0.2)
    emu.run()
    assert len(ap.sent) == len(ap4.sent) and ap.sent != ap4.sent


@pytest.mark.parametrize("fast", [True, False], ids=["fast", "tick"])
def test_stop_while_waiting_sends_no_unanswered_step(fast):
    """Ctrl-C while the emulator waits for an answer that does not come: the run ends without sending
    the next HIL_SENSOR (sending it before the answer would break PX4's lockstep)."""
    ap = ScriptedAutopilot(True, silent=2, stop_after=40)
    emu = Emulator(load_config(CONFIG), seed=3, transport=ap, speed=None, lockstep=True, px4=True, duration_s=30.0)
    emu.fast_lockstep = fast
    threading.Timer(0.8, lambda: setattr(emu, "stop_requested", True)).start()
    s = emu.run()
    ls = s["lockstep"]
    assert s["interrupted"] and not s["error"]
    assert ls["replies"] == 40 and ls["credits_left"] == 0
    assert ls["lockstep_steps"] == ls["replies"] - ls["credits_left"]  # every step after the first answer released
    assert ap.sensors == ls["free_run_steps"] + ls["lockstep_steps"]


# ------------------------------------------------------------------ the reply decoder
def _hac(mav, t_us, controls, mode, flags=1):
    buf = mavlink.MAVLink_hil_actuator_controls_message(t_us, controls, mode, flags).pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return buf


def _same_message(a, b) -> None:
    va, vb = dict(vars(a)), dict(vars(b))
    ha, hb = va.pop("_header"), vb.pop("_header")
    assert vars(ha) == vars(hb)
    assert va == vb
    assert type(a) is type(b) and a.get_msgbuf() == b.get_msgbuf()


def test_whole_replies_builds_what_pymavlink_decodes():
    rng = random.Random(1)
    ap = mavlink.MAVLink(None, 1, 1)
    frames = [_hac(ap, 0, [0.0] * 16, 0, 0),  # payload truncated to one byte
              _hac(ap, 4000, [0.0] * 16, 1),
              _hac(ap, 2**63 + 5, [0.5, -1.0] + [0.0] * 14, 129),
              _hac(ap, 12_345_678, [rng.uniform(-2, 2) for _ in range(16)], 128, 0)]
    assert len(frames[0]) < len(frames[1])
    chunk = b"".join(frames)
    ours = whole_replies(chunk, 1, EMU_ID)
    ref = decoder_messages(chunk)
    assert len(ours) == len(ref) == 4
    for a, b in zip(ours, ref):
        _same_message(a, b)
    assert whole_replies(chunk, 0, EMU_ID) is not None  # any sender accepted


def decoder_messages(chunk):
    m = mavlink.MAVLink(None, 255, 190)
    m.robust_parsing = True
    return m.parse_buffer(chunk) or []


def test_whole_replies_leaves_everything_else_to_the_receiver():
    ap = mavlink.MAVLink(None, 1, 1)
    good = _hac(ap, 4000, [0.1] * 16, 129)
    bad_crc = bytearray(good)
    bad_crc[-2] ^= 1
    hb = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(ap)
    signer = mavlink.MAVLink(None, 1, 1)
    signer.signing.secret_key = bytes(32)
    signer.signing.sign_outgoing = True
    signed = _hac(signer, 4000, [0.1] * 16, 129)
    echo = _hac(mavlink.MAVLink(None, *EMU_ID), 4000, [0.1] * 16, 129)
    foreign = _hac(mavlink.MAVLink(None, 9, 1), 4000, [0.1] * 16, 129)
    for chunk in [b"", good[:-1], good + good[:5], b"\x00" + good, bytes(bad_crc), hb, good + hb, signed, echo,
                  foreign, mavlink.MAVLink(None, 1, 1).hil_actuator_controls_encode(1, [0.0] * 16, 1, 1).pack(
                      ap, force_mavlink1=True)]:
        assert whole_replies(chunk, 1, EMU_ID) is None, chunk


def test_reply_feed_counts_as_the_receiver_does():
    """The same chunks through `ReplyFeed` and through `Receiver.feed` alone: the same messages and the same
    counters, for a stream (a frame split over chunks, garbage, other messages) and for datagrams."""
    ap = mavlink.MAVLink(None, 1, 1)
    frames = [_hac(ap, 4000 * k, [0.01 * k] * 16, 129 if k % 3 else 1) for k in range(40)]
    hb = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(ap)
    chunks = [frames[0], frames[1] + frames[2], frames[3][:20], frames[3][20:], b"junk" + frames[4], frames[5] + hb,
              hb + frames[6]] + frames[7:]
    for stream in (True, False):
        rx_a = Receiver(new_mav(*EMU_ID), key=None, accept_system=1, own=EMU_ID)
        rx_b = Receiver(new_mav(*EMU_ID), key=None, accept_system=1, own=EMU_ID)
        feed = ReplyFeed(rx_a)
        got_a = [m for c in chunks for m in feed(c, stream)]
        got_b = [m for c in chunks for m in rx_b.feed(c, stream=stream)]
        assert len(got_a) == len(got_b) >= 36
        for a, b in zip(got_a, got_b):
            _same_message(a, b)
        assert rx_a.stats.summary() == rx_b.stats.summary()
        assert rx_a.mav.total_bytes_received == rx_b.mav.total_bytes_received
        assert rx_a.mav.total_packets_received == rx_b.mav.total_packets_received
        assert feed.fast_chunks >= 33


def test_reply_feed_with_a_signing_key_goes_through_the_receiver():
    key = hashlib.sha256(b"k").digest()
    emu_mav = new_mav(*EMU_ID)
    rx = Receiver(emu_mav, key=key, accept_system=1, own=EMU_ID)
    feed = ReplyFeed(rx)
    ap = mavlink.MAVLink(None, 1, 1)
    unsigned = _hac(ap, 4000, [0.0] * 16, 1)
    assert feed(unsigned, True) == [] and rx.stats.unsigned_rejected == 1 and feed.fast_chunks == 0


# ------------------------------------------------------------------ the benchmark's autopilot
def test_bench_autopilot_reply_is_pymavlinks_frame():
    sys.path.insert(0, str(ROOT / "tools"))
    try:
        import bench_link
    finally:
        sys.path.remove(str(ROOT / "tools"))
    rng = random.Random(2)
    for controls, mode, flags in [((0.0,) * 16, 1, 1), ((0.0,) * 16, 0, 0), (tuple(rng.uniform(-1, 1) for _ in range(16)), 129, 1)]:
        packer = bench_link.ReplyPacker(controls=controls, mode=mode, flags=flags)
        mav = mavlink.MAVLink(None, 1, 1)
        for t in [0, 1, 4000, 2**40 + 3, 2**64 - 1] * 60:  # past a sequence number wrap
            assert packer.pack(t) == _hac(mav, t, list(controls), mode, flags)


# ------------------------------------------------------------------ TCP reads
def test_tcp_recv_reads_what_arrived_and_reports_the_close():
    with TcpServerTransport(("127.0.0.1", 0)) as tr:
        client = socket.create_connection(tuple(tr.local))
        tr.accept(5.0)
        assert tr.recv(0.0) == []
        payload = bytes(range(256)) * 1000  # 256 kB: more than one read
        sender = threading.Thread(target=client.sendall, args=(payload,))
        sender.start()
        got = b""
        t_end = time.monotonic() + 10
        while len(got) < len(payload) and time.monotonic() < t_end:
            got += b"".join(tr.recv(0.05))
        sender.join(10)
        assert got == payload
        client.sendall(b"tail")
        client.close()
        got = b""
        with pytest.raises(LinkClosed):
            for _ in range(100):
                got += b"".join(tr.recv(0.05))
        assert got == b"tail"
        tr.send(b"")  # nothing to send: no error


def test_tcp_send_of_a_large_block_reaches_a_slow_reader():
    with TcpServerTransport(("127.0.0.1", 0), send_timeout_s=10.0) as tr:
        client = socket.create_connection(tuple(tr.local))
        tr.accept(5.0)
        block = struct.pack("<I", 7) * 2_000_000  # 8 MB: more than the socket buffers take at once
        got = bytearray()

        def read():
            while len(got) < len(block):
                data = client.recv(1 << 16)
                if not data:
                    return
                got.extend(data)
                time.sleep(0.0005)

        t = threading.Thread(target=read)
        t.start()
        tr.send(block)
        t.join(20)
        client.close()
        assert bytes(got) == block and tr.bytes_sent == len(block)
