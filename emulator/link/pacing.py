"""Real-time pacing: absolute deadlines, no drift, sub-millisecond precision, with statistics.

The deadline of simulation time t (us) is ``wall0 + (t - t0) / speed``, computed from the start
every time (never "sleep one period"), so errors do not accumulate. A wait sleeps until `spin_us`
before the deadline (the OS wakes us late by tens to hundreds of microseconds) and then spins on
`time.perf_counter_ns()` until the deadline. A tick that starts late is not waited for (the clock
catches up instead of drifting); its lateness is recorded.

What else stalls a tick, and what the run loop does about it (`TickGc`, `tick_thread_hints`):

- Python's cyclic garbage collector: a full collection walks every tracked object (the simulator, numba,
  pymavlink and numpy leave about 130,000) and holds the thread 100-200 ms. `TickGc` collects once and
  freezes what exists before the first tick (``gc.freeze``: those objects are never walked again), turns
  the automatic collector off for the run and collects what is new since the freeze itself, every
  `every_ticks` ticks, right after a send when the next deadline is far enough away (a tick builds no
  reference cycles, so that collection finds little and takes ~0.1 ms).
- the wake-up from sleep: Linux rounds a sleeping thread's timer up by its timer slack (50 us by default);
  the tick thread sets it to 1 ns (``prctl(PR_SET_TIMERSLACK)``, no privilege needed).
- the CPU scheduler on a busy machine: on Linux >= 6.12 (EEVDF) a thread may ask for a shorter time
  slice (``sched_setattr`` ``sched_runtime`` under SCHED_OTHER, no privilege needed); a short slice gives
  it an earlier virtual deadline, so that on waking it preempts a CPU-bound task at once instead of
  waiting for that task's slice (~3 ms) to end. It is a latency request, not a priority: the thread still
  gets only its fair share of the CPU. SCHED_FIFO does more: the tick thread asks for it itself
  (``[link] tick_rt_priority``; ``--rt-priority`` sets the whole process) and, where it is not permitted
  (no CAP_SYS_NICE, no RLIMIT_RTPRIO), quietly keeps SCHED_OTHER with the short slice. Under SCHED_FIFO
  the wake-up no longer waits for other processes at all (``tools/trace_ticks.py`` on 2 cores at load 7:
  lateness p99 0.5 us instead of 5.7 ms). The policy is the tick thread's alone, with
  SCHED_RESET_ON_FORK: threads and processes it starts do not inherit it, and the kernel's RT throttling
  (sched_rt_runtime_us) keeps a runaway from locking a core.
- work that comes in blocks: the simulator makes its truth rows 512 ticks at a time (~0.3 ms, up to 1.8 ms
  on a loaded machine) and each sensor draws its random normals 1024 samples at a time; the run loop has
  both made right after a send, in the idle time before the next deadline (``prefetch``), not by the tick
  that needs them (same numbers, same stream). With that, ``tools/trace_ticks.py`` (20 s, load 5.7 on 2
  cores, SCHED_FIFO) saw 4 ticks later than 0.5 ms and a maximum of 1.7 ms, from 55 and 4.9 ms.
- other Python threads of the process: after a sleep or a send (both release the GIL) the tick thread
  must take the GIL back, and waits while another thread holds it, also while that thread waits for a
  CPU (a priority inversion: 10 ms stalls measured). The file writers are therefore processes, not
  threads (`filewriter.BackgroundWriter`).
"""

from __future__ import annotations

import gc
import sys
import time
from dataclasses import dataclass, field

import numpy as np


@dataclass
class PacingStats:
    """Lateness of each paced tick (wall time at release minus its deadline), in nanoseconds."""

    late_threshold_us: float = 500.0
    lateness_ns: list[int] = field(default_factory=list)
    sleep_ns: int = 0
    spin_ns: int = 0

    def summary(self) -> dict:
        n = len(self.lateness_ns)
        if n == 0:
            return {"ticks": 0, "late_ticks": 0, "late_threshold_us": self.late_threshold_us}
        lat_us = np.asarray(self.lateness_ns, dtype=float) * 1e-3
        return {
            "ticks": n,
            "late_ticks": int(np.count_nonzero(lat_us > self.late_threshold_us)),
            "late_threshold_us": self.late_threshold_us,
            "lateness_p50_us": float(np.percentile(lat_us, 50)),
            "lateness_p99_us": float(np.percentile(lat_us, 99)),
            "lateness_max_us": float(lat_us.max()),
            "sleep_s": self.sleep_ns * 1e-9,
            "spin_s": self.spin_ns * 1e-9,
        }


class Pacer:
    """Releases ticks at wall-clock deadlines: simulation time / `speed` after `start()`.

    `speed` None means "as fast as possible" (no waiting, no statistics).
    """

    def __init__(self, speed: float | None = 1.0, spin_us: float = 300.0, late_threshold_us: float = 500.0):
        if speed is not None and not speed > 0:
            raise ValueError(f"speed = {speed}: expected a number > 0 or None")
        self.speed = speed
        self.spin_ns = int(spin_us * 1000)
        self.stats = PacingStats(late_threshold_us=late_threshold_us)
        self._wall0_ns: int | None = None
        self._t0_us = 0

    def start(self, t_us: int) -> None:
        """Anchor simulation time `t_us` to now."""
        self._wall0_ns = time.perf_counter_ns()
        self._t0_us = int(t_us)

    def deadline_ns(self, t_us: int) -> int:
        assert self._wall0_ns is not None and self.speed is not None
        return self._wall0_ns + int(round((int(t_us) - self._t0_us) * 1000 / self.speed))

    def wait_until(self, t_us: int) -> int:
        """Block until the deadline of simulation time `t_us`; return the lateness in ns (>= 0)."""
        if self.speed is None:
            return 0
        if self._wall0_ns is None:
            self.start(t_us)
        deadline = self.deadline_ns(t_us)
        now = time.perf_counter_ns()
        remaining = deadline - now
        if remaining > self.spin_ns:
            t_sleep = time.perf_counter_ns()
            time.sleep((remaining - self.spin_ns) * 1e-9)
            now = time.perf_counter_ns()
            self.stats.sleep_ns += now - t_sleep
        if now < deadline:
            t_spin = now
            while now < deadline:
                now = time.perf_counter_ns()
            self.stats.spin_ns += now - t_spin
        late = max(0, now - deadline)
        self.stats.lateness_ns.append(late)
        return late

    def rebase(self, t_us: int) -> None:
        """Re-anchor so that `t_us` is due now (after a wait on a peer, e.g. lockstep)."""
        if self.speed is not None:
            self.start(t_us)


class TickGc:
    """The garbage collector kept out of the ticks (see the module docstring).

    `start()` before the first tick: one full collection, ``gc.freeze()``, automatic collection off.
    `after_send(slack_ns)` after each tick's send, with the time left to the next deadline (None: unpaced):
    every `every_ticks` ticks it collects what was created since the freeze, if at least `min_slack_ns`
    remain, else at the next tick that has them (at most `every_ticks` ticks later, it collects anyway).
    `stop()` restores the collector as it was. `collections` and `collect_ns` count the periodic work.
    """

    def __init__(self, every_ticks: int = 1000, min_slack_ns: int = 400_000):
        self.every_ticks = int(every_ticks)
        self.min_slack_ns = int(min_slack_ns)
        self.active = False
        self.collections = 0
        self.collect_ns = 0
        self.collect_max_ns = 0
        self.found = 0  # unreachable objects the periodic collections freed
        self._n = 0
        self._was_enabled = True

    def start(self) -> None:
        if self.active:
            return
        self._was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()
        self.active = True
        self._n = 0

    def after_send(self, slack_ns: int | None) -> None:
        if not self.active:
            return
        self._n += 1
        if self._n < self.every_ticks:
            return
        if slack_ns is not None and slack_ns < self.min_slack_ns and self._n < 2 * self.every_ticks:
            return
        t = time.perf_counter_ns()
        self.found += gc.collect()
        dt = time.perf_counter_ns() - t
        self.collections += 1
        self.collect_ns += dt
        self.collect_max_ns = max(self.collect_max_ns, dt)
        self._n = 0

    def stop(self) -> None:
        if not self.active:
            return
        self.active = False
        gc.unfreeze()
        if self._was_enabled:
            gc.enable()

    def summary(self) -> dict:
        return {"collections": self.collections, "collect_ms": self.collect_ns * 1e-6,
                "collect_max_ms": self.collect_max_ns * 1e-6, "found": self.found}


# ------------------------------------------------------------------ per-thread scheduling hints (Linux)
_PR_SET_TIMERSLACK = 29
_PR_GET_TIMERSLACK = 30
_SYS_SCHED_SETATTR = {"x86_64": 314, "aarch64": 274, "armv7l": 380, "riscv64": 274}
_SYS_SCHED_GETATTR = {"x86_64": 315, "aarch64": 275, "armv7l": 381, "riscv64": 275}


def _libc():
    if not sys.platform.startswith("linux"):
        return None
    import ctypes

    try:
        return ctypes.CDLL(None, use_errno=True)
    except OSError:
        return None


def _sched_attr_type():
    import ctypes

    class SchedAttr(ctypes.Structure):  # struct sched_attr (SCHED_ATTR_SIZE_VER1, 56 bytes), sched(7)
        _fields_ = [("size", ctypes.c_uint32), ("sched_policy", ctypes.c_uint32), ("sched_flags", ctypes.c_uint64),
                    ("sched_nice", ctypes.c_int32), ("sched_priority", ctypes.c_uint32),
                    ("sched_runtime", ctypes.c_uint64), ("sched_deadline", ctypes.c_uint64),
                    ("sched_period", ctypes.c_uint64), ("sched_util_min", ctypes.c_uint32),
                    ("sched_util_max", ctypes.c_uint32)]

    return SchedAttr


def get_timer_slack_ns() -> int | None:
    """The calling thread's timer slack (Linux), None elsewhere."""
    libc = _libc()
    if libc is None:
        return None
    v = libc.prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0)
    return int(v) if v >= 0 else None


def _get_sched_attr(libc):
    """The calling thread's struct sched_attr, None when the kernel does not give it."""
    import ctypes
    import platform

    nr = _SYS_SCHED_GETATTR.get(platform.machine())
    if libc is None or nr is None:
        return None
    sa_t = _sched_attr_type()
    a = sa_t()
    if libc.syscall(nr, 0, ctypes.byref(a), ctypes.sizeof(sa_t), 0) != 0:
        return None
    return a


def get_sched_slice_ns() -> int | None:
    """The calling thread's requested SCHED_OTHER slice (``sched_runtime``; 0 = the kernel's default), None
    when the kernel does not say (not Linux, or a policy other than SCHED_OTHER)."""
    import os

    a = _get_sched_attr(_libc())
    if a is None or a.sched_policy != os.SCHED_OTHER:
        return None
    return int(a.sched_runtime)


class ThreadHints:
    """`tick_thread_hints`' result: what was set on the calling thread, and `restore()` to undo it."""

    def __init__(self):
        self.timer_slack_ns: int | None = None  # as set (None: not set)
        self.slice_ns: int | None = None
        self.rt_priority: int | None = None  # SCHED_FIFO priority in force (None: not asked for, or refused)
        self._took_fifo = False  # taken by `tick_thread_hints` (given back by `restore`)
        self._old_slack: int | None = None
        self._old_slice: int | None = None
        self._restored = False

    def summary(self) -> dict:
        return {"timer_slack_ns": self.timer_slack_ns, "slice_us": None if self.slice_ns is None else self.slice_ns / 1000,
                "rt_priority": self.rt_priority}

    def restore(self) -> None:
        libc = _libc()
        if libc is None or self._restored:
            return
        self._restored = True
        if self._took_fifo:
            import os

            try:
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            except OSError:
                pass
        if self._old_slack is not None and self.timer_slack_ns is not None:
            libc.prctl(_PR_SET_TIMERSLACK, self._old_slack, 0, 0, 0)
        if self._old_slice is not None and self.slice_ns is not None:
            _set_slice(libc, 0)  # the kernel's default (what an unset thread has) ...
            if get_sched_slice_ns() != self._old_slice:  # ... unless the thread had asked for another
                _set_slice(libc, self._old_slice)


def _set_slice(libc, slice_ns: int) -> bool:
    """Set the calling thread's SCHED_OTHER slice, keeping its nice value (sched_setattr sets both)."""
    import ctypes
    import os
    import platform

    nr = _SYS_SCHED_SETATTR.get(platform.machine())
    a = _get_sched_attr(libc)
    if nr is None or a is None or a.sched_policy != os.SCHED_OTHER:
        return False
    sa_t = _sched_attr_type()
    new = sa_t(size=ctypes.sizeof(sa_t), sched_policy=os.SCHED_OTHER, sched_nice=a.sched_nice,
               sched_runtime=int(slice_ns))
    return libc.syscall(nr, 0, ctypes.byref(new), 0) == 0


def _try_fifo(priority: int) -> bool:
    """Put the calling thread under SCHED_FIFO at `priority` (its children and new threads not: reset on
    fork), if it is under SCHED_OTHER and the system permits it; False (nothing changed) otherwise."""
    import os

    if not hasattr(os, "SCHED_FIFO") or not 1 <= priority <= 99:
        return False
    try:
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            return False
        os.sched_setscheduler(0, os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0), os.sched_param(priority))
    except (OSError, AttributeError):
        return False
    return True


def tick_thread_hints(slice_us: float = 100.0, timer_slack_ns: int = 1, rt_priority: int = 0) -> ThreadHints:
    """Ask the kernel for prompt wake-ups of the calling thread (see the module docstring): SCHED_FIFO at
    `rt_priority` (0 = not asked for) where the system permits it, timer slack `timer_slack_ns`, and under
    SCHED_OTHER a time slice of `slice_us` (0 = leave the kernel's default; the kernel takes 100 us ..
    100 ms). Slack and slice need no privilege; whatever the kernel refuses is left as it was (not Linux,
    no CAP_SYS_NICE for SCHED_FIFO; a kernel before 6.12 takes the slice and ignores it). A thread already
    under SCHED_FIFO (``--rt-priority``) keeps its policy: the slice is not asked for."""
    h = ThreadHints()
    libc = _libc()
    if libc is None:
        return h
    old = get_timer_slack_ns()
    if old is not None and timer_slack_ns > 0 and libc.prctl(_PR_SET_TIMERSLACK, int(timer_slack_ns), 0, 0, 0) == 0:
        h._old_slack, h.timer_slack_ns = old, int(timer_slack_ns)
    if rt_priority > 0 and _try_fifo(int(rt_priority)):
        h.rt_priority, h._took_fifo = int(rt_priority), True
        return h
    import os

    try:  # already real-time (--rt-priority): said in the summary, left as it is
        if os.sched_getscheduler(0) & ~getattr(os, "SCHED_RESET_ON_FORK", 0) in (os.SCHED_FIFO, os.SCHED_RR):
            h.rt_priority = int(os.sched_getparam(0).sched_priority)
    except (OSError, AttributeError):
        pass
    if slice_us > 0:
        old_slice = get_sched_slice_ns()
        if old_slice is not None and _set_slice(libc, int(round(slice_us * 1000))):
            got = get_sched_slice_ns()
            h._old_slice = old_slice
            h.slice_ns = got or None  # 0: a kernel without custom slices took the request and ignores it
    return h


def set_realtime_priority(priority: int) -> None:
    """Run this process under SCHED_FIFO at `priority` (1..99; Linux, needs CAP_SYS_NICE or root).

    On a loaded machine the scheduler preempts even a spinning process for whole time slices
    (milliseconds); a real-time priority removes that. The loop sleeps most of each tick, and the
    kernel's RT throttling (sched_rt_runtime_us) keeps a runaway from locking a core.
    """
    import os

    from rockethil.errors import UserError

    if not 1 <= priority <= 99:
        raise UserError(f"--rt-priority {priority}: expected 1..99")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, PermissionError, OSError) as exc:
        raise UserError(f"--rt-priority {priority}: cannot switch to SCHED_FIFO ({exc}); run with CAP_SYS_NICE or without it") from None
