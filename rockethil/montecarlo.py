"""`rockethil montecarlo`: dispersed offline runs on dask.distributed; table, summary and plots.

    rockethil montecarlo --runs N [--config FILE] [--workers K | --scheduler tcp://HOST:8786] --out DIR [--seed S]

Each run disperses the configuration with the `[montecarlo]` table (see `rockethil.dispersion`)
and flies it offline in one worker process (`rockethil.offline.run_dispersed`: simulator,
sensors, MAVLink encoding and the estimator, no sockets). Runs go to a dask.distributed cluster:
a `LocalCluster` of K single-threaded worker processes by default, or an existing scheduler. Run
`i` of base seed `S` is a function of (S, i) only, so it comes out the same on any worker.

Output folder:
- ``runs.parquet``: one row per run (run, seed, status, error, worker, wall_s, ``in.*`` dispersed
  inputs, apogee, impact point, maximum speed, navigation errors, NEES);
- ``summary.json``: percentiles, the 95 % impact ellipse, the NEES consistency check, failures;
- ``impact.png``, ``apogee.png``, ``errors.png``.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path

from rockethil.errors import UserError

DEFAULT_RUNS = 20


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--runs", metavar="N", type=int, default=None,
                        help=f"number of runs (default: montecarlo.runs of the configuration, else {DEFAULT_RUNS})")
    parser.add_argument("--config", metavar="FILE", default=None, help="configuration (default: the built-in thesis rocket)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--workers", metavar="K", type=int, default=None,
                       help="local cluster of K worker processes, one thread each (default: the CPU count)")
    where.add_argument("--scheduler", metavar="ADDR", default=None, help="existing dask scheduler, e.g. tcp://HOST:8786")
    parser.add_argument("--out", metavar="DIR", required=True, help="output folder")
    parser.add_argument("--seed", metavar="S", type=int, default=None, help="base seed (default: montecarlo.seed, else 0)")
    parser.add_argument("--first", metavar="I", type=int, default=0, help="index of the first run: to extend the "
                        "study in --out (the new runs are added to its runs.parquet; runs already in it are refused)")
    parser.add_argument("--force", action="store_true", help="replace the study already in --out")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def prepare(config: str | None, runs: int | None, seed: int | None):
    """Load and check everything before any worker starts: (raw config, montecarlo config, runs, seed).

    Run 0's dispersed configuration is built and read by the simulator's and the sensors' loaders, so a
    bad key path or a dispersion that produces an invalid value is a one-line error now, not N failed runs.
    """
    from rockethil import dispersion
    from rockethil.config import RawConfig, check_config, load_config

    raw = load_config(config)
    mc = dispersion.load_montecarlo_config(raw)
    n = runs if runs is not None else (mc.runs or DEFAULT_RUNS)
    if n < 1:
        raise UserError(f"--runs {n}: expected an integer >= 1")
    base = seed if seed is not None else mc.seed
    if base < 0:
        raise UserError(f"--seed {base}: expected an integer >= 0")
    values = dispersion.sample_run(mc.dispersions, base, 0)
    trial = RawConfig(data=dispersion.apply_values(raw.data, mc.dispersions, values), path=raw.path, directory=raw.directory)
    check_config(trial)
    return raw, mc, n, base


def _client(workers: int | None, scheduler: str | None):
    """(client, cluster or None). Local cluster: `local_cluster`."""
    from distributed import Client

    if scheduler is not None:
        try:
            return Client(scheduler, timeout="10s"), None
        except (OSError, TimeoutError) as exc:
            raise UserError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
        except ValueError as exc:
            raise UserError(f"--scheduler {scheduler}: not a scheduler address ({exc}); expected tcp://HOST:PORT") from None
    import os

    k = workers if workers is not None else max(1, os.cpu_count() or 1)
    if k < 1:
        raise UserError(f"--workers {k}: expected an integer >= 1")
    cluster = local_cluster(k)
    return Client(cluster), cluster


#: dask settings of the local cluster:
#: - hand a worker its next run only when it is free (the default worker-saturation 1.1 sends a one-thread
#:   worker two tasks, so near the end of a study a run can wait behind another on a busy worker while a
#:   second worker idles);
#: - glibc malloc in the worker processes: dask's default MALLOC_TRIM_THRESHOLD_=65536 also switches off
#:   glibc's adaptive mmap threshold, so every array above 128 KiB is a fresh mmap whose pages fault in on
#:   first use and go back to the kernel when freed: a run of the thesis flight then takes about 60,000 page
#:   faults and half again its CPU time. Arrays up to 32 MiB come from the heap and up to 128 MiB of free
#:   heap stay with the worker instead.
CLUSTER_CONFIG = {
    "distributed.scheduler.worker-saturation": 1.0,
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": 128 << 20,
    "distributed.nanny.pre-spawn-environ.MALLOC_MMAP_THRESHOLD_": 32 << 20,
}


def local_cluster(workers: int):
    """A `LocalCluster` of `workers` single-threaded worker processes on 127.0.0.1, no dashboard, its
    scheduler handing out runs one at a time, the workers' malloc set for large arrays (`CLUSTER_CONFIG`)."""
    import logging
    import warnings

    import dask
    from distributed import LocalCluster

    with warnings.catch_warnings(), dask.config.set(CLUSTER_CONFIG):
        # "Port 8787 is already in use": another cluster on this machine; harmless
        warnings.filterwarnings("ignore", message="Port .* is already in use", category=UserWarning)
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                            host="127.0.0.1", silence_logs=logging.ERROR)


def run_study(raw, mc, runs: int, base: int, client, *, first: int = 0, progress: bool = True,
              interrupted=None) -> list[dict]:
    """Submit runs first..first+runs-1 and collect one row per run (errors included).

    `interrupted()` (optional) is polled between results: when it turns true the runs still pending are
    cancelled and the rows collected so far are returned.
    """
    from distributed import as_completed

    from rockethil.offline import run_dispersed

    data = client.scatter(raw.data, broadcast=True)  # sent to each worker once, not with every run
    directory = str(raw.directory)
    futures = {}
    for i in range(first, first + runs):
        f = client.submit(run_dispersed, data, directory, base, i, key=f"rockethil-run-{base}-{i}-{time.time_ns()}", pure=False)
        futures[f] = i
    rows = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=runs, unit="run", desc="monte carlo", file=sys.stderr, dynamic_ncols=True)
    failed = 0
    done = as_completed(futures)
    try:
        while not done.is_empty():
            if interrupted is not None and interrupted():
                break
            if not done.has_ready():
                time.sleep(0.1)
                continue
            for fut in done.next_batch(block=False):
                i = futures[fut]
                try:
                    row = fut.result()
                except Exception as exc:  # noqa: BLE001 - a worker lost mid-run, etc.
                    row = {"run": i, "status": "error", "error": f"{type(exc).__name__}: {exc}".replace("\n", " ")[:500]}
                if row.get("status") != "ok":
                    failed += 1
                rows.append(row)
                if bar is not None:
                    bar.set_postfix(failed=failed)
                    bar.update(1)
    finally:
        if bar is not None:
            bar.close()
        pending = [f for f in futures if not f.done()]
        if pending:
            client.cancel(pending)
    return rows


def write_outputs(rows: list[dict], out: Path, meta: dict) -> dict:
    """runs.parquet, summary.json and the plots; returns the summary."""
    from rockethil import study

    out.mkdir(parents=True, exist_ok=True)
    study.write_table(rows, out / "runs.parquet", metadata={"rockethil.study": json.dumps(meta)})
    summary = study.summarize(rows, meta=meta)
    tmp = out / "summary.json.part"
    tmp.write_text(json.dumps(summary, indent=2, default=float) + "\n")
    tmp.replace(out / "summary.json")
    study.plot_impacts(rows, summary["impact_ellipse"], out / "impact.png")
    study.plot_apogee(rows, out / "apogee.png")
    study.plot_errors(rows, summary["nees_consistency"], out / "errors.png")
    return summary


def _print_summary(summary: dict, out: Path) -> None:
    print(f"runs: {summary['runs']}  succeeded: {summary['succeeded']}  failed: {summary['failed']}")
    for f in summary["failures"][:5]:
        print(f"  run {f['run']} failed: {f['error']}")
    o = summary["outputs"]
    for key, label, unit in (("apogee_m", "apogee", "m"), ("max_speed_mps", "max speed", "m/s"),
                             ("impact_range_m", "impact range", "m"), ("position_rms_m", "position RMS", "m"),
                             ("velocity_rms_mps", "velocity RMS", "m/s"), ("nees_mean", "mean NEES", "")):
        if key in o:
            d = o[key]
            print(f"  {label:<13} p5 {d['p5']:10.2f}  p50 {d['p50']:10.2f}  p95 {d['p95']:10.2f} {unit}")
    e = summary["impact_ellipse"]
    if e:
        print(f"  {'impact' if e['points'] == 'impact' else 'end-point (no run landed)'} 95 % ellipse: {e['semi_major_m']:.1f} x {e['semi_minor_m']:.1f} m, major axis azimuth "
              f"{e['major_axis_azimuth_deg']:.1f} deg, centre N {e['mean_ne_m'][0]:.1f} E {e['mean_ne_m'][1]:.1f} m")
    n = summary["nees_consistency"]
    if n.get("available"):
        print(f"  NEES: mean {n['mean_nees']:.3f}, 95 % band [{n['band'][0]:.3f}, {n['band'][1]:.3f}] "
              f"(dof {n['dof']}, {n['runs']} runs): {n['verdict']}")
    print(f"output: {out}/ (runs.parquet, summary.json, impact.png, apogee.png, errors.png)")


def earlier_runs(out: Path, first: int, runs: int, base: int, force: bool) -> list[dict]:
    """The rows of the study already in `out` that this one extends ([] if none, or with --force).

    A study table is never replaced silently: without --force, runs.parquet in `out` is extended when
    the new runs first..first+runs-1 are all new to it and the base seed is the same; otherwise refused."""
    path = out / "runs.parquet"
    if force or not path.exists():
        return []
    try:
        import pyarrow.parquet as pq

        table = pq.read_table(path)
    except Exception as exc:  # unreadable, not Parquet
        raise UserError(f"--out {out}: runs.parquet there cannot be read ({exc}); --force replaces it") from None
    meta = {}
    try:
        meta = json.loads((table.schema.metadata or {}).get(b"rockethil.study", b"{}"))
    except ValueError:
        pass
    rows = table.to_pylist()
    have = sorted(int(r["run"]) for r in rows if r.get("run") is not None)
    if first == 0 and have:
        raise UserError(f"--out {out}: holds a study of {len(have)} runs already (runs.parquet); --first "
                        f"{have[-1] + 1} extends it, --force replaces it")
    clash = sorted(set(have) & set(range(first, first + runs)))
    if clash:
        raise UserError(f"--out {out}: runs {clash[0]}..{clash[-1]} are in its runs.parquet already "
                        f"(it holds {have[0]}..{have[-1]}); --first {have[-1] + 1} extends it, --force replaces it")
    if meta.get("base_seed") is not None and int(meta["base_seed"]) != base:
        raise UserError(f"--out {out}: its study has base seed {meta['base_seed']}, not {base}: runs of two seeds "
                        "do not make one study (--seed, or --force to replace it)")
    return rows


def main(args) -> int:
    if args.runs is not None and args.runs < 1:
        raise UserError(f"--runs {args.runs}: expected an integer >= 1")
    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers {args.workers}: expected an integer >= 1")
    if args.first < 0:
        raise UserError(f"--first {args.first}: expected an integer >= 0")
    if args.config is not None and not Path(args.config).is_file():
        raise UserError(f"--config {args.config}: no such file")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: exists and is not a folder")
    raw, mc, runs, base = prepare(args.config, args.runs, args.seed)
    earlier = earlier_runs(out, args.first, runs, base, getattr(args, "force", False))
    try:  # a destination that cannot be written fails now, not after the study
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {out}: cannot create the folder ({exc.strerror})") from None
    import os

    if not os.access(out, os.W_OK | os.X_OK):
        raise UserError(f"--out {out}: cannot write (permission denied)")
    client, cluster = _client(args.workers, args.scheduler)
    # Ctrl-C / SIGTERM: stop collecting, cancel what is pending, write what has finished
    stop: list[int] = []
    old = {sig: signal.signal(sig, lambda signum, _f: stop.append(signum)) for sig in (signal.SIGINT, signal.SIGTERM)}
    t0 = time.perf_counter()
    try:
        n_workers = len(client.scheduler_info().get("workers", {}))
        where = args.scheduler or f"local cluster of {n_workers} worker processes"
        print(f"rockethil montecarlo: {runs} runs, base seed {base}, {len(mc.dispersions)} dispersions, on {where}",
              file=sys.stderr)
        rows = run_study(raw, mc, runs, base, client, first=args.first, progress=not args.no_progress,
                         interrupted=lambda: bool(stop))
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
        client.close()
        if cluster is not None:
            cluster.close()
    if stop:
        print(f"rockethil montecarlo: {signal.Signals(stop[0]).name}: stopped after {len(rows)} of {runs} runs; "
              f"writing those", file=sys.stderr)
    wall = time.perf_counter() - t0
    meta = {
        "config": str(raw.path) if raw.path else "built-in thesis",
        "base_seed": base,
        "first_run": args.first,
        "runs_requested": runs,
        "scheduler": args.scheduler,
        "workers": n_workers,
        "dispersions": [d.name for d in mc.dispersions],
        "default_dispersions_skipped": list(mc.skipped),
        "wall_s": wall,
        "runs_per_minute": 60.0 * len(rows) / wall if wall > 0 else None,
    }
    meta["interrupted"] = bool(stop)
    if not rows:
        return 128 + stop[0] if stop else 1
    if earlier:
        meta["extends"] = len(earlier)
    summary = write_outputs(sorted(earlier + rows, key=lambda r: r.get("run", 0)), out, meta)
    _print_summary(summary, out)
    if stop:
        return 128 + stop[0]
    return 0 if summary["succeeded"] > 0 else 1
