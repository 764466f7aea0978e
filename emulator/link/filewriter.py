"""File writes off the tick thread.

A write to a file normally lands in the page cache in microseconds, but it can block for milliseconds
or more (the kernel throttling a process that dirties pages faster than the disk takes them, a slow or
network file system, a pipe nobody reads). The real-time loop therefore never calls ``write`` itself:
it hands whole chunks of bytes to a `BackgroundWriter`, whose own thread writes them in order. The
thread spends its time in ``os.write``, which releases the GIL, so it does not hold up the tick thread.
"""

from __future__ import annotations

import os
import queue
import threading


class BackgroundWriter:
    """Write byte chunks to the open file descriptor `fd`, in order, from a thread of its own.

    `write(data)` queues and returns at once. `close()` waits until everything queued is written and
    closes `fd`. The first write error (e.g. ENOSPC) stops the writing (later chunks are dropped) and is
    kept in `error`; `bytes_written` counts what reached the file. `thread_ids` holds the id of the
    thread that did the writing (for tests that the writes happen off the caller's thread).
    """

    def __init__(self, fd: int, name: str = "writer"):
        self.fd = fd
        self.error: OSError | None = None
        self.bytes_written = 0
        self.thread_ids: set[int] = set()
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=f"rockethil-{name}", daemon=True)
        self._thread.start()

    def write(self, data: bytes) -> None:
        if data and not self._closed:
            self._q.put(data)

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

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._q.put(None)
        self._thread.join()
        os.close(self.fd)
