"""The PX4 lockstep contract, as a small state machine (no I/O: the emulator feeds it events).

PX4 SITL's clock is the `time_usec` of the id-0 HIL_SENSOR. The simulator free-runs (paced) until the
first HIL_ACTUATOR_CONTROLS arrives; from then on it sends exactly one HIL_SENSOR step per
HIL_ACTUATOR_CONTROLS received. PX4 does not answer the first ~14 HIL_SENSOR messages while its
modules start; free-running until the first reply tolerates that warm-up, and replies that arrive
later for free-run steps each release one step ("one per received", as Gazebo does), so the number
of steps in flight stays constant. Sending an extra HIL_SENSOR before the reply would break lockstep
(PX4-SITL_gazebo-classic #631), so nothing is ever sent to "nudge" a silent autopilot: after
`timeout_s` of silence the run stops with a clear error instead.
"""

from __future__ import annotations

from rockethil.errors import UserError


class LockstepTimeout(UserError):
    """The autopilot stopped answering HIL_SENSOR with HIL_ACTUATOR_CONTROLS."""


class Lockstep:
    """Credit counter: each HIL_ACTUATOR_CONTROLS after engagement releases one HIL_SENSOR step."""

    def __init__(self, enabled: bool, timeout_s: float = 5.0):
        self.enabled = enabled
        self.timeout_s = timeout_s
        self.engaged = False
        self.credits = 0
        self.pending = False  # an id-0 HIL_SENSOR was sent and its step is not yet released
        self.free_run_steps = 0  # HIL_SENSOR steps sent before the first reply
        self.lockstep_steps = 0  # HIL_SENSOR steps sent after it
        self.replies = 0
        self.wait_s = 0.0  # wall time spent waiting for replies

    def on_reply(self) -> None:
        """One HIL_ACTUATOR_CONTROLS (accepted) has arrived."""
        if not self.enabled:
            return
        self.replies += 1
        if not self.engaged:
            self.engaged = True
            self.pending = True
        self.credits += 1

    def on_step_sent(self) -> None:
        """An id-0 HIL_SENSOR went out."""
        if not self.enabled:
            return
        if self.engaged:
            self.lockstep_steps += 1
            self.pending = True
        else:
            self.free_run_steps += 1

    @property
    def blocked(self) -> bool:
        """True while the next step must wait for a reply."""
        return self.engaged and self.pending and self.credits <= 0

    def release(self) -> bool:
        """Consume one credit if the next step was gated; return True if the step may run."""
        if not (self.engaged and self.pending):
            return True
        if self.credits <= 0:
            return False
        self.credits -= 1
        self.pending = False
        return True

    def summary(self) -> dict:
        return {
            "enabled": self.enabled,
            "engaged": self.engaged,
            "free_run_steps": self.free_run_steps,
            "lockstep_steps": self.lockstep_steps,
            "replies": self.replies,
            "credits_left": self.credits,
            "wait_s": self.wait_s,
        }
