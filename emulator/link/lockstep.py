"""The PX4 lockstep contract, as a small state machine (no I/O: the emulator feeds it events), and the
decoder of the reply stream (`ReplyFeed`: HIL_ACTUATOR_CONTROLS without pymavlink's byte-wise parser).

PX4 SITL's clock is the `time_usec` of the id-0 HIL_SENSOR. The simulator free-runs (paced) until the
first HIL_ACTUATOR_CONTROLS arrives; from then on it sends exactly one HIL_SENSOR step per
HIL_ACTUATOR_CONTROLS received. PX4 does not answer the first ~14 HIL_SENSOR messages while its
modules start; free-running until the first reply tolerates that warm-up, and replies that arrive
later for free-run steps each release one step ("one per received", as Gazebo does), so the number
of steps in flight stays constant. Sending an extra HIL_SENSOR before the reply would break lockstep
(PX4-SITL_gazebo-classic #631), so nothing is ever sent to "nudge" a silent autopilot: after
`timeout_s` of silence the run stops with a clear error instead.
"""

from __future__ import annotations

from emulator.link.mav import mavlink
from rockethil.errors import UserError


class LockstepTimeout(UserError):
    """The autopilot stopped answering HIL_SENSOR with HIL_ACTUATOR_CONTROLS."""


class Lockstep:
    """Credit counter: each HIL_ACTUATOR_CONTROLS after engagement releases one HIL_SENSOR step."""

    def __init__(self, enabled: bool, timeout_s: float = 5.0):
        self.enabled = enabled
        self.timeout_s = timeout_s
        self.engaged = False
        self.credits = 0
        self.pending = False  # an id-0 HIL_SENSOR was sent and its step is not yet released
        self.free_run_steps = 0  # HIL_SENSOR steps sent before the first reply
        self.lockstep_steps = 0  # HIL_SENSOR steps sent after it
        self.replies = 0
        self.wait_s = 0.0  # wall time spent waiting for replies

    def on_reply(self) -> None:
        """One HIL_ACTUATOR_CONTROLS (accepted) has arrived."""
        if not self.enabled:
            return
        self.replies += 1
        if not self.engaged:
            self.engaged = True
            self.pending = True
        self.credits += 1

    def on_step_sent(self) -> None:
        """An id-0 HIL_SENSOR went out."""
        if not self.enabled:
            return
        if self.engaged:
            self.lockstep_steps += 1
            self.pending = True
        else:
            self.free_run_steps += 1

    @property
    def blocked(self) -> bool:
        """True while the next step must wait for a reply."""
        return self.engaged and self.pending and self.credits <= 0

    def release(self) -> bool:
        """Consume one credit if the next step was gated; return True if the step may run."""
        if not (self.engaged and self.pending):
            return True
        if self.credits <= 0:
            return False
        self.credits -= 1
        self.pending = False
        return True

    def summary(self) -> dict:
        return {
            "enabled": self.enabled,
            "engaged": self.engaged,
            "free_run_steps": self.free_run_steps,
            "lockstep_steps": self.lockstep_steps,
            "replies": self.replies,
            "credits_left": self.credits,
            "wait_s": self.wait_s,
        }


# ------------------------------------------------------------------ the reply path's decoder
_HAC = mavlink.MAVLink_hil_actuator_controls_message
_HAC_ID = _HAC.id  # 93
_HAC_LEN = _HAC.unpacker.size  # 81 bytes: time_usec, flags, controls[16], mode
_HAC_CRC_EXTRA = bytes((_HAC.crc_extra,))
_HAC_UNPACK = _HAC.unpacker.unpack
_HAC_TYPE = _HAC.msgname
_ZEROS = bytes(_HAC_LEN)
_MCRF4XX = getattr(mavlink, "mcrf4xx", None)  # fastcrc's CRC-16/MCRF4XX, as pymavlink uses it
_Header = mavlink.MAVLink_header


def whole_replies(data, accept_system: int, own: tuple[int, int]) -> list | None:
    """The HIL_ACTUATOR_CONTROLS messages of `data` when it is nothing but whole, unsigned MAVLink 2
    HIL_ACTUATOR_CONTROLS frames with a good CRC from the system commands are taken from (`accept_system`,
    0 = any; not `own`); else None (the caller hands the bytes to `receive.Receiver`, which sorts out the
    rest: other messages, garbage, partial frames, signatures, foreign senders).

    Each message is the object pymavlink's `MAVLink.decode` builds from that frame (same class, fields and
    header, `_msgbuf`, `_payload`, `_crc`; tests/link/test_lockstep_fast.py compares them), without
    pymavlink's byte-wise parser: about a fifth of its cost, the emulator's largest per-step cost in
    lockstep after the simulator and the sensors."""
    if _MCRF4XX is None:
        return None
    n = len(data)
    i = 0
    out = []
    while i < n:
        # header: 0xFD, len, incompat flags, compat flags, seq, sys, comp, msg id (3 bytes); CRC after the payload
        if n < i + 12 or data[i] != 0xFD or data[i + 2]:
            return None
        plen = data[i + 1]
        end = i + 12 + plen
        if end > n or plen > _HAC_LEN or data[i + 7] != _HAC_ID or data[i + 8] or data[i + 9]:
            return None
        sysid, compid = data[i + 5], data[i + 6]
        if (accept_system and sysid != accept_system) or (sysid, compid) == own:
            return None
        crc = data[end - 2] | (data[end - 1] << 8)
        if _MCRF4XX(bytes(data[i + 1:end - 2]) + _HAC_CRC_EXTRA, 0xFFFF) != crc:
            return None
        msgbuf = bytearray(data[i:end])
        payload = bytes(msgbuf[10:10 + plen])
        if plen < _HAC_LEN:  # MAVLink 2 trailing-zero truncation
            payload += _ZEROS[plen:]
        t = _HAC_UNPACK(payload)
        m = _HAC(t[0], list(t[2:18]), t[18], t[1])
        m._msgbuf = msgbuf
        m._payload = msgbuf[6:-2]  # as pymavlink's decode sets it
        m._crc = crc
        m._header = _Header(_HAC_ID, 0, data[i + 3], plen, data[i + 4], sysid, compid)
        out.append(m)
        i = end
    return out or None


class ReplyFeed:
    """`receive.Receiver.feed` with a short cut for the lockstep reply stream: a chunk that is nothing but
    whole HIL_ACTUATOR_CONTROLS frames (`whole_replies`) is decoded directly, with the receiver's counters
    advanced as its own parse would; anything else, and every chunk of a signed link or while the parser
    holds part of a frame, goes through the receiver unchanged."""

    def __init__(self, receiver):
        self.receiver = receiver
        self.mav = receiver.mav
        self.fast_chunks = 0  # chunks decoded by the short cut

    def __call__(self, data, stream: bool) -> list:
        r = self.receiver
        mav = self.mav
        if r.key is None and mav.signing.secret_key is None and len(mav.buf) == mav.buf_index:
            msgs = whole_replies(data, r.accept_system, r.own)
            if msgs is not None:
                st = r.stats
                st.datagrams += 1
                st.bytes += len(data)
                st.accepted[_HAC_TYPE] += len(msgs)
                mav.total_bytes_received += len(data)
                mav.total_packets_received += len(msgs)
                self.fast_chunks += 1
                return msgs
        return r.feed(data, stream=stream)
