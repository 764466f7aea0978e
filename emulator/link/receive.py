"""Robust reception: per-datagram parsing, signing checks, sender filtering, counters.

pymavlink's parser keeps a buffer across calls, so a truncated datagram would swallow the start of
the next good one. For datagram transports the parser state is reset before every datagram (the
signing state, which lives in the same `MAVLink` object, is kept); for a TCP stream it is kept, and
the robust parser resynchronises on the next start marker after garbage. Nothing that arrives can
raise out of `Receiver.feed`: garbage, truncated packets, bad CRCs, unknown message ids, bad or
missing signatures and replays are counted in `RxStats` and dropped.
"""

from __future__ import annotations

import struct
from collections import Counter
from dataclasses import dataclass, field

from emulator.link import signing as signing_mod
from emulator.link.mav import mavlink

_SIGN_TS = struct.Struct("<IH")


@dataclass
class RxStats:
    datagrams: int = 0
    bytes: int = 0
    accepted: Counter = field(default_factory=Counter)  # per message type
    garbage: int = 0  # bytes that are not a packet start ("bad prefix") or unparseable headers
    bad_crc: int = 0
    truncated: int = 0  # datagrams ending inside a packet
    unknown_msg: int = 0  # well-formed packets of a message id outside the dialect
    malformed: int = 0  # other decode errors (length, payload)
    unsigned_rejected: int = 0
    badsig_rejected: int = 0
    replay_rejected: int = 0
    foreign_system: int = 0  # from a system id we do not take commands from
    own_echo: int = 0  # our own packets looped back

    def malformed_total(self) -> int:
        return self.garbage + self.bad_crc + self.truncated + self.unknown_msg + self.malformed

    def summary(self) -> dict:
        return {
            "datagrams": self.datagrams,
            "bytes": self.bytes,
            "accepted": dict(self.accepted),
            "malformed": {
                "garbage": self.garbage,
                "bad_crc": self.bad_crc,
                "truncated": self.truncated,
                "unknown_msg": self.unknown_msg,
                "other": self.malformed,
                "total": self.malformed_total(),
            },
            "rejected": {
                "unsigned": self.unsigned_rejected,
                "bad_signature": self.badsig_rejected,
                "replayed": self.replay_rejected,
                "foreign_system": self.foreign_system,
            },
            "own_echo": self.own_echo,
        }


def _signed_stream(packet: bytes) -> tuple[tuple[int, int, int], int] | None:
    """(link_id, sys, comp), timestamp of a signed MAVLink 2 packet, or None if unsigned/v1."""
    if len(packet) < 10 + 13 or packet[0] != mavlink.PROTOCOL_MARKER_V2 or not (packet[2] & mavlink.MAVLINK_IFLAG_SIGNED):
        return None
    link_id = packet[-13]
    lo, hi = _SIGN_TS.unpack(bytes(packet[-12:-6]))
    return (link_id, packet[5], packet[6]), lo + (hi << 32)


class Receiver:
    """Turns incoming bytes into accepted messages.

    `mav` is the link's pymavlink `MAVLink` object (shared with the sender so signing timestamps stay
    monotonic); `key` the signing key or None; `accept_system` the system id commands are taken from
    (0 = any); `own` = (system, component) of the emulator, whose echoes are ignored.
    """

    def __init__(self, mav, *, key: bytes | None, accept_system: int, own: tuple[int, int]):
        self.mav = mav
        self.key = key
        self.accept_system = accept_system
        self.own = own
        self.stats = RxStats()
        mav.robust_parsing = True

    def _reset_parser(self) -> None:
        m = self.mav
        m.buf = bytearray()
        m.buf_index = 0
        m.expected_length = mavlink.HEADER_LEN_V1 + 2
        m.have_prefix_error = False

    def _ensure_signing(self) -> None:
        if self.key is not None and self.mav.signing.secret_key != self.key:
            signing_mod.setup(self.mav, self.key, self.mav.signing.link_id)

    def feed(self, data: bytes, *, stream: bool = False) -> list:
        """Parse one datagram (or stream chunk); return the accepted messages, in order."""
        st = self.stats
        st.datagrams += 1
        st.bytes += len(data)
        if not stream:
            self._reset_parser()
        self._ensure_signing()
        ts_before = dict(self.mav.signing.stream_timestamps) if self.key is not None else None
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception:  # the robust parser should not raise; never let a packet kill the link
            st.malformed += 1
            msgs = []
        if not stream and self.mav.buf_len() > 0:
            st.truncated += 1
            self._reset_parser()
        out = []
        forged: set = set()
        for m in msgs:
            t = m.get_type()
            if t == "BAD_DATA":
                self._classify_bad(m, forged)
                continue
            if t == "UNKNOWN" or isinstance(m, mavlink.MAVLink_unknown):
                st.unknown_msg += 1
                continue
            src = (m.get_srcSystem(), m.get_srcComponent())
            if src == self.own:
                st.own_echo += 1
                continue
            if self.accept_system and src[0] != self.accept_system:
                st.foreign_system += 1
                continue
            st.accepted[t] += 1
            out.append(m)
        if forged:
            self._undo_forged_timestamps(forged, ts_before, msgs)
        return out

    def _undo_forged_timestamps(self, forged: set, ts_before: dict, msgs: list) -> None:
        # pymavlink stores a stream's timestamp before checking the signature: keep only what the
        # stream had before this datagram or what correctly signed packets in it established.
        stamps = self.mav.signing.stream_timestamps
        for key in forged:
            good = [ts_before[key]] if key in ts_before else []
            for m in msgs:
                if m.get_type() != "BAD_DATA":
                    info = _signed_stream(m.get_msgbuf())
                    if info is not None and info[0] == key:
                        good.append(info[1])
            if good:
                stamps[key] = max(good)
            else:
                stamps.pop(key, None)

    def _classify_bad(self, m, forged: set) -> None:
        st = self.stats
        reason = str(getattr(m, "reason", ""))
        raw = bytes(m.data) if getattr(m, "data", None) is not None else b""
        if "signature" in reason.lower():
            info = _signed_stream(raw)
            if info is None:
                st.unsigned_rejected += 1
                return
            key, _ts = info
            if self.key is not None and signing_mod.signature_valid(self.key, raw):
                st.replay_rejected += 1
            else:
                st.badsig_rejected += 1
                forged.add(key)
        elif "crc" in reason.lower():
            st.bad_crc += 1
        elif "prefix" in reason.lower() or "header" in reason.lower():
            st.garbage += 1
        else:
            st.malformed += 1
