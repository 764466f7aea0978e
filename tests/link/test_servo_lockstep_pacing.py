"""Servo model, lockstep state machine and real-time pacing."""

import math
import time

import numpy as np
import pytest

from emulator.link.lockstep import Lockstep
from emulator.link.pacing import Pacer
from emulator.link.servo import Servo, ServoConfig


def test_servo_mapping_limits_rate_and_lag():
    cfg = ServoConfig(channels=(3, 1, 2), signs=(1.0, -1.0, 1.0), max_deflection_rad=0.2, rate_limit_radps=1.0, tau_s=0.05)
    s = Servo(cfg)
    controls = [0.0] * 16
    controls[3], controls[1], controls[2] = 2.0, 0.5, 0.0  # roll saturates at +1
    assert s.command(controls)
    assert np.allclose(s.target_rad, [0.2, -0.1, 0.0])
    d = s.step(0.001)
    # rate limit 1 rad/s over 1 ms: at most 1e-3 rad; the lag alone would move 0.2*(1-e^-0.02) = 4e-3
    assert math.isclose(d[0], 1e-3, rel_tol=1e-9)
    for _ in range(2000):
        d = s.step(0.001)
    assert np.allclose(d, [0.2, -0.1, 0.0], atol=1e-6)
    controls[1] = float("nan")
    assert not s.command(controls)


def test_servo_first_order_lag_without_rate_limit():
    s = Servo(ServoConfig(max_deflection_rad=1.0, rate_limit_radps=1e9, tau_s=0.1))
    s.command([0.5, 0, 0] + [0.0] * 13)
    for _ in range(100):
        d = s.step(0.001)
    assert math.isclose(d[0], 0.5 * (1 - math.exp(-1.0)), rel_tol=1e-9)  # one time constant


def test_lockstep_free_runs_until_first_reply_then_one_per_reply():
    ls = Lockstep(True)
    for _ in range(14):  # silent start-up steps
        assert ls.release()
        ls.on_step_sent()
    assert not ls.engaged and ls.free_run_steps == 14
    ls.on_reply()
    assert ls.engaged and ls.release()  # the first reply releases one step
    ls.on_step_sent()
    assert ls.blocked and not ls.release()
    ls.on_reply()
    ls.on_reply()
    assert ls.release()
    ls.on_step_sent()
    assert ls.release()  # second credit
    ls.on_step_sent()
    assert ls.blocked
    assert ls.lockstep_steps == 3 and ls.replies == 3


def test_pacer_absolute_deadlines_no_drift():
    # 400 ticks of 1 ms with a 10 ms stall every 40th: a pacer that sleeps "one period" after each
    # tick would drift by ~90 ms; absolute deadlines catch up and end on time.
    p = Pacer(speed=1.0, spin_us=300)
    released = []
    t0 = time.perf_counter_ns()
    p.start(0)
    for k in range(1, 401):
        if k % 40 == 0:
            time.sleep(0.010)
        p.wait_until(k * 1000)
        released.append(time.perf_counter_ns())
    r = (np.array(released) - t0) / 1e6  # ms since start
    deadlines = np.arange(1, 401, dtype=float)
    assert np.all(r >= deadlines - 0.01)  # never early
    assert r[-1] - 400.0 < 45.0  # no accumulated drift (half of what a relative pacer would show)
    s = p.stats.summary()
    assert s["ticks"] == 400 and s["late_ticks"] >= 5  # the stalls are reported
    assert s["lateness_max_us"] >= 8000


@pytest.mark.slow
def test_pacer_sub_millisecond_precision_on_a_quiet_machine():
    p = Pacer(speed=1.0, spin_us=300)
    p.start(0)
    for k in range(1, 2001):
        p.wait_until(k * 1000)
    s = p.stats.summary()
    assert s["lateness_p99_us"] < 300


def test_pacer_unpaced():
    p = Pacer(speed=None)
    assert p.wait_until(10**9) == 0
