"""Real-time pacing: absolute deadlines, no drift, sub-millisecond precision, with statistics.

The deadline of simulation time t (us) is ``wall0 + (t - t0) / speed``, computed from the start
every time (never "sleep one period"), so errors do not accumulate. A wait sleeps until `spin_us`
before the deadline (the OS wakes us late by tens to hundreds of microseconds) and then spins on
`time.perf_counter_ns()` until the deadline. A tick that starts late is not waited for (the clock
catches up instead of drifting); its lateness is recorded.
"""

from __future__ import annotations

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
