"""What the real-time loop keeps off its ticks: the garbage collector (frozen, collected between ticks),
file writes (.tlog, truth CSV: writer processes fed through non-blocking pipes), and the tick thread's
scheduling hints (SCHED_FIFO where permitted, timer slack, time slice). Real emulator,
real files; no timing figures are asserted (the machine may be busy), only where the work happens."""

from __future__ import annotations

import gc
import os
import sys
import threading
import weakref

import pytest

from emulator.link import pacing
from emulator.link.cli import TruthCsv
from emulator.link.emulator import Emulator
from emulator.link.filewriter import BackgroundWriter
from emulator.link.tlog import TlogWriter
from emulator.link.transport import CallbackTransport
from rockethil.config import load_config
from rockethil.errors import UserError

from livehelpers import CONFIG

linux = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux thread hints")


def _emulator(out, speed, duration_s=0.4, **kw):
    return Emulator(load_config(CONFIG), seed=2, transport=CallbackTransport(out.append), speed=speed,
                    duration_s=duration_s, **kw)


def test_realtime_run_freezes_the_collector_during_ticks_and_restores_it():
    assert gc.isenabled()
    seen = []
    emu = _emulator([], speed=1.0, truth_sink=lambda t: seen.append((gc.isenabled(), gc.get_freeze_count())))
    s = emu.run()
    assert len(seen) == s["ticks"] == 400
    assert all(not enabled for enabled, _ in seen)  # no automatic collection inside a tick
    assert all(frozen > 10_000 for _, frozen in seen)  # what existed before the first tick is frozen
    assert gc.isenabled() and gc.get_freeze_count() == 0  # as before the run
    assert s["tick_thread"]["gc"]["collections"] == 0  # 400 ticks: fewer than one period (1000)


def test_unpaced_run_leaves_the_collector_alone():
    seen = []
    emu = _emulator([], speed=None, truth_sink=lambda t: seen.append(gc.isenabled()))
    s = emu.run()
    assert seen and all(seen)
    assert s["tick_thread"] == {"gc": None, "hints": None}


class _Cycle:
    def __init__(self):
        self.me = self


def test_periodic_collections_free_cyclic_garbage_made_during_the_run():
    """With the automatic collector off, cycles made by a tick's consumer are still freed (between ticks)."""
    refs = []

    def sink(truth):
        refs.append(weakref.ref(_Cycle()))  # unreachable at once, freed only by a collection

    emu = _emulator([], speed=1.0, duration_s=0.5, truth_sink=sink)
    emu.tick_gc = pacing.TickGc(every_ticks=100)
    s = emu.run()
    g = s["tick_thread"]["gc"]
    assert g["collections"] >= 4 and g["found"] >= 400
    assert sum(r() is None for r in refs[:400]) == 400  # the cycles of the first 400 ticks are gone


def test_tick_gc_waits_for_slack_but_not_for_ever():
    g = pacing.TickGc(every_ticks=10, min_slack_ns=400_000)
    g.start()
    try:
        for _ in range(10):
            g.after_send(100_000)  # little time before the next deadline: deferred
        assert g.collections == 0
        g.after_send(500_000)
        assert g.collections == 1
        for _ in range(20):  # never enough slack: collected anyway after two periods
            g.after_send(0)
        assert g.collections == 2
        for _ in range(10):
            g.after_send(None)  # unpaced: no deadline to protect
        assert g.collections == 3
    finally:
        g.stop()
    assert gc.isenabled() and gc.get_freeze_count() == 0


@linux
def test_thread_hints_set_and_restored():
    slack0, slice0 = pacing.get_timer_slack_ns(), pacing.get_sched_slice_ns()
    h = pacing.tick_thread_hints(slice_us=200.0)
    try:
        assert pacing.get_timer_slack_ns() == 1 == h.timer_slack_ns
        if h.slice_ns is not None:  # a kernel (or policy) that does not report slices leaves it unset
            assert pacing.get_sched_slice_ns() == 200_000 == h.slice_ns
    finally:
        h.restore()
    assert pacing.get_timer_slack_ns() == slack0
    assert pacing.get_sched_slice_ns() == slice0


@linux
def test_thread_hints_hold_on_the_tick_thread_during_a_realtime_run():
    slack0 = pacing.get_timer_slack_ns()
    seen = []
    emu = _emulator([], speed=1.0, duration_s=0.2, truth_sink=lambda t: seen.append(pacing.get_timer_slack_ns()))
    s = emu.run()
    # a thread under SCHED_FIFO (taken where permitted) has no timer slack at all: the kernel reports 0
    assert set(seen) == ({0} if s["tick_thread"]["hints"]["rt_priority"] else {1})
    assert s["tick_thread"]["hints"]["timer_slack_ns"] == 1
    assert pacing.get_timer_slack_ns() == slack0


def _record_writes(monkeypatch):
    """(thread id, fd) of every os.write in this process from now on."""
    calls = []
    real = os.write

    def write(fd, data):
        calls.append((threading.get_ident(), fd))
        return real(fd, data)

    monkeypatch.setattr(os, "write", write)
    return calls


def test_tlog_and_truth_csv_written_by_writer_processes_same_bytes(tmp_path, monkeypatch):
    """The files are written by copier processes: this process (its tick thread, or any thread of it that
    would share the GIL) never writes to them; it only puts chunks into the copiers' pipes."""
    calls = _record_writes(monkeypatch)
    tick = threading.get_ident()
    threads_before = threading.active_count()
    sent: list[bytes] = []
    truths = TruthCsv(str(tmp_path / "truth.csv"))
    emu = _emulator(sent, speed=1.0, duration_s=0.6, tlog_path=tmp_path / "f.tlog", truth_sink=truths.add)
    truths.start(emu)
    truths.add(emu.truth)
    writers = (emu.tlog.writer, truths.out)
    assert all(w.mode == "process" and w.pid not in (None, os.getpid()) for w in writers)
    assert threading.active_count() == threads_before  # no writer thread
    tlog_fd, csv_fd = (w.fd for w in writers)
    pipes = {w._pipe for w in writers}
    emu.run()
    truths.close()
    assert not [c for c in calls if c[1] in (tlog_fd, csv_fd)]  # the files: never written from this process
    assert {fd for t, fd in calls if t == tick} & pipes  # the chunks went into the pipes
    assert writers[0].bytes_written == (tmp_path / "f.tlog").stat().st_size

    # the .tlog holds every datagram's packets, whole and in order: 8-byte time + packet, concatenated
    data = (tmp_path / "f.tlog").read_bytes()
    packets, i = [], 0
    while i < len(data):
        i += 8
        plen = data[i + 1]
        n = 12 + plen + (13 if data[i + 2] & 1 else 0)
        packets.append(data[i:i + n])
        i += n
    assert b"".join(packets) == b"".join(sent)

    # the truth CSV: a header, then whole rows at the output rate (the test rocket: 100 Hz) to the last tick
    lines = (tmp_path / "truth.csv").read_text().splitlines()
    assert lines[0].startswith("t_s,")
    rows = [r.split(",") for r in lines[1:]]
    assert all(len(r) == len(lines[0].split(",")) for r in rows)
    t = [float(r[0]) for r in rows]
    assert t == sorted(t) and t[0] == 0.0 and abs(t[-1] - 0.6) < 1e-9
    assert len(rows) >= 60


def test_blocks_of_rows_and_random_numbers_are_made_after_a_send_not_in_a_tick():
    """The simulator's block of truth rows (512 ticks) and the sensors' blocks of random normals (1024
    samples) are made in the idle time after a send (`prefetch`), not by the tick that would need them;
    the stream is byte for byte that of an unpaced run, which makes them inside its ticks."""
    import inspect

    from emulator.sensors._util import NormalStream

    where = {"in_tick": 0, "ahead": 0}

    def watch(emu):
        real_block = emu.sim._new_block

        def new_block():
            ahead = inspect.stack()[1].function == "prefetch"
            if emu.ticks > 0:
                where["ahead" if ahead else "in_tick"] += 1
            real_block()

        emu.sim._new_block = new_block
        for _, _, model, _ in emu.sensors.sensors:
            for st in (v for v in vars(model).values() if isinstance(v, NormalStream)):
                real = st.rng.standard_normal

                class Rng:  # numpy's Generator does not take attributes: a proxy counts its calls
                    def standard_normal(self, *a, _real=real, **k):
                        if emu.ticks > 0:
                            ahead = inspect.stack()[1].function == "prefetch"
                            where["ahead" if ahead else "in_tick"] += 1
                        return _real(*a, **k)

                st.rng = Rng()

    paced: list[bytes] = []
    emu = _emulator(paced, speed=10.0, duration_s=2.2)
    watch(emu)
    emu.run()
    assert where["in_tick"] == 0 and where["ahead"] >= 4  # 4 blocks of rows by 2.2 s, and normals
    unpaced: list[bytes] = []
    _emulator(unpaced, speed=None, duration_s=2.2).run()
    assert paced == unpaced


def test_truth_csv_rows_match_simulate(tmp_path):
    """The rows written in batches from the run are byte for byte those of `rockethil simulate`'s table."""
    import io

    import numpy as np

    from sim.io import csv_table
    from sim.truth import Trajectory

    truths = TruthCsv(str(tmp_path / "truth.csv"))
    kept = []
    emu = _emulator([], speed=None, duration_s=0.35, truth_sink=lambda t: (truths.add(t), kept.append(t)))
    truths.start(emu)
    truths.add(emu.truth)
    kept.insert(0, emu.truth)
    emu.run()
    truths.close()
    every = truths.every
    rows = kept[::every]
    if rows[-1] is not kept[-1]:
        rows.append(kept[-1])
    table = csv_table(Trajectory.from_truths(rows))
    buf = io.StringIO()
    np.savetxt(buf, table, delimiter=",", fmt=["%.6f", "%d", "%.10f", "%.10f"] + ["%.9g"] * (table.shape[1] - 4))
    body = (tmp_path / "truth.csv").read_text().split("\n", 1)[1]
    assert body == buf.getvalue()


@pytest.mark.parametrize("mode", ["process", "thread"])
def test_background_writer_keeps_order_and_reports_a_full_disk(tmp_path, mode):
    path = tmp_path / "x.bin"
    w = BackgroundWriter(os.open(path, os.O_WRONLY | os.O_CREAT), "test", mode=mode)
    assert w.mode == mode
    chunks = [bytes([k % 256]) * (k + 1) for k in range(300)]
    for c in chunks:
        w.write(c)
    w.close()
    assert path.read_bytes() == b"".join(chunks) and w.error is None
    assert w.bytes_written == sum(map(len, chunks))
    if mode == "thread":
        assert threading.get_ident() not in w.thread_ids
    else:
        assert w.pid != os.getpid()

    if os.path.exists("/dev/full"):
        w = BackgroundWriter(os.open("/dev/full", os.O_WRONLY), "test", mode=mode)
        w.write(b"x" * 100_000)
        w.close()
        assert w.error is not None and w.error.errno == 28 and w.bytes_written == 0

    if os.path.exists("/dev/full"):
        t = TlogWriter("/dev/full")
        for _ in range(3000):
            t.write(b"\xfd" + bytes(40))
        with pytest.raises(UserError, match="--tlog.*no space left"):
            t.close()


@pytest.mark.skipif(not hasattr(os, "set_blocking") or not sys.platform.startswith("linux"), reason="POSIX pipes")
def test_writer_never_blocks_on_a_copier_that_does_not_read(tmp_path):
    """A copier that is stopped (SIGSTOP: a disk that takes nothing) does not hold up `write`: what its pipe
    cannot take waits in memory, and all of it reaches the file once the copier runs again."""
    import signal
    import time

    path = tmp_path / "x.bin"
    w = BackgroundWriter(os.open(path, os.O_WRONLY | os.O_CREAT), "test")
    os.kill(w.pid, signal.SIGSTOP)
    try:
        chunk = bytes(range(256)) * 64  # 16 KiB, a .tlog chunk
        t0 = time.monotonic()
        for _ in range(400):  # 6.4 MiB: several times what any pipe holds
            w.write(chunk)
        assert time.monotonic() - t0 < 5.0  # returned (a blocking write would hang here for ever)
        assert len(w._pending) > 0
    finally:
        os.kill(w.pid, signal.SIGCONT)
    w.close()
    assert path.stat().st_size == 400 * len(chunk) == w.bytes_written


def test_writer_process_outlives_a_ctrl_c_to_the_process_group(tmp_path):
    """SIGINT to the copier (as `rockethil run` signals the emulator's whole process group) does not cut
    the file short: the copier ends when its pipe does."""
    import signal
    import time

    path = tmp_path / "x.bin"
    w = BackgroundWriter(os.open(path, os.O_WRONLY | os.O_CREAT), "test")
    w.write(b"a" * 1000)
    time.sleep(0.5)  # the copier is up (its signal dispositions set)
    os.kill(w.pid, signal.SIGINT)
    w.write(b"b" * 1000)
    w.close()
    assert path.read_bytes() == b"a" * 1000 + b"b" * 1000


@linux
def test_tick_thread_takes_sched_fifo_where_permitted_and_gives_it_back():
    """A real-time run's tick thread asks for SCHED_FIFO ([link] tick_rt_priority); where the system refuses
    it (no CAP_SYS_NICE) it keeps SCHED_OTHER (and the short slice). Either way the policy is the tick
    thread's alone: a thread it starts does not inherit it, and the run ends under SCHED_OTHER again."""
    import subprocess

    probe = subprocess.run([sys.executable, "-c", "import os; os.sched_setscheduler(0, os.SCHED_FIFO, "
                            "os.sched_param(10))"], capture_output=True, timeout=60)
    permitted = probe.returncode == 0
    seen, child = [], []

    def policy():
        return os.sched_getscheduler(0) & ~getattr(os, "SCHED_RESET_ON_FORK", 0)

    def sink(truth):
        seen.append(policy())
        if not child:
            th = threading.Thread(target=lambda: child.append(os.sched_getscheduler(0)))
            th.start()
            th.join()

    emu = _emulator([], speed=1.0, duration_s=0.2, truth_sink=sink)
    s = emu.run()
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
    assert child == [os.SCHED_OTHER]
    if permitted:
        assert set(seen) == {os.SCHED_FIFO} and s["tick_thread"]["hints"]["rt_priority"] == 10
    else:
        assert set(seen) == {os.SCHED_OTHER} and s["tick_thread"]["hints"]["rt_priority"] is None
    unpaced = _emulator([], speed=None, duration_s=0.05, truth_sink=lambda t: seen.append(policy()))
    unpaced.run()
    assert seen[-1] == os.SCHED_OTHER  # as fast as possible: nothing to be on time for
    if permitted:  # a process already under SCHED_FIFO (--rt-priority 20) keeps it, and the summary says so
        code = ("import os; from emulator.link import pacing; os.sched_setscheduler(0, os.SCHED_FIFO, "
                "os.sched_param(20)); h = pacing.tick_thread_hints(rt_priority=10); h.restore(); "
                "print(h.summary()['rt_priority'], os.sched_getscheduler(0) == os.SCHED_FIFO)")
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
        assert out.stdout.split() == ["20", "True"]


@linux
def test_thread_hints_keep_the_nice_value():
    """sched_setattr sets the nice value along with the slice: a niced emulator stays niced (a child process,
    so that this one keeps its own)."""
    import subprocess

    code = ("import os; from emulator.link import pacing; os.nice(5); "
            "h = pacing.tick_thread_hints(slice_us=300.0); a = os.getpriority(os.PRIO_PROCESS, 0); "
            "h.restore(); print(a, os.getpriority(os.PRIO_PROCESS, 0), h.slice_ns)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    during, after, slice_ns = out.stdout.split()
    assert (int(during), int(after)) == (5, 5)
    assert slice_ns in ("None", "300000")
