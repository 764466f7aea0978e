"""`python tools/bench.py faults`: every fault-injection scenario of `docs/faults.md`, as a table.

One real `rockethil emulate` run is captured over UDP (the default flight with 4 s on the rail, 20 s, or
`--flight` for the whole default flight); each scenario alters that stream with the proxy's fault model
(`faultproxy.FaultModel` / `Fuzzer`, the code the UDP proxy runs) and feeds it to the in-process estimator
(`estimator.pipeline.Estimator.feed`, what the UDP listener calls). The process-level scenarios (kill -9,
signals, the proxy as a process) are in tests/faults/test_processes.py.

Columns: packets injected (datagrams dropped / duplicated / held / corrupted / forged by the scenario),
rejected (what the estimator counted against them: malformed, signature rejections, duplicates, late,
gate rejections), loss counted vs actual (HIL_SENSOR samples the estimator reports lost vs those the
fault model removed or made unusable), 3-D position RMS against SIM_STATE truth, and pass/fail by the
criteria of the tests.

    python tools/bench.py faults [--flight] [--fuzz N] [--seed N] [--markdown]
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT / "tests" / "faults"))  # harness.py: capture, feeding, reference counts

RMS_LIMIT_M = 5.0


def _fmt(v, nd=2) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return "nan" if not math.isfinite(v) else f"{v:.{nd}f}"
    return str(v)


def _rejected(link: dict) -> int:
    return sum(int(link.get(k) or 0) for k in ("malformed", "unknown_msg", "implausible", "foreign_sender",
                                                 "unsigned_rejected", "bad_signature", "replayed",
                                                 "sensor_implausible_time", "gps_implausible_time"))


class Bench:
    def __init__(self, datagrams: list[bytes], seed: int):
        import harness

        self.h = harness
        self.d = datagrams
        self.seed = seed
        self.rows: list[dict] = []
        t0 = time.process_time()
        self.est0, self.s0 = harness.feed(datagrams)
        self.feed_cpu_s = time.process_time() - t0
        self.emitted = harness.arrivals(datagrams)

    def row(self, name, injected, rejected, lost, actual, rms, ok, note=""):
        self.rows.append(dict(scenario=name, injected=injected, rejected=rejected, lost=lost, actual=actual,
                              rms=rms, ok=ok, note=note))

    def run(self, name, fn):
        t0 = time.process_time()
        try:
            fn()
        except Exception as exc:  # a scenario that crashes the estimator is a FAIL row, not a crashed bench
            self.row(name, None, None, None, None, None, False, f"exception: {exc!r}"[:120])
            traceback.print_exc(limit=3, file=sys.stderr)
        self.rows[-1]["cpu_s"] = time.process_time() - t0

    # ------------------------------------------------------------------ scenarios
    def clean(self):
        s = self.s0
        self.row("clean stream", 0, _rejected(s["link"]), s["link"]["sensor_lost"], 0, s["position_rms_m"],
                 s["runs"] == 1 and s["position_rms_m"] <= RMS_LIMIT_M)

    def faulted(self, name, spec, *, exact_loss=True, extra_ok=None):
        import faultproxy as fp

        out, model = fp.apply_offline(self.d, spec, seed=self.seed)
        est, s = self.h.feed(out)
        c = model.counts
        link = s["link"]
        injected = (c["dropped_random"] + c["dropped_burst"] + c["dropped_gap"] + c["duplicated"] + c["reordered"]
                    + c["corrupted_flip"] + c["corrupted_truncate"])
        if spec.flip or spec.truncate:  # corrupted frames carry garbage times: use the model's own account
            actual = sum(1 for i, _t in model.lost_sensor if i == 0)
        else:
            ref = self.h.reference_counts(self.emitted, self.h.arrivals(out))
            actual = ref["never_delivered"] + ref["late_unique"]
        ok = s["runs"] == 1 and s["position_rms_m"] <= RMS_LIMIT_M
        if exact_loss:
            ok = ok and abs(link["sensor_lost"] - actual) <= 2
        note = ""
        if extra_ok is not None:
            good, note = extra_ok(est, s, model)
            ok = ok and good
        self.row(name, injected, _rejected(link) + link["sensor_duplicates"] + link["sensor_late"], link["sensor_lost"],
                 actual, s["position_rms_m"], ok, note)

    def gap(self):
        import faultproxy as fp
        import numpy as np

        t0 = 10.0 if self.h.error_series(self.est0)[0][-1] < 60 else 40.0
        spec = fp.FaultSpec(gaps=((t0, 2.0),))

        def check(est, s, model):
            t, err, _sig = self.h.error_series(est)
            after = t >= t0 + 2.0 + 5.0
            e_after = float(err[after].max()) if after.any() else float("nan")
            k = int(np.searchsorted(t, t0 + 2.0))
            e_back = float(err[k]) if k < len(t) else float("nan")
            g = s["gaps"]
            reported = g["count"] == 1 and abs(g["max_s"] - 2.0) < 0.01 and g["list"][0]["action"] == "coasted"
            return (e_after <= RMS_LIMIT_M and reported,
                    f"error at return {e_back:.1f} m, max from +5 s {e_after:.1f} m, gap reported: "
                    f"{g['max_s']:.3f} s {g['list'][0]['action'] if g['list'] else '-'}")

        self.faulted("2 s gap (burst outage) mid-flight", spec, extra_ok=check)

    def fuzz(self, n_fuzz: int):
        """The fuzz groups of tests/faults/test_fuzz.py (framing, absurd values, absurd times, commands),
        each interleaved with the good stream after the alignment, scaled to n_fuzz datagrams in all."""
        import test_fuzz  # the same interleaving and checks as the test suite

        total = sum(n for _kinds, n in test_fuzz.GROUPS.values())
        sent = rejected = 0
        notes, ok, rms = [], True, 0.0
        for name, (kinds, n) in test_fuzz.GROUPS.items():
            n = max(1, round(n * n_fuzz / total))
            est, s, st = test_fuzz.fuzz_estimator(self.d, kinds, n, seed=self.seed)
            sent += st["sent"]
            good = st["exceptions"] == 0 and st["uncounted"] == 0 and bool(s)
            if good:
                try:
                    test_fuzz.check_unaffected(s, self.s0)
                    test_fuzz.check_group(name, s["link"], st["counts"])
                except AssertionError as exc:
                    good = False
                    notes.append(f"{name}: {str(exc)[:60]}")
                rejected += _rejected(s["link"]) + s["link"]["sensor_duplicates"] + s["link"]["sensor_late"]
            ok = ok and good
            rms = max(rms, float(s.get("position_rms_m", float("nan"))) if s else float("nan"))
            notes.append(f"{name} {'ok' if good else 'FAIL'} (RMS {_fmt(s.get('position_rms_m') if s else None)})")
        self.row(f"fuzz: {sent} hostile datagrams in {len(test_fuzz.GROUPS)} groups", sent, rejected, None, None,
                 rms, ok, ", ".join(notes) + f" (clean {self.s0['position_rms_m']:.2f})")

    def gps(self, name, offset_fn, limit_m, want_rejected):
        est, s = self.h.feed(self.h.rewrite_gps(self.d, offset_fn)[0])
        t, err, _sig = self.h.error_series(est)
        g = s["sensors"]["gps_pos"]
        rej = g["rejected"] - self.s0["sensors"]["gps_pos"]["rejected"]
        ok = s["runs"] == 1 and float(err.max()) <= limit_m and rej >= want_rejected
        self.row(name, self._touched(offset_fn), rej, s["link"]["sensor_lost"], 0, s["position_rms_m"], ok,
                 f"max error {float(err.max()):.1f} m")

    def _touched(self, offset_fn) -> int:
        import faultproxy as fp

        times = {t for d in self.d for _m, t, _e in fp.gps_keys(d)}
        return sum(1 for t in times if offset_fn(t * 1e-6) is not None)

    def spoof(self):
        import numpy as np
        import test_hostile_gps as T

        est, s = self.h.feed(self.h.rewrite_gps(self.d, T._spoof)[0])
        t, err, _sig = self.h.error_series(est)
        over = np.nonzero(err > 50.0)[0]
        t_50 = float(t[over[0]]) if len(over) else float(t[-1])
        t_flag = T._first_flag(s)
        ok = t_flag is not None and T.SPOOF_START_S <= t_flag < t_50
        self.row(f"GPS spoof ramp {T.SPOOF_RATE_MPS:g} m/s from {T.SPOOF_START_S:g} s", self._touched(T._spoof),
                 s["sensors"]["gps_pos"]["rejected"], s["link"]["sensor_lost"], 0, s["position_rms_m"], ok,
                 f"flag at {_fmt(t_flag)} s, "
                 + (f"error > 50 m at {t_50:.1f} s" if len(over) else f"error never above 50 m ({t_50:.0f} s stream)")
                 + f", max error {float(err.max()):.1f} m")

    def signing(self):
        import test_signing as T
        from estimator.pipeline import Estimator, EstimatorOptions

        pad = self.h.default_options().pad
        signed = T.resign(self.d, T.KEY)
        _e0, s0 = self.h.feed(signed, EstimatorOptions(pad=pad, signing_key=T.KEY), clock_unix_s=signed.t_unix_s)
        unsigned, forger = T.signer(None, *self.h.EMULATOR_ID), T.signer(T.WRONG_KEY, *self.h.EMULATOR_ID)
        est = T.clocked(Estimator(EstimatorOptions(pad=pad, signing_key=T.KEY)), signed)
        injected = 0
        want = 0
        for k, d in enumerate(signed):
            est.feed(d)
            if k < 3000 or k % 10:
                continue
            tt = (est.t_us or 0) + 501
            for bad in (bytes(T.sensor_msg(tt).pack(unsigned)), bytes(T.sensor_msg(tt).pack(forger)),
                        T.tamper(T.first_frame(d)), signed[k - 2500]):
                est.feed(bad)
                injected += 1
                want += T.frames(bad) if bad is signed[k - 2500] else 1
        s = est.finish()
        got = _rejected(s["link"]) - s["link"]["malformed"]
        ok = got == want and s["sensors"] == s0["sensors"] and s["runs"] == 1
        self.row("signing: unsigned/forged/tampered/replayed", injected, got, s["link"]["sensor_lost"], 0,
                 s["position_rms_m"], ok, f"{want} frames to reject")

    def restart(self):
        n = min(8000, len(self.d) // 2)
        est, s = self.h.feed(self.d[:n] + self.d)
        ok = s["runs"] == 2 and s["link"]["restarts"] == 1 and s["position_rms_m"] <= RMS_LIMIT_M
        self.row("emulator restart mid-stream", n, s["link"]["restarts"], s["link"]["sensor_lost"], 0,
                 s["position_rms_m"], ok, f"runs {s['runs']}")

    def midflight(self):
        import faultproxy as fp

        t_kill = 9.0
        k = next(i for i, x in enumerate(self.d) if fp.sensor_keys(x) and fp.sensor_keys(x)[0][1] >= t_kill * 1e6)
        est, s = self.h.feed(self.d[k:])
        init = s.get("initialised_s")
        ok = (init is not None and init <= t_kill + 5.0 and s["position_rms_m"] <= RMS_LIMIT_M
              and s["alignment"] == "in_flight")
        self.row(f"estimator restarted in flight (t = {t_kill:g} s)", k, 0, s["link"]["sensor_lost"], 0,
                 s["position_rms_m"], ok, f"aligned in flight at {_fmt(init)} s")


    def foreign_first(self):
        """One plausible HIL_SENSOR from system 99 before the stream: the stream is still taken."""
        import test_hostile_use as H

        _e, s = self.h.feed([H.sensor_frame(5_000_000)] + self.d)
        link, link0 = s["link"], self.s0["link"]
        ok = (link["sender"] == list(self.h.EMULATOR_ID) and link["sensor_received"] == link0["sensor_received"]
              and link["foreign_sender"] == 1 and s["position_rms_m"] == self.s0["position_rms_m"])
        self.row("one system-99 HIL_SENSOR before the stream", 1, link["foreign_sender"], link["sensor_lost"], 0,
                 s["position_rms_m"], ok, f"sender {link['sender']}, {link['sensor_received']} samples taken")

    def signed_ages(self):
        """Signed captures replayed at ages 0 s, 30 s, 2 min, 24 h to a fresh estimator with the key."""
        import test_hostile_use as H
        from estimator.pipeline import Estimator, EstimatorOptions

        notes, ok, injected, rejected = [], True, 0, 0
        for name, age in H.AGES_S.items():
            stream = H.signed_capture(self.d[:3000], age)
            est = Estimator(EstimatorOptions(pad=self.h.default_options().pad, signing_key=H.KEY))
            for d in stream:
                est.feed(d)
            link = est.finish()["link"]
            taken = link["sensor_received"]
            ok &= (taken == 3000) if age <= 60 else (taken == 0)
            if age > 60:
                injected += len(stream)
                rejected += link["replayed"]
            notes.append(f"{name}: {taken} taken")
        self.row("signed replays aged 0 s / 30 s / 2 min / 24 h", injected, rejected, 0, 0, None, ok, ", ".join(notes))

    def interleaved(self):
        """A second stream with the same ids, 8 s behind, interleaved in bursts of 1-5 datagrams."""
        import random

        rng = random.Random(self.seed)
        a, lag = self.d, 8000
        seq, ia, ib = [], lag, 0
        while ia < len(a) and ib < len(a) - lag:
            n = rng.randint(1, 5)
            if rng.random() < 0.5:
                seq += a[ia:ia + n]
                ia += n
            else:
                seq += a[ib:ib + n]
                ib += n
        _e, s = self.h.feed(seq)
        link = s["link"]
        ok = link["sensor_lost"] == 0
        self.row("second stream, same ids, 8 s behind, interleaved", ib, link["sensor_late"] + link["sensor_implausible_time"],
                 link["sensor_lost"], 0, s["position_rms_m"], ok,
                 f"{link['restarts']} restarts, {link['timeline_switches']} timeline switches (a limit: sign the link)")


def print_table(rows: list[dict], markdown: bool) -> None:
    head = ["scenario", "injected", "rejected", "loss counted / actual", "pos RMS m", "result", "notes"]
    body = [[r["scenario"], _fmt(r["injected"]), _fmt(r["rejected"]), f"{_fmt(r['lost'])} / {_fmt(r['actual'])}",
             _fmt(r["rms"]), "PASS" if r["ok"] else "FAIL", r.get("note", "")] for r in rows]
    if markdown:
        print("| " + " | ".join(head) + " |")
        print("|" + "|".join("---" for _ in head) + "|")
        for b in body:
            print("| " + " | ".join(b) + " |")
        return
    w = [max(len(str(x[i])) for x in [head] + body) for i in range(len(head))]
    print("  ".join(h.ljust(w[i]) for i, h in enumerate(head)))
    print("  ".join("-" * w[i] for i in range(len(head))))
    for b in body:
        print("  ".join(str(x).ljust(w[i]) for i, x in enumerate(b)))


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="python tools/bench.py faults", description=__doc__.split("\n\n")[0])
    p.add_argument("--flight", action="store_true", help="the whole default flight (default: 20 s, 4 s on the rail)")
    p.add_argument("--fuzz", type=int, default=100_000, help="fuzz datagrams (default 100000)")
    p.add_argument("--seed", type=int, default=1, help="fault model seed")
    p.add_argument("--markdown", action="store_true", help="print the table as Markdown")
    a = p.parse_args(argv)

    import harness
    import faultproxy as fp
    import test_hostile_gps as T

    t0, c0 = time.monotonic(), time.process_time()
    with tempfile.TemporaryDirectory(prefix="bench-faults-") as tmp:
        if a.flight:
            datagrams, emu = harness.capture_stream(None, Path(tmp), seed=0, timeout=900)
        else:
            datagrams, emu = harness.capture_stream(20.0, Path(tmp), seed=0,
                                                    extra=["--config", str(harness.QUICK_CONFIG)])
    print(f"captured {len(datagrams)} datagrams ({emu['sim_time_s']:.1f} s of flight) from rockethil emulate "
          f"in {time.monotonic() - t0:.1f} s", file=sys.stderr)
    b = Bench(datagrams, a.seed)
    t_jump = next(t for t in sorted({t for d in datagrams for _m, t, _e in fp.gps_keys(d)}) if t >= T.JUMP_T_S * 1e6) * 1e-6
    b.run("clean", b.clean)
    b.run("loss", lambda: b.faulted("20 % loss + 2 % duplicates + reorder <= 20 ms",
                                    fp.FaultSpec(drop=0.2, duplicate=0.02, reorder=0.05, reorder_window_s=0.02)))
    b.run("bursts", lambda: b.faulted("loss bursts of 20-200 datagrams", fp.FaultSpec(burst=0.002, burst_len=(20, 200)),
                                      exact_loss=False))
    b.run("corrupt", lambda: b.faulted("5 % bytes flipped + 5 % truncated", fp.FaultSpec(flip=0.05, truncate=0.05),
                                       exact_loss=False))
    b.run("gap", b.gap)
    b.run("fuzz", lambda: b.fuzz(a.fuzz))
    b.run("jump", lambda: b.gps("GPS 1 km jump (one fix)", lambda t: (1000.0, 0, 0, 0) if abs(t - t_jump) < 1e-7 else None,
                                RMS_LIMIT_M, 1))
    b.run("jump2", lambda: b.gps("GPS 1 km jump (held)", lambda t: (1000.0, 0, 0, 0) if t >= t_jump - 1e-7 else None,
                                 10.0, 1))
    b.run("spoof", b.spoof)
    b.run("signing", b.signing)
    b.run("restart", b.restart)
    b.run("midflight", b.midflight)
    b.run("foreign_first", b.foreign_first)
    b.run("signed_ages", b.signed_ages)
    b.run("interleaved", b.interleaved)
    print_table(b.rows, a.markdown)
    n_fail = sum(not r["ok"] for r in b.rows)
    print(f"\n{len(b.rows) - n_fail}/{len(b.rows)} pass; {time.monotonic() - t0:.0f} s wall, "
          f"{time.process_time() - c0:.0f} s CPU in this process (a clean feed of the stream: {b.feed_cpu_s:.1f} s)")
    return 0 if n_fail == 0 else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
