"""Hostile and careless use, each scenario with real processes:

- one plausible HIL_SENSOR from another system before the stream does not take the estimator; `rockethil
  run` pins the configuration's ids; a run whose estimator took none of the stream fails, saying why;
- signed captures of every age: a new stream more than a minute behind the local clock is refused, in the
  estimator as in the emulator's command port;
- kill -9 of the emulator leaves truth.csv readable up to about a second before the kill;
- a reused output folder is refused (run), an earlier study is never replaced silently (montecarlo);
- options and destinations are checked before the work: one line, exit 2 (full disk too);
- two streams with the same ids: the loss counter stays true;
- launch sites in all four quadrants (negative latitudes and longitudes) run.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path

import pytest

import harness

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

KEY = bytes(range(32))
SIGNING_EPOCH = 1420070400


def sensor_frame(t_us: int, system: int = 99, component: int = 1, mav=None) -> bytes:
    """A plausible HIL_SENSOR (at rest: 1 g up, Earth field, sea-level pressure)."""
    m = mav or mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
    msg = mavlink.MAVLink_hil_sensor_message(t_us, 0.0, 0.0, -9.81, 0.0, 0.0, 0.0, 0.2, 0.0, 0.4, 905.0, 0.0,
                                             930.0, 21.0, 0x1FFF, 0)
    return bytes(msg.pack(m))


def run_cli(*argv, timeout=120, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([*harness.ROCKETHIL, *map(str, argv)], capture_output=True, text=True, timeout=timeout, **kw)


def one_line_error(proc, *words) -> str:
    """The process failed with exit 2 and one line (no traceback) naming every word."""
    err = proc.stderr.strip()
    assert proc.returncode == 2, (proc.returncode, err[-2000:])
    assert "Traceback" not in err and len(err.splitlines()) == 1, err[-2000:]
    for w in words:
        assert w in err, (w, err)
    return err


# ---------------------------------------------------------------------------------------- sender trust
def test_one_foreign_datagram_before_the_stream_does_not_take_the_estimator(tmp_path):
    """A plausible HIL_SENSOR from system 99 sent to `rockethil estimate` before the emulator starts: the
    estimator still takes the emulator's whole stream (before: 1 of 20,000 samples, NaN summary, exit 0)."""
    port = harness.free_udp_port()
    # idle timeout: longer than the emulator's start-up after the foreign datagram
    est = harness.Estimate(tmp_path, port, rrd=False, idle_timeout=30.0)
    emu = None
    try:
        est.wait_ready()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(sensor_frame(5_000_000), ("127.0.0.1", port))
        time.sleep(0.3)
        emu = harness.start(harness.emulate_argv(port, duration=6.0, summary=tmp_path / "emu.json",
                                                 extra=["--config", str(harness.QUICK_CONFIG)]))
        _o, err = harness.communicate(emu, 240)
        assert emu.returncode == 0, err[-2000:]
        assert est.wait(120) == 0, est.stderr[-2000:]
    finally:
        if emu is not None:
            harness.stop(emu)
        est.kill()
    e = json.loads((tmp_path / "emu.json").read_text())
    link = json.loads(est.summary.read_text())["link"]
    assert link["sender"] == list(harness.EMULATOR_ID)
    assert link["sensor_received"] == e["ticks"]  # every sample of the stream, none of system 99
    assert link["foreign_sender"] == 1
    assert link["restarts"] == 0


def test_run_pins_the_configured_ids_against_a_foreign_flood(tmp_path):
    """`rockethil run` with `[link] system_id = 7`: a plausible system-99 HIL_SENSOR stream sent at its
    estimator from before the emulator starts takes nothing (the estimator is pinned to 7/51)."""
    cfg = tmp_path / "ids.toml"
    cfg.write_text(f'base = "{harness.QUICK_CONFIG}"\n[link]\nsystem_id = 7\n')
    port = harness.free_udp_port()
    out = tmp_path / "run"
    stop = threading.Event()
    sent = [0]

    def flood():
        mav = mavlink.MAVLink(None, srcSystem=99, srcComponent=51)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            k = 0
            while not stop.is_set():
                s.sendto(sensor_frame(900_000_000 + 1000 * k, mav=mav), ("127.0.0.1", port))
                sent[0] += 1
                k += 1
                time.sleep(0.002)

    th = threading.Thread(target=flood, daemon=True)
    th.start()
    try:
        proc = run_cli("run", "--config", cfg, "--out", out, "--lockstep", "--duration", "3", "--port", port,
                       "--quiet", timeout=600)
    finally:
        stop.set()
        th.join(5)
    assert proc.returncode == 0, proc.stderr[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["link"]["sender"] == [7, 51]
    assert s["link"]["foreign_sender"] > 0
    assert s["alignment"] is not None
    assert "--sysid 7 --compid 51" in (out / "commands.txt").read_text()


def test_run_verdict_names_a_stream_the_estimator_did_not_take():
    """The run's last check (both processes exited 0): no sample taken, too few taken, never aligned."""
    from rockethil.run import stream_verdict

    emu = {"sent": {"HIL_SENSOR": 20000}}
    none = {"link": {"sensor_received": 0, "foreign_sender": 20000, "by_type": {}}, "alignment": None}
    assert "took no IMU sample" in stream_verdict(none, emu)
    one = {"link": {"sensor_received": 1, "by_type": {"HIL_SENSOR": 1}}, "alignment": None}
    assert "took only 1 of the 20000" in stream_verdict(one, emu)
    never = {"link": {"sensor_received": 20000, "by_type": {"HIL_SENSOR": 20000}}, "alignment": None}
    assert "never aligned" in stream_verdict(never, emu)
    good = {"link": {"sensor_received": 20000, "by_type": {"HIL_SENSOR": 20000}}, "alignment": "launcher"}
    assert stream_verdict(good, emu) is None


# ------------------------------------------------------------------------------------------- signing
AGES_S = {"fresh": 0.0, "30 s": 30.0, "2 min": 120.0, "24 h": 86400.0}


def signed_capture(datagrams: list[bytes], age_s: float, system=(1, 51)) -> list[bytes]:
    """The captured stream re-signed as if recorded age_s ago (timestamps from then on)."""
    mav = mavlink.MAVLink(None, srcSystem=system[0], srcComponent=system[1])
    mav.signing.secret_key = KEY
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = int((time.time() - age_s - SIGNING_EPOCH) * 100_000)
    out = []
    for d in datagrams:
        m = mavlink.MAVLink(None)
        m.robust_parsing = True
        out.append(b"".join(bytes(x.pack(mav)) for x in (m.parse_buffer(d) or []) if x.get_type() != "BAD_DATA"))
    return out


@pytest.mark.parametrize("age", list(AGES_S))
def test_signed_replay_of_every_age_in_the_estimator(captured, age):
    """A fresh estimator with the key: captures up to a minute old open a stream (the specification's
    window), older ones are refused frame by frame (before: a 24 h old capture aligned the filter)."""
    from estimator.pipeline import Estimator, EstimatorOptions

    stream = signed_capture(captured[0][:3000], AGES_S[age])
    est = Estimator(EstimatorOptions(pad=harness.default_options().pad, signing_key=KEY))
    for d in stream:
        est.feed(d)
    link = est.finish()["link"]
    frames = sum(harness_frames(d) for d in stream)
    if AGES_S[age] <= 60.0:
        assert link["replayed"] == 0 and link["sensor_received"] == 3000
    else:
        assert link["sensor_received"] == 0 and link["messages"] == 0
        assert link["replayed"] == link["stale_stream"] == frames


@pytest.mark.parametrize("age", list(AGES_S))
def test_signed_commands_of_every_age_in_the_emulator(age):
    """The emulator's command port (its Receiver, with the same rules): signed HIL_ACTUATOR_CONTROLS of a
    capture up to a minute old are taken, older ones refused."""
    from emulator.link.mav import new_mav
    from emulator.link.receive import Receiver
    from emulator.link.signing import setup

    mav = new_mav(1, 51)
    setup(mav, KEY)
    rx = Receiver(mav, key=KEY, accept_system=1, own=(1, 51))
    peer = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    peer.signing.secret_key, peer.signing.sign_outgoing = KEY, True
    peer.signing.timestamp = int((time.time() - AGES_S[age] - SIGNING_EPOCH) * 100_000)
    taken = sum(len(rx.feed(bytes(mavlink.MAVLink_hil_actuator_controls_message(k, [0.1] * 16, 129, 1).pack(peer))))
                for k in range(200))
    st = rx.stats.summary()["rejected"]
    if AGES_S[age] <= 60.0:
        assert taken == 200 and st["replayed"] == 0
    else:
        assert taken == 0 and st["replayed"] == 200


def test_signed_24h_capture_sent_to_the_estimator_process(captured, tmp_path):
    """Real process, real socket: a 24 h old signed capture takes nothing; the estimator says so, exit 1."""
    keyfile = tmp_path / "key.bin"
    keyfile.write_bytes(KEY)
    port = harness.free_udp_port()
    est = harness.Estimate(tmp_path, port, rrd=False, idle_timeout=2.0, extra=["--signing-key", str(keyfile)])
    try:
        est.wait_ready()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for d in signed_capture(captured[0][:3000], 86400.0):
                s.sendto(d, ("127.0.0.1", port))
                time.sleep(0.0002)
        rc = est.wait(60)
    finally:
        est.kill()
    link = json.loads(est.summary.read_text())["link"]
    assert link["sensor_received"] == 0 and link["stale_stream"] > 0
    assert rc == 1 and "no IMU sample" in est.stderr


def test_signed_recording_replays_against_its_own_clock(captured, tmp_path):
    """`estimate --replay` of a signed .tlog recorded a day ago: the recording's clock is the local one,
    so the replay is taken whole (the window applies to live streams, not to the file's own age)."""
    from estimator import tlog as tl

    day = 86400.0
    stream = signed_capture(captured[0][:3000], day)
    path = tmp_path / "old.tlog"
    t0 = int((time.time() - day) * 1e6)
    with open(path, "wb") as fh:
        for k, d in enumerate(stream):
            for _m, _s, _c, _p, a, e in __import__("faultproxy").walk_frames(d):
                fh.write((t0 + 1000 * k).to_bytes(8, "big") + d[a:e])
    assert sum(1 for _ in tl.datagrams(path)) == 3000
    keyfile = tmp_path / "key.bin"
    keyfile.write_bytes(KEY)
    proc = run_cli("estimate", "--replay", path, "--signing-key", keyfile, "--no-rrd", "--summary", tmp_path / "s.json",
                   timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    link = json.loads((tmp_path / "s.json").read_text())["link"]
    assert link["sensor_received"] == 3000 and link["replayed"] == 0


def harness_frames(datagram: bytes) -> int:
    import faultproxy as fp

    return sum(1 for _ in fp.walk_frames(datagram))


# --------------------------------------------------------------------------------- kill -9 and files
def _tlog_last_sensor_s(path: Path) -> float:
    """time_usec (s) of the last HIL_SENSOR recorded in a .tlog."""
    from estimator import tlog as tl

    last = 0
    for _ts, pkt in tl.packets(path):
        if pkt[0] == 0xFD and (pkt[7] | pkt[8] << 8 | pkt[9] << 16) == 107:
            last = int.from_bytes(pkt[10:18], "little")
    return last * 1e-6


def _truth_last_s(path: Path) -> float:
    lines = path.read_text().splitlines()
    assert lines and lines[0].startswith("t_s,"), lines[:1]
    for line in lines[1:]:
        assert len(line.split(",")) == len(lines[0].split(",")), "a partial row"
    return float(lines[-1].split(",")[0]) if len(lines) > 1 else -1.0


def test_kill_9_of_the_emulator_leaves_truth_csv_readable(tmp_path):
    """Real time, kill -9 after a few seconds of flight: truth.csv holds whole rows up to about a second
    before the last sample sent (before: 0 bytes)."""
    truth, tlog = tmp_path / "truth.csv", tmp_path / "f.tlog"
    argv = harness.emulate_argv(harness.free_udp_port(), speed="1", extra=[
        "--config", str(harness.QUICK_CONFIG), "--truth-csv", str(truth), "--tlog", str(tlog)])
    emu = harness.start(argv)
    try:
        t_end = time.monotonic() + 180
        while time.monotonic() < t_end and not (tlog.exists() and tlog.stat().st_size > 400_000):
            assert emu.poll() is None, emu.stderr.read()[-2000:]
            time.sleep(0.2)
        time.sleep(3.0)
        emu.send_signal(signal.SIGKILL)
        emu.wait(10)
    finally:
        harness.stop(emu)
    sent_s = _tlog_last_sensor_s(tlog)
    assert sent_s > 3.0
    assert _truth_last_s(truth) >= sent_s - 1.5, (_truth_last_s(truth), sent_s)


# ---------------------------------------------------------------------------------- stale results
def test_run_refuses_a_folder_holding_an_earlier_run(tmp_path):
    """An earlier run's summary.json in --out: refused up front, its figures never printed as this run's."""
    out = tmp_path / "earlier"
    out.mkdir()
    (out / "summary.json").write_text(json.dumps({"position_rms_m": 123.456}))
    proc = run_cli("run", "--out", out, "--quiet", "--duration", "1", timeout=120)
    one_line_error(proc, "--out", "not empty", "--force")
    assert "123.456" not in proc.stdout + proc.stderr
    assert json.loads((out / "summary.json").read_text()) == {"position_rms_m": 123.456}


def test_run_force_deletes_the_earlier_outputs_first(tmp_path):
    from rockethil.run import prepare_out_dir

    out = tmp_path / "earlier"
    out.mkdir()
    for name in ("summary.json", "truth.csv", "notes.txt"):
        (out / name).write_text("old")
    prepare_out_dir(out, force=True)
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]  # only the run's own files go


def test_montecarlo_never_replaces_an_earlier_study_silently(tmp_path):
    """`montecarlo --first 1 --out` on a study of runs 0..1: refused before any worker starts, its
    runs.parquet kept whole."""
    from rockethil import study

    out = tmp_path / "mc"
    out.mkdir()
    study.write_table([{"run": 0, "seed": 1, "status": "ok"}, {"run": 1, "seed": 2, "status": "ok"}],
                      out / "runs.parquet", metadata={"rockethil.study": json.dumps({"base_seed": 0})})
    before = (out / "runs.parquet").read_bytes()
    for argv, words in ((["--first", "1"], ["runs 1..1", "--first 2", "--force"]),
                        ([], ["holds a study of 2 runs", "--force"]),
                        (["--first", "2", "--seed", "5"], ["base seed 0"])):
        proc = run_cli("montecarlo", "--runs", "1", "--workers", "1", "--out", out, "--no-progress", *argv,
                       timeout=300)
        one_line_error(proc, "--out", *words)
    assert (out / "runs.parquet").read_bytes() == before


# ------------------------------------------------------------------------------------- validation
@pytest.mark.parametrize("argv,words", [
    (["sensors", "--duration", "inf", "--out", "{tmp}/s.npz"], ["--duration", "inf"]),
    (["sensors", "--duration", "nan", "--out", "{tmp}/s.npz"], ["--duration", "nan"]),
    (["sensors", "--static", "--duration", "1e7", "--out", "{tmp}/s.npz"], ["--duration", "3600"]),
    (["sensors", "--static", "--duration", "1", "--out", "{tmp}/file/s.npz"], ["--out", "no such directory"]),
    (["estimate", "--declination", "nan", "--listen", "udp:127.0.0.1:0"], ["--declination", "nan"]),
    (["estimate", "--declination", "400", "--listen", "udp:127.0.0.1:0"], ["--declination", "400"]),
    (["estimate", "--duration", "nan", "--listen", "udp:127.0.0.1:0"], ["--duration", "nan"]),
    (["estimate", "--idle-timeout", "-1", "--listen", "udp:127.0.0.1:0"], ["--idle-timeout", "-1"]),
    (["estimate", "--idle-timeout", "inf", "--listen", "udp:127.0.0.1:0"], ["--idle-timeout", "inf"]),
    (["estimate", "--gps-outage", "nan,5", "--listen", "udp:127.0.0.1:0"], ["--gps-outage"]),
    (["report", "{tmp}", "--out", "{tmp}/file/figs"], ["--out", "file"]),
], ids=lambda v: " ".join(v) if isinstance(v, list) and v and v[0] in ("sensors", "estimate", "report") else None)
def test_bad_options_are_one_line_and_exit_2_before_any_work(tmp_path, argv, words):
    (tmp_path / "file").write_text("a file, not a folder")
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    t0 = time.monotonic()
    proc = run_cli(*argv, timeout=60)
    one_line_error(proc, *words)
    assert time.monotonic() - t0 < 30.0
    assert not (tmp_path / "s.npz").exists()


@pytest.mark.parametrize("content", ["empty", "random", "rrd"])
def test_replay_of_a_file_with_no_mavlink_is_an_error(tmp_path, content):
    path = tmp_path / f"x.{'rrd' if content == 'rrd' else 'tlog'}"
    if content == "empty":
        path.write_bytes(b"")
    elif content == "random":
        import numpy as np

        data = bytearray(np.random.default_rng(16).integers(0, 256, 100_000, dtype=np.uint8).tobytes())
        for i in range(8, len(data), 997):  # no accidental MAVLink start bytes where records would begin
            data[i] = 0x00
        path.write_bytes(bytes(data))
    else:
        import rerun as rr

        rec = rr.RecordingStream("rockethil-test")
        rec.save(str(path))
        rec.log("x", rr.Scalars([1.0]))
        rec.flush()
        rec.disconnect()
    proc = run_cli("estimate", "--replay", path, "--no-rrd", "--summary", tmp_path / "s.json", timeout=120)
    one_line_error(proc, "--replay", "no MAVLink")
    assert not (tmp_path / "s.json").exists()


def test_full_disk_is_one_line_and_exit_2(captured, tmp_path):
    """/dev/full as the destination (every write fails with ENOSPC): estimate --replay (CSV and summary),
    sensors, simulate and emulate's truth CSV end with one line naming the full disk."""
    from estimator import tlog as tl  # noqa: F401

    rec = tmp_path / "r.tlog"
    with open(rec, "wb") as fh:
        t0 = int(time.time() * 1e6)
        for k, d in enumerate(captured[0][:6000]):
            for _m, _s, _c, _p, a, e in __import__("faultproxy").walk_frames(d):
                fh.write((t0 + 1000 * k).to_bytes(8, "big") + d[a:e])
    for argv in (["estimate", "--replay", rec, "--no-rrd", "--estimates", "/dev/full"],
                 ["estimate", "--replay", rec, "--no-rrd", "--summary", "/dev/full"],
                 ["sensors", "--static", "--duration", "2", "--out", "/dev/full"],
                 ["simulate", "--config", harness.QUICK_CONFIG, "--out", "/dev/full"]):
        one_line_error(run_cli(*argv, timeout=300), "no space left")
    proc = run_cli(*harness.emulate_argv(harness.free_udp_port(), duration=2.0)[3:], "--truth-csv", "/dev/full",
                   timeout=300)
    one_line_error(proc, "--truth-csv", "no space left")


def test_simulate_on_a_full_filesystem_leaves_no_partial_csv(tmp_path):
    """A 256 kB tmpfs (root only): simulate fails with one line and leaves nothing behind (before: a
    truncated CSV)."""
    mnt = tmp_path / "small"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mnt)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        proc = run_cli("simulate", "--config", harness.QUICK_CONFIG, "--out", mnt / "t.csv", timeout=300)
        one_line_error(proc, "t.csv", "no space left")
        assert list(mnt.iterdir()) == []
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)


# --------------------------------------------------------------------------- second stream, same ids
def test_loss_counter_stays_true_with_a_second_stream_of_the_same_ids(captured):
    """Two emulator streams with the same ids (the second started 8 s later) interleaved in bursts of 1-5
    datagrams, nothing lost: the loss counter says 0 (before: millions for 32,000 datagrams)."""
    import random

    a = captured[0]
    b = [d for d in a]  # the same real stream, 8 s behind: its times are 8 s earlier than a's
    rng = random.Random(16)
    lag = 8000
    seq, ia, ib = [], lag, 0
    while ia < len(a) and ib < len(b) - lag:
        n = rng.randint(1, 5)
        if rng.random() < 0.5:
            seq += a[ia:ia + n]
            ia += n
        else:
            seq += b[ib:ib + n]
            ib += n
    _e, s = harness.feed(seq)
    link = s["link"]
    assert link["timeline_switches"] > 100  # the two streams took the estimator in turn
    assert link["sensor_lost"] == 0, link["sensor_lost"]


# ----------------------------------------------------------------------------------- four quadrants
QUADRANTS = {"NE": (38.6, 33.6), "SE": (-30.95, 136.5), "SW": (-33.4, -70.6), "NW": (67.9, -21.1)}


@pytest.mark.parametrize("quadrant", list(QUADRANTS))
def test_run_passes_every_launch_site_to_the_estimator(quadrant):
    """`rockethil run`'s estimator command line for a site in each quadrant parses back to the same pad
    (before: '--pad -30.95,...' read as an option, the run stopped before it started)."""
    import argparse

    from estimator import cli as est_cli
    from rockethil.run import site_args

    lat, lon = QUADRANTS[quadrant]
    p = argparse.ArgumentParser()
    est_cli.add_arguments(p)
    args = p.parse_args(site_args((lat, lon, 160.0), (85.0, -12.5, -3.0)))
    assert est_cli._parse_pad(args.pad) == pytest.approx((lat, lon, 160.0))
    assert est_cli._parse_launcher(args.launcher) == pytest.approx((85.0, -12.5, -3.0))


@pytest.mark.parametrize("quadrant", ["SW", pytest.param("SE", marks=pytest.mark.slow),
                                      pytest.param("NW", marks=pytest.mark.slow),
                                      pytest.param("NE", marks=pytest.mark.slow)])
def test_run_flies_from_every_quadrant(tmp_path, quadrant):
    """A real `rockethil run --lockstep` from a site in the quadrant (a negative latitude and/or
    longitude): both processes run, the estimator aligns on the given pad."""
    lat, lon = QUADRANTS[quadrant]
    cfg = tmp_path / "site.toml"
    cfg.write_text(f'base = "{harness.QUICK_CONFIG}"\n[launch]\nlat_deg = {lat}\nlon_deg = {lon}\nalt_m = 160.0\n')
    out = tmp_path / "run"
    proc = run_cli("run", "--config", cfg, "--out", out, "--lockstep", "--duration", "3", "--quiet", timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["alignment"] == "launcher"
    assert s["position_rms_m"] < 1.0
