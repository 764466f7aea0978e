"""A null-modem cable between two pseudo-terminals, for serial links between real processes.

`PtyCable()` opens two pty pairs and gives their slave device paths (`a`, `b`); a thread copies every
byte written to one end to the other (as socat's `pty,raw` pair does). Both processes open real tty
devices with pyserial; the bytes cross the kernel's tty layer. With ``relay=False`` nothing reads end `a`:
a writer there fills the pty's buffer and blocks (a flight controller that stopped reading).
"""

from __future__ import annotations

import os
import select
import threading
import tty


class PtyCable:
    def __init__(self, relay: bool = True):
        self._fds = []
        self.m_a, s_a = os.openpty()
        self.m_b, s_b = os.openpty()
        for fd in (s_a, s_b):
            tty.setraw(fd)
        # the slaves stay open here too, so a master never sees EIO between one user closing and the next
        self._slaves = (s_a, s_b)
        self.a, self.b = os.ttyname(s_a), os.ttyname(s_b)
        self.bytes_ab = self.bytes_ba = 0
        self._stop = False
        self._t = None
        if relay:
            self._t = threading.Thread(target=self._run, daemon=True)
            self._t.start()

    def _run(self):
        peer = {self.m_a: self.m_b, self.m_b: self.m_a}
        while not self._stop:
            r, _, _ = select.select(list(peer), [], [], 0.05)
            for fd in r:
                try:
                    data = os.read(fd, 65536)
                except OSError:
                    continue
                if not data:
                    continue
                if fd == self.m_a:
                    self.bytes_ab += len(data)
                else:
                    self.bytes_ba += len(data)
                view = memoryview(data)
                while view:
                    try:
                        view = view[os.write(peer[fd], view):]
                    except BlockingIOError:
                        select.select([], [peer[fd]], [], 0.005)

    def close(self):
        self._stop = True
        if self._t is not None:
            self._t.join(timeout=2)
        for fd in (self.m_a, self.m_b, *self._slaves):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
