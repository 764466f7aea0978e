"""Corruption and fuzzing: >= 100,000 hostile datagrams into the estimator and the emulator's command port.

Estimator: 100,000 fuzz datagrams (`faultproxy.Fuzzer`) interleaved with the captured good stream, fed
through the in-process `Estimator.feed` (what the UDP listener calls), in four groups by kind so a
failure names its kind; plus a real-UDP share into a running `rockethil estimate`
(test_processes.py). Emulator: 100,000 into its receive path (`emulator.link.receive.Receiver`, the code
behind its command port) and the servo it drives, plus a real-UDP share into a running `rockethil emulate`.

For every fuzz datagram: no exception, no hang, and at least one counter moved (rejected as malformed /
unknown message / unsigned / bad signature / replayed / foreign / implausible, or handled as a message).
Each group's hostile frames must land in the counter meant for them, no fuzzed sensor sample may be used
in place of a good one, and the good stream's estimate must stay what it is without the fuzz.
"""

from __future__ import annotations

import json
import zlib
import math
import os
import socket
import time

import numpy as np
import pytest

import faultproxy as fp
import harness

FUZZ_PER_GOOD = 5  # fuzz datagrams after each good one (from the end of the alignment on)


def _classified(c) -> int:
    """Sum of every per-frame counter of the estimator's decoder (all but 'datagrams' and 'by_type')."""
    d = c.as_dict()
    return sum(v for k, v in d.items() if k not in ("datagrams", "by_type") and isinstance(v, int))


def fuzz_estimator(good: list[bytes], kinds: tuple[str, ...], n_fuzz: int, seed: int):
    """Feed `good` with `n_fuzz` fuzz datagrams of `kinds` interleaved; return (est, summary, stats)."""
    from estimator.pipeline import Estimator

    fz = fp.Fuzzer(seed=seed, kinds=kinds)
    est = Estimator(harness.default_options())
    c = est.decoder.c
    start = max(0, len(good) - (n_fuzz + FUZZ_PER_GOOD - 1) // FUZZ_PER_GOOD)
    stats = {"sent": 0, "exceptions": 0, "uncounted": 0, "examples": []}
    t_wall = time.monotonic()
    t_good = 0  # the good stream's time (HIL_SENSOR time_usec), for the fuzz kinds that aim near it
    for k, g in enumerate(good):
        keys = fp.sensor_keys(g)
        if keys:
            t_good = keys[0][1]
        try:
            est.feed(g)
        except Exception as exc:  # noqa: BLE001 -- the test reports it
            stats["exceptions"] += 1
            if len(stats["examples"]) < 3:
                stats["examples"].append(f"good #{k}: {exc!r}")
        if k < start:
            continue
        for _ in range(FUZZ_PER_GOOD):
            if stats["sent"] >= n_fuzz:
                break
            kind, bad = fz.next(t_good)
            before = _classified(c)
            try:
                est.feed(bad)
            except Exception as exc:  # noqa: BLE001
                stats["exceptions"] += 1
                if len(stats["examples"]) < 3:
                    stats["examples"].append(f"{kind}: {exc!r}")
            if _classified(c) == before:
                stats["uncounted"] += 1
                if len(stats["examples"]) < 3:
                    stats["examples"].append(f"uncounted {kind}: {bad[:16].hex()}")
            stats["sent"] += 1
    stats["wall_s"] = time.monotonic() - t_wall
    stats["counts"] = dict(fz.counts)
    assert stats["wall_s"] < 240, "fuzzing took too long (a hang?)"
    try:
        s = est.finish()
    except Exception as exc:  # noqa: BLE001
        stats["exceptions"] += 1
        stats["examples"].append(f"finish: {exc!r}")
        s = {}
    return est, s, stats


def sensor_used(link: dict) -> int:
    """Instance-0 HIL_SENSOR samples the filter used: received, less every kind of drop."""
    return link["sensor_received"] - sum(link[k] for k in ("sensor_duplicates", "sensor_late", "sensor_held",
                                                           "sensor_implausible_time"))


def check_unaffected(s: dict, s0: dict) -> None:
    assert s.get("runs") == 1, f"re-initialised {s.get('runs', 0) - 1} times"
    assert s["link"]["restarts"] == 0 and s["link"]["time_jumps"] == 0, s["link"]
    assert math.isfinite(s["position_rms_m"])
    assert abs(s["position_rms_m"] - s0["position_rms_m"]) <= max(0.1, 0.1 * s0["position_rms_m"]), (
        s["position_rms_m"], s0["position_rms_m"])
    for sensor in ("gps_pos", "baro", "mag"):
        assert s["sensors"][sensor]["fused"] >= 0.98 * s0["sensors"][sensor]["fused"], (sensor, s["sensors"][sensor])
    # the good samples, and only those, were used (a fuzzed sample within the grid tolerance of a real
    # tick -- a few microseconds in a millisecond -- may take that tick's place: a handful at most)
    assert abs(sensor_used(s["link"]) - sensor_used(s0["link"])) <= 3, (s["link"], s0["link"])


def check_group(name: str, link: dict, counts: dict) -> None:
    """The group's hostile frames were rejected by the counter meant for them."""
    if name == "framing":
        assert link["unknown_msg"] >= counts["unknown_id"]  # one frame of an unknown id each
        assert link["malformed"] >= counts["truncated"] + 0.4 * counts["random_bytes"]  # garbage: half of them
    elif name == "absurd-values":
        by = link["implausible_by_reason"]
        # every absurd_sensor frame has a NaN/inf/huge accel, gyro, mag or pressure: all rejected, each once
        assert sum(v for k, v in by.items() if k.startswith("HIL_SENSOR.")) == counts["absurd_sensor"], by
        # GPS_INPUT (half of absurd_gps) always has an absurd float; HIL_GPS an absurd int most of the time
        assert sum(v for k, v in by.items() if k.startswith(("HIL_GPS.", "GPS_INPUT."))) >= 0.6 * counts["absurd_gps"], by
        assert link["gps_duplicates"] <= 3
    elif name == "absurd-time":
        # beyond 2^53 us: rejected by the decoder; the rest never became a timeline of their own
        assert link["implausible_by_reason"].get("HIL_SENSOR.time_usec", 0) > 0
        assert link["sensor_implausible_time"] > 0 and link["gps_implausible_time"] > 0
        assert link["sensor_held"] == 0 and link["gps_duplicates"] <= 3
    elif name == "commands":
        assert link["by_type"].get("HIL_ACTUATOR_CONTROLS", 0) == counts["absurd_command"]  # handled: ignored


GROUPS = {
    # kind group -> fuzz datagrams; 100,000 in all (what each group must be counted as: `check_group`)
    "framing": (("random_bytes", "bit_flip", "truncated", "wrong_length", "unknown_id"), 50_000),
    "absurd-values": (("absurd_sensor", "absurd_gps"), 30_000),
    "absurd-time": (("absurd_time",), 10_000),
    "commands": (("absurd_command",), 10_000),
}


def test_groups_add_up_to_100k():
    assert sum(n for _k, n in GROUPS.values()) >= 100_000
    assert {k for ks, _n in GROUPS.values() for k in ks} == set(fp.FUZZ_KINDS)


@pytest.mark.parametrize("name,kinds,n_fuzz", [pytest.param(name, k, n, id=name) for name, (k, n) in GROUPS.items()])
def test_fuzz_into_estimator(name, kinds, n_fuzz, captured, clean_run):
    good, _ = captured
    _e0, s0 = clean_run
    est, s, st = fuzz_estimator(good, kinds, n_fuzz, seed=zlib.crc32(name.encode()) % 1000)
    assert st["sent"] == n_fuzz
    assert st["exceptions"] == 0, st["examples"]
    assert st["uncounted"] == 0, st["examples"]
    assert s["link"]["datagrams"] == len(good) + n_fuzz
    assert s0["link"]["implausible"] == s0["link"]["sensor_implausible_time"] == 0  # the clean stream: none
    check_group(name, s["link"], st["counts"])
    check_unaffected(s, s0)


# ------------------------------------------------------------------------------------------- emulator
def _rx_total(stats) -> int:
    d = stats.summary()
    return (sum(d["accepted"].values()) + d["malformed"]["total"] + sum(d["rejected"].values()) + d["own_echo"])


def test_fuzz_into_emulator_receive_path_100k():
    """The emulator's command-port code (Receiver + Servo), 100,000 fuzz datagrams, one at a time."""
    from emulator.link.config import LinkConfig
    from emulator.link.mav import new_mav
    from emulator.link.receive import Receiver
    from emulator.link.servo import Servo

    cfg = LinkConfig()
    rx = Receiver(new_mav(cfg.system_id, cfg.component_id), key=None, accept_system=cfg.command_system_id,
                  own=(cfg.system_id, cfg.component_id))
    servo = Servo(cfg.servo)
    fz = fp.Fuzzer(seed=77, system_id=1, component_id=1)  # the expected peer's identity: the worst case
    uncounted = exceptions = applied = refused = 0
    t0 = time.monotonic()
    for k in range(100_000):
        _kind, data = fz.next(1_000_000 + 1000 * k)
        before = _rx_total(rx.stats)
        try:
            for msg in rx.feed(data):
                if msg.get_type() == "HIL_ACTUATOR_CONTROLS" and int(msg.mode) & 128:
                    if servo.command(msg.controls):
                        applied += 1
                    else:
                        refused += 1
                    servo.step(0.001)
        except Exception:  # noqa: BLE001
            exceptions += 1
        if _rx_total(rx.stats) == before:
            uncounted += 1
    assert time.monotonic() - t0 < 240
    assert exceptions == 0
    assert uncounted == 0
    assert rx.stats.datagrams == 100_000
    assert refused > 1000 and applied > 0  # NaN/inf commands refused, finite ones (clipped) taken
    assert np.all(np.isfinite(servo.state_rad))
    assert np.all(np.abs(servo.state_rad) <= cfg.servo.max_deflection_rad + 1e-12)


def test_fuzz_into_running_emulator_over_udp(tmp_path):
    """A real `rockethil emulate` keeps streaming while 10,000 fuzz datagrams hit its command port."""
    import faultproxy

    sink = harness.UdpSink()
    summ = tmp_path / "emu.json"
    cmd_port = harness.free_udp_port()
    # real time: 8 s of streaming leave the paced 10,000 (>= 2 s of sending) a wide margin on a loaded machine
    argv = harness.emulate_argv(sink.port, duration=8.0, speed="1", summary=summ,
                                extra=["--listen", f"127.0.0.1:{cmd_port}", "--config", str(harness.ROOT / "tests/faults/data/quick.toml")])
    proc = harness.start(argv)
    n_sent = 0
    try:
        # streaming has begun: its first datagram. The emulator's start-up (imports, numba kernels loaded or,
        # on a cold cache under load, compiled) has no fixed duration, so wait for the stream itself while
        # the process lives; the bound only catches a hang
        t_end = time.monotonic() + 300
        while not sink.datagrams:
            assert proc.poll() is None, proc.stderr.read()[-2000:]
            assert time.monotonic() < t_end, "the emulator sent nothing within 300 s"
            time.sleep(0.02)
        fz = faultproxy.Fuzzer(seed=5, system_id=1, component_id=1)
        s = harness.udp_socket()
        while n_sent < 10_000 and proc.poll() is None:
            for _ in range(50):
                s.sendto(fz.next(1_000_000)[1], ("127.0.0.1", cmd_port))
                n_sent += 1
            time.sleep(0.01)
        s.close()
        _out, err = harness.communicate(proc, 120)
    finally:
        harness.stop(proc)
        sink.close()
    assert proc.returncode == 0, err[-2000:]
    assert "Traceback" not in err
    emu = json.loads(summ.read_text())
    assert n_sent == 10_000
    assert emu["ticks"] == 8000 and emu["datagrams_sent"] == len(sink.datagrams)
    r = emu["received"]
    assert r["datagrams"] == n_sent  # every one taken in (paced: no kernel drops) and ...
    total = sum(r["accepted"].values()) + r["malformed"]["total"] + sum(r["rejected"].values()) + r["own_echo"]
    assert total >= n_sent  # ... classified
    assert emu["commands"].get("invalid", 0) > 0
    # the stream stayed sane: every HIL_SENSOR and SIM_STATE finite
    from pymavlink.dialects.v20 import common as mavlink

    m = mavlink.MAVLink(None)
    m.robust_parsing = True
    bad = 0
    for d in sink.datagrams[-2000:]:
        m.buf, m.buf_index = bytearray(), 0
        for msg in m.parse_buffer(d) or []:
            if msg.get_type() in ("HIL_SENSOR", "SIM_STATE"):
                vals = [v for v in msg.to_dict().values() if isinstance(v, float)]
                bad += not all(math.isfinite(v) for v in vals)
    assert bad == 0
