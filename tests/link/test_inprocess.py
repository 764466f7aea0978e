"""The emulator with the in-process transport (what the Monte Carlo uses): same bytes as the live
link, deterministic per seed, commands through the servo model into the simulator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from emulator.link.emulator import Emulator
from emulator.link.transport import CallbackTransport
from emulator.link.config import LinkConfig
from rockethil.config import load_config

from linkhelpers import mavlink
from livehelpers import CONFIG, decode_datagram


def stream(seed, duration_s=0.3):
    out: list[bytes] = []
    emu = Emulator(load_config(CONFIG), seed=seed, transport=CallbackTransport(out.append), speed=None,
                   duration_s=duration_s)
    emu.run()
    return out


def test_deterministic_per_seed_and_decodable():
    a, b, c = stream(5), stream(5), stream(6)
    assert a == b
    assert a != c
    assert len(a) == 300
    for dg in a:
        assert all(m.get_type() != "BAD_DATA" for m in decode_datagram(dg))


def test_schedule_runs_untouched_without_autopilot():
    from sim.config import load_sim_config
    from sim.simulation import simulate

    raw = load_config(CONFIG)
    truths = []
    Emulator(raw, seed=1, transport=CallbackTransport(lambda b: None), speed=None, duration_s=1.5,
             truth_sink=truths.append).run()
    traj = simulate(load_sim_config(raw), None)
    i = len(truths)
    assert traj.t_us[i] == truths[-1].t_us
    np.testing.assert_array_equal(traj.v_ned_mps[i], truths[-1].v_ned_mps)


def test_in_process_autopilot_drives_fins_through_the_servo_model():
    ap = mavlink.MAVLink(None, 1, 1)
    replies: list[bytes] = []
    arm_us = 1_000_000

    def on_send(data):
        for m in decode_datagram(data):
            if m.get_type() == "HIL_SENSOR" and m.id == 0:
                armed = m.time_usec >= arm_us
                msg = mavlink.MAVLink_hil_actuator_controls_message(
                    m.time_usec, [0.0, 1.0, -0.5] + [0.0] * 13 if armed else [0.0] * 16, 129 if armed else 1, 1)
                replies.append(msg.pack(ap))

    def recv():
        out = list(replies)
        replies.clear()
        return out

    truths = []
    emu = Emulator(load_config(CONFIG), seed=1, transport=CallbackTransport(on_send, recv), speed=None,
                   lockstep=True, duration_s=1.3, truth_sink=truths.append)
    s = emu.run()
    assert s["lockstep"]["engaged"] and s["commands"]["applied"] > 0
    servo = emu.cfg.servo
    before = [t for t in truths if t.t_us <= arm_us]
    assert all(np.all(t.fin_rad == 0) for t in before)
    fin = np.array([t.fin_rad for t in truths if t.t_us > arm_us])
    # pitch target +max, yaw -max/2; rate limited then a first-order lag: never beyond, monotonic
    assert np.all(np.abs(fin[:, 1]) <= servo.max_deflection_rad + 1e-12)
    assert np.all(np.diff(fin[:, 1]) >= -1e-15)
    steps = np.abs(np.diff(fin[:, 1]))
    assert steps.max() <= servo.rate_limit_radps * 1e-3 + 1e-12
    assert fin[-1, 1] == pytest.approx(servo.max_deflection_rad, rel=0.05)
    assert fin[-1, 2] == pytest.approx(-0.5 * servo.max_deflection_rad, rel=0.05)
    assert fin[-1, 0] == pytest.approx(0.0, abs=1e-12)
    assert math.isfinite(truths[-1].alt_m)


def test_state_quaternion_by_configuration_and_request_policy():
    out: list[bytes] = []
    raw = load_config(CONFIG, overrides={"link": {"state_quaternion_rate_hz": 100.0, "truth_rate_hz": 25.0,
                                                   "allow_state_quaternion_requests": False}})
    req = mavlink.MAVLink(None, 1, 1)
    pending = [mavlink.MAVLink_command_long_message(LinkConfig().system_id, 51, 511, 0, 115, 5000, 0, 0, 0, 0, 0).pack(req)]

    def recv():
        out_ = list(pending)
        pending.clear()
        return out_

    s = Emulator(raw, seed=1, transport=CallbackTransport(out.append, recv), speed=None, duration_s=1.0).run()
    # on the first tick, then at every multiple of the period up to t = 1.000 s
    assert s["sent"]["HIL_STATE_QUATERNION"] == 101 and s["sent"]["SIM_STATE"] == 26
    acks = [m for dg in out for m in decode_datagram(dg) if m.get_type() == "COMMAND_ACK"]
    assert [(a.command, a.result) for a in acks] == [(511, 2)]  # denied: configured for hardware-in-the-loop


def test_link_config_errors_are_one_line():
    from emulator.link.config import load_link_config
    from rockethil.errors import ConfigError

    for over, msg in [({"link": {"trut_rate_hz": 5}}, "unknown key 'link.trut_rate_hz'"),
                      ({"servo": {"channels": [0, 1, 16]}}, "servo.channels = [0, 1, 16]: expected a list of 3 integers"),
                      ({"link": {"truth_rate_hz": -1}}, "link.truth_rate_hz = -1.0: expected a number >= 0")]:
        with pytest.raises(ConfigError) as e:
            load_link_config(load_config(CONFIG, overrides=over))
        assert str(e.value).startswith(msg) and "\n" not in str(e.value)
