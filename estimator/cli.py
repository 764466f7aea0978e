"""`rockethil estimate`: the estimator process (UDP listener or .tlog replay; Rerun, CSV, JSON summary).

Only the standard library at module level (the CLI starts fast; `sim` is never imported).
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time

DEFAULT_LISTEN = "udp:127.0.0.1:14560"  # loopback unless told otherwise (--listen udp:0.0.0.0:PORT)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--listen", default=None, metavar="udp:HOST:PORT|serial:DEV:BAUD",
                   help=f"UDP address to receive the HIL stream on (default {DEFAULT_LISTEN}), or a serial line")
    p.add_argument("--replay", metavar="FILE.tlog", help="replay a .tlog as fast as possible instead of listening")
    out = p.add_mutually_exclusive_group()
    out.add_argument("--rrd", metavar="FILE.rrd", help="Rerun recording file (default: estimate.rrd)")
    out.add_argument("--viewer", metavar="ADDR", help="stream to a live Rerun viewer (gRPC URL, e.g. "
                     "rerun+http://127.0.0.1:9876/proxy) instead of a file")
    p.add_argument("--no-rrd", action="store_true", help="no Rerun output at all")
    p.add_argument("--summary", metavar="FILE.json", help="write the summary as JSON")
    p.add_argument("--estimates", metavar="FILE.csv", help="per truth sample: estimate, truth, error, 3 sigma")
    p.add_argument("--signing-key", metavar="FILE", help="accept only packets signed with this key "
                   "(32 raw bytes, or a passphrase hashed with SHA-256)")
    p.add_argument("--sysid", type=int, metavar="N", help="take data only from MAVLink system N (0 = any "
                   "system; `rockethil run` pins the configuration's [link] ids). Default: trust the first sender "
                   "whose stream proves itself (16 HIL_SENSOR samples on a consistent time grid, from 16 datagrams; "
                   "held meanwhile, nothing lost) and ignore any other sender, counted as foreign_sender")
    p.add_argument("--compid", type=int, metavar="N", help="take data only from MAVLink component N (0 = any "
                   "component, the default with --sysid)")
    p.add_argument("--pad", metavar="LAT,LON,ALT", help="surveyed launch-pad position (deg, deg, m ellipsoidal): "
                   "makes the GPS error observable on the rail")
    p.add_argument("--launcher", metavar="EL,AZ,ROLL", help="surveyed launcher attitude (deg): rail elevation, "
                   "azimuth from true north, and the vehicle's roll on the rail, as [launch] gives them. The "
                   "rail alignment then starts from it (0.1 deg pointing, 0.5 deg roll) instead of levelling "
                   "the accelerometer, which makes the accelerometer and magnetometer biases observable on the rail")
    p.add_argument("--pad-sigma", metavar="N,E,D", help="1 sigma of the surveyed pad position, north, east, "
                   "down (m); the survey is the filter's position prior at the rail alignment (default 0.05 m)")
    p.add_argument("--launcher-sigma", metavar="EL,AZ,ROLL", help="1 sigma of the surveyed launcher's elevation, "
                   "azimuth and roll (deg) (default: 0.1 deg pointing, 0.5 deg roll)")
    p.add_argument("--rail-length", type=float, metavar="M", help="the launch rail's length (m, the distance "
                   "the vehicle travels on it): after lift-off the rail guides the vehicle (no body-lateral "
                   "velocity) until it has travelled 0.9 of it, which measures the accelerometer's cross-axis "
                   "terms under thrust (default: no guidance)")
    p.add_argument("--config", metavar="FILE.toml", help="the run's configuration: the filter's sensor model "
                   "(noise, bias stability, ranges, rates, GNSS accuracy and correlation, mounting positions) "
                   "from its [sensors] datasheet presets and overrides (default: the built-in default suite)")
    p.add_argument("--declination", type=float, metavar="DEG", help="magnetic declination for the initial heading "
                   "(default: WMM at the pad on the stream's date when pygeomag is available, else 0)")
    p.add_argument("--gps-outage", metavar="START,END", help="ignore GPS fixes from START to END seconds after "
                   "lift-off (to evaluate dead reckoning and recovery)")
    p.add_argument("--lockstep-reply", action="store_true", help="answer each HIL_SENSOR with a disarmed "
                   "HIL_ACTUATOR_CONTROLS (flags=1) so an emulator in --lockstep runs as fast as the estimator")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds of stream (simulation) time")
    p.add_argument("--idle-timeout", type=float, default=None, metavar="S",
                   help="stop when no datagram arrived for S seconds after the first (default: never)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def _three_numbers(option: str, text: str, expected: str) -> tuple[float, float, float]:
    """'a,b,c' -> three floats, or a one-line UserError naming the option, the value and the form."""
    from rockethil.errors import UserError

    try:
        a, b, c = (float(v) for v in text.split(","))
    except ValueError:
        raise UserError(f"{option} {text!r}: expected {expected}") from None
    return a, b, c


def _parse_pad(text: str | None):
    from rockethil.errors import UserError

    if text is None:
        return None
    lat, lon, alt = _three_numbers("--pad", text, "LAT,LON,ALT (deg, deg, m)")
    if not (-90 <= lat <= 90 and -180 <= lon <= 360 and math.isfinite(alt)):
        raise UserError(f"--pad {text!r}: latitude/longitude out of range")
    return (lat, lon, alt)


def _parse_launcher(text: str | None):
    from rockethil.errors import UserError

    if text is None:
        return None
    el, az, roll = _three_numbers("--launcher", text, "EL,AZ,ROLL (deg)")
    if not (0 < el <= 90 and math.isfinite(az) and math.isfinite(roll)):
        raise UserError(f"--launcher {text!r}: elevation must be in (0, 90] deg, azimuth and roll finite")
    return (el, az, roll)


def _parse_sigmas(option: str, text: str | None, expected: str):
    from rockethil.errors import UserError

    if text is None:
        return None
    v = _three_numbers(option, text, expected)
    if not all(math.isfinite(x) and x > 0 for x in v):
        raise UserError(f"{option} {text!r}: expected {expected}, each a positive finite 1 sigma")
    return v


def _sensor_spec(path: str | None, quiet: bool):
    """(specification, source text) of --config, or (None, None) with a line on stderr."""
    if path is None:
        return None, None
    import os

    from rockethil.errors import UserError
    from estimator.spec import load_sensor_spec

    if not os.path.isfile(path):
        raise UserError(f"--config {path!r}: no such file")
    return load_sensor_spec(path), f"configuration {path}"


def _note_builtin_model(args) -> None:
    """The line on stderr saying that without --config the built-in sensor model is used (printed once every
    output is written, so that an error stays the only line; the summary says it too)."""
    if args.config is None and not args.quiet:
        print("estimate: no --config: the filter uses its built-in sensor model (the default suite: BMI088, "
              "RM3100, MS5611, u-blox M9 class)", file=sys.stderr, flush=True)


def _parse_udp(text: str) -> tuple[str, int]:
    from rockethil.errors import UserError

    t = text[4:] if text.startswith("udp:") else text
    host, _, port = t.rpartition(":")
    try:
        port_i = int(port)
    except ValueError:
        raise UserError(f"--listen {text!r}: expected udp:HOST:PORT") from None
    if not host or not 0 <= port_i <= 65535:
        raise UserError(f"--listen {text!r}: expected udp:HOST:PORT")
    return host, port_i


def _parse_sender(args) -> tuple[int, int] | None:
    """--sysid/--compid -> (system, component) with 0 = any, or None (lock onto the first sender)."""
    from rockethil.errors import UserError

    if args.sysid is None and args.compid is None:
        return None
    for opt, v, what in (("--sysid", args.sysid, "system"), ("--compid", args.compid, "component")):
        if v is not None and not 0 <= v <= 255:
            raise UserError(f"{opt} {v}: expected a MAVLink {what} id 0..255 (0 = any {what})")
    return (args.sysid or 0, args.compid or 0)


def _check_writable(option: str, path: str) -> None:
    """Fail now, not after the run, when an output file cannot be created (UserError naming the option)."""
    import os
    from pathlib import Path

    from rockethil.errors import UserError

    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    if p.is_dir():
        raise UserError(f"{option} {path!r}: cannot write (is a directory)")
    if not parent.is_dir():
        raise UserError(f"{option} {path!r}: cannot write (no such directory {str(parent)!r})")
    if not os.access(parent, os.W_OK | os.X_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise UserError(f"{option} {path!r}: cannot write (permission denied)")


def _check_number(option: str, value: float | None, lo: float | None = None, hi: float | None = None,
                  lo_open: bool = False) -> None:
    """A numeric option: finite and in [lo, hi] ((lo, hi] with lo_open), or a one-line UserError."""
    from rockethil.errors import UserError

    if value is None:
        return
    ok = math.isfinite(value) and (lo is None or (value > lo if lo_open else value >= lo)) and (hi is None or value <= hi)
    if not ok:
        rng = (f"{'>' if lo_open else '>='} {lo:g}" if hi is None else
               f"in {'(' if lo_open else '['}{lo:g}, {hi:g}]") if lo is not None else f"<= {hi:g}"
        raise UserError(f"{option} {value!r}: expected a finite number {rng}")


def validate(args) -> None:
    """Every option of `rockethil estimate` checked before anything starts (one-line UserError)."""
    from rockethil.errors import UserError

    _check_number("--declination", args.declination, -180.0, 180.0)
    _check_number("--duration", args.duration, 0.0, lo_open=True)
    _check_number("--idle-timeout", args.idle_timeout, 0.0, lo_open=True)
    if args.replay is not None:
        from pathlib import Path

        p = Path(args.replay)
        if args.listen is not None:
            raise UserError("--replay and --listen: give one of them")
        if not p.is_file():
            raise UserError(f"--replay {args.replay!r}: no such file")
        if args.lockstep_reply:
            raise UserError("--lockstep-reply: there is nobody to reply to in a --replay")
        from estimator import tlog

        if next(tlog.packets(p), None) is None:
            raise UserError(f"--replay {args.replay!r}: no MAVLink packet in it (expected a .tlog: 8-byte time, "
                            "then a MAVLink packet, repeated)")
    _parse_pad(args.pad)
    _parse_launcher(args.launcher)
    if args.rail_length is not None and not (math.isfinite(args.rail_length) and args.rail_length > 0):
        raise UserError(f"--rail-length {args.rail_length}: expected a length in metres > 0")
    if args.listen is not None and not args.listen.startswith("serial:"):  # serial lines: check_device in main
        _parse_udp(args.listen)
    _parse_sender(args)


#: set by SIGTERM / SIGINT: the listen and replay loops stop at the next datagram (or socket timeout)
_STOP = [False]


def main(args) -> int:
    from rockethil.errors import UserError
    from estimator.decode import load_signing_key
    from estimator.pipeline import Estimator, EstimatorOptions

    validate(args)
    key = load_signing_key(args.signing_key) if args.signing_key else None
    outage = None
    if args.gps_outage:
        try:
            a, b = (float(v) for v in args.gps_outage.split(","))
        except ValueError:
            raise UserError(f"--gps-outage {args.gps_outage!r}: expected START,END in seconds") from None
        if not (math.isfinite(a) and math.isfinite(b) and b > a):
            raise UserError(f"--gps-outage {args.gps_outage!r}: expected finite START,END with END after START")
        outage = (a, b)
    spec, spec_source = _sensor_spec(args.config, args.quiet)
    from estimator.fusion.rail import RailParams

    opts = EstimatorOptions(pad=_parse_pad(args.pad), launcher_deg=_parse_launcher(args.launcher),
                            declination_deg=args.declination, signing_key=key,
                            gps_outage=outage,
                            pad_sigma_ned_m=_parse_sigmas("--pad-sigma", args.pad_sigma, "N,E,D (m)"),
                            launcher_sigma_deg=_parse_sigmas("--launcher-sigma", args.launcher_sigma,
                                                             "EL,AZ,ROLL (deg)"),
                            sensor_spec=spec, sensor_spec_source=spec_source,
                            rail=RailParams(rail_length_m=args.rail_length))
    sender = _parse_sender(args)
    if (args.listen or "").startswith("serial:") and not args.replay:  # a bad serial line fails now
        from estimator.serial_link import check_device

        check_device(args.listen)
    # every output path is checked before anything is created or received
    rrd = None if args.no_rrd or args.viewer else (args.rrd or "estimate.rrd")
    for option, path in (("--rrd", rrd), ("--estimates", args.estimates), ("--summary", args.summary)):
        if path is not None:
            _check_writable(option, path)
    sinks = []
    if not args.no_rrd:
        from estimator.rerun_log import RerunSink

        try:
            sinks.append(RerunSink(path=rrd, viewer=args.viewer))
        except OSError as exc:
            option, value = ("--viewer", args.viewer) if args.viewer else ("--rrd", rrd)
            raise UserError(f"{option} {value!r}: cannot {'connect' if args.viewer else 'write'} ({exc})") from None
    if args.estimates:
        from estimator.outputs import CsvSink

        try:
            sinks.append(CsvSink(args.estimates))
        except OSError as exc:
            raise UserError(f"--estimates {args.estimates!r}: cannot write ({exc.strerror})") from None
    est = Estimator(opts, sinks)
    est.decoder.expect_sender(sender)

    # SIGTERM and SIGINT only raise a flag that the loops check between datagrams: an exception thrown
    # at an arbitrary bytecode could leave a library lock (Rerun's, a file's) held and hang the final flush
    def on_signal(signum, frame):
        _STOP[0] = True

    old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGTERM, signal.SIGINT)}
    t0 = time.monotonic()
    try:
        if args.replay:
            _replay(est, args)
        elif (args.listen or "").startswith("serial:"):
            from estimator import serial_link

            serial_link.listen(est, args, _STOP)
        else:
            _listen(est, args)
    except KeyboardInterrupt:  # a Ctrl-C before the handler was in place
        pass
    except OSError as exc:  # an output that cannot be written any more (a full disk): one line, exit 2
        try:
            est.finish()
        except OSError:
            pass
        raise UserError(f"estimate: cannot write the outputs ({_os_reason(exc)})") from None
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
    try:
        summary = est.finish()
    except OSError as exc:  # the last flush of the recording or the CSV: a full disk, a lost mount
        raise UserError(f"estimate: cannot write the outputs ({_os_reason(exc)})") from None
    summary["wall_s"] = time.monotonic() - t0
    if args.replay:
        link = summary.get("link") or {}
        frames = sum(int(link.get(k) or 0) for k in ("messages", "foreign_sender", "unproven_sender",
                                                     "unsigned_rejected", "bad_signature", "replayed", "implausible"))
        if frames == 0:
            raise UserError(f"--replay {args.replay!r}: no MAVLink packet in it (expected a .tlog: 8-byte time, then "
                            "a MAVLink packet, repeated)")
    _print_summary(summary)
    if args.summary:
        _write_summary(args.summary, summary)
    _note_builtin_model(args)
    if (summary.get("link") or {}).get("sensor_received", 0) == 0:
        print("estimate: no IMU sample (HIL_SENSOR) was taken from the stream", file=sys.stderr)
        return 1
    return 0


def _os_reason(exc: OSError) -> str:
    """An OSError as a few words: the disk is full, permission denied, ..."""
    import errno

    if exc.errno == errno.ENOSPC:
        return "no space left on the device"
    if exc.errno == errno.EDQUOT:
        return "disk quota exceeded"
    return exc.strerror or str(exc)


def _write_summary(path: str, summary: dict) -> None:
    """The summary JSON, written whole or not at all (a temporary file renamed over the target)."""
    import os

    from rockethil.errors import UserError

    special = os.path.exists(path) and not os.path.isfile(path)  # a device: written directly, never renamed over
    tmp = path if special else f"{path}.tmp{os.getpid()}"
    try:
        with open(tmp, "w") as fh:
            json.dump(summary, fh, indent=2, default=_json_default)
        if not special:
            os.replace(tmp, path)
    except OSError as exc:
        try:
            if not special:
                os.unlink(tmp)
        except OSError:
            pass
        raise UserError(f"--summary {path!r}: cannot write ({_os_reason(exc)})") from None


def _json_default(o):
    try:
        return float(o)
    except Exception:
        return str(o)


#: datagrams per `Estimator.feed_many` call of a replay (a SIGINT is seen between batches)
REPLAY_BATCH = 2000


def _over(est, args) -> bool:
    if args.duration is None or est.t_us is None or est.stream.received == 0:
        return False
    return est.t_us * 1e-6 >= args.duration


def _replay(est, args) -> None:
    """Feed the recording as fast as it goes: in batches (`Estimator.feed_many`), or datagram by datagram
    when a --duration must stop it at the exact sample."""
    from estimator import tlog

    batch: list[bytes] = []
    if est.opt.signing_key is not None:  # signed: datagram by datagram, the local clock the recording's
        for t_us, d in tlog.timed_datagrams(args.replay, est.opt.imu_instance):
            if _STOP[0]:
                break
            est.decoder.clock_unix_s = t_us * 1e-6
            est.feed(d)
            if _over(est, args):
                break
        return
    for d in tlog.datagrams(args.replay, est.opt.imu_instance):
        if _STOP[0]:
            break
        if args.duration is not None:
            est.feed(d)
            if _over(est, args):
                break
            continue
        batch.append(d)
        if len(batch) >= REPLAY_BATCH:
            est.feed_many(batch)
            batch = []
    if batch and not _STOP[0]:
        est.feed_many(batch)


def _listen(est, args) -> None:
    import socket

    from rockethil.errors import UserError
    from estimator.decode import actuator_reply, new_sender

    host, port = _parse_udp(args.listen or DEFAULT_LISTEN)

    def bind():
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 * 1024 * 1024)
        except OSError:
            pass
        try:
            s.bind((host, port))
        except OSError as exc:
            s.close()
            raise UserError(f"--listen {args.listen!r}: cannot bind ({exc.strerror})") from None
        return s

    # compile (or load) every kernel before the port is bound: nothing is sent to it until then (a
    # sender, or `rockethil run`, waits for the port), so a first run after an install cannot lose the
    # start of a real-time flight while compiling. A port that cannot be bound is reported first.
    bind().close()
    if not args.quiet:
        print("estimate: loading the filter's compiled kernels (the first run after an install compiles "
              "them: about a minute)", file=sys.stderr, flush=True)
    from estimator.warmup import warm_up

    warm_up(est.opt)
    sock = bind()
    if not args.quiet:
        print(f"estimate: listening on udp:{host}:{sock.getsockname()[1]}", file=sys.stderr, flush=True)
    sender = new_sender()
    if est.opt.signing_key is not None:
        sender.signing.secret_key = est.opt.signing_key
        sender.signing.sign_outgoing = True
        sender.signing.timestamp = int((time.time() - 1420070400) * 100_000)
    sock.settimeout(0.5)
    last_rx = None
    last_progress = time.monotonic()
    while not _STOP[0]:
        try:
            data, addr = sock.recvfrom(65535)
        except socket.timeout:
            if args.idle_timeout is not None and last_rx is not None and time.monotonic() - last_rx > args.idle_timeout:
                return
            continue
        except ConnectionResetError:
            continue
        last_rx = time.monotonic()
        n = est.feed(data, last_rx)
        if args.lockstep_reply and n:
            for t_us in est.sensor_ticks_in_last_datagram:
                try:
                    sock.sendto(actuator_reply(sender, t_us), addr)
                except OSError:
                    pass
        if _over(est, args):
            return
        if not args.quiet and last_rx - last_progress > 2.0:
            last_progress = last_rx
            t = est.t_us * 1e-6 if est.t_us is not None else float("nan")
            rows = est.summary.rows
            err = f" err={math.sqrt(float(rows[-1][2:5] @ rows[-1][2:5])):.2f}" if rows else ""
            c = est.decoder.c
            bad = c.malformed + c.unknown_msg + c.implausible + est.stream.implausible_time
            print(f"estimate: t={t:.1f} s received={est.stream.received} lost={est.stream.lost} rejected={bad} "
                  f"foreign={c.foreign_sender}{err}", file=sys.stderr, flush=True)


def _print_summary(s: dict) -> None:
    def f(k, unit):
        v = s.get(k)
        return f"{v:.3f} {unit}" if isinstance(v, float) and math.isfinite(v) else "n/a"

    print("estimator summary")
    print(f"  position RMS {f('position_rms_m', 'm')}  max {f('position_max_m', 'm')}"
          f"  (N {f('position_n_rms_m', 'm')}, E {f('position_e_rms_m', 'm')}, D {f('position_d_rms_m', 'm')})")
    print(f"  velocity RMS {f('velocity_rms_mps', 'm/s')}  max {f('velocity_max_mps', 'm/s')}")
    print(f"  tilt RMS {f('tilt_rms_deg', 'deg')}  heading RMS {f('heading_rms_deg', 'deg')}")
    print(f"  mean NEES {f('nees_mean', '')} (dof {s.get('nees_dof')})")
    c = s.get("consistency") or {}
    if c.get("nees_band_95"):
        lo, hi = c["nees_band_95"]
        print(f"  consistency: NEES {f('nees_mean', '')} in 95 % band [{lo:.2f}, {hi:.2f}]: "
              f"{'yes' if c.get('nees_in_band') else 'no'}; outside 3 sigma (N/E/D %): "
              + "  ".join(f"{k[:3]} " + "/".join(f"{100 * v:.1f}" for v in (c.get(f'{k}_outside_3sigma') or []))
                          for k in ("position", "velocity", "attitude")))
        nis = c.get("nis") or {}
        if nis:
            print("  NIS: " + "  ".join(f"{k} {v['nis_mean']:.2f} ({v['dof']} dof, band "
                                        f"{v['band_95'][0]:.2f}-{v['band_95'][1]:.2f})" for k, v in nis.items()))
    sv = s.get("survey") or {}
    if sv.get("pad") is not None:
        print(f"  told: pad sigma N/E/D {', '.join(f'{v:g}' for v in sv['pad_sigma_ned_m'])} m"
              f" ({'given' if sv.get('pad_sigma_given') else 'built-in default'})", end="")
        if sv.get("launcher_deg") is not None:
            print(f", launcher sigma el/az/roll {', '.join(f'{v:g}' for v in sv['launcher_sigma_deg'])} deg"
                  f" ({'given' if sv.get('launcher_sigma_given') else 'built-in default'})", end="")
        print()
    sm = s.get("sensor_model") or {}
    if sm:
        print(f"  sensor model: {sm.get('source')} (imu {sm.get('imu_preset')}, mag {sm.get('mag_preset')}, "
              f"baro {sm.get('baro_preset')}, gps {sm.get('gps_preset')})")
    it = s.get("imu_temperature")
    if it is not None:
        print(f"  imu temperature: reference {it['reference_degc']:.2f} degC, change {it['change_k']:+.2f} K "
              "(bias temperature coefficients as consider states)" if it["used"] else
              "  imu temperature: none usable (bias random walk with its temperature part)")
    for name, c in (s.get("sensors") or {}).items():
        print(f"  {name}: fused {c['fused']} rejected {c['rejected']} skipped {c['skipped']}")
    link = s.get("link", {})
    print(f"  packets: datagrams {link.get('datagrams')} messages {link.get('messages')} malformed "
          f"{link.get('malformed')} lost {link.get('sensor_lost')} duplicated {link.get('sensor_duplicates')} "
          f"late {link.get('sensor_late')} restarts {link.get('restarts')} rejected-signing "
          f"{(link.get('unsigned_rejected') or 0) + (link.get('bad_signature') or 0) + (link.get('replayed') or 0)}")
    print(f"  rejected: unknown message {link.get('unknown_msg')} implausible {link.get('implausible')} "
          f"implausible time {link.get('sensor_implausible_time')} (gps {link.get('gps_implausible_time')}) "
          f"foreign sender {link.get('foreign_sender')} (data taken from {link.get('sender')})")
