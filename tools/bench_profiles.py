"""`python tools/bench.py ekf --profiles [--seeds N] [--jobs J] [--only NAME,...] [--seed0 S] [--json FILE]
[--table FILE] [--no-survey-cases]`: the estimator's accuracy and consistency on the profile suite.

Each profile `configs/profiles/NAME.toml` is flown N times (seeds S .. S+N-1) through the offline path
(`rockethil.offline.run_flight`: simulator -> sensors -> MAVLink -> estimator in one process, the code
`rockethil run` and the Monte Carlo run; the estimator is given the surveyed pad and launcher, true value
plus a survey error drawn from the seed with the `[launch.survey]` 1-sigmas, and the configuration's
sensor specification). Two survey cases fly the thesis profile with a given 2 m pad survey error and a
2 m survey sigma (north; up).

Printed per profile (over all truth comparisons from the filter's start, every run):
- position RMS / max (3-D, m), velocity RMS (m/s), tilt and heading RMS (deg): RMS over runs of each
  run's RMS (the RMS over all samples for runs of equal length), max over runs of each run's maximum;
- mean NEES (9 dof: attitude, velocity, position) over the runs with its two-sided 95 % chi-square band
  chi2inv(0.025, N n)/N .. chi2inv(0.975, N n)/N for N runs of n dof (reference/sensors.md, "Filter
  consistency"; each run's time-averaged NEES counts as one draw, the band of a single instant, which
  is the wider one);
- the share of samples whose error is outside +-3 sigma of the filter's covariance, per local NED axis of
  position, velocity and attitude (0.27 % for a consistent Gaussian filter);
- for a receiver that loses its fix under high g (|C f + g| above its dynamic model's limit, plus its
  reacquisition time): the worst axis's share outside +-3 sigma inside those intervals;
- pass/fail against the acceptance bars (`BARS`; `HIGHG_BARS` for profiles named ``highg*``; survey
  cases: the position RMS at most the survey error plus the receiver's 3-D 1-sigma).
Exit status 0 when every case passes, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PROFILE_DIR = ROOT / "configs" / "profiles"

#: the issue's acceptance bars (every profile, 30 seeds, default survey errors)
BARS = {"position_rms_m": 2.0, "position_max_m": 8.0, "velocity_rms_mps": 0.15, "tilt_rms_deg": 0.5,
        "heading_rms_deg": 1.0, "outside3": 0.01}
HIGHG_BARS = {**BARS, "position_rms_m": 5.0, "position_max_m": 25.0}
#: survey cases: (base profile, survey table, survey error m)
SURVEY_CASES = {
    "thesis+pad2m-north": ("thesis", {"pad_sigma_ned_m": [2.0, 2.0, 2.0], "pad_error_ned_m": [2.0, 0.0, 0.0]}),
    "thesis+pad2m-up": ("thesis", {"pad_sigma_ned_m": [2.0, 2.0, 2.0], "pad_error_ned_m": [0.0, 0.0, -2.0]}),
}
AXES = tuple(f"{q}_{ax}" for q in ("pos", "vel", "att") for ax in "ned")
FIGS = ("position_rms_m", "position_max_m", "velocity_rms_mps", "tilt_rms_deg", "heading_rms_deg", "nees_mean")


def _flight(job: tuple[str, str, dict | None, int]) -> dict:
    """One seeded flight of one case; its figures (a row)."""
    from rockethil.config import load_config
    from rockethil.offline import run_flight

    case, path, survey, seed = job
    t0 = time.perf_counter()
    raw = load_config(path, overrides={"launch": {"survey": survey}} if survey else None)
    row: dict = {"case": case, "seed": seed}
    try:
        summary, truth = run_flight(raw, seed)
    except Exception as exc:  # noqa: BLE001 - a failed flight is a result of the benchmark
        row["error"] = f"{type(exc).__name__}: {exc}"[:300]
        return row
    for k in FIGS:
        row[k] = float(summary.get(k, math.nan))
    row["nees_dof"] = int(summary.get("nees_dof", 9))
    for ax in AXES:
        row[f"outside3_{ax}"] = float(summary.get(f"outside3_{ax}", math.nan))
    row["samples"] = float(summary.get("outside3_samples", summary.get("samples", 0)) or 0)
    for k in ("outside3_gpsloss_max", "outside3_gpsloss_samples"):
        row[k] = float(summary[k]) if k in summary else None
    row["gps_accel_loss_s"] = truth.get("gps_accel_loss_s")
    row["max_specific_force_g"] = truth.get("max_specific_force_g")
    sensors = summary.get("sensors") or {}
    for kind in ("gps_pos", "gps_vel", "baro", "mag"):
        c = sensors.get(kind) or {}
        row[f"{kind}_nis"] = c.get("nis_mean")
        row[f"{kind}_rejected"] = c.get("rejected")
    sv = summary.get("survey") or {}
    row["survey_pad_error_ned_m"] = sv.get("pad_error_ned_m")
    row["survey_launcher_error_deg"] = sv.get("launcher_error_deg")
    row["max_mach"] = truth.get("max_mach")
    row["wall_s"] = time.perf_counter() - t0
    return row


def _gps_sigma_3d(path: str) -> float:
    """The primary receiver's 3-D position 1-sigma (m) of a configuration."""
    from emulator.sensors.config import load_sensor_config
    from rockethil.config import load_config

    g = load_sensor_config(load_config(path)).gps[0]
    return math.sqrt(2 * g.horizontal_accuracy_m**2 + g.vertical_accuracy_m**2)


def aggregate(rows: list[dict]) -> dict:
    """Figures of one case over its runs (see the module docstring)."""
    import numpy as np
    from scipy.stats import chi2

    ok = [r for r in rows if "error" not in r]
    out: dict = {"runs": len(ok), "failed": len(rows) - len(ok)}
    if not ok:
        return out
    for k in ("position_rms_m", "velocity_rms_mps", "tilt_rms_deg", "heading_rms_deg"):
        out[k] = float(np.sqrt(np.nanmean(np.array([r[k] for r in ok]) ** 2)))
    out["position_max_m"] = float(np.nanmax([r["position_max_m"] for r in ok]))
    n, dof = len(ok), ok[0]["nees_dof"]
    out["nees_mean"] = float(np.nanmean([r["nees_mean"] for r in ok]))
    out["nees_dof"] = dof
    out["nees_band"] = [float(chi2.ppf(0.025, n * dof) / n), float(chi2.ppf(0.975, n * dof) / n)]
    w = np.array([max(r["samples"], 1.0) for r in ok])
    for ax in AXES:
        v = np.array([r[f"outside3_{ax}"] for r in ok])
        good = np.isfinite(v)
        out[f"outside3_{ax}"] = float(np.sum(v[good] * w[good]) / np.sum(w[good])) if good.any() else math.nan
    loss = [(r["outside3_gpsloss_max"], r["outside3_gpsloss_samples"]) for r in ok
            if r.get("outside3_gpsloss_max") is not None and r.get("outside3_gpsloss_samples")]
    if loss:  # each run's worst axis during its high-g fix loss, sample-weighted over the runs
        out["outside3_gpsloss_max"] = float(sum(v * n for v, n in loss) / sum(n for _, n in loss))
        out["gps_accel_loss_s"] = float(np.mean([r["gps_accel_loss_s"] for r in ok if r.get("gps_accel_loss_s")]))
    out["max_specific_force_g"] = float(np.nanmax([r.get("max_specific_force_g") or math.nan for r in ok]))
    out["max_mach"] = float(np.nanmax([r.get("max_mach") or math.nan for r in ok]))
    for kind in ("gps_pos", "gps_vel", "baro", "mag"):
        nis = [r[f"{kind}_nis"] for r in ok if r.get(f"{kind}_nis") is not None]
        rej = [r[f"{kind}_rejected"] for r in ok if r.get(f"{kind}_rejected") is not None]
        out[f"{kind}_nis"] = float(np.mean(nis)) if nis else None
        out[f"{kind}_rejected_per_run"] = float(np.mean(rej)) if rej else None
    return out


def verdict(case: str, agg: dict, bars: dict) -> list[str]:
    """The bars `agg` misses (empty: pass)."""
    if not agg.get("runs"):
        return ["no run succeeded"]
    miss = []
    lo, hi = agg["nees_band"]
    if not lo <= agg["nees_mean"] <= hi:
        miss.append(f"NEES {agg['nees_mean']:.2f} outside [{lo:.2f}, {hi:.2f}]")
    for k in ("position_rms_m", "position_max_m", "velocity_rms_mps", "tilt_rms_deg", "heading_rms_deg"):
        if k in bars and not agg[k] <= bars[k]:
            miss.append(f"{k} {agg[k]:.3f} > {bars[k]:g}")
    worst = max(AXES, key=lambda ax: agg[f"outside3_{ax}"] if agg[f"outside3_{ax}"] == agg[f"outside3_{ax}"] else -1)
    if not agg[f"outside3_{worst}"] <= bars["outside3"]:
        bad = [ax for ax in AXES if agg[f"outside3_{ax}"] > bars["outside3"]]
        miss.append("outside 3 sigma > 1 %: " + ", ".join(f"{ax} {100 * agg[f'outside3_{ax}']:.1f} %" for ax in bad))
    if "outside3_gpsloss_max" in agg and not agg["outside3_gpsloss_max"] <= bars["outside3"]:
        miss.append(f"outside 3 sigma during the high-g GPS loss ({agg['gps_accel_loss_s']:.1f} s): worst axis "
                    f"{100 * agg['outside3_gpsloss_max']:.1f} %")
    if agg["failed"]:
        miss.append(f"{agg['failed']} flights failed")
    return miss


def format_table(results: dict, seeds: int) -> str:
    lines = [f"python tools/bench.py ekf --profiles --seeds {seeds}  (offline path, default survey errors drawn per seed)",
             "",
             f"{'case':<22} {'runs':>4} {'pos RMS':>7} {'pos max':>7} {'vel RMS':>7} {'tilt':>6} {'head':>6} "
             f"{'NEES':>7} {'95 % band':>13}  outside 3 sigma %: pos N/E/D | vel N/E/D | att N/E/D   verdict"]
    for case, res in results.items():
        a = res["agg"]
        if not a.get("runs"):
            lines.append(f"{case:<22} {0:>4}  all flights failed: {res['errors'][:1]}")
            continue
        out3 = " | ".join("/".join(f"{100 * a[f'outside3_{q}_{ax}']:.1f}" for ax in "ned") for q in ("pos", "vel", "att"))
        band = f"[{a['nees_band'][0]:.2f},{a['nees_band'][1]:.2f}]"
        v = "PASS" if not res["miss"] else "FAIL"
        lines.append(f"{case:<22} {a['runs']:>4} {a['position_rms_m']:7.3f} {a['position_max_m']:7.2f} "
                     f"{a['velocity_rms_mps']:7.3f} {a['tilt_rms_deg']:6.3f} {a['heading_rms_deg']:6.3f} "
                     f"{a['nees_mean']:7.2f} {band:>13}  {out3}   {v}")
    lines.append("")
    lines.append("units: m, m, m/s, deg, deg; NEES on 9 dof. Misses and NIS per sensor (mean NIS, rejected updates per run):")
    for case, res in results.items():
        a = res["agg"]
        nis = ", ".join(f"{k} {a[f'{k}_nis']:.2f} ({a[f'{k}_rejected_per_run']:.0f} rej)" for k in ("gps_pos", "gps_vel", "baro", "mag")
                        if a.get(f"{k}_nis") is not None and a.get(f"{k}_rejected_per_run") is not None)
        flight = f"peak {a['max_specific_force_g']:.1f} g, Mach {a['max_mach']:.2f}" if a.get("runs") else ""
        if "outside3_gpsloss_max" in a:
            flight += (f", high-g GPS loss {a['gps_accel_loss_s']:.1f} s: worst axis outside 3 sigma "
                       f"{100 * a['outside3_gpsloss_max']:.1f} %")
        lines.append(f"  {case} ({flight}): {'; '.join(res['miss']) or 'all bars met'}")
        if nis:
            lines.append(f"    NIS: {nis}")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python tools/bench.py ekf --profiles")
    ap.add_argument("--seeds", type=int, default=30, help="seeded flights per profile (default 30)")
    ap.add_argument("--seed0", type=int, default=0, help="first seed")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes")
    ap.add_argument("--only", default=None, help="comma-separated case names (profiles and survey cases)")
    ap.add_argument("--no-survey-cases", action="store_true", help="the profiles only")
    ap.add_argument("--json", default=None, metavar="FILE", help="write every run's row and the aggregates")
    ap.add_argument("--table", default=None, metavar="FILE", help="write the printed table to FILE as well")
    a = ap.parse_args(argv)
    if a.seeds < 1 or a.jobs < 1:
        ap.error("--seeds and --jobs must be >= 1")
    cases: dict[str, tuple[str, dict | None]] = {p.stem: (str(p), None) for p in sorted(PROFILE_DIR.glob("*.toml"))}
    if not a.no_survey_cases:
        for name, (base, survey) in SURVEY_CASES.items():
            cases[name] = (str(PROFILE_DIR / f"{base}.toml"), survey)
    if a.only:
        want = [w.strip() for w in a.only.split(",") if w.strip()]
        unknown = [w for w in want if w not in cases]
        if unknown:
            ap.error(f"--only {','.join(unknown)}: unknown case, expected some of {', '.join(cases)}")
        cases = {k: v for k, v in cases.items() if k in want}
    jobs = [(name, path, survey, a.seed0 + i) for i in range(a.seeds) for name, (path, survey) in cases.items()]
    t0 = time.perf_counter()
    rows: list[dict] = []

    def note(r: dict) -> None:
        rows.append(r)
        if "error" in r:
            print(f"  {r['case']} seed {r['seed']}: FAILED {r['error']}", flush=True)
        else:
            print(f"  {r['case']:<22} seed {r['seed']:3d}: pos {r['position_rms_m']:.3f}/{r['position_max_m']:.2f} m, vel "
                  f"{r['velocity_rms_mps']:.3f}, tilt {r['tilt_rms_deg']:.3f}, head {r['heading_rms_deg']:.3f}, NEES "
                  f"{r['nees_mean']:.2f}, worst out3 {100 * max(r[f'outside3_{ax}'] for ax in AXES):.1f} % "
                  f"({r['wall_s']:.0f} s)", flush=True)

    if a.jobs > 1:
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(a.jobs) as ex:
            for fut in as_completed([ex.submit(_flight, j) for j in jobs]):
                note(fut.result())
    else:
        for j in jobs:
            note(_flight(j))
    results = {}
    for name, (path, survey) in cases.items():
        mine = sorted((r for r in rows if r["case"] == name), key=lambda r: r["seed"])
        agg = aggregate(mine)
        bars = dict(HIGHG_BARS if name.startswith("highg") else BARS)
        if survey:
            err = math.sqrt(sum(v * v for v in survey.get("pad_error_ned_m", [0, 0, 0])))
            bars["position_rms_m"] = err + _gps_sigma_3d(path)
            bars.pop("position_max_m")
        results[name] = {"agg": agg, "bars": bars, "miss": verdict(name, agg, bars) if agg.get("runs") else ["no run"],
                         "errors": [r["error"] for r in mine if "error" in r]}
    text = format_table(results, a.seeds)
    print()
    print(text)
    print(f"\n{len(rows)} flights in {time.perf_counter() - t0:.0f} s on {a.jobs} worker processes "
          f"(load average {os.getloadavg()[0]:.1f})")
    if a.table:
        Path(a.table).write_text(text + "\n")
    if a.json:
        Path(a.json).write_text(json.dumps({"results": results, "runs": rows}, indent=2, default=float) + "\n")
    return 0 if all(not r["miss"] for r in results.values()) else 1
