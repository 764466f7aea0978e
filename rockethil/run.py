"""`rockethil run`: the emulator and the estimator as two processes over UDP on 127.0.0.1.

The main job. It

1. reads the configuration once (to fail early with a one-line error and to find the launch pad),
2. picks a free UDP port on 127.0.0.1 and starts ``rockethil estimate`` listening on it, writing
   ``flight.rrd``, ``summary.json`` (and ``estimates.csv``) into the output folder,
3. starts ``rockethil emulate`` sending to that port, recording ``flight.tlog`` (and ``truth.csv``),
4. shows one progress line (sim time, flight phase, current position error) from the children's
   status lines on stderr,
5. when the emulator has flown the whole flight, waits while the estimator reads what is still queued
   in its socket (as long as it makes progress: `wait_estimator_drain`), lets it stop, then prints the
   estimator's summary; the exit status is non-zero when either process failed or the estimator had to
   be stopped before it had read the whole stream.

Real time by default (HIL); ``--speed N`` runs N times faster; ``--lockstep`` paces the emulator by the
estimator (one sensor step per reply, as fast as the estimator goes).

Ctrl-C / SIGTERM: both children run in their own process group (so the terminal's Ctrl-C reaches only
this process); the signal is forwarded first to the emulator, then to the estimator, which completes
its recording and summary; a child that does not stop within its grace period is terminated, then killed.
Every file written up to then stays readable.

Which options the two subcommands accept is read from their own argument parsers (their `cli`
modules import only the standard library), so optional features (pad position, lockstep reply,
truth and estimate CSVs) are passed only when the installed pieces support them.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from datetime import datetime
from pathlib import Path

from rockethil.errors import UserError

EMULATE_MODULE = "emulator.link.cli"
ESTIMATE_MODULE = "estimator.cli"

#: how long each child gets to stop after a forwarded signal, before SIGTERM, then SIGKILL (s)
STOP_GRACE_S = 10.0
#: after the emulator has finished, the estimator reads what is still queued in its socket and stops
#: itself (`--idle-timeout`: IDLE_TIMEOUT_S after its last datagram). It is waited for as long as it
#: makes progress (`EstimatorProgress`); it is told to stop (SIGINT) when it has read everything and has
#: been quiet for DRAIN_QUIET_S (plus its idle timeout), when it has made no progress for DRAIN_STALL_S,
#: or after DRAIN_MAX_S at the latest (the last two with a one-line message: its result is incomplete)
DRAIN_QUIET_S = 1.5
DRAIN_STALL_S = 30.0
DRAIN_MAX_S = 300.0
IDLE_TIMEOUT_S = 2.0
#: how long the estimator may take to start listening (s): the first run after an install compiles the
#: filter's kernels first (about a minute on 2 cores)
ESTIMATOR_READY_S = 600.0
#: lockstep: how long the emulator waits for the estimator's reply before giving up (s)
LOCKSTEP_TIMEOUT_S = 60.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE", default=None, help="configuration (default: the built-in thesis rocket)")
    parser.add_argument("--out", metavar="DIR", default=None, help="output folder (default: a new "
                        "out/run-YYYYmmdd-HHMMSS); an existing folder must be empty unless --force")
    parser.add_argument("--force", action="store_true", help="write into a non-empty --out folder: the outputs of "
                        "an earlier run there are deleted first, never shown as this run's")
    pace = parser.add_mutually_exclusive_group()
    pace.add_argument("--speed", metavar="N", type=float, default=None, help="run N times faster than real time")
    pace.add_argument("--lockstep", action="store_true",
                      help="lockstep between the two processes: as fast as the estimator goes, nothing dropped")
    parser.add_argument("--seed", metavar="N", type=int, default=None, help="sensor noise seed (default: the emulator's)")
    parser.add_argument("--duration", metavar="S", type=float, default=None,
                        help="stop the flight after S seconds of simulation time (default: the whole flight)")
    parser.add_argument("--port", metavar="PORT", type=int, default=None, help="UDP port on 127.0.0.1 (default: a free one)")
    parser.add_argument("--quiet", action="store_true", help="no progress line")
    parser.add_argument("--px4", metavar="PX4_BUILD_DIR", default=None,
                        help="fly with PX4 SITL firmware in the loop (a built PX4-Autopilot build/px4_sitl_default; "
                             "see rockethil/px4run.py)")
    parser.add_argument("--px4-param", metavar="NAME=VALUE", action="append", default=None,
                        help="with --px4: set a PX4 parameter after the rocket setup's (repeatable)")


# ---------------------------------------------------------------------------- children's options
def cli_options(module_name: str) -> set[str]:
    """The option strings a subcommand's parser accepts (read from its `add_arguments`)."""
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        raise UserError(f"{module_name}: not available in this build ({exc.name} missing)") from None
    parser = argparse.ArgumentParser(add_help=False)
    module.add_arguments(parser)
    return {s for action in parser._actions for s in action.option_strings}


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port on `host` nobody holds now (the OS's ephemeral choice)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def udp_port_taken(port: int, host: str = "127.0.0.1") -> bool:
    """True when some socket holds UDP `port` on `host` or on any address (the estimator has bound it).

    On Linux read from /proc/net/udp (no socket of ours can collide with the estimator's bind);
    elsewhere probe by binding.
    """
    try:
        with open("/proc/net/udp") as fh:
            lines = fh.read().splitlines()[1:]
    except OSError:
        lines = None
    if lines is not None:
        want = {f"{_hex_ip(host)}:{port:04X}", f"00000000:{port:04X}"}
        return any(line.split()[1] in want for line in lines if len(line.split()) > 1)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return True
        return False


def _hex_ip(host: str) -> str:
    """'127.0.0.1' -> '0100007F' (the little-endian hex of /proc/net/udp)."""
    return "".join(f"{int(b):02X}" for b in reversed(host.split(".")))


def default_out_dir() -> Path:
    """A new folder out/run-YYYYmmdd-HHMMSS (with -2, -3, ... if a run of the same second has it)."""
    base = Path("out") / datetime.now().strftime("run-%Y%m%d-%H%M%S")
    out, k = base, 1
    while out.exists():
        k += 1
        out = base.with_name(f"{base.name}-{k}")
    return out


#: the files a run writes into its folder (what --force deletes before a run)
RUN_FILES = ("flight.rrd", "flight.tlog", "summary.json", "estimates.csv", "truth.csv", "emulate.json",
             "commands.txt", "estimate.log", "emulate.log", "survey.json", "px4.ulg", "px4.log")


def prepare_out_dir(out: Path, force: bool) -> None:
    """Create the run's folder, or accept an existing one only when empty (or with --force, after deleting
    an earlier run's outputs in it): a failed run must never present an earlier run's results."""
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: exists and is not a folder")
    if out.is_dir():
        try:
            entries = sorted(p.name for p in out.iterdir())
        except OSError as exc:
            raise UserError(f"--out {out}: cannot read the folder ({exc.strerror})") from None
        if entries and not force:
            shown = ", ".join(entries[:3]) + (", ..." if len(entries) > 3 else "")
            raise UserError(f"--out {out}: folder not empty ({shown}); give a new folder, or --force to replace "
                            "an earlier run's outputs")
        for name in RUN_FILES:
            try:
                (out / name).unlink(missing_ok=True)
            except OSError as exc:
                raise UserError(f"--out {out}: cannot delete the earlier {name} ({exc.strerror})") from None
    writable_dir(out)


def writable_dir(out: Path, option: str = "--out") -> None:
    """Create folder `out` (with its parents) if needed; a one-line error naming `option` if it is not a
    folder or cannot be written."""
    if out.exists() and not out.is_dir():
        raise UserError(f"{option} {out}: exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{option} {out}: cannot create the folder ({exc.strerror})") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise UserError(f"{option} {out}: cannot write (permission denied)")


def _site_of(config_path: str | None, seed: int = 0):
    """Check the configuration (the simulator's, the sensors' and the link's tables, before any process
    starts: a mistake is a one-line error, exit 2); return its surveyed launch site for run seed `seed`
    (`rockethil.survey.Surveyed`: the pad (lat deg, lon deg, alt m) and launcher attitude (elevation,
    azimuth, roll deg; None for a free-flight start) as a launch crew surveys them, true value plus a
    survey error drawn from the seed, with the survey's 1-sigmas): what the estimator is given."""
    from rockethil.config import check_config, load_config
    from rockethil.survey import surveyed_site

    raw = load_config(config_path)
    check_config(raw)
    return surveyed_site(raw, seed)


def _rail_length_of(config_path: str | None) -> float | None:
    """The launch rail's length (m) of the configuration, None for a free-flight start: the estimator's
    --rail-length (the rail guides the vehicle after lift-off)."""
    from rockethil.config import load_config
    from sim.config import load_sim_config

    launch = load_sim_config(load_config(config_path)).launch
    return None if launch.free_flight else float(launch.rail_length_m)


def cli_default(module_name: str, dest: str):
    """The default of option `dest` in a subcommand's parser (e.g. the emulator's --seed)."""
    module = importlib.import_module(module_name)
    parser = argparse.ArgumentParser(add_help=False)
    module.add_arguments(parser)
    return next((a.default for a in parser._actions if a.dest == dest), None)


def _csv(values, fmt: str) -> str:
    return ",".join(format(float(v), fmt) for v in values)


def spec_args(args, est_opts: set[str]) -> list[str]:
    """The estimator's --config argument: the run's configuration, whose `[sensors]` datasheet figures are
    the filter's sensor specification (the built-in thesis file without --config)."""
    if "--config" not in est_opts:
        return []
    from rockethil.config import builtin_config_path

    return [f"--config={args.config or builtin_config_path('thesis')}"]


def flight_args(args, emu_opts: set[str]) -> list[str]:
    """The emulator's flight arguments of `run` and `run --px4`: the configuration, the seed, the pace
    (`--speed`; unpaced under `--lockstep`, where the peer paces the flight) and the duration."""
    emu: list[str] = []
    if args.config:
        emu += ["--config", str(args.config)]
    if args.seed is not None:
        emu += ["--seed", str(args.seed)]
    if args.speed is not None:
        emu += ["--speed", repr(float(args.speed))]
    elif args.lockstep and "--speed" in emu_opts:
        emu += ["--speed", "max"]
    if args.duration is not None:
        emu += ["--duration", repr(float(args.duration))]
    return emu


def sender_ids_of(config_path: str | None) -> tuple[int, int] | None:
    """The emulator's MAVLink (system id, component id) of the configuration (`[link] system_id`,
    `component_id`), which `rockethil run` pins the estimator to; None when the link package is absent."""
    import importlib.util

    if importlib.util.find_spec("emulator") is None:
        return None
    from emulator.link.config import load_link_config
    from rockethil.config import load_config

    cfg = load_link_config(load_config(config_path))
    return int(cfg.system_id), int(cfg.component_id)


def site_args(pad: tuple[float, float, float] | None, launcher: tuple[float, float, float] | None,
              est_opts: set[str] | None = None, *, pad_sigma: tuple[float, float, float] | None = None,
              launcher_sigma: tuple[float, float, float] | None = None, rail_length: float | None = None) -> list[str]:
    """The estimator's --pad, --launcher (and --pad-sigma, --launcher-sigma, --rail-length) arguments (those of
    `est_opts` only, when given), each as one ``--opt=value`` word: a value starting with '-' (a southern
    latitude) would otherwise read as an option."""
    out = []

    def add(opt: str, value) -> None:
        if value is not None and (est_opts is None or opt in est_opts):
            out.append(f"{opt}={value}")

    add("--pad", None if pad is None else f"{pad[0]:.9f},{pad[1]:.9f},{pad[2]:.3f}")
    add("--pad-sigma", None if pad is None or pad_sigma is None else _csv(pad_sigma, ".6g"))
    add("--launcher", None if launcher is None else _csv(launcher, ".6f"))
    add("--launcher-sigma", None if launcher is None or launcher_sigma is None else _csv(launcher_sigma, ".6g"))
    add("--rail-length", None if launcher is None or rail_length is None else f"{rail_length:.3f}")
    return out


# ---------------------------------------------------------------------------- processes
class Child:
    """A subprocess in its own process group whose stderr is read line by line on a thread."""

    def __init__(self, name: str, argv: list[str], log_path: Path, on_line):
        self.name = name
        self.argv = argv
        self.log = open(log_path, "w", buffering=1)
        self.tail: deque[str] = deque(maxlen=20)
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            argv,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
            start_new_session=True,  # Ctrl-C in the terminal reaches only us; we forward it
            env=env,
        )
        self.signalled = False
        self.last_line = time.monotonic()
        self._thread = threading.Thread(target=self._pump, args=(on_line,), daemon=True)
        self._thread.start()

    def _pump(self, on_line) -> None:
        assert self.proc.stdout is not None
        for raw in self.proc.stdout:
            for line in raw.replace("\r", "\n").splitlines():
                line = line.rstrip()
                if not line:
                    continue
                self.log.write(line + "\n")
                self.tail.append(line)
                self.last_line = time.monotonic()
                on_line(self.name, line)

    def poll(self) -> int | None:
        return self.proc.poll()

    def send(self, sig: int) -> None:
        if self.proc.poll() is None:
            self.signalled = True
            try:
                os.killpg(self.proc.pid, sig)
                if sig != signal.SIGKILL and hasattr(signal, "SIGCONT"):  # a stopped child handles it now
                    os.killpg(self.proc.pid, signal.SIGCONT)
            except ProcessLookupError:
                pass

    def stop(self, sig: int = signal.SIGINT, grace_s: float = STOP_GRACE_S) -> int:
        """Forward `sig`, wait `grace_s`, then SIGTERM, then SIGKILL. Returns the exit status."""
        if self.proc.poll() is None:
            self.send(sig)
            for follow in (signal.SIGTERM, signal.SIGKILL):
                try:
                    self.proc.wait(timeout=grace_s)
                    break
                except subprocess.TimeoutExpired:
                    print(f"rockethil run: {self.name} did not stop, sending {signal.Signals(follow).name}", file=sys.stderr)
                    self.send(follow)
                    grace_s = 3.0
        rc = self.proc.wait()
        self.close()
        return rc

    def close(self) -> None:
        self._thread.join(timeout=2.0)
        if not self.log.closed:
            self.log.close()


# ---------------------------------------------------------------------------- the estimator's drain
_RECEIVED_RE = re.compile(r"\breceived=(\d+)")


def udp_queue(port: int, host: str = "127.0.0.1") -> tuple[int, int] | None:
    """(bytes queued, datagrams dropped) of the UDP socket bound to `host`:`port` (or to any address), from
    /proc/net/udp (Linux): what its owner has not read yet, and what the kernel dropped because its
    buffer was full. None when not known (not Linux, or no such socket)."""
    try:
        with open("/proc/net/udp") as fh:
            lines = fh.read().splitlines()[1:]
    except OSError:
        return None
    want = {f"{_hex_ip(host)}:{port:04X}", f"00000000:{port:04X}"}
    for line in lines:
        f = line.split()  # sl local rem st tx_queue:rx_queue tr:when retrnsmt uid timeout inode ref pointer drops
        if len(f) > 12 and f[1] in want:
            try:
                return int(f[4].split(":")[1], 16), int(f[12])
            except (IndexError, ValueError):
                return None
    return None


def cpu_ticks(pid: int) -> int | None:
    """User + system CPU time of process `pid` in clock ticks (/proc/PID/stat, Linux); None when not known."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            stat = fh.read()
        fields = stat[stat.rindex(b")") + 2:].split()  # after "pid (comm) ": state ppid ... utime stime
        return int(fields[11]) + int(fields[12])
    except (OSError, ValueError, IndexError):
        return None


class EstimatorProgress:
    """Whether the estimator is still working through the stream after the emulator has finished.

    Progress is any of: a new output line, more CPU time used, fewer bytes waiting in its UDP socket.
    `caught_up` is True when its socket holds nothing unread (unknown off Linux: then taken as True,
    and its output lines alone tell progress). `received` is the last count of the emulator's samples its
    status lines gave (``received=N``): a count that stays put over a status line tells that what still
    arrives is not the emulator's stream (another sender's datagrams, which keep its socket busy).
    """

    def __init__(self, child: "Child", port: int, host: str = "127.0.0.1"):
        self.child, self.port, self.host = child, port, host
        self.received: int | None = None
        self.queued: int | None = None
        self.drops: int | None = None
        self._last = None
        self.last_progress = time.monotonic()
        self.last_busy = self.last_progress  # the last time its socket held data, or it printed a line
        self.count_changed = self.last_progress  # the last time `received` changed
        self.count_line = None  # the time of the last status line with a count

    def on_line(self, line: str) -> None:
        m = _RECEIVED_RE.search(line)
        if m:
            now = time.monotonic()
            n = int(m.group(1))
            if n != self.received:
                self.received, self.count_changed = n, now
            self.count_line = now

    def stream_read(self, quiet_s: float) -> bool:
        """True when the estimator has read the emulator's whole stream, as far as can be seen: its socket
        is empty and it has been quiet (no line, nothing queued) for `quiet_s`, or its status lines have
        reported the same count of the emulator's samples for `quiet_s`."""
        now = time.monotonic()
        if self.caught_up and now - self.last_busy > quiet_s:
            return True
        return (self.count_line is not None and self.count_line > self.count_changed
                and now - self.count_changed > quiet_s)

    def poll(self) -> None:
        now = time.monotonic()
        q = udp_queue(self.port, self.host)
        self.queued, self.drops = (None, None) if q is None else q
        state = (self.child.last_line, cpu_ticks(self.child.proc.pid), self.queued)
        if self._last is None or state[0] != self._last[0] or state[1] != self._last[1] or (
                state[2] is not None and self._last[2] is not None and state[2] < self._last[2]):
            self.last_progress = now
        if self.queued or self.child.last_line > self.last_busy:
            self.last_busy = max(now if self.queued else 0.0, self.child.last_line)
        self._last = state

    @property
    def caught_up(self) -> bool:
        return not self.queued

    def describe(self) -> str:
        parts = []
        if self.queued is not None:
            parts.append(f"{self.queued} bytes still unread on UDP {self.host}:{self.port}")
        if self.drops:
            parts.append(f"{self.drops} datagrams dropped by the kernel (socket buffer full)")
        if self.received is not None:
            parts.append(f"its last status: received={self.received}")
        return "; ".join(parts)


def wait_estimator_drain(progress: EstimatorProgress, *, quiet_s: float, stall_s: float = DRAIN_STALL_S,
                         max_s: float = DRAIN_MAX_S, interrupted=(), poll_s: float = 0.05) -> str | None:
    """After the emulator has finished: wait while the estimator reads the rest of the stream (see
    `EstimatorProgress`), until it exits (by its idle timeout), or has read everything
    (`EstimatorProgress.stream_read`), or has made no progress for `stall_s`, or `max_s` have passed, or
    `interrupted` is non-empty.
    Returns None, or the one-line reason why it is stopped before it has read the whole stream."""
    child = progress.child
    t0 = progress.last_progress = progress.last_busy = progress.count_changed = time.monotonic()
    while child.poll() is None and not interrupted:
        progress.poll()
        now = time.monotonic()
        if progress.stream_read(quiet_s):
            return None
        if now - progress.last_progress > stall_s:
            return (f"the estimator made no progress for {stall_s:g} s after the emulator finished "
                    f"({progress.describe() or 'no progress information'}); stopping it")
        if now - t0 > max_s:
            return (f"the estimator was still reading the stream {max_s:g} s after the emulator finished "
                    f"({progress.describe() or 'no progress information'}); stopping it")
        time.sleep(poll_s)
    return None


# ---------------------------------------------------------------------------- progress
_NUM = r"[-+]?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?"
_T_RE = re.compile(rf"\b(?:t|sim_t|t_s|sim_time)\s*[=:]\s*({_NUM})")
_PHASE_RE = re.compile(r"\bphase\s*[=:]\s*([A-Za-z_]+)")
_ERR_RE = re.compile(rf"\b(?:err|pos_err|pos_err_m|err_m|error_m|position_error_m)\s*[=:]\s*({_NUM})")


class ErrorTail:
    """The estimator's current 3D position error, read from the growing end of its estimates CSV.

    Used when the estimator's status lines carry no ``err=``: the CSV (one row per truth sample, columns
    ``t_s`` and ``err_pos_{n,e,d}_m``) is read incrementally from where the last read stopped.
    """

    COLS = ("err_pos_n_m", "err_pos_e_m", "err_pos_d_m")

    def __init__(self, path: Path):
        self.path = path
        self.offset = 0
        self.index: list[int] | None = None
        self.t_s: float | None = None
        self.err_m: float | None = None

    def poll(self) -> None:
        try:
            with open(self.path, "rb") as fh:
                fh.seek(self.offset)
                chunk = fh.read()
        except OSError:
            return
        end = chunk.rfind(b"\n")
        if end < 0:
            return
        self.offset += end + 1
        lines = chunk[:end].decode("utf-8", "replace").splitlines()
        if self.index is None and lines:
            header = lines.pop(0).split(",")
            try:
                self.index = [header.index("t_s")] + [header.index(c) for c in self.COLS]
            except ValueError:
                self.index = []
        if not self.index or not lines:
            return
        cells = lines[-1].split(",")
        try:
            t, n, e, d = (float(cells[i]) for i in self.index)
        except (ValueError, IndexError):
            return
        if all(v == v for v in (n, e, d)):  # not NaN
            self.t_s = t
            self.err_m = (n * n + e * e + d * d) ** 0.5


class Progress:
    """The run's progress from the children's status lines.

    The emulator prints ``emulate: t=12.345 phase=POWERED ...`` and the estimator ``estimate: t=12.3 s
    ... [err=1.23]`` (key=value tokens; any of t=, phase=, err= makes a line a status line). The current
    position error comes from ``err=`` when the estimator prints it, else from its estimates CSV.
    On a terminal: one status line redrawn in place. Otherwise (a pipe, a log): the children's other
    lines are passed through with a prefix, and the status at most every `every_s` seconds.
    """

    def __init__(self, enabled: bool, every_s: float = 5.0, error_tail: ErrorTail | None = None):
        self.enabled = enabled
        self.tty = sys.stderr.isatty()
        self.every_s = every_s
        self.t_s: dict[str, float] = {}
        self.phase: str | None = None
        self.err_m: float | None = None
        self.error_tail = error_tail
        self._last_draw = 0.0
        self._last_tail = 0.0
        self._lock = threading.Lock()

    def feed(self, name: str, line: str) -> None:
        with self._lock:
            status = False
            m = _T_RE.search(line)
            if m:
                self.t_s[name] = float(m.group(1))
                status = True
            m = _PHASE_RE.search(line)
            if m:
                self.phase = m.group(1)
                status = True
            m = _ERR_RE.search(line)
            if m and name == "estimate":
                self.err_m = float(m.group(1))
                self.error_tail = None  # the estimator says it itself
                status = True
            if self.enabled and not status:
                if self.tty:
                    sys.stderr.write("\r\033[K")
                    self._last_draw = 0.0  # redraw the status line below the passed-through one
                print(f"[{name}] {line}", file=sys.stderr, flush=True)
        self.draw()

    def text(self) -> str:
        t = self.t_s.get("emulate", self.t_s.get("estimate"))
        parts = [f"sim t = {t:7.2f} s" if t is not None else "sim t = -"]
        parts.append(f"phase {self.phase}" if self.phase else "phase -")
        parts.append(f"position error {self.err_m:.2f} m" if self.err_m is not None else "position error -")
        return "   ".join(parts)

    def draw(self, force: bool = False) -> None:
        if not self.enabled:
            return
        with self._lock:
            now = time.monotonic()
            if self.error_tail is not None and now - self._last_tail > 1.0:
                self._last_tail = now
                self.error_tail.poll()
                if self.error_tail.err_m is not None:
                    self.err_m = self.error_tail.err_m
            if not force and now - self._last_draw < (0.2 if self.tty else self.every_s):
                return
            if not self.t_s and self.phase is None and self.err_m is None:
                return
            self._last_draw = now
            if self.tty:
                sys.stderr.write("\r\033[K" + self.text())
            else:
                sys.stderr.write("rockethil run: " + self.text() + "\n")
            sys.stderr.flush()

    def end(self) -> None:
        if self.enabled and self.tty:
            self.draw(force=True)
            sys.stderr.write("\n")
            sys.stderr.flush()


# ---------------------------------------------------------------------------- the job
def _fmt_summary(summary: dict) -> str:
    keys = [
        ("position_rms_m", "position RMS", "m"),
        ("position_max_m", "position max", "m"),
        ("velocity_rms_mps", "velocity RMS", "m/s"),
        ("tilt_rms_deg", "tilt RMS", "deg"),
        ("heading_rms_deg", "heading RMS", "deg"),
        ("nees_mean", "mean NEES", ""),
    ]
    lines = []
    for k, label, unit in keys:
        v = summary.get(k)
        if isinstance(v, (int, float)):
            lines.append(f"  {label:<14} {v:10.3f} {unit}")
    return "\n".join(lines)


def _fmt_survey(site) -> str:
    """One line: the survey error the estimator was given, and its 1-sigma."""
    e, sg = site.pad_error_ned_m, site.pad_sigma_ned_m
    text = (f"survey error   pad N {e[0]:+.3f} E {e[1]:+.3f} D {e[2]:+.3f} m "
            f"(1-sigma {sg[0]:g}/{sg[1]:g}/{sg[2]:g} m)")
    if site.launcher is not None:
        le, ls = site.launcher_error_deg, site.launcher_sigma_deg
        text += (f", launcher el {le[0]:+.3f} az {le[1]:+.3f} roll {le[2]:+.3f} deg "
                 f"(1-sigma {ls[0]:g}/{ls[1]:g}/{ls[2]:g} deg)")
    return text


def build_commands(args, out: Path, port: int, emu_opts: set[str], est_opts: set[str],
                   pad: tuple[float, float, float] | None,
                   launcher: tuple[float, float, float] | None = None,
                   sender: tuple[int, int] | None = None, *,
                   pad_sigma: tuple[float, float, float] | None = None,
                   launcher_sigma: tuple[float, float, float] | None = None,
                   rail_length: float | None = None) -> tuple[list[str], list[str]]:
    """argv of the estimator and of the emulator for this run (`pad`, `launcher`: the surveyed site,
    with the survey's 1-sigmas). sender: the emulator's (system id, component id), which the estimator is
    pinned to (no other sender's data is taken)."""
    py = [sys.executable, "-m", "rockethil.cli"]
    est = py + ["estimate", "--listen", f"udp:127.0.0.1:{port}", "--rrd", str(out / "flight.rrd"),
                "--summary", str(out / "summary.json")]
    if "--estimates" in est_opts:
        est += ["--estimates", str(out / "estimates.csv")]
    est += site_args(pad, launcher, est_opts, pad_sigma=pad_sigma, launcher_sigma=launcher_sigma,
                     rail_length=rail_length)
    if sender is not None and "--sysid" in est_opts:
        est += ["--sysid", str(sender[0]), "--compid", str(sender[1])]
    est += spec_args(args, est_opts)
    emu = py + ["emulate", "--target", f"udp:127.0.0.1:{port}", "--tlog", str(out / "flight.tlog")]
    emu += flight_args(args, emu_opts)
    if args.lockstep:
        if "--lockstep" not in emu_opts:
            raise UserError("--lockstep: this build's `rockethil emulate` has no UDP lockstep (--lockstep)")
        reply = next((o for o in ("--lockstep-reply", "--lockstep") if o in est_opts), None)
        if reply is None:
            raise UserError("--lockstep: this build's `rockethil estimate` cannot reply in lockstep (--lockstep-reply)")
        emu += ["--lockstep"]
        if "--lockstep-timeout" in emu_opts:  # the estimator may pause (numba compilation at alignment)
            emu += ["--lockstep-timeout", repr(LOCKSTEP_TIMEOUT_S)]
        est += [reply]
    if "--idle-timeout" in est_opts:
        est += ["--idle-timeout", repr(IDLE_TIMEOUT_S)]
    if "--truth-csv" in emu_opts:
        emu += ["--truth-csv", str(out / "truth.csv")]
    if "--summary-json" in emu_opts:
        emu += ["--summary-json", str(out / "emulate.json")]
    return est, emu


#: a run whose estimator took less than this share of the emulator's IMU samples failed
MIN_TAKEN_SHARE = 0.5


def stream_verdict(summary: dict, emu_summary: dict | None) -> str | None:
    """Why the estimator's run is no result though both processes exited well (None: it is one): it took
    (almost) none of the emulator's IMU samples, or it never aligned."""
    link = summary.get("link") or {}
    received = int(link.get("sensor_received") or 0)
    taken = received - sum(int(link.get(k) or 0) for k in ("sensor_duplicates", "sensor_late", "sensor_held",
                                                          "sensor_implausible_time"))
    sent = int(((emu_summary or {}).get("sent") or {}).get("HIL_SENSOR") or 0)  # frames, every IMU instance
    got = int((link.get("by_type") or {}).get("HIL_SENSOR") or 0)
    if taken <= 0:
        return (f"the estimator took no IMU sample of the stream (HIL_SENSOR sent {sent or '?'}; foreign sender "
                f"{link.get('foreign_sender', 0)}, unproven sender {link.get('unproven_sender', 0)}, rejected by "
                f"signing {sum(int(link.get(k) or 0) for k in ('unsigned_rejected', 'bad_signature', 'replayed'))})")
    if sent and got < MIN_TAKEN_SHARE * sent:
        return f"the estimator took only {got} of the {sent} HIL_SENSOR frames sent ({100.0 * got / sent:.1f} %)"
    if summary.get("alignment") is None:
        return f"the estimator never aligned ({taken} IMU samples taken)"
    return None


def main(args) -> int:
    if args.speed is not None and not args.speed > 0:
        raise UserError(f"--speed {args.speed:g}: expected a number > 0")
    if args.duration is not None and not args.duration > 0:
        raise UserError(f"--duration {args.duration:g}: expected a number > 0")
    if args.seed is not None and args.seed < 0:
        raise UserError(f"--seed {args.seed}: expected an integer >= 0")
    if args.config is not None and not Path(args.config).is_file():
        raise UserError(f"--config {args.config}: no such file")
    if getattr(args, "px4", None):
        from rockethil.px4run import main as px4_main

        return px4_main(args)
    sender = sender_ids_of(args.config)
    emu_opts = cli_options(EMULATE_MODULE)
    est_opts = cli_options(ESTIMATE_MODULE)
    seed = args.seed if args.seed is not None else int(cli_default(EMULATE_MODULE, "seed") or 0)
    site = _site_of(args.config, seed)  # the survey error is drawn from the run's (the sensors') seed

    out = Path(args.out) if args.out else default_out_dir()
    prepare_out_dir(out, getattr(args, "force", False))
    if args.port is not None:
        if not 1 <= args.port <= 65535:
            raise UserError(f"--port {args.port}: expected 1..65535")
        if udp_port_taken(args.port):
            raise UserError(f"--port {args.port}: UDP port 127.0.0.1:{args.port} is in use")
        port = args.port
    else:
        port = free_udp_port()
    est_argv, emu_argv = build_commands(args, out, port, emu_opts, est_opts, site.pad, site.launcher, sender,
                                        pad_sigma=site.pad_sigma_ned_m, launcher_sigma=site.launcher_sigma_deg,
                                        rail_length=_rail_length_of(args.config))
    try:
        (out / "survey.json").write_text(json.dumps(site.as_dict(), indent=2) + "\n")
        (out / "commands.txt").write_text(" ".join(est_argv) + "\n" + " ".join(emu_argv) + "\n")
    except OSError as exc:
        raise UserError(f"--out {out}: cannot write ({exc.strerror})") from None

    tail = ErrorTail(out / "estimates.csv") if "--estimates" in est_opts else None
    progress = Progress(enabled=not args.quiet, error_tail=tail)
    interrupted: list[int] = []

    def on_signal(signum, _frame):
        interrupted.append(signum)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    estimator = emulator = None
    drain_failed = None
    try:
        print(f"rockethil run: output {out}/  (UDP 127.0.0.1:{port}, "
              f"{'lockstep' if args.lockstep else f'speed x{args.speed:g}' if args.speed else 'real time'})",
              file=sys.stderr)
        listening = threading.Event()

        def on_estimator_line(name: str, line: str) -> None:
            if line.startswith("estimate: listening on"):
                listening.set()
            if est_progress is not None:
                est_progress.on_line(line)
            progress.feed(name, line)

        est_progress = None
        estimator = Child("estimate", est_argv, out / "estimate.log", on_estimator_line)
        est_progress = EstimatorProgress(estimator, port)
        # wait until the estimator listens (or dies): it binds the port once its compiled kernels are
        # loaded, which on the first run after an install means compiled (about a minute), and then says
        # so. The line, not the port, is the signal: its check that the port is free holds the port for
        # an instant before the warm-up.
        t_wait = time.monotonic()
        told = False
        while not listening.is_set():
            if estimator.poll() is not None or interrupted:
                break
            waited = time.monotonic() - t_wait
            if waited > ESTIMATOR_READY_S:
                raise UserError(f"estimator did not open UDP 127.0.0.1:{port} within {ESTIMATOR_READY_S:g} s")
            if waited > 5.0 and not told and not args.quiet:
                told = True
                print("rockethil run: waiting for the estimator to compile its kernels (first run after an "
                      "install only)", file=sys.stderr)
            time.sleep(0.05)
        if estimator.poll() is None and not interrupted:
            emulator = Child("emulate", emu_argv, out / "emulate.log", progress.feed)

        # supervise
        while True:
            if interrupted:
                break
            if emulator is None or emulator.poll() is not None:
                break
            if estimator.poll() is not None:
                break
            time.sleep(0.05)
            progress.draw()

        if interrupted:
            sig = interrupted[0]
            progress.end()
            print(f"rockethil run: {signal.Signals(sig).name}: stopping the emulator and the estimator", file=sys.stderr)
            emu_rc = emulator.stop(signal.SIGINT) if emulator else None
            est_rc = estimator.stop(signal.SIGINT)
        else:
            emu_rc = emulator.proc.wait() if emulator and emulator.poll() is not None else None
            if emulator is not None and emu_rc is None:  # the estimator died first
                emu_rc = emulator.stop(signal.SIGINT)
            # the emulator has finished: let the estimator read the rest of the stream (as long as it
            # makes progress), then tell it to finish
            quiet_s = DRAIN_QUIET_S + (IDLE_TIMEOUT_S if "--idle-timeout" in est_opts else 0)
            drain_failed = wait_estimator_drain(est_progress, quiet_s=quiet_s, interrupted=interrupted)
            if drain_failed:
                progress.end()
                print(f"rockethil run: {drain_failed}", file=sys.stderr)
            est_rc = estimator.stop(signal.SIGINT)
            if emulator is not None:
                emulator.close()
        progress.end()
    finally:
        for child in (emulator, estimator):
            if child is not None and child.poll() is None:
                child.stop(signal.SIGTERM, grace_s=3.0)
        for s, h in old.items():
            signal.signal(s, h)

    summary_path = out / "summary.json"
    summary = None
    if summary_path.is_file():
        try:
            summary = json.loads(summary_path.read_text())
        except (OSError, ValueError):
            summary = None
    if isinstance(summary, dict):  # the run's summary records the survey error the estimator was given
        summary["survey"] = site.as_dict()
        try:
            summary_path.write_text(json.dumps(summary, indent=2, default=float) + "\n")
        except OSError:
            pass

    def ok(child: Child | None, rc: int | None) -> bool:
        if child is None or rc is None:
            return False
        if rc == 0:
            return True
        # stopped at our request: SIGINT handled (130) or died of it
        return child.signalled and rc in (128 + signal.SIGINT, -signal.SIGINT, 128 + signal.SIGTERM, -signal.SIGTERM)

    emu_ok = ok(emulator, emu_rc)
    est_ok = ok(estimator, est_rc) and summary is not None
    verdict = None
    if emu_ok and est_ok and not interrupted:
        emu_summary = None
        try:
            emu_summary = json.loads((out / "emulate.json").read_text())
        except (OSError, ValueError):
            pass
        verdict = stream_verdict(summary, emu_summary)
    for child, good, rc in ((emulator, emu_ok, emu_rc), (estimator, est_ok, est_rc)):
        if child is not None and not good:
            print(f"rockethil run: {child.name} failed (exit status {rc}); last lines of {out / (child.name + '.log')}:",
                  file=sys.stderr)
            for line in list(child.tail)[-8:]:
                print(f"  | {line}", file=sys.stderr)
    if emulator is None and not interrupted:
        print("rockethil run: the estimator exited before the emulator could start", file=sys.stderr)

    files = [p for p in ("flight.rrd", "flight.tlog", "summary.json", "estimates.csv", "truth.csv") if (out / p).exists()]
    print(f"output: {out}/  ({', '.join(files) or 'no files'})")
    if summary is not None:
        print("summary:")
        print(_fmt_summary(summary) or json.dumps(summary, indent=2))
        print("  " + _fmt_survey(site))
    if verdict is None and drain_failed:
        verdict = "the estimator was stopped before it had read the whole stream (see above)"
    if verdict is not None:
        print(f"rockethil run: failed: {verdict}", file=sys.stderr)
    if interrupted:
        return 128 + interrupted[0]
    return 0 if (emu_ok and est_ok and verdict is None) else 1
