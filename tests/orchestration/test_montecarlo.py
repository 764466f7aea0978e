"""`rockethil montecarlo` on real dask clusters: a LocalCluster, and a real `dask scheduler` with two
`dask worker` processes on 127.0.0.1; reproducibility of a run on different workers."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from rockethil import dispersion
from rockethil.config import load_config

DASK = shutil.which("dask", path=os.path.dirname(sys.executable)) or shutil.which("dask")

#: a study of the short flight, cut to 8 s (3 s on the rail, 5 s of powered flight), with a dispersion
#: that is invalid for some draws (final mass above the initial 33 kg): those runs must come back as
#: error rows, not end the study.
STUDY_TOML = """\
base = "{short}"

[simulation]
t_end_s = 8.0

[montecarlo]
seed = {seed}

[montecarlo.dispersions]
"motor.thrust_n" = {{ dist = "normal", sigma = 0.03, relative = true, common = true }}
"launch.elevation_deg" = {{ dist = "normal", sigma = 1.0, max = 90.0 }}
"launch.azimuth_deg" = {{ dist = "uniform", half_width = 10.0 }}
"environment.wind_ned_mps" = {{ dist = "normal", sigma = [4.0, 4.0, 0.0], nominal = [0.0, 0.0, 0.0] }}
"vehicle.mass_final_kg" = {{ dist = "uniform", low = 14.0, high = {mass_high} }}
"""


def study_config(tmp_path: Path, short_config: Path, *, failing: bool) -> tuple[Path, int]:
    """A study file; with `failing`, a base seed whose run 0 is valid and run 1 is not."""
    mass_high = 40.0 if failing else 16.0
    for seed in range(200):
        path = tmp_path / "study.toml"
        path.write_text(STUDY_TOML.format(short=short_config, seed=seed, mass_high=mass_high))
        if not failing:
            return path, seed
        mc = dispersion.load_montecarlo_config(load_config(path))
        m = [dispersion.sample_run(mc.dispersions, seed, i)["vehicle.mass_final_kg"] for i in range(3)]
        if m[0] < 32.0 and m[1] > 33.5 and m[2] < 32.0:
            return path, seed
    raise AssertionError("no suitable seed")


def check_study(out: Path, runs: int, *, failed: set[int]) -> tuple[list[dict], dict]:
    table = pq.read_table(out / "runs.parquet")
    rows = table.to_pylist()
    assert [r["run"] for r in rows] == list(range(runs))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"] == runs and summary["failed"] == len(failed)
    for r in rows:
        if r["run"] in failed:
            assert r["status"] == "error" and "mass_final_kg" in r["error"], r
            assert r["apogee_m"] is None
        else:
            assert r["status"] == "ok", r.get("error")
            assert r["seed"] == dispersion.run_seed(summary["base_seed"], r["run"])
            assert r["apogee_m"] > 50 and r["max_speed_mps"] > 20
            for k in ("position_rms_m", "velocity_rms_mps", "tilt_rms_deg", "nees_mean"):
                assert math.isfinite(r[k]) and r[k] >= 0, (k, r[k])
            assert r["in.motor.thrust_n"] > 0 and -10 <= r["in.launch.azimuth_deg"] <= 10
    ok = [r for r in rows if r["status"] == "ok"]
    assert math.isclose(summary["outputs"]["apogee_m"]["max"], max(r["apogee_m"] for r in ok))
    for name in ("impact.png", "apogee.png", "errors.png"):
        assert (out / name).read_bytes()[:4] == b"\x89PNG"
    return rows, summary


def test_montecarlo_local_cluster_reports_failed_runs(tmp_path, short_config, cli):
    cfg, seed = study_config(tmp_path, short_config, failing=True)
    out = tmp_path / "mc"
    proc = cli("montecarlo", "--runs", "3", "--config", str(cfg), "--workers", "2", "--out", str(out),
               "--no-progress", timeout=400)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows, summary = check_study(out, 3, failed={1})
    assert summary["base_seed"] == seed
    assert summary["nees_consistency"]["dof"] == rows[0]["nees_dof"]
    # the dispersed values are the ones drawn from (seed, run index)
    mc = dispersion.load_montecarlo_config(load_config(cfg))
    for r in rows:
        v = dispersion.sample_run(mc.dispersions, seed, r["run"])
        assert r["in.launch.azimuth_deg"] == v["launch.azimuth_deg"]
        assert r["in.environment.wind_ned_mps[1]"] == v["environment.wind_ned_mps"][1]


def test_montecarlo_bad_dispersion_is_one_line(tmp_path, short_config, cli):
    bad = tmp_path / "bad.toml"
    bad.write_text(f'base = "{short_config}"\n[montecarlo.dispersions]\n"motor.thrust" = {{ dist = "normal", sigma = 1 }}\n')
    proc = cli("montecarlo", "--runs", "2", "--config", str(bad), "--out", str(tmp_path / "o"), timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "motor.thrust" in proc.stderr, proc.stderr


def _wait_for(path: Path, timeout: float, procs) -> None:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if path.exists() and path.stat().st_size > 0:
            return
        for p in procs:
            if p.poll() is not None:
                raise AssertionError(f"{p.args} exited with {p.returncode}: {p.stderr.read() if p.stderr else ''}")
        time.sleep(0.1)
    raise AssertionError(f"{path} not written within {timeout} s")


@pytest.fixture
def dask_cluster(tmp_path):
    """A real `dask scheduler` and two `dask worker` processes (one thread each) on 127.0.0.1, free ports."""
    assert DASK, "the dask CLI is not installed"
    sched_file = tmp_path / "scheduler.json"
    logs = []
    procs = []

    def start(*args):
        log = open(tmp_path / f"dask-{len(procs)}.log", "w")
        logs.append(log)
        p = subprocess.Popen([DASK, *args], stdout=log, stderr=subprocess.STDOUT, cwd=tmp_path)
        procs.append(p)
        return p

    try:
        start("scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--scheduler-file", str(sched_file))
        _wait_for(sched_file, 60, procs)
        address = json.loads(sched_file.read_text())["address"]
        for _ in range(2):
            start("worker", "--scheduler-file", str(sched_file), "--host", "127.0.0.1", "--nworkers", "1",
                  "--nthreads", "1", "--no-dashboard", "--worker-port", "0", "--nanny-port", "0")
        from distributed import Client

        with Client(address, timeout="30s") as c:
            c.wait_for_workers(2, timeout=60)
        yield address
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for log in logs:
            log.close()


def test_montecarlo_on_a_scheduler_and_reproducible_on_any_worker(tmp_path, short_config, cli, dask_cluster):
    from distributed import Client

    from rockethil.offline import run_dispersed

    cfg, seed = study_config(tmp_path, short_config, failing=False)
    out = tmp_path / "mc"
    proc = cli("montecarlo", "--runs", "2", "--config", str(cfg), "--scheduler", dask_cluster, "--out", str(out),
               "--no-progress", timeout=400)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows, summary = check_study(out, 2, failed=set())
    assert summary["workers"] == 2 and summary["scheduler"] == dask_cluster

    # run 1 again, once on each worker: every drawn input and every result is identical
    raw = load_config(cfg)
    with Client(dask_cluster) as client:
        workers = sorted(client.scheduler_info()["workers"])
        assert len(workers) == 2
        futs = [client.submit(run_dispersed, raw.data, str(raw.directory), seed, 1, workers=[w],
                              allow_other_workers=False, pure=False) for w in workers]
        again = client.gather(futs)
    assert again[0]["worker"] != again[1]["worker"]
    first = next(r for r in rows if r["run"] == 1)
    for r in again:
        assert r["status"] == "ok", r.get("error")
        for k, v in r.items():
            if k in ("worker", "wall_s", "cpu_s"):
                continue
            same = first[k] == v or (first[k] is None and isinstance(v, float) and math.isnan(v))
            assert same, (k, first[k], v)


def _worker_settings():
    return (os.environ.get("MALLOC_TRIM_THRESHOLD_"), os.environ.get("MALLOC_MMAP_THRESHOLD_"),
            os.environ.get("OMP_NUM_THREADS"))


def test_local_cluster_workers_run_one_task_at_a_time_with_heap_malloc():
    """The local cluster `rockethil montecarlo` starts: one run at a time per worker (worker-saturation 1.0)
    and the workers' glibc malloc keeping large arrays on the heap (not dask's trim threshold of 64 KiB,
    which makes every large array a fresh mmap), numerical libraries still single-threaded."""
    from distributed import Client

    from rockethil.montecarlo import local_cluster

    with local_cluster(1) as cluster, Client(cluster) as client:
        client.wait_for_workers(1)
        settings = list(client.run(_worker_settings).values())
        assert settings == [(str(128 << 20), str(32 << 20), "1")]
        assert cluster.scheduler.WORKER_SATURATION == 1.0
