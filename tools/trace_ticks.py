#!/usr/bin/env python3
"""Where the late ticks of a real-time stream come from: `python tools/trace_ticks.py [options]`.

Runs `rockethil emulate` in this process as `rockethil run` starts it (UDP to a reading process,
.tlog, truth CSV, progress lines, real time) and records for every tick: its lateness, the time spent in
each stage before the release (simulator, sensors, encode) and after it (send, truth sink, garbage
collection), and the tick thread's resource usage (page faults, voluntary and involuntary context
switches, from getrusage(RUSAGE_THREAD)). Prints the late ticks' profile against all ticks' and writes
the per-tick table (`--out FILE.npz`).

A tick is released at its deadline by `pacing.Pacer`; it is late when the work before its wait did not
fit before the deadline (an earlier tick's work after its send, or this tick's own work, ran long) or
when the thread was not running at the deadline (an involuntary context switch: the CPU scheduler).
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent

SINK = r"""
import socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
s.bind(("127.0.0.1", 0))
print(s.getsockname()[1], flush=True)
s.settimeout(30)
n = 0
try:
    while True:
        s.recv(65535)
        n += 1
        s.settimeout(3)
except socket.timeout:
    pass
print(n, flush=True)
"""

COLS = ("t_us", "late_us", "before_us", "sim_us", "sensors_us", "encode_us", "wait_us", "send_us", "gap_us",
        "minflt", "majflt", "nvcsw", "nivcsw", "gc", "sink_us", "progress")


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="python tools/trace_ticks.py", description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=30.0, help="seconds of flight (default 30)")
    p.add_argument("--config", default=None)
    p.add_argument("--out", default=None, help="write the per-tick table here (.npz)")
    p.add_argument("--no-files", action="store_true", help="no .tlog, truth CSV or progress lines")
    p.add_argument("--rt-priority", type=int, default=None, help="SCHED_FIFO priority of the emulator (as `rockethil emulate --rt-priority`)")
    p.add_argument("--late-us", type=float, default=200.0, help="ticks later than this are profiled (default 200)")
    a = p.parse_args(argv)
    sys.path.insert(0, str(ROOT))

    from emulator.link import cli as emu_cli
    from emulator.link import emulator as emu_mod

    rows: list[tuple] = []
    real_init = emu_mod.Emulator.__init__
    ru = resource.getrusage
    who = resource.RUSAGE_THREAD
    clock = time.perf_counter_ns

    def init(self, *args, **kw):
        real_init(self, *args, **kw)
        cur = {}
        sim_step, sens_step, encode, wait, send = self.sim.step, self.sensors.step, self._encode, self.pacer.wait_until, self._send
        gc_ctl = self.tick_gc

        def timed(name, fn):
            def f(*x, **k):
                t = clock()
                r = fn(*x, **k)
                cur[name] = cur.get(name, 0) + clock() - t
                return r
            return f

        self.sim.step = timed("sim", sim_step)
        self.sensors.step = timed("sensors", sens_step)
        self._encode = timed("encode", encode)
        self.pacer.wait_until = timed("wait", wait)
        self._send = timed("send", send)
        if self.truth_sink is not None:
            self.truth_sink = timed("sink", self.truth_sink)
        if self.progress is not None:
            self.progress = timed("progress", self.progress)
        if gc_ctl is not None:
            gc_ctl.after_send = timed("gc", gc_ctl.after_send)
        real_step = self.step
        stats = self.pacer.stats

        last_end = [None]

        def step():
            cur.clear()
            n_late = len(stats.lateness_ns)
            r0 = ru(who)
            t0 = clock()
            out = real_step()
            t1 = clock()
            r1 = ru(who)
            if out is None:
                return out
            gap_from = last_end[0]
            last_end[0] = t1
            late = stats.lateness_ns[-1] if len(stats.lateness_ns) > n_late else 0
            before = (t1 - t0) - cur.get("wait", 0) - cur.get("send", 0) - cur.get("sink", 0) - cur.get("progress", 0)
            rows.append((out.t_us, late / 1e3, before / 1e3, cur.get("sim", 0) / 1e3, cur.get("sensors", 0) / 1e3,
                         cur.get("encode", 0) / 1e3, cur.get("wait", 0) / 1e3, cur.get("send", 0) / 1e3,
                         0.0 if gap_from is None else (t0 - gap_from) / 1e3,
                         r1.ru_minflt - r0.ru_minflt, r1.ru_majflt - r0.ru_majflt, r1.ru_nvcsw - r0.ru_nvcsw,
                         r1.ru_nivcsw - r0.ru_nivcsw, 0.0, cur.get("sink", 0) / 1e3, cur.get("progress", 0) / 1e3))
            return out

        self.step = step
        real_run_gc = gc_ctl

        # the periodic collection runs after step() returns: charge it to the tick before
        if real_run_gc is not None:
            inner = gc_ctl.after_send

            def after_send(slack):
                t = clock()
                inner(slack)
                if rows:
                    r = list(rows[-1])
                    r[COLS.index("gc")] = (clock() - t) / 1e3
                    rows[-1] = tuple(r)
            gc_ctl.after_send = after_send

    emu_mod.Emulator.__init__ = init
    sys.path.insert(0, str(ROOT / "tools"))
    from bench_link import cpu_times, steal_share

    c0 = cpu_times()
    sink = subprocess.Popen([sys.executable, "-c", SINK], stdout=subprocess.PIPE, text=True)
    port = int(sink.stdout.readline())
    with tempfile.TemporaryDirectory() as tmp:
        args = ["--target", f"udp:127.0.0.1:{port}", "--duration", repr(a.duration), "--speed", "1"]
        if a.config:
            args += ["--config", a.config]
        if a.rt_priority is not None:
            args += ["--rt-priority", str(a.rt_priority)]
        if not a.no_files:
            args += ["--tlog", f"{tmp}/flight.tlog", "--truth-csv", f"{tmp}/truth.csv",
                     "--summary-json", f"{tmp}/emulate.json"]
        else:
            args += ["--quiet"]
        parser = argparse.ArgumentParser()
        emu_cli.add_arguments(parser)
        devnull = open(os.devnull, "w")
        old_err, sys.stderr = sys.stderr, devnull
        try:
            emu_cli.main(parser.parse_args(args))
        finally:
            sys.stderr = old_err
    steal = steal_share(c0, cpu_times())
    got = int(sink.communicate(timeout=30)[0].split()[-1])
    t = np.array(rows, dtype=float)
    if a.out:
        np.savez(a.out, **{c: t[:, i] for i, c in enumerate(COLS)})
    late = t[:, 1]
    print(f"trace: {len(t)} ticks, {got} datagrams received; lateness p50 {np.percentile(late, 50):.1f} us, "
          f"p99 {np.percentile(late, 99):.1f} us, p99.9 {np.percentile(late, 99.9):.1f} us, max {late.max():.1f} us; "
          f"{int(np.sum(late > 500))} ticks > 500 us; load average {os.getloadavg()[0]:.2f}, hypervisor steal "
          f"{'n/a' if steal is None else f'{100 * steal:.1f} %'}")
    sel = late > a.late_us
    print(f"  {int(sel.sum())} ticks later than {a.late_us:g} us; mean over all ticks -> over those ticks:")
    for c in ("gap_us", "before_us", "sim_us", "sensors_us", "encode_us", "send_us", "sink_us", "progress", "gc",
              "minflt", "majflt", "nvcsw", "nivcsw"):
        i = COLS.index(c)
        prev = np.roll(t[:, i], 1)  # the tick before a late one (its work after the send delays the next)
        print(f"    {c:11s} {t[:, i].mean():9.2f} -> {t[sel, i].mean() if sel.any() else float('nan'):9.2f}"
              f"   (tick before: {prev[sel].mean() if sel.any() else float('nan'):9.2f})")
    worst = np.argsort(late)[-12:][::-1]
    print("  the latest ticks: t_s late_us | before sim sensors encode | prev: send sink progress gc | minflt nvcsw nivcsw")
    for k in worst:
        r, q = t[k], t[k - 1]
        print(f"    {r[0] * 1e-6:8.3f} {r[1]:8.1f} | {r[2]:7.1f} {r[3]:6.1f} {r[4]:6.1f} {r[5]:6.1f} | "
              f"{q[7]:6.1f} {q[14]:6.1f} {q[15]:6.1f} {q[13]:6.1f} | {r[9]:4.0f} {r[11]:3.0f} {r[12]:3.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
