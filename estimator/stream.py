"""Ordering of the incoming stream by time_usec: duplicates, late (reordered) samples, loss, restarts.

Policy: the filter only moves forward in time. A HIL_SENSOR whose time is equal to one already used is a
duplicate; one older than the newest used is late (reordered) and dropped -- never fused twice, never
fused out of order. Gaps are counted as lost samples against the nominal step (the median of recent
steps). A restart of the sender is the RESET flag (bit 31) on a new time, or time going back by more
than `restart_back_s`; the estimator then re-initialises.
"""

from __future__ import annotations

from collections import deque

OK, DUPLICATE, LATE, RESTART = "ok", "duplicate", "late", "restart"


class StreamTracker:
    def __init__(self, restart_back_s: float = 1.0, recent: int = 256):
        self.restart_back_us = int(restart_back_s * 1e6)
        self.last_t_us: int | None = None
        self.recent: deque[int] = deque(maxlen=recent)
        self.recent_set: set[int] = set()
        self.steps: deque[int] = deque(maxlen=64)
        self.nominal_step_us: int | None = None
        self.received = 0
        self.duplicates = 0
        self.late = 0
        self.lost = 0
        self.restarts = 0

    def _remember(self, t_us: int) -> None:
        if len(self.recent) == self.recent.maxlen:
            self.recent_set.discard(self.recent[0])
        self.recent.append(t_us)
        self.recent_set.add(t_us)

    def reset(self) -> None:
        self.last_t_us = None
        self.recent.clear()
        self.recent_set.clear()
        self.steps.clear()
        self.nominal_step_us = None

    def accept(self, t_us: int, reset_flag: bool) -> str:
        """Classify one HIL_SENSOR time: OK (use it), DUPLICATE, LATE (drop), or RESTART (re-init, then use)."""
        self.received += 1
        last = self.last_t_us
        if last is None:
            self.last_t_us = t_us
            self._remember(t_us)
            return OK
        if t_us > last and not reset_flag:  # the common case: the next sample
            step = t_us - last
            nom = self.nominal_step_us
            if nom is None:
                self.steps.append(step)
                if len(self.steps) >= 16:
                    self.nominal_step_us = nom = sorted(self.steps)[len(self.steps) // 2]
            if nom and step > nom + (nom >> 1):
                self.lost += int(round(step / nom)) - 1
            self.last_t_us = t_us
            self._remember(t_us)
            return OK
        if t_us in self.recent_set:
            self.duplicates += 1
            return DUPLICATE
        if reset_flag or t_us < last - self.restart_back_us:
            self.restarts += 1
            self.reset()
            self.last_t_us = t_us
            self._remember(t_us)
            return RESTART
        self.late += 1
        return LATE

    def as_dict(self) -> dict:
        return {
            "sensor_received": self.received,
            "sensor_duplicates": self.duplicates,
            "sensor_late": self.late,
            "sensor_lost": self.lost,
            "restarts": self.restarts,
            "nominal_step_us": self.nominal_step_us,
        }
