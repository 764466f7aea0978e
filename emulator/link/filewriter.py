"""File writes off the tick thread, and off its interpreter.

A write to a file normally lands in the page cache in microseconds, but it can block for milliseconds
or more (the kernel throttling a process that dirties pages faster than the disk takes them, a slow or
network file system, a pipe nobody reads). The real-time loop therefore never calls ``write`` on the file
itself: it hands whole chunks of bytes to a `BackgroundWriter`.

A writer *thread* of the same process is not enough: each time it wakes up to write, it takes the GIL,
and when the tick thread wants the GIL back (after its sleep before a deadline, or after a send, which
release it) it waits until the writer thread has run and dropped it again. On a busy machine that thread
may be waiting for a CPU meanwhile: the tick stalls for milliseconds (measured with
``tools/trace_ticks.py``; under SCHED_FIFO the tick thread still waited for a SCHED_OTHER writer thread
for up to 10 ms). The writer therefore is a small process of its own (``python -S -c COPIER``) that copies
a pipe to the file: the tick thread writes each chunk into the pipe without blocking (``O_NONBLOCK``;
what the pipe cannot take now waits in memory for the next chunk), which costs a few microseconds and
shares no lock with anything. Where a process or a non-blocking pipe cannot be had, a thread does the
writing (`mode` = "thread").
"""

from __future__ import annotations

import errno
import os
import queue
import subprocess
import sys
import threading

#: the copier process: stdin (the pipe) to stdout (the file), in order, until the pipe is closed (also when
#: the emulator is killed); at the end one line on stderr, "BYTES_WRITTEN ERRNO" (ERRNO 0: no error). After
#: a write error it reads on (the writer never blocks) and writes nothing more.
COPIER = r"""
import os, signal
signal.signal(signal.SIGINT, signal.SIG_IGN)  # it ends when the pipe does (a Ctrl-C or SIGTERM to the
signal.signal(signal.SIGTERM, signal.SIG_IGN)  # emulator's process group must not lose the file's tail)
n = err = 0
while True:
    try:
        b = os.read(0, 1 << 20)
    except InterruptedError:
        continue
    if not b:
        break
    if err:
        continue
    v = memoryview(b)
    try:
        while v:
            k = os.write(1, v)
            v = v[k:]
            n += k
    except OSError as e:
        err = e.errno or 5
os.write(2, b"%d %d\n" % (n, err))
"""

#: the pipe's capacity asked for (Linux F_SETPIPE_SZ; an unprivileged process may ask up to
#: /proc/sys/fs/pipe-max-size, 1 MiB by default): a few seconds of the stream
PIPE_BYTES = 1 << 20
_F_SETPIPE_SZ = 1031


class BackgroundWriter:
    """Write byte chunks to the open file descriptor `fd`, in order, from a process of its own (see the
    module docstring), or a thread where that cannot be had.

    `write(data)` returns at once. `close()` waits until everything is written and closes `fd`. The first
    write error (e.g. ENOSPC) stops the writing (later chunks are dropped) and is kept in `error`;
    `bytes_written` counts what reached the file (known after `close()` in process mode). `pid` is the
    copier's process id (None in thread mode), `thread_ids` the writing thread's id (thread mode).
    """

    def __init__(self, fd: int, name: str = "writer", mode: str = "process"):
        self.fd = fd
        self.name = name
        self.error: OSError | None = None
        self.bytes_written = 0
        self.thread_ids: set[int] = set()
        self.pid: int | None = None
        self._closed = False
        self._pending = bytearray()
        self._proc = None
        self._pipe: int | None = None
        if mode == "process":
            self._start_process()
        if self._proc is None:
            self.mode = "thread"
            self._q: queue.SimpleQueue = queue.SimpleQueue()
            self._thread = threading.Thread(target=self._run, name=f"rockethil-{name}", daemon=True)
            self._thread.start()
        else:
            self.mode = "process"

    # ------------------------------------------------------------------ process mode
    def _start_process(self) -> None:
        try:
            r, w = os.pipe()
        except OSError:
            return
        try:
            os.set_blocking(w, False)
            try:
                import fcntl

                fcntl.fcntl(w, _F_SETPIPE_SZ, PIPE_BYTES)
            except (ImportError, OSError):
                pass  # the default capacity (64 KiB) also works: what it cannot take waits in memory
            self._proc = subprocess.Popen([sys.executable, "-S", "-c", COPIER], stdin=r, stdout=self.fd,
                                          stderr=subprocess.PIPE, close_fds=True)
        except (OSError, ValueError):
            os.close(w)
            self._proc = None
            return
        finally:
            os.close(r)
        self._pipe = w
        self.pid = self._proc.pid

    def _push(self) -> None:
        """Put what waits into the pipe, as far as it takes it now (never blocks)."""
        while self._pending:
            try:
                n = os.write(self._pipe, self._pending)
            except BlockingIOError:
                return
            except BrokenPipeError:  # the copier has gone: close() reports it
                self._pending.clear()
                return
            del self._pending[:n]

    # ------------------------------------------------------------------ thread mode
    def _run(self) -> None:
        self.thread_ids.add(threading.get_ident())
        while True:
            data = self._q.get()
            if data is None:
                return
            if self.error is not None:
                continue
            view = memoryview(data)
            try:
                while view:  # one write normally; a short write (a full disk) is finished or fails
                    n = os.write(self.fd, view)
                    view = view[n:]
                    self.bytes_written += n
            except OSError as exc:
                self.error = exc

    # ------------------------------------------------------------------ interface
    def write(self, data: bytes) -> None:
        if not data or self._closed:
            return
        if self._proc is None:
            self._q.put(data)
            return
        self._pending += data
        self._push()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._proc is None:
            self._q.put(None)
            self._thread.join()
            os.close(self.fd)
            return
        try:
            os.set_blocking(self._pipe, True)
            view = memoryview(bytes(self._pending))
            self._pending.clear()
            while view:
                view = view[os.write(self._pipe, view):]
        except BrokenPipeError:
            pass
        finally:
            os.close(self._pipe)
        _, err = self._proc.communicate()
        os.close(self.fd)
        try:
            n, code = (int(x) for x in err.split()[:2])
        except ValueError:
            n, code = 0, errno.EIO  # the copier died without its report
        self.bytes_written = n
        if code:
            self.error = OSError(code, os.strerror(code))
