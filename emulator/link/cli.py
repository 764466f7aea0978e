"""`rockethil emulate`: stream the flight as MAVLink 2 HIL over UDP, or to PX4 SITL in lockstep.

Standard library only at module level (heavy imports inside `main`).
"""

from __future__ import annotations

import argparse
import json
import sys

from rockethil.errors import UserError

PEERS = ("rockethil", "px4")  # emulator.link.emulator.PEERS (not imported: the CLI starts fast)


def _speed(text: str) -> float | None:
    if text.lower() in ("max", "inf", "fast", "0"):
        return None
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a number > 0 or 'max'") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a number > 0 or 'max'")
    return v


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE", default=None, help="configuration (default: the built-in thesis rocket)")
    parser.add_argument("--target", metavar="udp:HOST:PORT|serial:DEV:BAUD", default=None,
                        help="where the stream goes (default: [link] target, udp:127.0.0.1:14560); "
                             "serial:DEVICE:BAUD = a flight controller in HITL (USB or UART, 8N1)")
    parser.add_argument("--listen", metavar="HOST:PORT", default=None,
                        help="local address of the UDP socket the stream leaves from and commands come back to "
                             "(default: [link] listen, port 0 = any free port, on the --bind host)")
    parser.add_argument("--bind", metavar="HOST", default=None,
                        help="host the sockets listen on (--px4's TCP port, the UDP socket). Default [link] bind: "
                             "127.0.0.1, or for a UDP target on another machine the interface that reaches it; "
                             "0.0.0.0 = every interface")
    parser.add_argument("--peer", choices=PEERS, default=None,
                        help="what the other end reads: px4 = only what PX4 takes (no SIM_STATE, GPS_INPUT, "
                             "SYSTEM_TIME; HIL_GPS time_usec in UTC); rockethil = our estimator (truth, GPS_INPUT). "
                             "Default: px4 with --px4 or a serial target, else rockethil")
    parser.add_argument("--bandwidth", action="store_true",
                        help="print the bytes/s each message and the whole stream need (for the given --peer, "
                             "--px4, config) against common serial baud rates, and exit")
    parser.add_argument("--px4", action="store_true",
                        help="PX4 SITL: be the TCP server PX4 connects to (port 4560), lockstep, PX4 sensor profile")
    parser.add_argument("--px4-port", metavar="N", type=int, default=None, help="TCP port for --px4 (default 4560; 0 = any free port, printed)")
    parser.add_argument("--lockstep", action="store_true",
                        help="UDP lockstep: after the peer's first HIL_ACTUATOR_CONTROLS, one HIL_SENSOR step per reply")
    parser.add_argument("--speed", metavar="N", type=_speed, default=1.0,
                        help="N times real time (default 1); 'max' = as fast as possible")
    parser.add_argument("--seed", metavar="N", type=int, default=0, help="sensor noise seed (default 0)")
    parser.add_argument("--duration", metavar="S", type=float, default=None, help="stop after S seconds of flight")
    parser.add_argument("--tlog", metavar="FILE", default=None, help="record every packet sent and received (.tlog)")
    parser.add_argument("--signing-key", metavar="FILE", default=None,
                        help="MAVLink 2 signing key file: 32 raw bytes, or a passphrase (SHA-256, as MAVProxy)")
    parser.add_argument("--command-sysid", metavar="N", type=int, default=None,
                        help="accept commands only from this MAVLink system id (0 = any; default [link] command_system_id = 1)")
    parser.add_argument("--lockstep-timeout", metavar="S", type=float, default=None,
                        help="stop when the autopilot is silent this long in lockstep, or takes no bytes this "
                             "long on TCP or serial (a peer that does not read); default 5")
    parser.add_argument("--connect-timeout", metavar="S", type=float, default=None,
                        help="--px4: how long to wait for PX4 to connect (default 120)")
    parser.add_argument("--truth-csv", metavar="FILE", default=None, help="write the truth trajectory (rockethil simulate CSV)")
    parser.add_argument("--summary-json", metavar="FILE", default=None, help="write the end-of-run summary as JSON")
    parser.add_argument("--rt-priority", metavar="N", type=int, default=None,
                        help="pace under SCHED_FIFO priority N (1..99, needs CAP_SYS_NICE): sub-ms timing on a loaded machine")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")


def _positive(name: str, value, allow_zero=False):
    if value is not None and not (value >= 0 if allow_zero else value > 0):
        raise UserError(f"{name} {value:g}: expected a number {'>= 0' if allow_zero else '> 0'}")


def main(args) -> int:
    import dataclasses

    from emulator.link.config import load_link_config
    from rockethil.config import check_config, load_config

    _positive("--duration", args.duration)
    _positive("--lockstep-timeout", args.lockstep_timeout)
    _positive("--connect-timeout", args.connect_timeout)
    if args.seed < 0:
        raise UserError(f"--seed {args.seed}: expected an integer >= 0")
    if args.command_sysid is not None and not 0 <= args.command_sysid <= 255:
        raise UserError(f"--command-sysid {args.command_sysid}: expected 0..255")
    if args.px4 and args.target:
        raise UserError("--px4 and --target: PX4 SITL connects to us over TCP; give one of them")
    serial_target = bool(args.target) and args.target.startswith("serial:")
    if serial_target and args.lockstep:
        raise UserError("--lockstep with a serial target: PX4 HITL runs on its own clock (no lockstep); "
                        "drop --lockstep")

    raw = load_config(args.config)
    check_config(raw)  # every table, not only this command's
    cfg = load_link_config(raw)
    changes = {}
    if args.command_sysid is not None:
        changes["command_system_id"] = args.command_sysid
    if args.lockstep_timeout is not None:
        changes["lockstep_timeout_s"] = args.lockstep_timeout
    if args.connect_timeout is not None:
        changes["connect_timeout_s"] = args.connect_timeout
    if args.bind is not None:
        changes["bind"] = args.bind
    if args.px4_port is not None:
        if not 0 <= args.px4_port <= 65535:
            raise UserError(f"--px4-port {args.px4_port}: expected 0..65535 (0 = any free port)")
        changes["px4_port"] = args.px4_port
    cfg = dataclasses.replace(cfg, **changes)

    key = None
    if args.signing_key:
        from emulator.link.signing import load_key

        key = load_key(args.signing_key)

    from emulator.link.emulator import Emulator, format_summary
    from emulator.link.transport import (SerialTransport, TcpServerTransport, UdpTransport, default_bind,
                                         parse_hostport, parse_serial)

    quiet = args.quiet

    def progress(line: str) -> None:
        if not quiet:
            print(line, file=sys.stderr, flush=True)

    target_text = args.target or cfg.target
    serial_target = not args.px4 and target_text.startswith("serial:")
    peer = args.peer or ("px4" if args.px4 or serial_target else "rockethil")
    if serial_target and cfg.state_quaternion_rate_hz > 0:
        raise UserError(f"[link] state_quaternion_rate_hz = {cfg.state_quaternion_rate_hz:g}: HIL_STATE_QUATERNION "
                        f"never goes to real hardware (serial target); set it to 0")
    if args.bandwidth:
        from emulator.link.bandwidth import format_table, measure

        table = measure(raw, link_config=cfg, peer=peer, px4=args.px4, seed=args.seed, signing_key=key)
        print(format_table(table, baud=parse_serial(target_text, "--target")[1] if serial_target else None))
        return 0
    if serial_target:
        device, baud = parse_serial(target_text, "--target")
        from emulator.link.bandwidth import check_baud, measure

        transport = SerialTransport(device, baud, send_timeout_s=cfg.lockstep_timeout_s)
        try:
            check_baud(measure(raw, link_config=cfg, peer=peer, px4=False, seed=args.seed, signing_key=key,
                               sim_s=2.0), baud, progress)
        except BaseException:
            transport.close()
            raise
        progress(f"emulate: streaming to {transport.name} (peer profile {peer})")
    elif args.px4:
        transport = TcpServerTransport((cfg.bind or default_bind(), cfg.px4_port),
                                       send_timeout_s=cfg.lockstep_timeout_s)
    else:
        target = parse_hostport(target_text, "--target")
        listen = parse_hostport(args.listen or cfg.listen or "0", "--listen", default_host=cfg.bind or "")
        if not listen[0]:
            listen = (None, listen[1])  # default_bind of the resolved target
        transport = UdpTransport(target, bind=listen, send_timeout_s=cfg.lockstep_timeout_s)
        if not quiet:
            progress(f"emulate: streaming to udp:{transport.target[0]}:{transport.target[1]} "
                     f"from {transport.local[0]}:{transport.local[1]}")

    truths = TruthCsv(args.truth_csv) if args.truth_csv else None  # fails now, not after the flight
    if args.rt_priority is not None:
        from emulator.link.pacing import set_realtime_priority

        set_realtime_priority(args.rt_priority)
    with transport:
        emu = Emulator(
            raw,
            seed=args.seed,
            transport=transport,
            speed=args.speed,
            lockstep=args.lockstep or args.px4,
            tlog_path=args.tlog,
            signing_key=key,
            duration_s=args.duration,
            px4=args.px4,
            progress=progress,
            truth_sink=truths.add if truths is not None else None,
            link_config=cfg,
            peer=peer,
            hardware=serial_target,
        )
        if truths is not None:
            truths.start(emu)
            truths.add(emu.truth)  # t = 0, as `rockethil simulate` writes it
        if args.px4:
            transport.accept(cfg.connect_timeout_s, progress)
        # SIGINT and SIGTERM ask the loop to stop after the current step (summary printed, .tlog closed
        # on a whole record); a second signal interrupts at once
        import signal

        def _on_signal(signum, frame):
            if emu.stop_requested:
                raise KeyboardInterrupt
            emu.stop_requested = True

        old = {sig: signal.signal(sig, _on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
        lines = _background_stderr() if not quiet else None  # the progress lines: off the tick thread
        if lines is not None:
            emu.progress = lambda line: lines.write((line + "\n").encode())
        try:
            summary = emu.run()
        finally:
            if lines is not None:
                lines.close()  # everything written before the summary below
            for sig, h in old.items():
                signal.signal(sig, h)
    truth_error = None
    if truths is not None:
        try:
            truths.close()
        except UserError as exc:  # reported after the summary is out
            truth_error = exc
    if not quiet:
        print(format_summary(summary), file=sys.stderr, flush=True)
    if args.summary_json:
        try:
            with open(args.summary_json, "w") as fh:
                json.dump(summary, fh, indent=2, default=str)
        except OSError as exc:
            raise UserError(f"--summary-json {args.summary_json!r}: cannot write ({exc.strerror})") from None
    if truth_error is not None:
        raise truth_error
    if summary.get("error"):
        raise UserError(summary["error"])
    if summary.get("interrupted"):
        print("rockethil emulate: interrupted", file=sys.stderr)
        return 130
    return 0


def _background_stderr():
    """A `BackgroundWriter` on (a duplicate of) stderr's file descriptor, None when stderr has none: a pipe
    that `rockethil run` reads late (or a terminal that scrolls slowly) never holds up a tick."""
    import os

    from emulator.link.filewriter import BackgroundWriter

    try:
        sys.stderr.flush()
        fd = os.dup(sys.stderr.fileno())
    except (AttributeError, OSError, ValueError):  # io.UnsupportedOperation is both
        return None
    return BackgroundWriter(fd, "progress")


class TruthCsv:
    """The flown truth as `rockethil simulate`'s CSV, at the simulator's output rate (plus the last tick),
    written while the flight runs. The rows are formatted in batches of FLUSH_ROWS (or after FLUSH_S of
    wall time, whichever comes first), a tenth of a millisecond each right after a tick's send, and the
    text goes to the file from a writer process (`filewriter.BackgroundWriter`): a tick never waits on the
    disk, and a kill -9 leaves a file readable up to a fraction of a second before it (whole rows only).
    A write error (a full disk) stops the writing and is reported, one line, when the run ends."""

    FLUSH_S = 0.5
    FLUSH_ROWS = 10

    def __init__(self, path: str):
        import os
        import time

        from emulator.link.filewriter import BackgroundWriter

        self.path = path
        self._time = time.monotonic
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        except OSError as exc:
            raise UserError(f"--truth-csv {path!r}: cannot write ({exc.strerror})") from None
        self.out = BackgroundWriter(fd, "truth-csv")
        self.rows: list = []
        self.k = 0
        self.every = 1
        self.last = None
        self.last_written = None
        self.t_flush = self._time()

    @property
    def error(self) -> OSError | None:
        return self.out.error

    def start(self, emu) -> None:
        """The decimation of the emulator's simulator; the header row."""
        from sim.io import CSV_COLUMNS
        from sim.simulation import decimation

        self.every = decimation(emu.sim.cfg, emu.sim.cfg.simulation.output_rate_hz)
        self.out.write((",".join(CSV_COLUMNS) + "\n").encode())

    def add(self, truth) -> None:
        """One tick's Truth (every tick, in order)."""
        if self.k % self.every == 0:
            self.rows.append(truth)
        self.k += 1
        self.last = truth
        if self.rows and (len(self.rows) >= self.FLUSH_ROWS or self._time() - self.t_flush >= self.FLUSH_S):
            self.flush()

    def flush(self) -> None:
        self.t_flush = self._time()
        if not self.rows or self.error is not None:
            self.rows = []
            return
        import io

        import numpy as np

        from sim.io import csv_table
        from sim.truth import Trajectory

        table = csv_table(Trajectory.from_truths(self.rows))
        fmt = ["%.6f", "%d", "%.10f", "%.10f"] + ["%.9g"] * (table.shape[1] - 4)
        buf = io.StringIO()
        np.savetxt(buf, table, delimiter=",", fmt=fmt)
        self.last_written = self.rows[-1]
        self.rows = []
        self.out.write(buf.getvalue().encode())

    def close(self) -> None:
        """The rows still in memory and the last tick; a write error of the run as a UserError."""
        if self.last is not None and self.last is not self.last_written and (not self.rows or self.rows[-1] is not self.last):
            self.rows.append(self.last)
        self.flush()
        self.out.close()
        if self.error is not None:
            why = "no space left on the device" if self.error.errno == 28 else (self.error.strerror or str(self.error))
            raise UserError(f"--truth-csv {self.path!r}: cannot write ({why}); the file holds the rows before that")
