"""`rockethil estimate --listen serial:DEVICE:BAUD`: the estimator at the end of a serial line.

A serial line is a byte stream, not datagrams: frames may arrive split across reads and garbage may sit
between them. `Regrouper` finds the frames (checking each CRC, resynchronising byte by byte after
garbage); the frames are regrouped the way the emulator writes them and the way a
.tlog replay groups them (`estimator.tlog`): a group starts at each HIL_SENSOR of the primary IMU
instance and holds everything up to the next one. A group is handed to `Estimator.feed` when the next one
starts, or when the line has been quiet for `FLUSH_S` (the last tick of a burst, or a sender waiting for
our lockstep reply). Bytes the parser rejects are fed alone, so the decoder counts them as malformed.

The port is opened with pymavlink's serial transport (`mavutil.mavserial`, pyserial underneath), 8N1,
no flow control.
"""

from __future__ import annotations

import os
import select
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from rockethil.errors import UserError  # noqa: E402

HIL_SENSOR_ID = 107
#: a group still open is fed after the line has been quiet this long: longer than the gaps inside one
#: tick's bytes on a real line (a USB-serial adapter delivers in bursts: FTDI's latency timer is 16 ms)
FLUSH_S = 0.05


def parse_serial(text: str) -> tuple[str, int]:
    """'serial:DEVICE:BAUD' -> (device, baud), or a one-line UserError."""
    body = text[len("serial:"):]
    device, sep, baud_s = body.rpartition(":")
    try:
        baud = int(baud_s)
    except ValueError:
        baud = 0
    if not sep or not device or not 50 <= baud <= 20_000_000:
        raise UserError(f"--listen {text!r}: expected serial:DEVICE:BAUD with a baud rate in 50..20000000 "
                        f"(e.g. serial:/dev/ttyUSB0:921600)")
    return device, baud


def check_device(text: str) -> None:
    """The --listen serial form and the device's existence, checked before any work (one-line UserError)."""
    device, baud = parse_serial(text)
    if not os.path.exists(device):
        raise UserError(f"--listen serial:{device}:{baud}: serial device {device!r} does not exist")


def open_port(device: str, baud: int):
    """The pyserial port of a `mavutil.mavserial` link (non-blocking reads), or a one-line UserError."""
    try:
        import serial  # noqa: F401
    except ImportError:
        raise UserError("--listen serial: needs pyserial (pip install pyserial)") from None
    from pymavlink import mavutil

    if not os.path.exists(device):
        raise UserError(f"--listen serial:{device}:{baud}: serial device {device!r} does not exist")
    try:
        return mavutil.mavserial(device, baud=baud, autoreconnect=False).port
    except Exception as exc:
        raise UserError(f"--listen serial:{device}:{baud}: cannot open ({exc})") from None


try:
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pymavlink's own CRC (slower)
    _mcrf4xx = None

_CRC_EXTRA = {k: v.crc_extra for k, v in mavlink.mavlink_map.items()}


def _crc(data: bytes) -> int:
    if _mcrf4xx is not None:
        return _mcrf4xx(data, 0xFFFF)
    return mavlink.x25crc(data).crc


class Regrouper:
    """Byte stream -> datagram-like groups of whole frames (see the module docstring).

    Framing: a frame starts at 0xFD (MAVLink 2) or 0xFE (MAVLink 1); its length comes from the header and
    its CRC (with the message's CRC_EXTRA) must hold. A start byte whose frame fails the CRC, or whose
    message id is unknown, is one byte of garbage: the search goes on from the next byte, so a fake start
    marker in garbage never swallows the real frame behind it. Garbage runs come out on their own."""

    def __init__(self, primary_instance: int = 0):
        self.primary = primary_instance
        self.buf = bytearray()
        self.group: list[bytes] = []
        self.bytes_in = 0

    def feed(self, chunk: bytes) -> list[bytes]:
        """The groups (and rejected byte runs) completed by `chunk`, in order."""
        self.bytes_in += len(chunk)
        self.buf += chunk
        buf = self.buf
        out: list[bytes] = []
        i, n = 0, len(buf)
        junk_start = None
        while i < n:
            b = buf[i]
            ln = 0
            if b == 0xFD and i + 10 <= n:
                ln = 10 + buf[i + 1] + 2 + (13 if buf[i + 2] & 1 else 0)
                msgid = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
                body = 10 + buf[i + 1]
            elif b == 0xFE and i + 6 <= n:
                ln = 6 + buf[i + 1] + 2
                msgid = buf[i + 5]
                body = 6 + buf[i + 1]
            elif b in (0xFD, 0xFE):
                break  # a header still incomplete: wait for more bytes
            if ln:
                if i + ln > n:
                    break  # wait for the rest of the frame
                extra = _CRC_EXTRA.get(msgid)
                frame = bytes(buf[i:i + ln])
                if extra is not None and _crc(frame[1:body] + bytes((extra,))) == frame[body] | (frame[body + 1] << 8):
                    if junk_start is not None:
                        out.append(bytes(buf[junk_start:i]))
                        junk_start = None
                    self._frame(frame, msgid, out)
                    i += ln
                    continue
            if junk_start is None:
                junk_start = i
            i += 1
        if junk_start is not None:
            out.append(bytes(buf[junk_start:i]))
        del buf[:i]
        return out

    def _frame(self, frame: bytes, msgid: int, out: list) -> None:
        if msgid == HIL_SENSOR_ID and self.group:
            inst = (frame[10 + 64] if frame[1] > 64 else 0) if frame[0] == 0xFD else 0
            if inst == self.primary:
                out.append(b"".join(self.group))
                self.group = []
        self.group.append(frame)

    def flush(self) -> bytes | None:
        if not self.group:
            return None
        g = b"".join(self.group)
        self.group = []
        return g


def listen(est, args, stop) -> None:
    """Read the serial line until `stop[0]`, --duration or --idle-timeout; feed the estimator; with
    --lockstep-reply answer each HIL_SENSOR used with a disarmed HIL_ACTUATOR_CONTROLS on the same line."""
    from estimator.decode import actuator_reply, new_sender

    device, baud = parse_serial(args.listen)
    port = open_port(device, baud)  # fail before the kernels load, as a UDP port that cannot be bound does
    if not args.quiet:
        print("estimate: loading the filter's compiled kernels (the first run after an install compiles "
              "them: about a minute)", file=sys.stderr, flush=True)
    from estimator.warmup import warm_up

    warm_up(est.opt)
    port.reset_input_buffer()  # what came while the kernels loaded is stale
    if not args.quiet:
        print(f"estimate: listening on serial:{device}:{baud}", file=sys.stderr, flush=True)
    sender = new_sender()
    if est.opt.signing_key is not None:
        sender.signing.secret_key = est.opt.signing_key
        sender.signing.sign_outgoing = True
        sender.signing.timestamp = int((time.time() - 1420070400) * 100_000)
    rg = Regrouper(est.opt.imu_instance)
    fd = port.fileno()
    last_rx = None

    def feed(group: bytes) -> bool:
        n = est.feed(group, time.monotonic())
        if args.lockstep_reply and n:
            for t_us in est.sensor_ticks_in_last_datagram:
                try:
                    port.write(actuator_reply(sender, t_us))
                except Exception:
                    pass
        return _over(est, args)

    try:
        while not stop[0]:
            ready = select.select([fd], [], [], FLUSH_S if rg.group else 0.5)[0]
            if not ready:
                g = rg.flush()
                if g is not None and feed(g):
                    return
                if (not rg.group and args.idle_timeout is not None and last_rx is not None
                        and time.monotonic() - last_rx > args.idle_timeout):
                    return
                continue
            try:
                chunk = port.read(max(1, port.in_waiting))
            except Exception as exc:  # device unplugged
                raise UserError(f"--listen serial:{device}:{baud}: read failed ({exc})") from None
            if not chunk:
                continue
            last_rx = time.monotonic()
            for g in rg.feed(chunk):
                if feed(g):
                    return
        g = rg.flush()
        if g is not None:
            feed(g)
    finally:
        try:
            port.close()
        except Exception:
            pass


def _over(est, args) -> bool:
    if args.duration is None or est.t_us is None or est.stream.received == 0:
        return False
    return est.t_us * 1e-6 >= args.duration
