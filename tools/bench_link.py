#!/usr/bin/env python3
"""Benchmark of the HIL link: `python tools/bench.py link [options]`.

1. Real-time stream: the emulator (this process: simulator, sensors, encoders, pacing, UDP) streams
   `--duration` s (default 60) of flight in real time to a receiving process that decodes every datagram
   with pymavlink. Printed: messages lost (gaps in HIL_SENSOR id-0 time_usec, target 0), receive-interval
   jitter |interval - 1 ms| p50/p99/max between HIL_SENSOR datagrams (target p99 <= 0.3 ms; from the
   kernel's receive timestamps, and as the receiving Python process saw them), the emulator's CPU share,
   its own pacing statistics (target lateness p99 <= 0.3 ms, max <= 5 ms), what its tick thread did to
   keep stalls out (garbage collector, scheduling hints), and the per-tick cost of each stage.
2. Lockstep: the emulator as PX4's TCP server (PX4 profile, IMU 250 Hz, unpaced) against a minimal
   autopilot process that answers every HIL_SENSOR with one HIL_ACTUATOR_CONTROLS, at once: usually one step
   in flight, so each step costs the emulator's work, the autopilot's and two hand-overs between them.
   `--lockstep-runs` runs (default 3) of `--lockstep-duration` s of flight; printed: their median
   multiple of real time (target >= 20x at 250 Hz) and each run's, the CPU time per step of both
   processes, the machine calibration (`bench_all.calibration_ns`) before and after and the hypervisor's
   steal share over the runs.

Internal modes (used by the benchmark itself): ``--receiver PORTFILE``, ``--autopilot HOST:PORT``.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TEST_ROCKET = ROOT / "tests" / "link" / "data" / "rocket.toml"


# ------------------------------------------------------------------------------------ child modes
def _mav():
    os.environ["MAVLINK20"] = "1"
    from pymavlink.dialects.v20 import common as mavlink

    return mavlink


def receiver(portfile: str, idle_s: float = 2.0) -> int:
    """Receive datagrams, decode them, print statistics as JSON (one line) after `idle_s` of silence.

    Each datagram's arrival is taken twice: the kernel's receive timestamp (SO_TIMESTAMPNS: when it
    reached this socket, i.e. when the emulator sent it; this process's own scheduling does not enter)
    and the time this process got it from recv (that adds this process's wake-up latency, as any Python
    peer on a busy machine would see it). The collector is off while receiving (a full collection of this
    process would otherwise show up as a late datagram that the emulator did not cause)."""
    import gc
    import struct

    import numpy as np

    mavlink = _mav()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    so_timestampns = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform.startswith("linux") else None)
    kernel_ts = False
    if so_timestampns is not None:
        try:
            sock.setsockopt(socket.SOL_SOCKET, so_timestampns, 1)
            kernel_ts = True
        except OSError:
            pass
    ts = struct.Struct("@qq")  # struct timespec
    sock.bind(("127.0.0.1", 0))
    Path(portfile + ".tmp").write_text(str(sock.getsockname()[1]))
    os.replace(portfile + ".tmp", portfile)
    mav = mavlink.MAVLink(None, 255, 190)
    mav.robust_parsing = True
    arrivals = []  # (monotonic ns, kernel receive time ns, time_usec) of datagrams carrying an id-0 HIL_SENSOR
    counts: dict[str, int] = {}
    bad = 0
    sock.settimeout(30.0)  # the emulator takes a few seconds to build the flight
    gc.collect()
    gc.freeze()
    gc.disable()
    while True:
        try:
            data, anc, _flags, _addr = sock.recvmsg(65535, 256)
        except socket.timeout:
            break
        now = time.monotonic_ns()
        t_kernel = 0
        for level, kind, cdata in anc:
            if level == socket.SOL_SOCKET and kind == so_timestampns and len(cdata) >= ts.size:
                sec, nsec = ts.unpack_from(cdata)
                t_kernel = sec * 1_000_000_000 + nsec
        sock.settimeout(idle_s)
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        for m in mav.parse_buffer(data) or []:
            t = m.get_type()
            counts[t] = counts.get(t, 0) + 1
            if t == "BAD_DATA":
                bad += 1
            elif t == "HIL_SENSOR" and m.id == 0:
                arrivals.append((now, t_kernel, m.time_usec))
    gc.enable()
    a = np.array(arrivals, dtype=np.int64)
    out = {"counts": counts, "bad": bad}
    if len(a) > 2:
        dt_sim = np.diff(a[:, 2])
        nominal_ns = int(np.median(dt_sim)) * 1000
        lost = int(np.sum(dt_sim // (nominal_ns // 1000) - 1))
        jit = np.abs(np.diff(a[:, 0]) - nominal_ns) / 1e6  # ms
        out.update(hil_sensor=len(a), lost=lost, nominal_ms=nominal_ns / 1e6,
                   app_jitter_p50_ms=float(np.percentile(jit, 50)), app_jitter_p99_ms=float(np.percentile(jit, 99)),
                   app_jitter_max_ms=float(jit.max()), span_s=(a[-1, 0] - a[0, 0]) / 1e9)
        if kernel_ts and np.all(a[:, 1] > 0):
            jit = np.abs(np.diff(a[:, 1]) - nominal_ns) / 1e6
        out.update(kernel_timestamps=bool(kernel_ts and np.all(a[:, 1] > 0)),
                   jitter_p50_ms=float(np.percentile(jit, 50)), jitter_p99_ms=float(np.percentile(jit, 99)),
                   jitter_max_ms=float(jit.max()))
    print(json.dumps(out))
    return 0


class ReplyPacker:
    """HIL_ACTUATOR_CONTROLS frames (MAVLink 2, unsigned) with fixed controls, mode and flags: byte for byte
    what pymavlink's `MAVLink_hil_actuator_controls_message(...).pack(mav)` gives (tests/link/
    test_lockstep_fast.py), with the payload after `time_usec` and the header layout made once and the CRC
    from fastcrc (pymavlink's own CRC routine when it has fastcrc)."""

    def __init__(self, system_id: int = 1, component_id: int = 1, controls=(0.0,) * 16, mode: int = 1, flags: int = 1):
        import struct

        mavlink = _mav()
        from pymavlink.generator.mavcrc import x25crc

        cls = mavlink.MAVLink_hil_actuator_controls_message
        self._crc = getattr(mavlink, "mcrf4xx", None) or (lambda buf, crc: x25crc(buf).crc)
        self._time = struct.Struct("<Q").pack
        tail = cls.unpacker.pack(0, flags, *controls, mode)[8:]
        self._tail, self._tail_zeros = tail.rstrip(b"\0"), len(tail) - len(tail.rstrip(b"\0"))
        self._head = struct.Struct("<BBBBBBBHB").pack
        self._sys, self._comp, self._id, self._extra = system_id, component_id, cls.id, bytes((cls.crc_extra,))
        self.seq = 0

    def pack(self, time_usec: int) -> bytes:
        payload = self._time(time_usec) + self._tail
        if self._tail_zeros:  # MAVLink 2 trailing-zero truncation (never below one byte)
            payload = payload.rstrip(b"\0") or b"\0"
        frame = self._head(253, len(payload), 0, 0, self.seq, self._sys, self._comp, self._id & 0xFFFF, self._id >> 16) + payload
        self.seq = (self.seq + 1) % 256
        crc = self._crc(frame[1:] + self._extra, 0xFFFF)
        return frame + bytes((crc & 0xFF, crc >> 8))


def autopilot(hostport: str) -> int:
    """Minimal lockstep autopilot over TCP: one HIL_ACTUATOR_CONTROLS per id-0 HIL_SENSOR, at once.

    Minimal as PX4's own lockstep loop is (compiled code, a few microseconds a step): it walks the
    MAVLink 2 frames of the stream by their length byte and reads only the HIL_SENSOR `time_usec` and
    `id` (no full pymavlink decode, which would cost ~100 us of Python per step and dominate what the
    benchmark measures: the emulator), and it packs its (fixed, disarmed) reply around the time with
    `ReplyPacker`. Its own CPU time per step is reported alongside.
    """
    import struct

    host, port = hostport.rsplit(":", 1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    t_end = time.monotonic() + 60
    while True:
        try:
            sock.connect((host, int(port)))
            break
        except ConnectionRefusedError:
            if time.monotonic() > t_end:
                raise
            time.sleep(0.05)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    reply = ReplyPacker().pack
    replies = 0
    buf = b""
    head = struct.Struct("<Q")
    c0 = time.process_time()
    while True:
        try:
            data = sock.recv(65536)
        except (ConnectionResetError, OSError):
            break
        if not data:
            break
        buf = buf + data if buf else data
        i, n = 0, len(buf)
        while True:
            j = buf.find(b"\xfd", i)  # MAVLink 2 start marker (the emulator's stream has only v2 frames)
            if j < 0 or j + 10 > n:
                i = n if j < 0 else j
                break
            plen = buf[j + 1]
            end = j + 12 + plen + (13 if buf[j + 2] & 1 else 0)
            if end > n:
                i = j
                break
            msg_id = buf[j + 7] | (buf[j + 8] << 8) | (buf[j + 9] << 16)
            if msg_id == 107:  # HIL_SENSOR: time_usec at payload 0, id at payload 64 (0 when truncated)
                payload = buf[j + 10:j + 10 + plen]
                sensor_id = payload[64] if plen > 64 else 0
                if sensor_id == 0:
                    t_usec = head.unpack(payload[:8].ljust(8, b"\0"))[0]
                    try:
                        sock.sendall(reply(t_usec))
                    except OSError:
                        break
                    replies += 1
            i = end
        buf = buf[i:]
    print(json.dumps({"replies": replies, "cpu_s": time.process_time() - c0}))
    return 0


# ------------------------------------------------------------------------------------ benchmark
def _config(path):
    from rockethil.config import builtin_config_path, load_config

    if path is None and not builtin_config_path("thesis").exists():
        path = TEST_ROCKET  # the built-in thesis rocket is not in this build yet
    return load_config(path), (path or "built-in thesis rocket")


def stage_costs(raw, seconds: float = 3.0) -> dict:
    """Per-tick cost of each stage (us), unpaced, in this process: sim step, sensors step, encode."""
    from emulator.link.emulator import Emulator
    from emulator.link.transport import CallbackTransport

    # warm-up: compiled kernels load or compile on their first call (both profiles, as the runs below use them)
    Emulator(raw, seed=0, transport=CallbackTransport(lambda b: None), speed=None, duration_s=0.2).run()
    Emulator(raw, seed=0, transport=CallbackTransport(lambda b: None), speed=None, duration_s=0.2, px4=True).run()
    emu = Emulator(raw, seed=0, transport=CallbackTransport(lambda b: None), speed=None, duration_s=seconds)
    sim_step, sens_step, enc = emu.sim.step, emu.sensors.step, emu._encode
    acc = {"sim": 0, "sensors": 0, "encode": 0}
    cpu = {"sim": 0, "sensors": 0, "encode": 0}

    def timed(name, fn):
        def run(*a, **k):
            t, c = time.perf_counter_ns(), time.thread_time_ns()
            r = fn(*a, **k)
            cpu[name] += time.thread_time_ns() - c
            acc[name] += time.perf_counter_ns() - t
            return r
        return run

    emu.sim.step = timed("sim", sim_step)
    emu.sensors.step = timed("sensors", sens_step)
    emu._encode = timed("encode", enc)
    t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
    s = emu.run()
    total, total_cpu = time.perf_counter_ns() - t0, time.thread_time_ns() - c0
    n = s["ticks"]
    out = {k: v / n / 1000 for k, v in acc.items()}
    out["total"] = total / n / 1000
    out["cpu"] = {k: v / n / 1000 for k, v in cpu.items()}
    out["cpu"]["total"] = total_cpu / n / 1000
    return out


def cpu_times() -> tuple[int, int] | None:
    """(total, steal) CPU time of the machine in clock ticks (/proc/stat, Linux): steal is the time a virtual
    machine's CPUs were runnable but the hypervisor ran something else (no priority inside helps then)."""
    try:
        with open("/proc/stat") as fh:
            f = [int(x) for x in fh.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    return sum(f[:8]), (f[7] if len(f) > 7 else 0)


def steal_share(before, after) -> float | None:
    if before is None or after is None or after[0] <= before[0]:
        return None
    return (after[1] - before[1]) / (after[0] - before[0])


def stream_bench(raw, duration_s: float, rt_priority: int | None = None) -> dict:
    from emulator.link.emulator import Emulator
    from emulator.link.transport import UdpTransport

    portfile = f"/tmp/bench_link_{os.getpid()}.port"
    rt = [] if rt_priority is None else ["--rt-priority", str(rt_priority)]
    rx = subprocess.Popen([sys.executable, __file__, "--receiver", portfile, *rt], stdout=subprocess.PIPE, text=True)
    t_end = time.monotonic() + 30
    while not os.path.exists(portfile):
        if time.monotonic() > t_end or rx.poll() is not None:
            raise RuntimeError("receiver did not start")
        time.sleep(0.02)
    port = int(Path(portfile).read_text())
    os.unlink(portfile)
    with UdpTransport(("127.0.0.1", port), bind=("127.0.0.1", 0)) as tr:
        emu = Emulator(raw, seed=0, transport=tr, speed=1.0, duration_s=duration_s)
        c0 = cpu_times()
        summary = emu.run()
        steal = steal_share(c0, cpu_times())
    out, _ = rx.communicate(timeout=60)
    return {"emulator": summary, "receiver": json.loads(out.strip().splitlines()[-1]), "steal": steal}


def lockstep_bench(raw, duration_s: float, rt_priority: int | None = None) -> dict:
    from emulator.link.emulator import Emulator
    from emulator.link.transport import TcpServerTransport

    with TcpServerTransport(("127.0.0.1", 0)) as tr:
        emu = Emulator(raw, seed=0, transport=tr, speed=None, lockstep=True, px4=True, duration_s=duration_s)
        rt = [] if rt_priority is None else ["--rt-priority", str(rt_priority)]
        ap = subprocess.Popen([sys.executable, __file__, "--autopilot", f"127.0.0.1:{tr.local[1]}", *rt],
                              stdout=subprocess.PIPE, text=True)
        tr.accept(60.0)
        summary = emu.run()
    out, _ = ap.communicate(timeout=60)
    return {"emulator": summary, "autopilot": json.loads(out.strip().splitlines()[-1])}


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="python tools/bench.py link", description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=60.0, help="real-time stream length, s (default 60)")
    p.add_argument("--lockstep-duration", type=float, default=20.0, help="sim seconds of each lockstep run (default 20)")
    p.add_argument("--lockstep-runs", type=int, default=3, help="lockstep runs; the figure is their median (default 3)")
    p.add_argument("--config", default=None)
    p.add_argument("--rt-priority", type=int, default=None,
                   help="run the emulator and the receiver under SCHED_FIFO at this priority (needs CAP_SYS_NICE)")
    p.add_argument("--skip-stream", action="store_true")
    p.add_argument("--skip-lockstep", action="store_true")
    p.add_argument("--receiver", default=None, help=argparse.SUPPRESS)
    p.add_argument("--autopilot", default=None, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.rt_priority is not None:
        from emulator.link.pacing import set_realtime_priority

        set_realtime_priority(a.rt_priority)
    if a.receiver:
        return receiver(a.receiver)
    if a.autopilot:
        return autopilot(a.autopilot)

    sys.path.insert(0, str(ROOT))
    raw, name = _config(a.config)
    load = os.getloadavg()
    rt = "no --rt-priority (the tick thread's own scheduling: see below)" if a.rt_priority is None else f"SCHED_FIFO priority {a.rt_priority}"
    print(f"bench link: config {name}; {os.cpu_count()} cores, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; {rt}")
    print("  (the cores are shared with other work: jitter and CPU figures measured under load are pessimistic)")
    c = stage_costs(raw)
    print(f"  per-tick cost, unpaced: sim {c['sim']:.1f} us, sensors {c['sensors']:.1f} us, "
          f"encode {c['encode']:.1f} us, whole tick {c['total']:.1f} us (budget at 1 kHz: 1000 us)")
    cc = c["cpu"]
    print(f"  per-tick CPU time (fair under load): sim {cc['sim']:.1f} us, sensors {cc['sensors']:.1f} us, "
          f"encode {cc['encode']:.1f} us, whole tick {cc['total']:.1f} us "
          f"(link loop without sim and sensors: {cc['total'] - cc['sim'] - cc['sensors']:.1f} us)")
    if not a.skip_stream:
        r = stream_bench(raw, a.duration, a.rt_priority)
        e, rx = r["emulator"], r["receiver"]
        p_ = e["pacing"]
        print(f"  real-time stream, {a.duration:g} s: HIL_SENSOR id 0 received {rx.get('hil_sensor', 0)}, "
              f"lost {rx.get('lost', 'n/a')} (target 0), bad datagrams {rx['bad']}")
        nan = float("nan")
        where = "kernel receive timestamps" if rx.get("kernel_timestamps") else "receiver's clock at recv"
        print(f"    receive-interval jitter |dt - {rx.get('nominal_ms', 1):g} ms| ({where}): p50 {rx.get('jitter_p50_ms', nan):.3f} ms, "
              f"p99 {rx.get('jitter_p99_ms', nan):.3f} ms (target <= 0.3), max {rx.get('jitter_max_ms', nan):.3f} ms")
        if rx.get("kernel_timestamps"):
            print(f"    as the receiving Python process saw it (adds its own wake-up latency): p50 {rx.get('app_jitter_p50_ms', nan):.3f} ms, "
                  f"p99 {rx.get('app_jitter_p99_ms', nan):.3f} ms, max {rx.get('app_jitter_max_ms', nan):.3f} ms")
        rates = e["rate_wall_hz"]
        print(f"    rates (wall): HIL_SENSOR {rates.get('HIL_SENSOR', 0):.1f}/s (2 IMUs), HIL_GPS {rates.get('HIL_GPS', 0):.2f}/s, "
              f"SIM_STATE {rates.get('SIM_STATE', 0):.2f}/s; wall {e['wall_time_s']:.2f} s for {e['sim_time_s']:.2f} s of flight")
        work_us = 1e6 * (e["cpu_time_s"] - p_.get("spin_s", 0.0)) / max(e["ticks"], 1)
        print(f"    emulator CPU per tick {1e6 * e['cpu_time_s'] / max(e['ticks'], 1):.1f} us, of which work "
              f"(without the pacing spin) {work_us:.1f} us = {work_us / 10:.1f} % of the 1 ms tick")
        print(f"    emulator CPU share {100 * e['cpu_share']:.1f} % of one core (includes the pacing spin); "
              f"pacing: {p_['late_ticks']} late ticks of {p_['ticks']} (> {p_['late_threshold_us']:g} us), "
              f"lateness p99 {p_['lateness_p99_us']:.1f} us, max {p_['lateness_max_us']:.1f} us "
              f"(target p99 <= 300 us, max <= 5000 us)")
        if r.get("steal") is not None:
            print(f"    hypervisor steal during the stream: {100 * r['steal']:.1f} % of the machine's CPU time "
                  f"(a virtual machine's CPU taken away: no priority inside the machine helps then)")
        tt = e.get("tick_thread") or {}
        g, h = tt.get("gc") or {}, tt.get("hints") or {}
        if g or h:
            sched = (f"SCHED_FIFO priority {h['rt_priority']}" if h.get("rt_priority") else
                     f"SCHED_OTHER (SCHED_FIFO not permitted), time slice {h.get('slice_us')} us (None: not available here)")
            print(f"    tick thread: garbage collector frozen, {g.get('collections', 0)} collections between ticks "
                  f"(max {g.get('collect_max_ms', float('nan')):.2f} ms); {sched}; timer slack {h.get('timer_slack_ns')} ns")
    if not a.skip_lockstep:
        from bench_all import calibration_ns

        cal_before, c0 = calibration_ns(), cpu_times()
        runs = [lockstep_bench(raw, a.lockstep_duration, a.rt_priority) for _ in range(max(1, a.lockstep_runs))]
        steal, cal_after = steal_share(c0, cpu_times()), calibration_ns()

        def rate(r):
            e = r["emulator"]
            steps = e["lockstep"]["lockstep_steps"] + e["lockstep"]["free_run_steps"]
            return steps / e["wall_time_s"] if e["wall_time_s"] > 0 else 0.0

        runs.sort(key=rate)
        r = runs[len(runs) // 2]  # the median run (the upper one of an even count)
        e = r["emulator"]
        steps = e["lockstep"]["lockstep_steps"] + e["lockstep"]["free_run_steps"]
        sps = rate(r)
        print(f"  lockstep over TCP (PX4 profile, 250 Hz), median of {len(runs)} runs: {steps} steps in {e['wall_time_s']:.2f} s "
              f"= {sps:.0f} steps/s = {sps / 250:.1f}x real time (target >= 20x); autopilot replies {r['autopilot']['replies']}")
        print("    each run: " + ", ".join(f"{rate(x) / 250:.1f}x" for x in runs) +
              f"; machine calibration {cal_before:.0f} ns/iteration before, {cal_after:.0f} after (plain Python loop; "
              f"about 30-50 on an idle modern core)" +
              (f"; hypervisor steal {100 * steal:.1f} % of the machine's CPU time over the runs" if steal is not None else ""))
        emu_cpu = 1e6 * e["cpu_time_s"] / steps
        ap_cpu = 1e6 * r["autopilot"].get("cpu_s", float("nan")) / max(r["autopilot"]["replies"], 1)
        in_flight = max(e["lockstep"]["free_run_steps"], 1)  # the steps sent before the first reply stay in flight
        if in_flight == 1:
            bound = (f"one step in flight, so a step's wall time is at least their sum: {emu_cpu + ap_cpu:.0f} us "
                     f"= {1e6 / (emu_cpu + ap_cpu) / 250:.1f}x real time at most here")
        else:
            bound = (f"{in_flight} steps in flight (sent before the first reply came), so the two overlap on 2 cores: "
                     f"the larger CPU time bounds the step, {1e6 / max(emu_cpu, ap_cpu) / 250:.1f}x real time at most here")
        print(f"    CPU per step: emulator {emu_cpu:.0f} us (4 sim ticks, sensors, encode, TCP send/receive incl. kernel), "
              f"autopilot {ap_cpu:.0f} us (its read, reply and send); {bound}")
        w = e["lockstep"]["wait_s"]
        print(f"    per step: {1e6 * (e['wall_time_s'] - w) / steps:.0f} us emulator work (4 sim ticks, sensors, encode, send; "
              f"includes the autopilot's turn when it runs on the same core during the send), {1e6 * w / steps:.0f} us "
              f"waiting for the autopilot's reply")
    load = os.getloadavg()
    print(f"  load average at the end: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
