"""The HIL emulator loop: sim step -> sensors -> encode -> (pace) -> send; receive commands.

One `Emulator.step()` is one simulator tick:

1. take in whatever arrived (commands, SET_MESSAGE_INTERVAL, heartbeats), never blocking, except in
   engaged lockstep where the step waits (up to `lockstep_timeout_s`) for the autopilot's reply;
2. the fins: with an armed autopilot, its HIL_ACTUATOR_CONTROLS through the servo model; otherwise
   the simulator's configured fin schedule (``fin_cmd_rad=None``);
3. ``Simulation.step`` -> `Truth`; ``SensorSuite.step(truth)`` -> samples;
4. encode the tick into one datagram: the HIL_SENSOR(s), then SIM_STATE (which takes that
   HIL_SENSOR's time), HIL_STATE_QUATERNION, HIL_GPS + GPS_INPUT for fixes delivered now,
   HEARTBEAT, SYSTEM_TIME, command acknowledgements (the peer profile below decides which);
5. wait for the tick's wall-clock deadline (`pacing.Pacer`), send it, record it to the .tlog.

The transport decides where the bytes go (UDP, PX4's TCP 4560, a serial line, or a Python callback
in-process), so the Monte Carlo and the live link run the same code.

The peer profile decides what goes: ``"rockethil"`` (our estimator: everything above, HIL_GPS
``time_usec`` = the fix's time of validity on the simulation timeline) or ``"px4"`` (only what PX4
reads, `SimulatorMavlink.cpp` in SITL and `mavlink_receiver.cpp` in HITL: HEARTBEAT first, HIL_SENSOR,
HIL_GPS, HIL_STATE_QUATERNION on request (SITL only), command acknowledgements; no SIM_STATE, GPS_INPUT
or SYSTEM_TIME, which PX4 ignores). PX4 stores HIL_GPS ``time_usec`` as the fix's UTC time
(``sensor_gps.time_utc_usec``), so the px4 profile sends the UNIX time of the time of validity there, and
it withholds a fix whose NED velocity does not fit HIL_GPS's int16 cm/s (PX4 takes +-32767 as a real
+-327.67 m/s: docs/ARCHITECTURE.md, wire conventions). On real hardware (``hardware=True``: a serial
link) HIL_STATE_QUATERNION is never sent: it would overwrite the autopilot's own state estimate.
"""

from __future__ import annotations

import functools
import time
from collections import Counter, deque
from datetime import datetime, timezone

import numpy as np

from earthmodel.geodesy import WGS84_A_M, WGS84_E2, radii_of_curvature
from emulator.link import encode as enc
from emulator.link import signing as signing_mod
from emulator.link.config import LinkConfig, load_link_config
from emulator.link.lockstep import Lockstep, LockstepTimeout, ReplyFeed
from emulator.link.mav import (
    MAV_CMD_SET_MESSAGE_INTERVAL,
    MAV_MODE_FLAG_SAFETY_ARMED,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_UNSUPPORTED,
    MSG_ID,
    new_mav,
)
from emulator.link.pacing import Pacer, TickGc, tick_thread_hints
from emulator.link.receive import Receiver
from emulator.link.servo import Servo
from emulator.link.tlog import TlogWriter
from emulator.link.transport import LinkClosed, LinkTimeout, Transport
from emulator.sensors.samples import BaroSample, GpsSample, ImuSample, MagSample
from rockethil.errors import UserError


#: the peer profiles (see the module docstring)
PEERS = ("rockethil", "px4")

#: after the last tick, the emulator reads the autopilot's replies still in flight: until the reply to
#: the last HIL_SENSOR arrives (a peer stamping its replies with the sensor times), else until no reply
#: has come for DRAIN_QUIET_S; at most DRAIN_MAX_S either way
DRAIN_QUIET_S = 0.25
DRAIN_MAX_S = 2.0


def truth_at_point(truth, position_m):
    """The truth moved from the centre of mass to a body point (rigid body), for SIM_STATE and
    HIL_STATE_QUATERNION: the link's truth is that of the navigation reference point, the primary IMU, so
    that an estimator navigating there (it cannot know the moving centre of mass) is scored where it
    navigates. `position_m` = [m aft of the nose tip, right, down]; the lever from the centre of mass is
    r = [cg - x, y, z] (body, FRD). p = p_cg + C r; v = v_cg + C ((omega_ib - C^T omega_ie) x r + r'), Earth
    rate neglected (7e-5 rad/s: under 0.1 mm/s per metre), r' = [cg', 0, 0] the structure's motion relative
    to the burning vehicle's centre of mass (`Truth.cg_rate_mps`). Geodetic increments by the WGS-84 radii
    of curvature.
    Returns `truth` itself when the lever and its rate are zero."""
    import dataclasses
    import math

    if position_m is None:
        return truth
    r = np.array([truth.cg_from_nose_m - position_m[0], position_m[1], position_m[2]], dtype=np.float64)
    if not r.any() and not truth.cg_rate_mps:
        return truth
    w, x, y, z = (float(v) for v in truth.q_body_to_ned)
    c = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    d = c @ r
    # omega x r, the same products and differences as np.cross (a tenth of its cost on a 3-vector)
    o0, o1, o2 = (float(v) for v in truth.omega_body_radps)
    r0, r1, r2 = float(r[0]), float(r[1]), float(r[2])
    wxr = np.array([o1 * r2 - o2 * r1 + truth.cg_rate_mps, o2 * r0 - o0 * r2, o0 * r1 - o1 * r0])
    dv = c @ wxr
    lat = float(truth.lat_rad)
    n_rad, m_rad = radii_of_curvature.py_func(WGS84_A_M, WGS84_E2, math.sin(lat))
    h = float(truth.alt_m)
    return dataclasses.replace(truth, lat_rad=lat + d[0] / (m_rad + h),
                               lon_rad=float(truth.lon_rad) + d[1] / ((n_rad + h) * math.cos(lat)),
                               alt_m=h - d[2], v_ned_mps=truth.v_ned_mps + dv, ned_m=truth.ned_m + d)


def _instance(sample) -> int:
    return sample.instance


class _Every:
    """A schedule on simulation time: due at multiples of `period_us` (0 = never)."""

    def __init__(self, rate_hz: float):
        self.set_rate(rate_hz)

    def set_rate(self, rate_hz: float) -> None:
        self.period_us = int(round(1e6 / rate_hz)) if rate_hz and rate_hz > 0 else 0
        self.next_us: int | None = None

    def is_due(self, t_us: int) -> bool:
        """Whether `due(t_us)` would return True (without taking the slot)."""
        return self.period_us > 0 and (self.next_us is None or t_us >= self.next_us)

    def due(self, t_us: int) -> bool:
        if self.period_us <= 0:
            return False
        if self.next_us is None or t_us >= self.next_us:
            self.next_us = (t_us // self.period_us + 1) * self.period_us
            return True
        return False


class Emulator:
    """The HIL link for one flight.

    raw: `rockethil.config.RawConfig`; seed: sensor noise seed; transport: a `Transport`;
    speed: wall-clock pacing factor (1 = real time, None = as fast as possible);
    lockstep: one HIL_SENSOR step per HIL_ACTUATOR_CONTROLS after the first one (PX4 contract);
    tlog_path: record every packet sent and received; signing_key: 32-byte MAVLink 2 key or None;
    duration_s: stop after this much simulation time (None: until the simulator is done);
    px4: PX4 SITL (HIL_STATE_QUATERNION on request); PX4 SITL and the px4 peer profile also set PX4's sensor
    profile (IMU rate / accel range overrides), whatever the peer profile (`rockethil run --px4` streams
    the rockethil profile's messages to PX4 as well, so that our estimator can replay the recording);
    simulation / sensors: ready-made objects instead of building them from `raw`;
    progress: callable(str) for status lines (None = silent); truth_sink: callable(Truth) per tick;
    peer: "rockethil" or "px4" (what the other end reads; default "px4" with px4=True, else
    "rockethil"); hardware: the peer is a real flight controller (never HIL_STATE_QUATERNION).
    """

    def __init__(
        self,
        raw,
        *,
        seed: int = 0,
        transport: Transport,
        speed: float | None = 1.0,
        lockstep: bool = False,
        tlog_path=None,
        signing_key: bytes | None = None,
        duration_s: float | None = None,
        px4: bool = False,
        simulation=None,
        sensors=None,
        progress=None,
        progress_every_s: float = 1.0,
        truth_sink=None,
        link_config: LinkConfig | None = None,
        peer: str | None = None,
        hardware: bool = False,
    ):
        self.cfg = link_config if link_config is not None else load_link_config(raw)
        cfg = self.cfg
        self.peer = peer or ("px4" if px4 else "rockethil")
        if self.peer not in PEERS:
            raise ValueError(f"peer {self.peer!r}: expected one of {', '.join(PEERS)}")
        self.to_px4 = self.peer == "px4"
        self.hardware = hardware
        if simulation is None:
            from sim.config import load_sim_config
            from sim.simulation import Simulation

            simulation = Simulation(load_sim_config(raw))
        self.sim = simulation
        if sensors is None:
            from emulator.sensors.config import load_sensor_config, px4_profile
            from emulator.sensors.suite import SensorSuite

            scfg = load_sensor_config(raw)
            if self.to_px4 or px4:  # IMUs at 250 Hz, instance 0 within +-16 g / +-2000 deg/s; noise stays on
                scfg = px4_profile(scfg, imu_rate_hz=cfg.px4_imu_rate_hz)
            sensors = SensorSuite(scfg, seed, self.sim.meta, self.sim.dt_us)
        self.sensors = sensors
        #: the body point whose truth SIM_STATE / HIL_STATE_QUATERNION carry: the primary IMU (instance 0;
        #: the centre of mass when the suite has none or its configuration is not at hand)
        imus = sorted(getattr(getattr(sensors, "cfg", None), "imu", ()) or (), key=lambda c: c.instance)
        self.truth_point_m = tuple(imus[0].position_m) if imus else None
        self.transport = transport
        self.speed = speed
        self.duration_us = None if duration_s is None else int(round(duration_s * 1e6))
        self.progress = progress
        self.progress_every_s = progress_every_s
        self.truth_sink = truth_sink

        self.mav = new_mav(cfg.system_id, cfg.component_id)
        self.signing_key = signing_key
        if signing_key is not None:
            signing_mod.setup(self.mav, signing_key)
        self.packer = enc.Packer(self.mav)
        self.receiver = Receiver(
            self.mav, key=signing_key, accept_system=cfg.command_system_id, own=(cfg.system_id, cfg.component_id)
        )
        self.pacer = Pacer(speed, spin_us=cfg.spin_us, late_threshold_us=cfg.late_threshold_us)
        #: a real-time run (paced, or in lockstep with an autopilot) keeps the garbage collector out of its
        #: ticks and asks for prompt wake-ups of its thread (`pacing.TickGc`, `pacing.tick_thread_hints`)
        self.realtime = speed is not None or lockstep
        self.tick_gc = TickGc() if self.realtime else None
        self.tick_slice_us = cfg.tick_slice_us
        self.thread_hints = None
        self.lockstep = Lockstep(lockstep, cfg.lockstep_timeout_s)
        self._reply_feed = ReplyFeed(self.receiver)
        self.servo = Servo(cfg.servo)
        self.tlog = TlogWriter(tlog_path) if tlog_path is not None else None
        self.sat = enc.Saturation()

        self.utc_start = self._utc_start()
        self.truth_every = _Every(cfg.truth_rate_hz)
        self.hsq_every = _Every(0.0 if hardware else cfg.state_quaternion_rate_hz)
        self.heartbeat_every = _Every(cfg.heartbeat_rate_hz)
        self.systime_every = _Every(cfg.system_time_rate_hz)
        self.allow_hsq_requests = cfg.allow_state_quaternion_requests and not hardware
        self.gps_withheld = 0  # px4 profile: fixes not sent because their velocity does not fit HIL_GPS

        self.truth = self.sim.truth()
        self.sensors.warm_up(self.truth)  # before the pacer's clock starts (the simulator's kernel is loaded)
        self.ticks = 0
        self.datagrams_sent = 0
        self.bytes_sent = 0
        self.commands = Counter()  # received, armed, applied, invalid, disarmed
        self.peer_heartbeats = 0
        self.armed = False
        self.last_reply_wall = None
        self._last_imu_t: dict[int, int] = {}
        self._last_gps_t: dict[int, int] = {}
        self._reset_sent: set[int] = set()
        self._pending_out: list = []  # messages (acknowledgements) to send with the next datagram
        self._wall_start = None
        self._cpu_start = None
        self._wall_end = None  # when the last tick went out (the summary's wall time stops there)
        self._cpu_end = None
        self._last_progress = 0.0
        self._finished = False
        self._recent_id0_us: deque[int] = deque(maxlen=256)  # time_usec of the last id-0 HIL_SENSORs sent
        self.last_reply_us = None  # time_usec of the last HIL_ACTUATOR_CONTROLS received
        self.drain_s = 0.0  # wall time spent after the last tick reading the autopilot's last replies
        self.drain_end = None  # why that ended: "last reply", "quiet", "limit", "link closed" (None: no drain)

    # ------------------------------------------------------------------ set-up helpers
    def _utc_start(self) -> datetime:
        if self.cfg.utc_start:
            return enc.parse_utc(self.cfg.utc_start)
        date = (self.sim.meta or {}).get("date") if hasattr(self.sim, "meta") else None
        if date:
            try:
                return enc.parse_utc(str(date))
            except ValueError:
                pass
        return datetime.now(timezone.utc).replace(microsecond=0)

    @property
    def done(self) -> bool:
        if self._finished or self.sim.done:
            return True
        return self.duration_us is not None and self.truth.t_us >= self.duration_us

    # ------------------------------------------------------------------ receive side
    def _take(self, timeout: float = 0.0, feed=None) -> int:
        """Receive and handle whatever arrived (waiting up to `timeout` s for it); return # accepted.
        `feed` decodes a chunk (default `receive.Receiver.feed`; the lockstep loop's `lockstep.ReplyFeed`)."""
        feed = feed or self.receiver.feed
        stream, tlog, handle = self.transport.stream, self.tlog, self._handle
        n = 0
        for data in self.transport.recv(timeout):
            for msg in feed(data, stream=stream):
                if tlog is not None:
                    tlog.write(msg.get_msgbuf())
                handle(msg)
                n += 1
        return n

    def _handle(self, msg) -> None:
        t = msg.get_type()
        if t == "HIL_ACTUATOR_CONTROLS":
            self._on_actuators(msg)
        elif t == "COMMAND_LONG":
            self._on_command_long(msg)
        elif t == "HEARTBEAT":
            self.peer_heartbeats += 1

    def _on_actuators(self, msg) -> None:
        c = self.commands
        c["received"] += 1
        self.last_reply_wall = time.monotonic()
        self.last_reply_us = int(msg.time_usec)
        self.lockstep.on_reply()
        if int(msg.mode) & MAV_MODE_FLAG_SAFETY_ARMED:
            c["armed"] += 1
            if self.servo.command(msg.controls):
                if not self.armed:
                    self.servo.state_rad = np.asarray(self.truth.fin_rad, dtype=float).copy()
                self.armed = True
                c["applied"] += 1
            else:
                c["invalid"] += 1
        else:
            c["disarmed"] += 1
            if self.armed:
                self.servo.release(self.truth.fin_rad)
            self.armed = False

    def _on_command_long(self, msg) -> None:
        if msg.target_system not in (0, self.cfg.system_id) or msg.target_component not in (0, self.cfg.component_id):
            return
        result = MAV_RESULT_UNSUPPORTED
        if msg.command == MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id = int(msg.param1)
            interval_us = float(msg.param2)
            rate = 0.0 if interval_us < 0 else (None if interval_us == 0 else 1e6 / interval_us)
            if msg_id == MSG_ID["HIL_STATE_QUATERNION"]:
                if self.allow_hsq_requests:
                    self.hsq_every.set_rate(50.0 if rate is None else rate)
                    result = MAV_RESULT_ACCEPTED
                else:
                    result = MAV_RESULT_DENIED
            elif msg_id == MSG_ID["SIM_STATE"]:
                self.truth_every.set_rate(self.cfg.truth_rate_hz if rate is None else rate)
                result = MAV_RESULT_ACCEPTED
        self.commands["command_long"] += 1
        ack = enc.command_ack(msg.command, result, msg.get_srcSystem(), msg.get_srcComponent())
        self._pending_out.append(ack)  # packed with the next datagram (signing timestamps stay in order)

    def _wait_reply(self, take=None) -> None:
        """Engaged lockstep: block until the autopilot's next HIL_ACTUATOR_CONTROLS (or time out)."""
        t_start = time.monotonic()
        try:
            self._wait_reply_loop(t_start, take or self._take)
        finally:
            self.lockstep.wait_s += time.monotonic() - t_start

    def _wait_reply_loop(self, t_start: float, take) -> None:
        while self.lockstep.blocked and not self.stop_requested:
            left = self.lockstep.timeout_s - (time.monotonic() - t_start)
            if left <= 0:
                raise LockstepTimeout(
                    f"lockstep: the autopilot sent no HIL_ACTUATOR_CONTROLS for {self.lockstep.timeout_s:g} s "
                    f"(after {self.lockstep.replies} replies, sim t = {self.truth.t_us * 1e-6:.3f} s); "
                    f"it has stopped or crashed (PX4 would log 'poll timeout')"
                )
            take(min(left, 0.05))

    # ------------------------------------------------------------------ send side
    def _fin_command(self, dt_s: float):
        if not self.armed:
            return None
        return self.servo.step(dt_s).copy()

    def _encode(self, truth, samples) -> tuple[list[bytes], bool]:
        """Pack one tick; return (packets, whether an id-0 HIL_SENSOR is among them)."""
        imus: list = []
        mags: dict = {}
        baros: dict = {}
        gpss: list = []
        for s in samples:
            k = type(s)
            if k is ImuSample:
                imus.append(s)
            elif k is MagSample:
                mags[s.instance] = s
            elif k is BaroSample:
                baros[s.instance] = s
            elif k is GpsSample:
                gpss.append(s)
        out: list[bytes] = []
        pack = self.packer.pack
        pack_fields = self.packer.pack_fields
        has_id0 = False
        heartbeat_due = self.heartbeat_every.due(truth.t_us)
        if heartbeat_due and self.to_px4:  # PX4 HITL takes the simulator's stream only after a heartbeat
            out.append(pack(enc.heartbeat()))
        if imus:
            if len(imus) > 1:
                imus.sort(key=_instance)
            lone_mag = lone_baro = None
            if mags or baros:
                ids = [s.instance for s in imus]
                # a mag/baro rides with the HIL_SENSOR of its instance, else with the first one of the tick
                lone_mag = next((m for i, m in mags.items() if i not in ids), None)
                lone_baro = next((b for i, b in baros.items() if i not in ids), None)
            for k, imu in enumerate(imus):
                inst = imu.instance
                last = self._last_imu_t.get(inst)
                if last is not None and imu.t_us <= last:
                    raise RuntimeError(f"IMU {inst}: t_us {imu.t_us} not after {last} (sensor contract)")
                self._last_imu_t[inst] = imu.t_us
                if mags or baros:
                    mag = mags.get(inst) or (lone_mag if k == 0 else None)
                    baro = baros.get(inst) or (lone_baro if k == 0 else None)
                else:
                    mag = baro = None
                reset = inst not in self._reset_sent
                if reset:
                    self._reset_sent.add(inst)
                out.append(pack_fields(enc.HIL_SENSOR, enc.hil_sensor_fields(imu, mag, baro, reset)))
                if inst == 0:
                    has_id0 = True
                    self._recent_id0_us.append(imu.t_us)
            if not self.to_px4 and self.truth_every.due(truth.t_us):
                out.append(pack_fields(enc.SIM_STATE, enc.sim_state_fields(truth_at_point(truth, self.truth_point_m))))
        if self.hsq_every.due(truth.t_us):
            out.append(pack(enc.hil_state_quaternion(truth_at_point(truth, self.truth_point_m), sat=self.sat)))
        for g in gpss:
            last = self._last_gps_t.get(g.instance)
            if last is not None and g.t_us <= last:
                raise RuntimeError(f"GPS {g.instance}: t_us {g.t_us} not after {last} (sensor contract)")
            self._last_gps_t[g.instance] = g.t_us
            if self.to_px4:
                if not self.cfg.hil_gps:
                    continue
                if not enc.hil_gps_velocity_fits(g):
                    self.gps_withheld += 1
                    continue
                out.append(pack(enc.hil_gps(g, sat=self.sat, time_usec=enc.utc_unix_us(self.utc_start, g.t_us))))
                continue
            if self.cfg.hil_gps:
                out.append(pack(enc.hil_gps(g, sat=self.sat)))
            if self.cfg.gps_input:
                out.append(pack(enc.gps_input(g, self.utc_start, sat=self.sat)))
        if heartbeat_due and not self.to_px4:
            out.append(pack(enc.heartbeat()))
        if not self.to_px4 and self.systime_every.due(truth.t_us):
            out.append(pack(enc.system_time(self.utc_start, truth.t_us)))
        if self._pending_out:
            out.extend(pack(m) for m in self._pending_out)
            self._pending_out.clear()
        return out, has_id0

    def _send(self, packets: list[bytes]) -> None:
        data = b"".join(packets)
        self.transport.send(data)
        self.datagrams_sent += 1
        self.bytes_sent += len(data)
        if self.tlog is not None:
            now_us = time.time_ns() // 1000
            for p in packets:
                self.tlog.write(p, now_us)

    # ------------------------------------------------------------------ the loop
    def step(self):
        """Run one simulator tick (see the module docstring); return its `Truth`, or None when done."""
        if self.done:
            return None
        if self._wall_start is None:
            self._wall_start = time.monotonic()
            self._cpu_start = time.process_time()
            self.pacer.start(self.truth.t_us)
        ls = self.lockstep
        if not ls.engaged or ls.pending:  # engaged lockstep between steps: nothing can change the next tick
            self._take(0.0)
        waited = False
        if ls.enabled:
            if ls.blocked:
                self._wait_reply()
                waited = True
                if ls.blocked:  # stopped while waiting (Ctrl-C): the step was not released, nothing goes out
                    return None
            ls.release()
        if self.armed:
            truth = self.sim.step(self.servo.step(self.sim.dt_us * 1e-6).copy())
        else:
            truth = self.sim.step(None)
            fin = truth.fin_rad
            self.servo.state_rad = fin.copy() if type(fin) is np.ndarray and fin.dtype == np.float64 else np.asarray(fin, dtype=float).copy()
        self.truth = truth
        samples = self.sensors.step(truth)
        packets, has_id0 = self._encode(truth, samples)
        if packets:
            if waited and self.speed is not None and time.perf_counter_ns() > self.pacer.deadline_ns(truth.t_us):
                self.pacer.rebase(truth.t_us)  # the autopilot is the clock: do not burst to catch up
            self.pacer.wait_until(truth.t_us)
            self._send(packets)
            if has_id0:
                self.lockstep.on_step_sent()
        self.ticks += 1
        if self.truth_sink is not None:
            self.truth_sink(truth)
        if self.progress is not None:
            now = time.monotonic()
            if now - self._last_progress >= self.progress_every_s:
                self._last_progress = now
                self.progress(self.status_line())
        return truth

    #: an unpaced lockstep run goes through `_run_lockstep` (False: through `step`, tick by tick; the two put
    #: the same bytes on the wire, tests/link/test_lockstep_fast.py)
    fast_lockstep = True

    def _run_lockstep(self, gc_ctl) -> None:
        """`step()` until done or stopped, for an unpaced lockstep run: the same ticks in the same order with
        the same bytes on the wire, for less Python per tick (what bounds a lockstep run against a fast
        autopilot: PX4 SITL's own step costs microseconds). The differences, none visible on the link:
        the look-ups are made once; replies go through `lockstep.ReplyFeed`; a tick with no sample due skips
        `_encode` when nothing else (heartbeat, HIL_STATE_QUATERNION, SYSTEM_TIME, acknowledgement) is due
        either; while disarmed the servo's state takes the simulator's fins once, at the end (nothing reads
        it meanwhile: arming starts the servo from the simulator's fins); the garbage collector's periodic
        pass counts lockstep steps, not ticks."""
        sim, sensors, servo, ls = self.sim, self.sensors, self.servo, self.lockstep
        sim_step, sensors_step, encode, send = sim.step, sensors.step, self._encode, self._send
        take = functools.partial(self._take, feed=self._reply_feed)
        dt_s = sim.dt_us * 1e-6
        duration_us = self.duration_us
        heartbeat_due, hsq_due, systime_due = self.heartbeat_every.is_due, self.hsq_every.is_due, self.systime_every.is_due
        check_systime = not self.to_px4
        pending_out = self._pending_out
        sink, progress = self.truth_sink, self.progress
        after_send = gc_ctl.after_send if gc_ctl is not None else None
        asarray, float64, ndarray = np.asarray, np.float64, np.ndarray
        monotonic = time.monotonic
        fin_truth = None  # disarmed: the last truth, whose fins the servo's state takes at the end

        def sync_servo():
            fin = fin_truth.fin_rad
            servo.state_rad = fin.copy() if type(fin) is ndarray and fin.dtype == float64 else asarray(fin, dtype=float).copy()

        try:
            while not self.stop_requested:
                truth = self.truth
                if self._finished or sim.done or (duration_us is not None and truth.t_us >= duration_us):
                    return
                if self._wall_start is None:
                    self._wall_start = monotonic()
                    self._cpu_start = time.process_time()
                    self.pacer.start(truth.t_us)
                if not ls.engaged or ls.pending:
                    take(0.0)
                    if ls.blocked:
                        self._wait_reply(take)
                        if ls.blocked:  # stopped while waiting (Ctrl-C): nothing goes out
                            return
                    ls.release()
                if self.armed:
                    truth = sim_step(servo.step(dt_s).copy())
                    fin_truth = None
                else:
                    truth = sim_step(None)
                    fin_truth = truth
                self.truth = truth
                samples = sensors_step(truth)
                if samples or pending_out:
                    packets, has_id0 = encode(truth, samples)
                else:  # no sample: `_encode` would send what a schedule has due now, if any
                    t = truth.t_us
                    if heartbeat_due(t) or hsq_due(t) or (check_systime and systime_due(t)):
                        packets, has_id0 = encode(truth, samples)
                    else:
                        packets = None
                if packets:
                    send(packets)
                    if has_id0:
                        ls.on_step_sent()
                        if after_send is not None:
                            after_send(None)
                self.ticks += 1
                if sink is not None:
                    sink(truth)
                if progress is not None:
                    now = monotonic()
                    if now - self._last_progress >= self.progress_every_s:
                        self._last_progress = now
                        progress(self.status_line())
        finally:
            if fin_truth is not None:
                sync_servo()

    def status_line(self) -> str:
        t = self.truth
        try:
            from sim.truth import FlightPhase

            phase = FlightPhase(int(t.phase)).name
        except (ValueError, ImportError):
            phase = str(t.phase)
        v = float(np.linalg.norm(t.v_ned_mps))
        ls = ""
        if self.lockstep.enabled:
            ls = f" lockstep={'on' if self.lockstep.engaged else 'waiting'}"
        return (f"emulate: t={t.t_us * 1e-6:.3f} phase={phase} alt={float(t.alt_m):.1f}m v={v:.1f}m/s "
                f"sent={self.datagrams_sent} cmds={self.commands['received']}{ls}")

    #: set (by a signal handler of the CLI, or another thread) to end `run` after the current step: the
    #: loop stops between steps, never inside one (no half-sent tick, no half-written .tlog record)
    stop_requested = False
    interrupted = False
    error: str | None = None
    link_closed: str | None = None

    def run(self) -> dict:
        """Step until the simulator is done (or the duration is reached); return `summary()`.

        A run that ends on its own then reads the autopilot's last replies (`_drain`). A lockstep
        timeout ends the run: the summary then carries the message in ``error``; Ctrl-C (SIGINT) ends
        it with ``interrupted`` set. A diverging flight (`sim.simulation.SimulationDiverged`) ends it
        with ``error`` set, like a lockstep timeout: the summary is kept."""
        from sim.simulation import SimulationDiverged

        gc_ctl = self.tick_gc
        try:
            if self.realtime and self.thread_hints is None:
                self.thread_hints = tick_thread_hints(self.tick_slice_us,
                                                      rt_priority=self.cfg.tick_rt_priority if self.speed is not None else 0)
            if gc_ctl is not None:
                gc_ctl.start()
            pacer, paced, clock = self.pacer, self.speed is not None, time.perf_counter_ns
            prefetch = [f for f in (getattr(self.sim, "prefetch", None), getattr(self.sensors, "prefetch", None))
                        if f is not None] if paced else []
            if self.fast_lockstep and self.lockstep.enabled and not paced:
                self._run_lockstep(gc_ctl)
            while not self.stop_requested and self.step() is not None:
                if gc_ctl is not None:  # after the send: the time left to the next tick's deadline
                    gc_ctl.after_send(pacer.deadline_ns(self.truth.t_us + self.sim.dt_us) - clock() if paced else None)
                for f in prefetch:  # the next ticks' blocks of rows / random numbers, made in this idle time
                    f()
            self._stop_clock()
            if self.stop_requested:
                self.interrupted = True
            else:
                self._drain()
        except LinkClosed as exc:
            if self.progress is not None:
                self.progress(f"emulate: link closed: {exc}")
            self.link_closed = str(exc)
        except (LockstepTimeout, LinkTimeout, SimulationDiverged) as exc:
            self.error = str(exc)
        except KeyboardInterrupt:  # Ctrl-C / forwarded SIGINT: stop cleanly, keep the summary
            self.interrupted = True
        finally:
            self._stop_clock()
            self._finished = True
            if gc_ctl is not None:
                gc_ctl.stop()
            if self.thread_hints is not None:
                self.thread_hints.restore()
            self.close()
        return self.summary()

    def _stop_clock(self) -> None:
        """Fix the end of the run's wall and CPU time (the summary's rates stop at the last tick)."""
        if self._wall_end is None:
            self._wall_end = time.monotonic()
            self._cpu_end = time.process_time()

    def _drain(self) -> None:
        """After the last tick, read the autopilot's replies still in flight, so that the summary and
        the .tlog count them (in lockstep, up to `free_run_steps` replies trail the last step).

        An autopilot that stamps its HIL_ACTUATOR_CONTROLS with the time_usec of the HIL_SENSOR it
        answers (PX4 in lockstep: its clock is that time) tells when the reply to the last step is in:
        then the drain waits for that reply, up to DRAIN_MAX_S. Otherwise it reads until nothing has
        come for DRAIN_QUIET_S. Nothing is sent. Skipped when no autopilot ever replied; a link the
        autopilot closes meanwhile ends it quietly (the run is over)."""
        if not self.commands["received"] or not self._recent_id0_us:
            return
        last_us = self._recent_id0_us[-1]
        t0 = time.monotonic()
        t_end = t0 + DRAIN_MAX_S
        stamped = self.last_reply_us in self._recent_id0_us
        quiet_until = t_end if stamped else t0 + DRAIN_QUIET_S
        self.drain_end = "limit" if stamped else "quiet"
        try:
            while True:
                if stamped and self.last_reply_us >= last_us:
                    self._take(0.0)  # what came with the last reply
                    self.drain_end = "last reply"
                    return
                if self.stop_requested:  # Ctrl-C meanwhile
                    self.interrupted = True
                    self.drain_end = "interrupted"
                    return
                now = time.monotonic()
                if now >= quiet_until:
                    return
                replies = self.commands["received"]
                self._take(min(0.02, quiet_until - now))
                if self.commands["received"] > replies and not stamped:  # a reply (not a heartbeat)
                    quiet_until = min(time.monotonic() + DRAIN_QUIET_S, t_end)
                    if quiet_until == t_end:
                        self.drain_end = "limit"
        except LinkClosed:
            self.drain_end = "link closed"
        finally:
            self.drain_s = time.monotonic() - t0

    def close(self) -> None:
        if self.tlog is not None:
            tlog, self.tlog = self.tlog, None
            try:
                tlog.close()  # waits for its writer thread
            except UserError as exc:  # a full disk: the run's summary carries it (the CLI exits 2 with it)
                self.error = self.error or str(exc)

    def summary(self) -> dict:
        wall_now = self._wall_end if self._wall_end is not None else time.monotonic()
        cpu_now = self._cpu_end if self._cpu_end is not None else time.process_time()
        wall = (wall_now - self._wall_start) if self._wall_start is not None else 0.0
        cpu = (cpu_now - self._cpu_start) if self._cpu_start is not None else 0.0
        sim_s = self.truth.t_us * 1e-6
        sent = dict(self.packer.counts)
        return {
            "sim_time_s": sim_s,
            "wall_time_s": wall,
            "cpu_time_s": cpu,
            "cpu_share": cpu / wall if wall > 0 else 0.0,
            "speed": self.speed,
            "ticks": self.ticks,
            "datagrams_sent": self.datagrams_sent,
            "bytes_sent": self.bytes_sent,
            "sent": sent,
            "rate_sim_hz": {k: v / sim_s for k, v in sent.items()} if sim_s > 0 else {},
            "rate_wall_hz": {k: v / wall for k, v in sent.items()} if wall > 0 else {},
            "saturated": dict(self.sat),
            "peer": self.peer,
            "hil_gps_withheld_velocity_range": self.gps_withheld,
            "system_id": self.cfg.system_id,
            "component_id": self.cfg.component_id,
            "pacing": self.pacer.stats.summary() if self.speed is not None else {"ticks": 0, "unpaced": True},
            "lockstep": self.lockstep.summary(),
            "commands": dict(self.commands),
            "peer_heartbeats": self.peer_heartbeats,
            "received": self.receiver.stats.summary(),
            "signing": self.signing_key is not None,
            "events": [getattr(e, "name", str(e)) for e in getattr(self.sim, "events", [])],
            "link_closed": self.link_closed,
            "error": self.error,
            "interrupted": self.interrupted,
            "drain": {"s": self.drain_s, "end": self.drain_end},
            "tick_thread": {
                "gc": self.tick_gc.summary() if self.tick_gc is not None else None,
                "hints": self.thread_hints.summary() if self.thread_hints is not None else None,
            },
        }


def format_summary(s: dict) -> str:
    """Human-readable multi-line summary for stderr."""
    lines = [
        f"emulate: {s['sim_time_s']:.3f} s of flight in {s['wall_time_s']:.3f} s wall "
        f"({s['ticks']} ticks, {s['datagrams_sent']} datagrams, {s['bytes_sent']} bytes, CPU {100 * s['cpu_share']:.0f} %)",
        "  sent (count, rate in sim time / wall time):",
    ]
    for k in sorted(s["sent"]):
        lines.append(f"    {k:22s} {s['sent'][k]:8d}  {s['rate_sim_hz'].get(k, 0):9.2f} Hz  {s['rate_wall_hz'].get(k, 0):9.2f} Hz")
    if s.get("hil_gps_withheld_velocity_range"):
        lines.append(f"  HIL_GPS withheld (velocity beyond +-327.67 m/s, which PX4 would take as real): "
                     f"{s['hil_gps_withheld_velocity_range']} fixes")
    if s["saturated"]:
        lines.append("  saturated fields (sent as +-32767 / 65534): " + ", ".join(f"{k} {v}" for k, v in sorted(s["saturated"].items())))
    p = s["pacing"]
    if p.get("ticks"):
        lines.append(
            f"  pacing: {p['ticks']} paced ticks, {p['late_ticks']} late (> {p['late_threshold_us']:g} us), "
            f"lateness p50 {p['lateness_p50_us']:.1f} us, p99 {p['lateness_p99_us']:.1f} us, max {p['lateness_max_us']:.1f} us"
        )
    else:
        lines.append("  pacing: unpaced (as fast as possible)")
    tt = s.get("tick_thread") or {}
    g, h = tt.get("gc"), tt.get("hints")
    if g is not None or h is not None:
        parts = []
        if g is not None:
            parts.append(f"garbage collector frozen, {g['collections']} collections between ticks "
                         f"(max {g['collect_max_ms']:.2f} ms)")
        if h is not None:
            if h.get("rt_priority") is not None:
                parts.append(f"SCHED_FIFO priority {h['rt_priority']}")
            if h.get("timer_slack_ns") is not None:
                parts.append(f"timer slack {h['timer_slack_ns']} ns")
            if h.get("slice_us") is not None:
                parts.append(f"time slice {h['slice_us']:g} us")
        lines.append("  tick thread: " + ", ".join(parts))
    ls = s["lockstep"]
    if ls["enabled"]:
        lines.append(
            f"  lockstep: {'engaged' if ls['engaged'] else 'never engaged'}, {ls['free_run_steps']} free-run steps, "
            f"{ls['lockstep_steps']} lockstep steps, {ls['replies']} replies"
        )
    c = s["commands"]
    r = s["received"]
    rej = r["rejected"]
    lines.append(
        f"  commands: {c.get('received', 0)} HIL_ACTUATOR_CONTROLS ({c.get('applied', 0)} applied armed, "
        f"{c.get('disarmed', 0)} disarmed, {c.get('invalid', 0)} invalid); rejected: {rej['unsigned']} unsigned, "
        f"{rej['bad_signature']} bad signature, {rej['replayed']} replayed, {rej['foreign_system']} foreign system id"
    )
    d = s.get("drain") or {}
    if d.get("end"):
        lines.append(f"  after the last tick: read the autopilot's last replies for {d['s'] * 1e3:.0f} ms "
                     f"(ended on: {d['end']})")
    m = r["malformed"]
    lines.append(
        f"  received {r['datagrams']} datagrams/chunks; malformed: {m['total']} (garbage {m['garbage']}, bad CRC "
        f"{m['bad_crc']}, truncated {m['truncated']}, unknown id {m['unknown_msg']}, other {m['other']})"
    )
    if s.get("link_closed"):
        lines.append(f"  link closed: {s['link_closed']}")
    return "\n".join(lines)
