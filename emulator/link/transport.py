"""Byte transports for the link: one interface, three carriers.

A `Transport` moves whole MAVLink packets' bytes:
- ``send(data)`` sends one datagram (UDP) or writes the bytes to the stream (TCP);
- ``recv(timeout)`` returns the datagrams (or stream chunks) received so far, waiting up to
  `timeout` seconds for the first one (0 = poll);
- ``stream`` tells the receiver whether chunks are datagrams (parse each alone, with a fresh parser
  state) or pieces of one byte stream (TCP: a packet may span chunks).

`UdpTransport` sends to a fixed target from one socket and receives commands on that same socket
(the natural reply address for a peer). `TcpServerTransport` is the simulator side of PX4 SITL's
TCP 4560 link (PX4 connects as the client). `CallbackTransport` runs in-process: the same emulator
code path hands its bytes to a function (the Monte Carlo feeds the estimator directly).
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

    def __init__(self, target: tuple[str, int], bind: tuple[str, int] = ("0.0.0.0", 0)):
        self.target = _resolve(target[0], target[1], "link target")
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
        self.local = self.sock.getsockname()[:2]
        self.send_errors = 0

    def send(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.target)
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

    def __init__(self, bind: tuple[str, int] = ("0.0.0.0", 4560)):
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
                self.conn, self.peer = conn, addr
                if progress:
                    progress(f"autopilot connected from {addr[0]}:{addr[1]}")
                return

    def send(self, data: bytes) -> None:
        if self.conn is None:
            raise LinkClosed("no autopilot connected")
        try:
            self.conn.sendall(data)
        except (BrokenPipeError, ConnectionResetError):
            raise LinkClosed("autopilot closed the TCP connection") from None

    def recv(self, timeout: float = 0.0) -> list[bytes]:
        if self.conn is None:
            return []
        out: list[bytes] = []
        ready, _, _ = select.select([self.conn], [], [], max(timeout, 0.0))
        if not ready:
            return out
        while True:
            try:
                data = self.conn.recv(65536, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                return out
            except ConnectionResetError:
                raise LinkClosed("autopilot reset the TCP connection") from None
            if not data:
                if out:
                    return out
                raise LinkClosed("autopilot closed the TCP connection")
            out.append(data)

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
