"""`python tools/bench.py all [--out docs/benchmarks.md] [--only NAME,...] [--list]`: every benchmark, one table.

Runs each benchmark of `tools/bench.py` (and the NESC comparison) as its own process, one after the other,
reads its headline figures from what it prints (or from its JSON), and writes one Markdown table: each
figure with the command that measures it, its target, whether it meets it, and the date, commit and
machine calibration it was measured with. A rerun replaces the page; it keeps no history.

The machine calibration is the time per iteration of a plain Python loop (``for i: s += i``), measured
before and after the benchmarks (about 30-50 ns on an idle modern core), plus the core count and load
average: speed figures depend on the machine, accuracy figures do not.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_OUT = ROOT / "docs" / "benchmarks.md"


@dataclass
class Figure:
    what: str
    value: str
    target: str
    ok: bool | None  # None: no target to meet


@dataclass
class Bench:
    name: str
    argv: list[str]  # after `python`
    parse: Callable[[str, Path | None], list[Figure]]
    json_file: bool = False  # the bench writes JSON to a file given with --json
    timeout_s: float = 1800.0
    notes: list[str] = field(default_factory=list)


def _num(pattern: str, text: str, cast=float):
    m = re.search(pattern, text)
    if not m:
        raise ValueError(f"figure not found: /{pattern}/")
    return cast(m.group(1))


def _ge(v: float, t: float) -> bool:
    return v >= t


def _parse_sim(out: str, _) -> list[Figure]:
    rtf = _num(r"real-time factor \d+x \(cpu (\d+)x", out)
    step = _num(r"Simulation\.step\(\): wall [\d.]+ us/call, cpu ([\d.]+) us/call", out)
    return [Figure("simulator, thesis flight launch to impact, 1 kHz output (real-time factor, CPU)", f"{rtf:.0f}x", ">= 500x", rtf >= 500),
            Figure("simulator, `Simulation.step()` per call (CPU)", f"{step:.2f} us", "< 10 us", step < 10)]


def _parse_sensors(out: str, _) -> list[Figure]:
    x = _num(r"CPU \((\d+)x real time on one core; target", out)
    return [Figure("sensor suite, batch over the whole flight (CPU)", f"{x:.0f}x real time", ">= 2000x", x >= 2000)]


def _parse_link(out: str, _) -> list[Figure]:
    lost = _num(r"lost (\d+) \(target 0\)", out, int)
    p99 = _num(r"p99 ([\d.]+) ms \(target <= 0\.3\)", out)
    mx = _num(r"\(target <= 0\.3\), max ([\d.]+) ms", out)
    late_p99 = _num(r"lateness p99 ([\d.]+) us", out)
    late_max = _num(r"lateness p99 [\d.]+ us, max ([\d.]+) us", out)
    ls = _num(r"= ([\d.]+)x real time \(target >= 20x\)", out)
    return [Figure("real-time stream, 60 s: HIL_SENSOR datagrams lost", str(lost), "0", lost == 0),
            Figure("real-time stream: receive-interval jitter p99 / max", f"{p99:.3f} ms / {mx:.1f} ms", "p99 <= 0.3 ms", p99 <= 0.3),
            Figure("real-time stream: emulator pacing lateness p99 / max", f"{late_p99 / 1e3:.3f} ms / {late_max / 1e3:.1f} ms",
                   "p99 <= 0.3 ms, max <= 5 ms", late_p99 <= 300 and late_max <= 5000),
            Figure("lockstep against the test autopilot, PX4 profile (250 Hz, TCP)", f"{ls:.1f}x real time", ">= 20x", ls >= 20)]


def _ekf_replay(what: str):
    def parse(out: str, _) -> list[Figure]:
        r = json.loads(out[out.index("{"):])
        x = r["speed_x_cpu"]
        return [Figure(f"estimator replay, {what}, 1 kHz IMU, Rerun on (CPU)",
                       f"{x:.1f}x real time ({r['us_per_imu_cpu']:.1f} us per IMU sample)", ">= 200x", x >= 200)]
    return parse


def _parse_ekf_nees(out: str, _) -> list[Figure]:
    r = json.loads(out[out.index("{"):])
    a = r["rms_over_runs"]
    lo, hi = r["band_95"]
    n = r["runs"]
    return [Figure(f"estimator, thesis flight, {n} seeds: position RMS / max (3-D)",
                   f"{a['position_rms_m']:.3f} m / {a['position_max_m']:.3f} m", "<= 2 m / <= 8 m",
                   a["position_rms_m"] <= 2 and a["position_max_m"] <= 8),
            Figure(f"estimator, {n} seeds: velocity RMS", f"{a['velocity_rms_mps']:.3f} m/s", "<= 0.15 m/s", a["velocity_rms_mps"] <= 0.15),
            Figure(f"estimator, {n} seeds: tilt / heading RMS", f"{a['tilt_rms_deg']:.3f} deg / {a['heading_rms_deg']:.3f} deg",
                   "<= 0.5 deg / <= 1 deg", a["tilt_rms_deg"] <= 0.5 and a["heading_rms_deg"] <= 1),
            Figure(f"estimator, {n} seeds: mean NEES ({r['nees_dof']} dof)", f"{r['nees_mean']:.2f}",
                   f"inside [{lo:.2f}, {hi:.2f}]", bool(r["consistent"]))]


def _parse_profiles(_: str, path: Path | None) -> list[Figure]:
    """One row per case of `tools/bench_profiles.py`: accuracy, NEES and the worst axis outside 3 sigma."""
    res = json.loads(path.read_text())["results"]
    figs = []
    for name, r in res.items():
        a, bars = r["agg"], r["bars"]
        if not a.get("runs"):
            figs.append(Figure(f"profile {name}", "no run succeeded", "", False))
            continue
        lo, hi = a["nees_band"]
        axes = [k for k in a if k.startswith("outside3_") and k.count("_") == 2 and "gpsloss" not in k]
        worst = max(axes, key=lambda k: a[k] if a[k] == a[k] else -1.0)
        value = (f"pos {a['position_rms_m']:.2f} m RMS / {a['position_max_m']:.1f} m max, vel {a['velocity_rms_mps']:.3f} m/s, "
                 f"tilt {a['tilt_rms_deg']:.2f} / heading {a['heading_rms_deg']:.2f} deg, NEES {a['nees_mean']:.2f} "
                 f"[{lo:.2f}, {hi:.2f}], worst axis outside 3 sigma {100 * a[worst]:.1f} % ({worst[9:]})")
        target = (f"pos <= {bars['position_rms_m']:.3g} m" + (f" / {bars['position_max_m']:g} m" if "position_max_m" in bars else "")
                  + f", vel <= {bars.get('velocity_rms_mps', 0.15):g} m/s, NEES in band, <= 1 % outside")
        figs.append(Figure(f"estimator, profile `{name}`, {a['runs']} seeds", value, target, not r["miss"]))
    return figs


def _parse_montecarlo(_: str, path: Path | None) -> list[Figure]:
    rows = json.loads(path.read_text())
    one = next(r for r in rows if r["workers"] == 1)
    two = next((r for r in rows if r["workers"] == 2), None)
    figs = [Figure("Monte Carlo: full offline runs per minute, 1 worker", f"{one['runs_per_minute']:.1f}", ">= 60",
                   one["runs_per_minute"] >= 60)]
    if two is not None and "efficiency" in two:
        figs.append(Figure("Monte Carlo: parallel efficiency on 2 workers", f"{100 * two['efficiency']:.1f} %", ">= 85 %",
                           two["efficiency"] >= 0.85))
    return figs


def _parse_faults(out: str, _) -> list[Figure]:
    m = re.search(r"(\d+)/(\d+) pass", out)
    if not m:
        raise ValueError("figure not found: N/M pass")
    k, n = int(m.group(1)), int(m.group(2))
    return [Figure("fault scenarios on a captured emulator stream", f"{k}/{n} pass", "all pass", k == n)]


def _parse_nesc(out: str, _) -> list[Figure]:
    rows = [ln.split() for ln in out.splitlines() if re.match(r"\s*\d+\s+[\d.e+-]+", ln)]
    head = next(ln.split()[1:] for ln in out.splitlines() if ln.startswith("case"))
    worst = {k: max(float(r[1 + i]) for r in rows) for i, k in enumerate(head)}
    text = ", ".join(f"{k} {v:.2g}" for k, v in worst.items())
    return [Figure(f"NESC check-cases {', '.join(r[0] for r in rows)}: largest error against NASA's reference", text,
                   "inside the test tolerances", None)]


BENCHES = [
    Bench("nesc", ["tools/nesc_check.py"], _parse_nesc),
    Bench("sim", ["tools/bench.py", "sim"], _parse_sim),
    Bench("sensors", ["tools/bench.py", "sensors"], _parse_sensors),
    Bench("link", ["tools/bench.py", "link", "--duration", "60"], _parse_link),
    Bench("ekf", ["tools/bench.py", "ekf", "--json"], _ekf_replay("the committed 25 s recording")),
    Bench("ekf-flight", ["tools/bench.py", "ekf", "--flight", "--json"], _ekf_replay("the whole thesis flight")),
    Bench("ekf-nees", ["tools/bench.py", "ekf", "--nees-runs", "30", "--jobs", "2", "--json"], _parse_ekf_nees),
    Bench("profiles", ["tools/bench.py", "ekf", "--profiles", "--seeds", "30", "--jobs", "2"], _parse_profiles,
          json_file=True, timeout_s=5400.0),
    # the same profiles over 100 seeds: a consistent filter's error is correlated over a whole flight, so
    # the share outside 3 sigma of 30 runs moves with the one or two runs whose noise draw sits near 3 sigma
    Bench("profiles-100", ["tools/bench.py", "ekf", "--profiles", "--seeds", "100", "--jobs", "2",
                           "--no-survey-cases"], _parse_profiles, json_file=True, timeout_s=7200.0),
    Bench("montecarlo", ["tools/bench.py", "montecarlo"], _parse_montecarlo, json_file=True),
    Bench("faults", ["tools/bench.py", "faults"], _parse_faults),
]


def calibration_ns() -> float:
    """ns per iteration of a plain Python loop on this machine now."""
    best = float("inf")
    for _ in range(3):
        t = time.perf_counter()
        s = 0
        for i in range(1_000_000):
            s += i
        best = min(best, (time.perf_counter() - t) * 1e3)
    return best


def commit() -> str:
    try:
        sha = subprocess.run(["git", "rev-parse", "--short=10", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                             check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, capture_output=True,
                               text=True).stdout.strip()
        return sha + ("+local changes" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def run_bench(b: Bench) -> tuple[list[Figure], float, str | None]:
    """Run one benchmark; its figures, wall time, and an error text (None when it ran)."""
    argv = [sys.executable, *b.argv]
    jpath = None
    with tempfile.TemporaryDirectory() as td:
        if b.json_file:
            jpath = Path(td) / "bench.json"
            argv += ["--json", str(jpath)]
        t0 = time.perf_counter()
        try:
            p = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=b.timeout_s)
        except subprocess.TimeoutExpired:
            return [], time.perf_counter() - t0, f"timed out after {b.timeout_s:.0f} s"
        wall = time.perf_counter() - t0
        if p.returncode not in (0, 1):
            tail = (p.stderr or p.stdout).strip().splitlines()[-1:] or ["(no output)"]
            return [], wall, f"exit {p.returncode}: {tail[0][:200]}"
        try:
            return b.parse(p.stdout, jpath), wall, None
        except (ValueError, KeyError, StopIteration, json.JSONDecodeError, OSError) as exc:
            return [], wall, f"could not read its figures ({exc})"


def render(results: list[tuple[Bench, list[Figure], float, str | None]], meta: dict) -> str:
    lines = [
        "# Benchmarks",
        "",
        "Generated by `python tools/bench.py all` (`tools/bench_all.py`); a rerun replaces this page.",
        "",
        f"- date (UTC): {meta['date']}",
        f"- commit: `{meta['commit']}`",
        f"- machine: {meta['cores']} cores, Python {meta['python']}; calibration: a plain Python loop ran at "
        f"{meta['cal_before']:.0f} ns/iteration before the benchmarks and {meta['cal_after']:.0f} after "
        f"(about 30-50 on an idle modern core); load average {meta['load_before']:.2f} before, {meta['load_after']:.2f} after"
        + (f"; hypervisor steal {100 * meta['steal']:.1f} % of the machine's CPU time over the benchmarks (a virtual "
           "machine's CPU taken by its host: every speed figure is lower by about that share or more)"
           if meta.get("steal") is not None else ""),
        "",
        "Speed figures depend on the machine and on what else it runs; accuracy figures do not.",
        "",
        "| what | measured | target | meets | command |",
        "|---|---|---|---|---|",
    ]
    for b, figs, wall, err in results:
        cmd = "`python " + " ".join(b.argv) + "`"
        if err:
            lines.append(f"| {b.name} | not measured: {err} | | | {cmd} |")
        for f in figs:
            meets = "" if f.ok is None else ("yes" if f.ok else "**no**")
            lines.append(f"| {f.what} | {f.value} | {f.target} | {meets} | {cmd} |")
    lines.append("")
    lines.append("Wall time of each benchmark: " + ", ".join(f"{b.name} {w:.0f} s" for b, _, w, _ in results) + ".")
    return "\n".join(lines) + "\n"


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python tools/bench.py all", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(DEFAULT_OUT), help="Markdown page to write (default docs/benchmarks.md)")
    ap.add_argument("--only", default=None, help="comma-separated benchmark names (default: all)")
    ap.add_argument("--list", action="store_true", help="list the benchmarks and their commands")
    a = ap.parse_args(argv)
    names = [b.name for b in BENCHES]
    if a.list:
        for b in BENCHES:
            print(f"{b.name:12s} python {' '.join(b.argv)}")
        return 0
    chosen = BENCHES
    if a.only:
        want = [w.strip() for w in a.only.split(",") if w.strip()]
        bad = [w for w in want if w not in names]
        if bad:
            print(f"bench all: --only {','.join(bad)}: expected some of {','.join(names)}", file=sys.stderr)
            return 2
        chosen = [b for b in BENCHES if b.name in want]
    out = Path(a.out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        with open(out, "a"):
            pass
    except OSError as exc:
        print(f"bench all: --out {str(out)!r}: cannot write ({exc.strerror})", file=sys.stderr)
        return 2
    meta = {"date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M"), "commit": commit(),
            "cores": os.cpu_count(), "python": sys.version.split()[0],
            "cal_before": calibration_ns(), "load_before": os.getloadavg()[0]}
    from bench_link import cpu_times, steal_share

    cpu0 = cpu_times()
    results = []
    for b in chosen:
        print(f"bench all: {b.name}: python {' '.join(b.argv)} ...", flush=True)
        figs, wall, err = run_bench(b)
        results.append((b, figs, wall, err))
        for f in figs:
            print(f"  {f.what}: {f.value} (target {f.target})", flush=True)
        if err:
            print(f"  not measured: {err}", flush=True)
    meta["cal_after"], meta["load_after"] = calibration_ns(), os.getloadavg()[0]
    meta["steal"] = steal_share(cpu0, cpu_times())
    out.write_text(render(results, meta))
    print(f"bench all: wrote {out}")
    return 1 if any(err for *_, err in results) else 0
