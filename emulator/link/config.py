"""The `[link]` and `[servo]` configuration tables.

```toml
[link]
target = "udp:127.0.0.1:14560"   # where the UDP stream goes (--target overrides)
listen = ""                      # local HOST:PORT of the UDP socket; commands come back to it
                                 # ("" = port 0 on the bind address below)
bind = ""                        # host the sockets listen on (--px4's TCP port, the UDP socket):
                                 # "" = 127.0.0.1, or for a UDP target elsewhere the address of the
                                 # interface that reaches it; "0.0.0.0" = every interface
system_id = 250                  # the emulator's MAVLink identity (system 250, component 51): not 1
                                 # (PX4 / ArduPilot vehicles, numbered upward in a fleet), 255
                                 # (QGroundControl, MAVProxy, Mission Planner) or 245 (MAVSDK)
component_id = 51
command_system_id = 1            # take commands only from this system id (0 = any); PX4 is 1
truth_rate_hz = 50.0             # SIM_STATE; 0 = off
state_quaternion_rate_hz = 0.0   # HIL_STATE_QUATERNION without being asked; 0 = only on request
allow_state_quaternion_requests = true   # honour SET_MESSAGE_INTERVAL for it (false for HITL)
heartbeat_rate_hz = 1.0
system_time_rate_hz = 1.0
hil_gps = true
gps_input = true                 # GPS_INPUT (#232) alongside HIL_GPS
px4_port = 4560
px4_imu_rate_hz = 250.0          # PX4 profile (--px4): IMU rate (instance 0 also within +-16 g)
lockstep_timeout_s = 5.0         # autopilot silence that ends a lockstep run; also how long a TCP or
                                 # serial write may wait for a peer that does not read
connect_timeout_s = 120.0        # how long --px4 waits for PX4 to connect
spin_us = 300.0                  # pacing: sleep until this long before a deadline, then spin
tick_slice_us = 100.0            # real-time runs: the CPU time slice the tick thread asks for (Linux >= 6.12,
                                 # no privilege needed; prompt wake-ups on a busy machine); 0 = kernel default
tick_rt_priority = 10            # real-time runs: the SCHED_FIFO priority the tick thread asks for (Linux;
                                 # needs CAP_SYS_NICE or an RLIMIT_RTPRIO, else quietly the slice above); 0 = never
late_threshold_us = 500.0        # a tick released later than this counts as late
utc_start = ""                   # UTC of t = 0 (ISO); "" = the flight date at 12:00 UTC

[servo]
channels = [0, 1, 2]             # HIL_ACTUATOR_CONTROLS.controls[] index of roll, pitch, yaw fins
signs = [1.0, 1.0, 1.0]
max_deflection_deg = 25.0             # the thesis schedule deflects 0.4 rad = 22.9 deg
rate_limit_dps = 300.0
tau_s = 0.02                     # first-order lag time constant
```
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from emulator.link.servo import ServoConfig


@dataclass(frozen=True)
class LinkConfig:
    target: str = "udp:127.0.0.1:14560"
    listen: str = ""
    bind: str = ""
    system_id: int = 250
    component_id: int = 51
    command_system_id: int = 1
    truth_rate_hz: float = 50.0
    state_quaternion_rate_hz: float = 0.0
    allow_state_quaternion_requests: bool = True
    heartbeat_rate_hz: float = 1.0
    system_time_rate_hz: float = 1.0
    hil_gps: bool = True
    gps_input: bool = True
    px4_port: int = 4560
    px4_imu_rate_hz: float = 250.0
    lockstep_timeout_s: float = 5.0
    connect_timeout_s: float = 120.0
    spin_us: float = 300.0
    tick_slice_us: float = 100.0
    tick_rt_priority: int = 10
    late_threshold_us: float = 500.0
    utc_start: str = ""
    servo: ServoConfig = field(default_factory=ServoConfig)


def load_link_config(raw) -> LinkConfig:
    """Read `[link]` and `[servo]` of a `rockethil.config.RawConfig` (unknown keys are errors)."""
    s = raw.section("link")
    d = LinkConfig()
    cfg = dict(
        target=s.str("target", d.target),
        listen=s.str("listen", d.listen),
        bind=s.str("bind", d.bind),
        system_id=s.int("system_id", d.system_id, ge=1, le=255),
        component_id=s.int("component_id", d.component_id, ge=1, le=255),
        command_system_id=s.int("command_system_id", d.command_system_id, ge=0, le=255),
        truth_rate_hz=s.float("truth_rate_hz", d.truth_rate_hz, ge=0),
        state_quaternion_rate_hz=s.float("state_quaternion_rate_hz", d.state_quaternion_rate_hz, ge=0),
        allow_state_quaternion_requests=s.bool("allow_state_quaternion_requests", d.allow_state_quaternion_requests),
        heartbeat_rate_hz=s.float("heartbeat_rate_hz", d.heartbeat_rate_hz, ge=0),
        system_time_rate_hz=s.float("system_time_rate_hz", d.system_time_rate_hz, ge=0),
        hil_gps=s.bool("hil_gps", d.hil_gps),
        gps_input=s.bool("gps_input", d.gps_input),
        px4_port=s.int("px4_port", d.px4_port, ge=1, le=65535),
        px4_imu_rate_hz=s.float("px4_imu_rate_hz", d.px4_imu_rate_hz, gt=0),
        lockstep_timeout_s=s.float("lockstep_timeout_s", d.lockstep_timeout_s, gt=0),
        connect_timeout_s=s.float("connect_timeout_s", d.connect_timeout_s, gt=0),
        spin_us=s.float("spin_us", d.spin_us, ge=0),
        tick_slice_us=s.float("tick_slice_us", d.tick_slice_us, ge=0, le=100_000),
        tick_rt_priority=s.int("tick_rt_priority", d.tick_rt_priority, ge=0, le=99),
        late_threshold_us=s.float("late_threshold_us", d.late_threshold_us, gt=0),
        utc_start=s.str("utc_start", d.utc_start),
    )
    s.finish()
    if cfg["utc_start"]:
        from emulator.link.encode import parse_utc

        try:
            parse_utc(cfg["utc_start"])
        except ValueError:
            raise s.fail("utc_start", cfg["utc_start"], "an ISO date or date-time such as '2024-06-01T10:00:00Z'") from None

    v = raw.section("servo")
    ds = ServoConfig()
    channels = v.raw("channels", list(ds.channels))
    if (not isinstance(channels, list) or len(channels) != 3
            or not all(isinstance(c, int) and not isinstance(c, bool) and 0 <= c <= 15 for c in channels)):
        raise v.fail("channels", channels, "a list of 3 integers in 0..15 (controls[] index of roll, pitch, yaw)")
    signs = v.floats("signs", list(ds.signs), n=3)
    if not all(x in (-1.0, 1.0) for x in signs):
        raise v.fail("signs", signs, "a list of 3 values, each 1 or -1")
    servo = ServoConfig(
        channels=tuple(channels),
        signs=tuple(signs),
        max_deflection_rad=math.radians(v.float("max_deflection_deg", math.degrees(ds.max_deflection_rad), gt=0, le=45)),
        rate_limit_radps=math.radians(v.float("rate_limit_dps", math.degrees(ds.rate_limit_radps), gt=0)),
        tau_s=v.float("tau_s", ds.tau_s, ge=0),
    )
    v.finish()
    cfg["servo"] = servo
    return LinkConfig(**cfg)

