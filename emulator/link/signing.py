"""MAVLink 2 signing: key files and the set-up on a pymavlink `MAVLink` object.

Key file: exactly 32 bytes -> the raw secret key; anything else is a passphrase (UTF-8 text, a
trailing newline stripped) hashed with SHA-256, as MAVProxy's ``signing setup PASSPHRASE`` does
(``hashlib.sha256(passphrase.encode()).digest()``). (A 32-character passphrase file without newline
is therefore read as a raw key: add the newline.)

Incoming packets: only correctly signed ones with a fresh timestamp are accepted. pymavlink also asks
the unsigned callback about packets with a *bad* signature, so the callback we install refuses
everything (a permissive one would let forgeries in). pymavlink records a new stream's timestamp
before it checks the signature; `Receiver` undoes that for rejected packets so a forged future
timestamp cannot lock the real peer out.
"""

from __future__ import annotations

import hashlib
import time
from pathlib import Path

from rockethil.errors import UserError

SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z; timestamps count 10 us units from it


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


def now_timestamp() -> int:
    """Signing timestamp of now: 10 us units since 2015-01-01 UTC."""
    return int((time.time() - SIGNING_EPOCH_UNIX_S) * 100_000)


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


def signature_valid(key: bytes, packet: bytes) -> bool:
    """True if a signed MAVLink 2 packet's signature matches `key` (timestamp freshness not checked)."""
    h = hashlib.sha256()
    h.update(key)
    h.update(packet[:-6])
    return h.digest()[:6] == bytes(packet[-6:])
