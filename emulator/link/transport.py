"""Byte transports for the link: one interface, four carriers.

A `Transport` moves whole MAVLink packets' bytes:
- ``send(data)`` sends one datagram (UDP) or writes the bytes to the stream (TCP);
- ``recv(timeout)`` returns the datagrams (or stream chunks) received so far, waiting up to
  `timeout` seconds for the first one (0 = poll);
- ``stream`` tells the receiver whether chunks are datagrams (parse each alone, with a fresh parser
  state) or pieces of one byte stream (TCP: a packet may span chunks).

`UdpTransport` sends to a fixed target from one socket and receives commands on that same socket
(the natural reply address for a peer). `TcpServerTransport` is the simulator side of PX4 SITL's
TCP 4560 link (PX4 connects as the client). `SerialTransport` writes to a serial device (a flight
controller in HITL over USB or a UART; pymavlink's `mavserial` opens it with pyserial).
`CallbackTransport` runs in-process: the same emulator code path hands its bytes to a function (the
Monte Carlo feeds the estimator directly).

Nothing blocks for ever: every send waits at most `send_timeout_s` for the peer to take the bytes (a TCP
peer that connected and never reads, a serial line without a reader) and then raises `LinkTimeout`.
Sockets listen on 127.0.0.1 unless told otherwise (`default_bind`).
"""

from __future__ import annotations

import errno
import select
import socket
import time
from typing import Callable

from rockethil.errors import UserError


class LinkClosed(Exception):
    """The peer closed the connection (TCP) or the link can no longer carry data."""


class LinkTimeout(UserError):
    """The peer has not taken the bytes sent to it for `send_timeout_s` (it stopped reading)."""


def _send_timeout(what: str, timeout_s: float, queued: int, sent: int) -> LinkTimeout:
    return LinkTimeout(f"{what}: the peer has taken no data for {timeout_s:g} s ({sent} bytes sent, {queued} "
                       f"still queued); it is not reading (stopped or hung): see --lockstep-timeout")


def default_bind(target_host: str | None = None) -> str:
    """The host to listen on when none is given: 127.0.0.1, or for a UDP target that is not on this
    machine the address of the interface that reaches it (the kernel's route), so that the socket still
    listens on one interface only."""
    if target_host is None:
        return "127.0.0.1"
    try:
        host = socket.getaddrinfo(target_host, 1, socket.AF_INET, socket.SOCK_DGRAM)[0][4][0]
    except socket.gaierror:
        return "127.0.0.1"  # the target's own resolution reports the error
    if host.startswith("127.") or host == "0.0.0.0":
        return "127.0.0.1"
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.connect((host, 1))  # no packet is sent: this only asks the routing table
        return s.getsockname()[0]
    except OSError:
        return "0.0.0.0"
    finally:
        s.close()


class Transport:
    """Interface (see the module docstring)."""

    stream = False
    name = "transport"

    def send(self, data: bytes) -> None:
        raise NotImplementedError

    def recv(self, timeout: float = 0.0) -> list[bytes]:
        raise NotImplementedError

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def parse_hostport(text: str, what: str, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """'udp:HOST:PORT', 'udpout:HOST:PORT', 'HOST:PORT' or 'PORT' -> (host, port)."""
    body = text
    for prefix in ("udpout:", "udp:"):
        if body.startswith(prefix):
            body = body[len(prefix):]
            break
    if ":" in body:
        host, _, port_s = body.rpartition(":")
    else:
        host, port_s = default_host, body
    host = host or default_host
    try:
        port = int(port_s)
    except ValueError:
        raise UserError(f"{what} = {text!r}: expected udp:HOST:PORT with an integer port") from None
    if not 0 <= port <= 65535:
        raise UserError(f"{what} = {text!r}: port {port} outside 0..65535")
    return host, port


def _resolve(host: str, port: int, what: str) -> tuple[str, int]:
    try:
        info = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
    except socket.gaierror as exc:
        raise UserError(f"{what} = {host}:{port}: cannot resolve host ({exc.strerror})") from None
    return info[0][4][:2]


class UdpTransport(Transport):
    """UDP: send each datagram to `target`; receive on the same socket (bound to `bind`)."""

    stream = False

    def __init__(self, target: tuple[str, int], bind: tuple[str | None, int] = ("127.0.0.1", 0),
                 send_timeout_s: float = 5.0):
        self.target = _resolve(target[0], target[1], "link target")
        if bind[0] is None:  # the default: see `default_bind`
            bind = (default_bind(self.target[0]), bind[1])
        self.send_timeout_s = send_timeout_s
        self.name = f"udp:{self.target[0]}:{self.target[1]}"
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        except OSError:
            pass
        try:
            self.sock.bind(bind)
        except OSError as exc:
            self.sock.close()
            if exc.errno == errno.EADDRINUSE:
                raise UserError(f"listen address {bind[0]}:{bind[1]}: port already in use") from None
            raise UserError(f"listen address {bind[0]}:{bind[1]}: cannot bind ({exc.strerror})") from None
        self.sock.setblocking(False)
        self.local = self.sock.getsockname()[:2]
        self.send_errors = 0

    def send(self, data: bytes) -> None:
        try:
            try:
                self.sock.sendto(data, self.target)
            except BlockingIOError:  # send buffer full: wait for room, at most send_timeout_s
                if not select.select([], [self.sock], [], self.send_timeout_s)[1]:
                    raise _send_timeout(self.name, self.send_timeout_s, len(data), 0) from None
                self.sock.sendto(data, self.target)
        except BlockingIOError:
            self.send_errors += 1
        except OSError as exc:
            if exc.errno in (errno.ENETUNREACH, errno.EHOSTUNREACH, errno.EADDRNOTAVAIL, errno.EACCES, errno.EINVAL):
                raise UserError(f"link target {self.target[0]}:{self.target[1]}: unreachable ({exc.strerror})") from None
            # ECONNREFUSED (ICMP from an earlier datagram), ENOBUFS: transient, count and go on
            self.send_errors += 1

    def recv(self, timeout: float = 0.0) -> list[bytes]:
        out: list[bytes] = []
        if timeout > 0:
            ready, _, _ = select.select([self.sock], [], [], timeout)
            if not ready:
                return out
        while True:
            try:
                data, _addr = self.sock.recvfrom(65535, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                return out
            except ConnectionRefusedError:
                continue  # ICMP port unreachable from an earlier send: not data
            out.append(data)

    def close(self) -> None:
        self.sock.close()


class TcpServerTransport(Transport):
    """TCP server (the simulator side of PX4 SITL's link): listen on `bind`, accept one client."""

    stream = True

    def __init__(self, bind: tuple[str, int] = ("127.0.0.1", 4560), send_timeout_s: float = 5.0):
        self.send_timeout_s = send_timeout_s
        self.bytes_sent = 0
        self.srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.srv.bind(bind)
        except OSError as exc:
            self.srv.close()
            if exc.errno == errno.EADDRINUSE:
                raise UserError(f"PX4 port {bind[1]}: already in use (another simulator running?)") from None
            raise UserError(f"PX4 listen address {bind[0]}:{bind[1]}: cannot bind ({exc.strerror})") from None
        self.srv.listen(1)
        self.local = self.srv.getsockname()[:2]
        self.name = f"tcpin:{self.local[0]}:{self.local[1]}"
        self.conn: socket.socket | None = None
        self.peer = None

    def accept(self, timeout_s: float | None, progress: Callable[[str], None] | None = None) -> None:
        """Wait for the autopilot to connect (None = forever); UserError on timeout."""
        t_end = None if timeout_s is None else time.monotonic() + timeout_s
        if progress:
            progress(f"waiting for PX4 SITL to connect on TCP {self.local[0]}:{self.local[1]}")
        while True:
            left = 0.5 if t_end is None else min(0.5, t_end - time.monotonic())
            if left <= 0:
                raise UserError(f"PX4 port {self.local[1]}: no autopilot connected within {timeout_s:g} s")
            ready, _, _ = select.select([self.srv], [], [], left)
            if ready:
                conn, addr = self.srv.accept()
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                conn.setblocking(False)  # every send waits in select, at most send_timeout_s
                self.conn, self.peer = conn, addr
                if progress:
                    progress(f"autopilot connected from {addr[0]}:{addr[1]}")
                return

    def send(self, data: bytes) -> None:
        if self.conn is None:
            raise LinkClosed("no autopilot connected")
        try:
            n = self.conn.send(data)  # the usual case: the socket takes it all at once
        except BlockingIOError:
            n = 0
        except (BrokenPipeError, ConnectionResetError):
            raise LinkClosed("autopilot closed the TCP connection") from None
        self.bytes_sent += n
        if n == len(data):
            return
        view = memoryview(data)[n:]
        t_end = None
        try:
            while view:
                try:
                    n = self.conn.send(view)
                except BlockingIOError:
                    n = 0
                if n:
                    view = view[n:]
                    self.bytes_sent += n
                    t_end = None  # progress: the wait restarts
                    continue
                now = time.monotonic()
                if t_end is None:
                    t_end = now + self.send_timeout_s
                if now >= t_end or not select.select([], [self.conn], [], t_end - now)[1]:
                    raise _send_timeout(f"PX4 TCP link {self.local[0]}:{self.local[1]}", self.send_timeout_s,
                                        len(view), self.bytes_sent)
        except (BrokenPipeError, ConnectionResetError):
            raise LinkClosed("autopilot closed the TCP connection") from None

    #: bytes asked of the socket per read; a shorter read means its queue is empty
    recv_size = 65536

    def recv(self, timeout: float = 0.0) -> list[bytes]:
        """What has arrived (waiting up to `timeout` s for the first bytes): one read of the socket's queue
        when it holds less than `recv_size` bytes, which is the usual case; a poll (timeout 0) costs one
        system call."""
        if self.conn is None:
            return []
        out: list[bytes] = []
        if timeout > 0:
            ready, _, _ = select.select([self.conn], [], [], timeout)
            if not ready:
                return out
        size = self.recv_size
        while True:
            try:
                data = self.conn.recv(size, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                return out
            except ConnectionResetError:
                raise LinkClosed("autopilot reset the TCP connection") from None
            if not data:
                if out:
                    return out
                raise LinkClosed("autopilot closed the TCP connection")
            out.append(data)
            if len(data) < size:  # the queue is empty now (what comes later is read at the next call)
                return out

    #: at close, how long to keep reading what the autopilot still sends (its replies to the steps in flight)
    close_drain_s = 0.5

    def close(self) -> None:
        """Graceful close: send FIN, then read (and drop) what the autopilot still sends until it closes too
        (at most `close_drain_s`). Closing with its replies to the steps in flight unread would answer them
        with a TCP reset, which the autopilot sees as an error instead of the end of the simulation."""
        if self.conn is not None:
            conn, self.conn = self.conn, None
            try:
                conn.shutdown(socket.SHUT_WR)
                t_end = time.monotonic() + self.close_drain_s
                while (left := t_end - time.monotonic()) > 0:
                    ready, _, _ = select.select([conn], [], [], left)
                    if ready and not conn.recv(65536):
                        break
            except OSError:
                pass
            conn.close()
        self.srv.close()


def parse_serial(text: str, what: str) -> tuple[str, int]:
    """'serial:DEVICE:BAUD' -> (device, baud); the device may itself contain ':' (the last one splits)."""
    body = text[len("serial:"):] if text.startswith("serial:") else text
    device, sep, baud_s = body.rpartition(":")
    if not sep or not device:
        raise UserError(f"{what} = {text!r}: expected serial:DEVICE:BAUD (e.g. serial:/dev/ttyACM0:921600)")
    try:
        baud = int(baud_s)
    except ValueError:
        raise UserError(f"{what} = {text!r}: baud rate {baud_s!r} is not an integer") from None
    if not 50 <= baud <= 20_000_000:
        raise UserError(f"{what} = {text!r}: baud rate {baud} outside 50..20000000")
    return device, baud


def open_serial(device: str, baud: int, what: str):
    """Open `device` at `baud` with pymavlink's serial transport (`mavutil.mavserial`, pyserial underneath),
    8N1, no flow control; returns the pyserial port (non-blocking reads). UserError when it cannot."""
    import emulator.link.mav  # noqa: F401  (MAVLINK20 before mavutil)

    try:
        import serial  # noqa: F401
    except ImportError:
        raise UserError(f"{what}: serial links need pyserial (pip install pyserial)") from None
    import os

    from pymavlink import mavutil

    if not os.path.exists(device):
        raise UserError(f"{what}: serial device {device!r} does not exist")
    try:
        link = mavutil.mavserial(device, baud=baud, autoreconnect=False)
    except Exception as exc:  # serial.SerialException, OSError
        raise UserError(f"{what}: cannot open serial device {device!r} ({exc})") from None
    return link.port


class SerialTransport(Transport):
    """A serial line (HITL: a flight controller on USB or a UART): a byte stream, like TCP."""

    stream = True

    def __init__(self, device: str, baud: int, send_timeout_s: float = 5.0):
        self.device, self.baud = device, baud
        self.name = f"serial:{device}:{baud}"
        self.send_timeout_s = send_timeout_s
        self.port = open_serial(device, baud, "--target")
        self.port.write_timeout = send_timeout_s
        self.bytes_sent = 0

    def send(self, data: bytes) -> None:
        import serial

        try:
            n = self.port.write(data)
        except serial.SerialTimeoutException:
            raise _send_timeout(self.name, self.send_timeout_s, len(data), self.bytes_sent) from None
        except (serial.SerialException, OSError) as exc:
            raise LinkClosed(f"serial device {self.device}: {exc}") from None
        self.bytes_sent += n or 0

    def recv(self, timeout: float = 0.0) -> list[bytes]:
        import serial

        try:
            if timeout > 0 and not select.select([self.port.fileno()], [], [], timeout)[0]:
                return []
            n = self.port.in_waiting
            return [self.port.read(n)] if n else []
        except (serial.SerialException, OSError) as exc:
            raise LinkClosed(f"serial device {self.device}: {exc}") from None

    def close(self) -> None:
        try:
            self.port.close()
        except Exception:
            pass


class CallbackTransport(Transport):
    """In-process transport: `send(bytes)` is called with each datagram; `recv()` (optional) returns
    the datagrams sent back (e.g. HIL_ACTUATOR_CONTROLS from an in-process consumer)."""

    stream = False
    name = "in-process"

    def __init__(self, send: Callable[[bytes], None], recv: Callable[[], list[bytes]] | None = None):
        self._send = send
        self._recv = recv

    def send(self, data: bytes) -> None:
        self._send(data)

    def recv(self, timeout: float = 0.0) -> list[bytes]:
        out = list(self._recv()) if self._recv is not None else []
        if not out and timeout > 0:  # nothing yet: yield the core briefly instead of spinning the caller
            time.sleep(min(timeout, 0.001))
        return out
