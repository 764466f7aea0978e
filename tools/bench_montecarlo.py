"""Benchmark: Monte Carlo throughput on dask.distributed with 1 and 2 workers.

    python tools/bench.py montecarlo [--runs N] [--config FILE] [--workers 1,2] [--seed S]

Each measured run is a full offline run (`rockethil.offline.run_dispersed`: dispersed simulator,
sensors, MAVLink encoding and the estimator) of the configuration's `[montecarlo]` study. For each
worker count K a fresh local cluster of K single-threaded processes is started as `rockethil montecarlo`
starts it (`rockethil.montecarlo.local_cluster`: a worker gets its next run when it is free); every worker first
flies one warm-up run (imports, numba compilation/cache loading), then the same N*K_max runs (run
indices 0 .. N*K_max - 1, whatever K) are timed from submission to the last result, so every K flies
exactly the same flights (dispersed flights differ in length; different runs per K would bias the
ratio). Prints runs per minute for each K and the parallel efficiency E_K = rate_K / (K * rate_1)
(target: E_2 >= 85 %).

The figures depend on what else the machine runs: the load average before and after each
measurement and each run's CPU time are printed with them (a run's CPU time barely changes with
contention, its wall time does); on a shared machine, say so next to the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path


def _parse(argv):
    p = argparse.ArgumentParser(prog="python tools/bench.py montecarlo", description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=10, help="timed runs per worker of the largest worker count "
                   "(default 10: on 2 workers the 20 runs of a default study): every worker count flies the same runs")
    p.add_argument("--config", default=None, help="configuration (default: the built-in thesis rocket)")
    p.add_argument("--workers", default="1,2", help="comma-separated worker counts (default 1,2)")
    p.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    p.add_argument("--json", default=None, metavar="FILE", help="also write the figures as JSON")
    return p.parse_args(argv)


def measure(raw, base: int, workers: int, n: int) -> dict:
    """Time runs 0 .. n - 1 on a fresh local cluster of `workers` processes, set up as `rockethil
    montecarlo` sets it up (`rockethil.montecarlo.local_cluster`, the configuration scattered to the
    workers once), after one warm-up run per worker."""
    from distributed import Client, wait

    from rockethil.montecarlo import local_cluster
    from rockethil.offline import run_dispersed

    with local_cluster(workers) as cluster, Client(cluster) as client:
        client.wait_for_workers(workers)
        addrs = sorted(client.scheduler_info()["workers"])
        data = client.scatter(raw.data, broadcast=True)
        warm = [client.submit(run_dispersed, data, str(raw.directory), base, 10_000 + k, workers=[a],
                              allow_other_workers=False, pure=False) for k, a in enumerate(addrs)]
        wait(warm)
        warm_rows = [f.result() for f in warm]
        load0 = os.getloadavg()[0]
        t0 = time.perf_counter()
        futs = [client.submit(run_dispersed, data, str(raw.directory), base, i, pure=False) for i in range(n)]
        rows = client.gather(futs)
        wall = time.perf_counter() - t0
        load1 = os.getloadavg()[0]
    ok = [r for r in rows if r.get("status") == "ok"]
    errors = [r.get("error") for r in rows + warm_rows if r.get("status") != "ok"]
    per_run = sorted(r["wall_s"] for r in ok)
    cpu = sorted(r["cpu_s"] for r in ok if "cpu_s" in r)
    return {
        "run_cpu_s_median": cpu[len(cpu) // 2] if cpu else None,
        "cpu_busy": (sum(cpu) / (workers * wall)) if cpu else None,
        "workers": workers,
        "runs": n,
        "ok": len(ok),
        "errors": errors[:3],
        "wall_s": wall,
        "runs_per_minute": 60.0 * n / wall,
        "run_wall_s_median": per_run[len(per_run) // 2] if per_run else None,
        "warmup_wall_s": [r.get("wall_s") for r in warm_rows],
        "loadavg_1min": [load0, load1],
    }


def main(argv) -> int:
    args = _parse(argv)
    from rockethil.config import load_config
    from rockethil.errors import UserError

    try:
        raw = load_config(args.config)
        from rockethil.dispersion import load_montecarlo_config

        load_montecarlo_config(raw)
        counts = [int(k) for k in args.workers.split(",")]
    except (UserError, ValueError) as exc:
        print(f"bench montecarlo: error: {exc}", file=sys.stderr)
        return 2
    print(f"Monte Carlo throughput: {args.runs} timed runs per worker, full offline runs "
          f"(sim + sensors + MAVLink + estimator), {os.cpu_count()} CPUs on this machine", flush=True)
    results = []
    n = max(counts) * args.runs
    for k in counts:
        r = measure(raw, args.seed, k, n)
        results.append(r)
        print(f"  {k} worker(s): {r['runs']} runs ({r['ok']} ok) in {r['wall_s']:.1f} s -> "
              f"{r['runs_per_minute']:.2f} runs/min (median run {r['run_wall_s_median'] or float('nan'):.2f} s wall, "
              f"{r['run_cpu_s_median'] or float('nan'):.2f} s CPU; workers busy {100 * (r['cpu_busy'] or 0):.0f} % of "
              f"their wall time; load average {r['loadavg_1min'][0]:.1f} -> {r['loadavg_1min'][1]:.1f} "
              f"on {os.cpu_count()} CPUs)", flush=True)
        for e in r["errors"]:
            print(f"    failed run: {e}")
    base = next((r for r in results if r["workers"] == 1), None)
    if any(r["ok"] < r["runs"] or r["errors"] for r in results):
        print("  parallel efficiency: not computed (some runs failed; fix them first)")
    elif base is not None:
        for r in results:
            if r["workers"] > 1:
                eff = r["runs_per_minute"] / (r["workers"] * base["runs_per_minute"])
                r["efficiency"] = eff
                verdict = "meets" if eff >= 0.85 else "below"
                print(f"  parallel efficiency on {r['workers']} workers: {100 * eff:.1f} % ({verdict} the 85 % target)")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    ok = all(r["ok"] == r["runs"] for r in results)
    return 0 if ok else 1
