"""MAVLink 2 signing: key files and the set-up on a pymavlink `MAVLink` object.

Key file: exactly 32 bytes -> the raw secret key; anything else is a passphrase (UTF-8 text, a
trailing newline stripped) hashed with SHA-256, as MAVProxy's ``signing setup PASSPHRASE`` does
(``hashlib.sha256(passphrase.encode()).digest()``). (A 32-character passphrase file without newline
is therefore read as a raw key: add the newline.)

Incoming packets: only correctly signed ones with a fresh timestamp are accepted, by the timestamp rules
of the MAVLink 2 signing specification (https://mavlink.io/en/guide/message_signing.html, "Timestamp
handling" and "Accepting incoming packets"), in `rockethil.signing_rules.check_timestamp` -- the one
place they are written (standard library only: the estimator imports nothing of the emulator), used
by the emulator's command port (installed on its pymavlink object by `setup`) and by the estimator's
decoder (`estimator.decode`):

- a stream is a (link id, system id, component id); each packet of a stream must carry a timestamp newer
  than the last one accepted on it (else it is a replay);
- a *new* stream is accepted only if its timestamp is at most one minute (6,000,000 units of 10 us) behind
  the local timestamp: a capture older than that cannot open a stream;
- the local timestamp is the larger of the system clock and the newest timestamp accepted (signed
  packets may carry a clock ahead of ours).

The signature is checked before the timestamp is recorded (pymavlink's own check records a new stream's
timestamp first, so a forged packet with a future timestamp could lock the real peer out). pymavlink
also asks the unsigned callback about packets with a *bad* signature, so the callback we install refuses
everything (a permissive one would let forgeries in).
"""

from __future__ import annotations

import hashlib
import time
import types
from pathlib import Path

from rockethil.errors import UserError
from rockethil.signing_rules import (NEW_STREAM_WINDOW, REPLAYED, SIGNING_EPOCH_UNIX_S,  # noqa: F401 (re-exported)
                                     STALE_STREAM, check_timestamp, now_timestamp)



def load_key(path) -> bytes:
    """The 32-byte secret key of a key file (see the module docstring)."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise UserError(f"--signing-key {str(path)!r}: cannot read ({exc.strerror})") from None
    if len(data) == 32:
        return data
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise UserError(f"--signing-key {str(path)!r}: {len(data)} bytes, expected 32 raw bytes or a UTF-8 passphrase") from None
    text = text.rstrip("\r\n")
    if not text:
        raise UserError(f"--signing-key {str(path)!r}: empty, expected 32 raw bytes or a passphrase")
    return passphrase_key(text)


def passphrase_key(passphrase: str) -> bytes:
    """MAVProxy's key derivation: SHA-256 of the UTF-8 passphrase."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def _check_signature(self, msgbuf, srcSystem: int, srcComponent: int) -> bool:
    """pymavlink `MAVLink.check_signature` with the rules of `check_timestamp` (installed by `setup`): the
    signature first, then the timestamp against max(own timestamp, system clock)."""
    sg = self.signing
    if not signature_valid(sg.secret_key, bytes(msgbuf)):
        return False
    tlow, thigh = self.mav_sign_unpacker.unpack(msgbuf[-12:-6])
    ts = tlow + (thigh << 32)
    local = max(sg.timestamp, now_timestamp())
    if check_timestamp(sg.stream_timestamps, (msgbuf[-13], srcSystem, srcComponent), ts, local) is not None:
        return False
    sg.timestamp = max(local, ts)  # the next timestamp we send with (the specification's rule)
    return True


def refuse_unsigned(_mav, _msg_id) -> bool:
    """Unsigned-packet callback that accepts nothing (also asked about bad signatures)."""
    return False


def setup(mav, key: bytes, link_id: int = 0) -> None:
    """Sign outgoing packets of `mav` with `key` and refuse unsigned or badly signed incoming ones."""
    if len(key) != 32:
        raise ValueError("signing key must be 32 bytes")
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.allow_unsigned_callback = refuse_unsigned
    mav.signing.link_id = link_id
    mav.signing.timestamp = max(mav.signing.timestamp, now_timestamp())
    mav.check_signature = types.MethodType(_check_signature, mav)


def signature_valid(key: bytes, packet: bytes) -> bool:
    """True if a signed MAVLink 2 packet's signature matches `key` (timestamp freshness not checked)."""
    h = hashlib.sha256()
    h.update(key)
    h.update(packet[:-6])
    return h.digest()[:6] == bytes(packet[-6:])
