"""Ordering of the incoming stream by time_usec: duplicates, late (reordered) samples, loss, restarts, and
samples whose time does not fit the stream (fuzzed, forged, corrupted-but-valid).

Policy: the filter only moves forward in time. A HIL_SENSOR whose time is equal to one already used is a
duplicate; one older than the newest used (by at most `restart_back_s`) is late (reordered) and dropped --
never fused twice, never fused out of order. Gaps are counted as lost samples against the nominal step.

The time grid. A sensor samples at a fixed rate, so its times lie on a grid: the nominal step (the median
of the first 16 steps) and a tolerance learned with it (4x the upper quartile of the steps' distance to
the nearest multiple of the nominal step, at least `grid_tol_us`; an exact simulator grid gives a few
microseconds, a jittery sender more; a sender jittering by more than 1/8 of its step gets no grid check).
A sample whose step from the newest used one is not close to a whole number of nominal steps cannot be
the next sample of this sensor: it is held as a candidate, not used (see below). This is what keeps a
well-formed sample at a plausible time, but between two real ones, out of the filter.

A new timeline must be confirmed. A sample that does not continue the current timeline -- off the grid,
time going back by more than `restart_back_s`, a forward jump longer than `jump_s` (or 32 nominal steps,
if shorter), or the RESET flag (bit 31) on a time that is not the next step -- is held as a candidate and
not used. Only when `confirm` candidates in a row (no sample of the current timeline in between) form a
consistent timeline of their own (each step `min_step_us` .. `jump_s`) is it taken: a restart (time back,
or RESET: the estimator re-initialises) or a confirmed jump (forward: a long gap, or a sender that changed
its grid; the grid is then learned again). The candidates before the confirming one are not used
(`sensor_held`: 2 samples, a few milliseconds, per restart). A candidate followed by a sample of the
current timeline was a lone outlier: counted in `sensor_implausible_time`, and the timeline goes on
undisturbed.

The RESET flag alone never re-initialises: it can be forged (or survive in a corrupted frame whose CRC
happens to hold) as easily as a time. A RESET on a sample that is simply the next step of the current
timeline (a sender cannot restart within one step) is ignored (`reset_ignored`) and the sample used as
usual; a real restart is a new timeline, confirmed within `confirm` samples like any other. The first
sample of a stream starts the timeline at once; if it was itself an outlier, the real stream is a
confirmed new timeline two samples later (one counted restart).

Loss is counted per timeline, between samples that *arrived* (used or not). The tracker remembers the
last few timelines it left (`REMEMBERED`, their newest arrival and step): a sample that is not used but
continues one of them (its next sample, within the long-jump limit) counts that timeline's missing
samples, and when such a timeline is confirmed again (two senders with the same ids interleaving, each
taking the estimator in turn: `timeline_switches`) the time between the two timelines is not loss. Only
a forward jump within one timeline (a real gap) counts its gap.

GNSS fixes (`gps_time_ok`): a fix's time of validity must lie at most `gps_ahead_s` after the newest
sensor time (it travels with the HIL_SENSOR of its time + latency), at most `gps_max_age_s` before it,
and -- once the receiver's own epoch grid is learned (median of the first 8 steps between fixes, same
tolerance rule) -- on that grid. Others are counted in `gps_implausible_time` and dropped: without this a
single well-formed fix stamped just ahead of the real ones would make every real fix look like a
duplicate. If no fix has fitted the grid for `gps_regrid_s` while fixes keep arriving, the grid is
learned again (a receiver that changed its rate or phase).
"""

from __future__ import annotations

from collections import deque

import numpy as np

OK, DUPLICATE, LATE, RESTART, HELD = "ok", "duplicate", "late", "restart", "held"
#: timelines left behind that the tracker keeps following for the loss count (see the module docstring)
REMEMBERED = 4


def _missing(step_us: int, nominal_us: int) -> int:
    """Samples missing in a step between two successive ones of a grid of period nominal_us."""
    return int(round(step_us / nominal_us)) - 1 if step_us > nominal_us + (nominal_us >> 1) else 0


class TimeGrid:
    """The grid of a periodic stream's times: a period learned from the first `learn` steps, and a
    tolerance (None = no grid check: not learned yet, or the sender is too irregular)."""

    def __init__(self, learn: int, tol_min_us: int):
        self.learn = learn
        self.tol_min_us = tol_min_us
        self.steps: list[int] = []
        self.period_us: int | None = None
        self.tol_us: int | None = None

    def reset(self) -> None:
        self.steps = []
        self.period_us = self.tol_us = None

    def add_step(self, step_us: int) -> None:
        """Learn from one step between successive samples (> 0); no-op once learned."""
        if self.period_us is not None:
            return
        self.steps.append(step_us)
        if len(self.steps) < self.learn:
            return
        st = sorted(self.steps)
        p = st[len(st) // 2]
        res = sorted(abs(s - max(1, round(s / p)) * p) for s in st)
        spread = res[(3 * len(res)) // 4]
        self.period_us = p
        self.tol_us = max(self.tol_min_us, 4 * spread) if spread <= p // 8 else None

    def fits(self, d_us: int, k_min: int = 1) -> bool:
        """Whether d_us (a time difference to a sample on the grid) is a multiple k >= k_min of the period."""
        p, tol = self.period_us, self.tol_us
        if tol is None:
            return True
        k = round(d_us / p)
        return k >= k_min and abs(d_us - k * p) <= tol


class StreamTracker:
    def __init__(self, restart_back_s: float = 1.0, recent: int = 256, jump_s: float = 0.2, confirm: int = 3,
                 min_step_us: int = 50, grid_tol_us: int = 5, gps_ahead_s: float = 0.1,
                 gps_max_age_s: float = 5.0, gps_regrid_s: float = 3.0):
        if confirm < 2:
            raise ValueError(f"confirm = {confirm!r}: expected >= 2 samples")
        self.restart_back_us = int(restart_back_s * 1e6)
        self.jump_us = int(jump_s * 1e6)
        self.confirm = int(confirm)
        self.min_step_us = int(min_step_us)
        self.gps_ahead_us = int(gps_ahead_s * 1e6)
        self.gps_max_age_us = int(gps_max_age_s * 1e6)
        self.gps_regrid_us = int(gps_regrid_s * 1e6)
        self.grid = TimeGrid(16, grid_tol_us)
        self.gps_grid = TimeGrid(8, grid_tol_us)
        self.last_t_us: int | None = None
        self._recent: deque[int] = deque(maxlen=recent)
        #: times `remember_many` was given and `recent` has not taken yet (arrays, oldest first)
        self._recent_pending: list = []
        self._recent_set: set[int] = set()
        self._recent_stale = False  # `remember_many` extended `recent` only: the set is rebuilt when read
        self.nominal_step_us: int | None = None
        self.big_step_us = self.jump_us  # a forward step longer than this needs confirmation
        self.cand: list[int] = []  # the candidate timeline's times
        self.cand_reset = False  # ... and whether it began with the RESET flag
        self.cand_other: list[int] | None = None  # ... and the remembered timeline its first sample continued
        #: remembered timelines: [newest arrival t_us, step us (0: not learned), jump limit us, grid period, tolerance]
        self.others: list[list] = []
        self.timeline_switches = 0
        self.gps_last_t_us: int | None = None  # newest fix time that fitted (the GNSS grid's anchor)
        self.gps_fit_sensor_t_us: int | None = None  # sensor time when a fix last fitted
        self.received = 0
        self.duplicates = 0
        self.late = 0
        self.lost = 0
        self.restarts = 0
        self.held = 0
        self.implausible_time = 0
        self.jumps = 0
        self.reset_ignored = 0
        self.gps_implausible_time = 0
        self.gps_regrids = 0

    @property
    def recent(self) -> deque[int]:
        """The last sample times used (at most `recent` of them, oldest first)."""
        if self._recent_pending:
            pend = self._recent_pending
            times = pend[0] if len(pend) == 1 else np.concatenate(pend)
            self._recent.extend(times[-self._recent.maxlen:].tolist())
            self._recent_pending = []
        return self._recent

    @property
    def recent_set(self) -> set[int]:
        """The remembered sample times as a set (for the duplicate check)."""
        if self._recent_stale:
            self._recent_set = set(self.recent)
            self._recent_stale = False
        return self._recent_set

    def _remember(self, t_us: int) -> None:
        rs = self.recent_set
        if len(self.recent) == self.recent.maxlen:
            rs.discard(self.recent[0])
        self.recent.append(t_us)
        rs.add(t_us)

    def remember_many(self, times: np.ndarray) -> None:
        """`_remember` each of `times` (int64 array, increasing, all newer than the remembered ones) in turn.
        The deque and the set are brought up to date only when they are read (most samples of a batched
        replay never need them); until then the arrays are kept, the last `recent` times of them."""
        if not len(times):
            return
        pend = self._recent_pending
        pend.append(np.asarray(times, dtype=np.int64))
        cap = self._recent.maxlen
        if len(pend) > 64:  # keep the pending times bounded: only the newest `cap` can matter
            keep = np.concatenate(pend)[-cap:]
            self._recent_pending = [keep]
        self._recent_stale = True

    def reset(self) -> None:
        """Forget the timeline (a restart): the sensor and GNSS grids are learned again."""
        self.last_t_us = None
        self._recent.clear()
        self._recent_pending = []
        self._recent_set = set()
        self._recent_stale = False
        self._regrid()
        self.gps_grid.reset()
        self.gps_last_t_us = self.gps_fit_sensor_t_us = None

    def _regrid(self) -> None:
        self.grid.reset()
        self.nominal_step_us = None
        self.big_step_us = self.jump_us

    def _advance(self, t_us: int, count_loss: bool = True) -> None:
        """Make t_us (> last) the newest sample of the current timeline, counting the samples skipped
        (unless count_loss is False: the step was counted when the sample arrived, see `_follow_other`)."""
        last = self.last_t_us
        if last is not None:
            step = t_us - last
            nom = self.nominal_step_us
            if nom is None:
                self.grid.add_step(step)
                nom = self.grid.period_us
                if nom is not None:
                    self.nominal_step_us = nom
                    self.big_step_us = min(self.jump_us, max(32 * nom, 20_000))
                    # the samples missing between those the grid was learned from count as lost too
                    if count_loss:
                        self.lost += sum(_missing(st, nom) for st in self.grid.steps)
            elif count_loss:
                self.lost += _missing(step, nom)
        self.last_t_us = t_us
        self._remember(t_us)

    def _follow_other(self, t_us: int) -> list[int] | None:
        """The remembered timeline an unused sample continues (its next sample), with that timeline's
        missing samples counted; None if it continues none."""
        best = None
        for o in self.others:
            d = t_us - o[0]
            if 0 < d <= o[2] and (best is None or o[0] > best[0]):
                best = o
        if best is not None:
            if best[1]:
                self.lost += _missing(t_us - best[0], best[1])
            best[0] = t_us
        return best

    def _restore_grid(self, other: list) -> None:
        """Take up a remembered timeline's learned grid again (no samples lost to learning it anew)."""
        if not other[1]:
            return
        self.grid.steps = []
        self.grid.period_us, self.grid.tol_us = other[3], other[4]
        self.nominal_step_us, self.big_step_us = other[1], other[2]

    def _leave_timeline(self) -> None:
        """Remember the current timeline (newest sample, step, jump limit) before the tracker leaves it."""
        if self.last_t_us is None:
            return
        g = self.grid
        self.others.append([self.last_t_us, self.nominal_step_us or 0, self.big_step_us, g.period_us, g.tol_us])
        if len(self.others) > REMEMBERED:
            self.others.pop(0)

    def _discard_candidates(self) -> None:
        self.implausible_time += len(self.cand)
        self.cand = []
        self.cand_reset = False
        self.cand_other = None

    def _candidate(self, t_us: int, reset_flag: bool) -> str:
        """Start a new candidate timeline at t_us (an older, unconfirmed one was outliers)."""
        self._discard_candidates()
        self.cand = [t_us]
        self.cand_reset = reset_flag
        self.cand_other = self._follow_other(t_us)
        return HELD

    def _confirmed(self) -> str:
        chain, reset_flag, other = self.cand, self.cand_reset, self.cand_other
        self.cand, self.cand_reset, self.cand_other = [], False, None
        self.held += len(chain) - 1
        back = chain[0] < self.last_t_us
        self._leave_timeline()
        counted = other is not None  # a remembered timeline again: its loss was counted as its samples arrived
        if counted:
            self.timeline_switches += 1
            if other in self.others:
                self.others.remove(other)
        if reset_flag or back:  # a restart: the estimator re-initialises
            self.restarts += 1
            self.reset()
            if counted:
                self._restore_grid(other)
            for t in chain:
                self._advance(t, not counted)
            return RESTART
        # forward: a long gap or a new grid; the timeline goes on from the new samples
        self.jumps += 1
        if counted:  # not a gap in one timeline: the time between the two is no loss
            self.last_t_us = None
            self._restore_grid(other)
            for t in chain:
                self._advance(t, False)
            return OK
        on_grid = self.grid.fits(chain[0] - self.last_t_us)
        self._advance(chain[0])
        if not on_grid:
            self._regrid()
        for t in chain[1:]:
            self._advance(t)
        return OK

    def accept(self, t_us: int, reset_flag: bool) -> str:
        """Classify one HIL_SENSOR time: OK (use it), DUPLICATE, LATE (drop), HELD (a candidate of a new
        timeline, not used), or RESTART (re-init, then use it)."""
        self.received += 1
        last = self.last_t_us
        if last is None:
            self._advance(t_us)
            return OK
        step = t_us - last
        if 0 < step <= self.big_step_us:
            tol = self.grid.tol_us
            if tol is not None:  # on the grid? (integer arithmetic inline: the hot path)
                per = self.grid.period_us
                k = (step + (per >> 1)) // per
                on_grid = k > 0 and -tol <= step - k * per <= tol
            else:
                on_grid = True
        else:
            on_grid = False
        if on_grid:  # the next sample (RESET or not)
            if reset_flag:
                self.reset_ignored += 1
            if self.cand:  # the current timeline is alive: the candidates were outliers
                self._discard_candidates()
            self._advance(t_us)
            return OK
        cand = self.cand
        if cand:
            if t_us in cand:  # a copy of a candidate (e.g. the RESET datagram duplicated)
                self.duplicates += 1
                return DUPLICATE
            if not reset_flag and self.min_step_us <= t_us - cand[-1] <= self.jump_us:
                cand.append(t_us)
                if self.cand_other is not None:
                    self._follow_other(t_us)
                return self._confirmed() if len(cand) >= self.confirm else HELD
        if t_us in self.recent_set:  # a copy of a used sample, RESET or not (a RESET datagram duplicated)
            self.duplicates += 1
            return DUPLICATE
        if reset_flag:
            return self._candidate(t_us, True)
        if last - self.restart_back_us <= t_us < last and self.grid.fits(last - t_us, 1):
            self.late += 1
            return LATE
        return self._candidate(t_us, False)  # off the grid, far back, or a long jump forward

    def gps_time_ok(self, t_us: int) -> bool:
        """Whether a GNSS fix's time of validity fits the sensor timeline and the receiver's epoch grid
        (see the module docstring). Fixes at or before the newest one that fitted pass when on the grid:
        the pipeline counts them as duplicates."""
        last = self.last_t_us
        ok = last is not None and last - self.gps_max_age_us <= t_us <= last + self.gps_ahead_us
        if ok:
            g, anchor = self.gps_grid, self.gps_last_t_us
            if anchor is not None:
                d = t_us - anchor
                ok = g.fits(d, k_min=-(1 << 62))
                if ok and d > 0:
                    g.add_step(d)
            if not ok and last - (self.gps_fit_sensor_t_us or last) > self.gps_regrid_us:
                self.gps_regrids += 1  # nothing fitted for a long while: learn the receiver's grid again
                g.reset()
                ok = True
            if ok:
                if anchor is None or t_us > anchor:
                    self.gps_last_t_us = t_us
                self.gps_fit_sensor_t_us = last
                return True
        self.gps_implausible_time += 1
        return False

    def as_dict(self) -> dict:
        return {
            "sensor_received": self.received,
            "sensor_duplicates": self.duplicates,
            "sensor_late": self.late,
            "sensor_lost": self.lost,
            "sensor_held": self.held,
            # candidates never confirmed, including any still pending now (an outlier just before the end)
            "sensor_implausible_time": self.implausible_time + len(self.cand),
            "restarts": self.restarts,
            "time_jumps": self.jumps,
            "timeline_switches": self.timeline_switches,
            "reset_ignored": self.reset_ignored,
            "gps_implausible_time": self.gps_implausible_time,
            "gps_regrids": self.gps_regrids,
            "nominal_step_us": self.nominal_step_us,
            "grid_tolerance_us": self.grid.tol_us,
        }
