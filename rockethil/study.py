"""Monte Carlo study results: the per-run table, its statistics and its plots.

Pure functions of the list of run rows (dicts, one per run, as `rockethil.offline.run_dispersed`
returns them); no dask, no sockets. `rockethil.montecarlo` calls them once the runs are in.

Statistics written to the summary:
- percentiles (5, 50, 95), mean, standard deviation, min and max of every numeric output column;
- the impact dispersion ellipse: the sample covariance C of the impact points (north, east, metres
  from the launch point), its eigen-decomposition C = V diag(l) V^T, and the semi-axes
  a_i = sqrt(chi2_2^-1(p) * l_i) of the p = 95 % ellipse (x - m)^T C^-1 (x - m) <= chi2_2^-1(p);
  the major axis's azimuth from north (degrees, clockwise towards east, in [0, 180));
- the NEES consistency check (Bar-Shalom, Li & Kirubarajan, "Estimation with Applications to
  Tracking and Navigation", sec. 5.4.2): with N runs and an n-dimensional error, N * mean NEES is
  chi-square with N n degrees of freedom for a consistent filter, so the mean over runs must lie in
  [chi2_{Nn}^-1(0.025) / N, chi2_{Nn}^-1(0.975) / N]. Each run contributes its time-averaged NEES
  (`nees_mean` of the estimator summary) as one draw; its degrees of freedom come from the
  estimator summary (`nees_dof`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

#: Outputs summarised with percentiles (when present in the rows).
OUTPUT_COLUMNS = (
    "apogee_m",
    "apogee_t_s",
    "impact_n_m",
    "impact_e_m",
    "impact_range_m",
    "impact_t_s",
    "end_n_m",
    "end_e_m",
    "flight_time_s",
    "max_speed_mps",
    "max_mach",
    "position_rms_m",
    "position_max_m",
    "velocity_rms_mps",
    "tilt_rms_deg",
    "heading_rms_deg",
    "nees_mean",
)

#: Leading columns of the table, in this order; dispersed inputs (`in.*`) and others follow.
LEADING_COLUMNS = ("run", "seed", "status", "error", "worker", "wall_s", "cpu_s")


# ---------------------------------------------------------------------------- table
def to_table(rows: list[dict[str, Any]]):
    """Rows -> `pyarrow.Table`, one row per run sorted by run index; a missing value is null.

    Column types: `run`, `seed` int64; `status`, `error`, `worker` and other text columns string;
    everything else float64.
    """
    import pyarrow as pa

    rows = sorted(rows, key=lambda r: r["run"])
    names: list[str] = [c for c in LEADING_COLUMNS]
    inputs = sorted({k for r in rows for k in r if k.startswith("in.")})
    others = sorted({k for r in rows for k in r if k not in names and k not in inputs})
    ordered_outputs = [c for c in OUTPUT_COLUMNS if c in others] + [c for c in others if c not in OUTPUT_COLUMNS]
    names += inputs + ordered_outputs
    arrays = []
    fields = []
    for name in names:
        values = [r.get(name) for r in rows]
        if name in ("run", "seed"):
            typ = pa.uint64() if name == "seed" else pa.int64()
        elif all(v is None or isinstance(v, str) for v in values) and any(isinstance(v, str) for v in values):
            typ = pa.string()
        elif name in ("status", "error", "worker"):
            typ = pa.string()
        else:
            typ = pa.float64()
            values = [None if v is None or (isinstance(v, float) and math.isnan(v)) else float(v) for v in values]
        arrays.append(pa.array(values, type=typ))
        fields.append(pa.field(name, typ))
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields))


def write_table(rows: list[dict[str, Any]], path: Path, metadata: dict[str, str] | None = None) -> None:
    """Write the rows as Parquet (`metadata` goes into the file's key-value metadata)."""
    import pyarrow.parquet as pq

    table = to_table(rows)
    if metadata:
        table = table.replace_schema_metadata({**(table.schema.metadata or {}), **{k.encode(): v.encode() for k, v in metadata.items()}})
    tmp = path.with_suffix(path.suffix + ".part")
    pq.write_table(table, tmp)
    tmp.replace(path)


# ---------------------------------------------------------------------------- statistics
def _finite(values) -> list[float]:
    return [float(v) for v in values if v is not None and isinstance(v, (int, float)) and math.isfinite(v)]


def describe(values: list[float]) -> dict[str, float] | None:
    """Mean, std (ddof 1), min, p5, p50, p95, max of the finite values (None if there are none)."""
    import numpy as np

    x = np.asarray(_finite(values))
    if x.size == 0:
        return None
    p5, p50, p95 = np.percentile(x, [5, 50, 95])
    return {
        "n": int(x.size),
        "mean": float(x.mean()),
        "std": float(x.std(ddof=1)) if x.size > 1 else 0.0,
        "min": float(x.min()),
        "p5": float(p5),
        "p50": float(p50),
        "p95": float(p95),
        "max": float(x.max()),
    }


def impact_ellipse(north_m: list[float], east_m: list[float], probability: float = 0.95) -> dict[str, Any] | None:
    """Dispersion ellipse of impact points (north, east in metres). None with fewer than 3 points.

    Returns the mean, the 2x2 covariance (north-east order), eigenvalues (ascending) and unit
    eigenvectors (columns), the semi-major and semi-minor axes of the `probability` ellipse (m),
    the major axis's azimuth (deg from north towards east, [0, 180)) and the fraction of points inside.
    """
    import numpy as np
    from scipy.stats import chi2

    pts = np.array([(n, e) for n, e in zip(north_m, east_m) if n is not None and e is not None
                    and math.isfinite(n) and math.isfinite(e)], dtype=float)
    if len(pts) < 3:
        return None
    mean = pts.mean(axis=0)
    cov = np.cov(pts.T, ddof=1)
    evals, evecs = np.linalg.eigh(cov)  # ascending
    evals = np.clip(evals, 0.0, None)
    k2 = float(chi2.ppf(probability, 2))
    semi = np.sqrt(k2 * evals)
    major = evecs[:, 1]  # (north, east) components of the major axis
    azimuth = math.degrees(math.atan2(major[1], major[0])) % 180.0
    d = pts - mean
    try:
        m2 = np.einsum("ij,jk,ik->i", d, np.linalg.inv(cov), d)
        inside = float(np.mean(m2 <= k2))
    except np.linalg.LinAlgError:
        inside = float("nan")
    return {
        "probability": probability,
        "n": int(len(pts)),
        "mean_ne_m": mean.tolist(),
        "covariance_ne_m2": cov.tolist(),
        "eigenvalues_m2": evals.tolist(),
        "eigenvectors_ne": evecs.tolist(),
        "semi_major_m": float(semi[1]),
        "semi_minor_m": float(semi[0]),
        "major_axis_azimuth_deg": float(azimuth),
        "chi2_quantile": k2,
        "fraction_inside": inside,
    }


def nees_band(nees_means: list[float], dof: int | None, probability: float = 0.95) -> dict[str, Any]:
    """Check the mean NEES over runs against its two-sided chi-square band (see module docstring)."""
    from scipy.stats import chi2

    x = _finite(nees_means)
    n_runs = len(x)
    if n_runs == 0 or not dof:
        return {"available": False, "reason": "no NEES values" if n_runs == 0 else "estimator summary has no nees_dof",
                "runs": n_runs, "dof": dof}
    mean = sum(x) / n_runs
    alpha = 1.0 - probability
    lo = float(chi2.ppf(alpha / 2, n_runs * dof)) / n_runs
    hi = float(chi2.ppf(1 - alpha / 2, n_runs * dof)) / n_runs
    return {
        "available": True,
        "runs": n_runs,
        "dof": int(dof),
        "probability": probability,
        "mean_nees": mean,
        "band": [lo, hi],
        "consistent": bool(lo <= mean <= hi),
        "verdict": "consistent" if lo <= mean <= hi else ("overconfident (NEES too large)" if mean > hi else "pessimistic (NEES too small)"),
    }


def _ellipse_of(ok: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The 95 % ellipse of the impact points of the runs that landed; when none did (flights cut short
    by `simulation.t_end_s`), of the flights' end points, marked as such in ``points``."""
    landed = [r for r in ok if r.get("impact_n_m") is not None]
    if landed:
        e = impact_ellipse([r["impact_n_m"] for r in landed], [r["impact_e_m"] for r in landed])
        points = "impact"
    else:
        e = impact_ellipse([r.get("end_n_m") for r in ok], [r.get("end_e_m") for r in ok])
        points = "end of simulation (no run landed)"
    if e is not None:
        e["points"] = points
    return e


def summarize(rows: list[dict[str, Any]], *, meta: dict[str, Any]) -> dict[str, Any]:
    """The study summary (JSON-ready): counts, failures, percentiles, impact ellipse, NEES check."""
    ok = [r for r in rows if r.get("status") == "ok"]
    failed = [r for r in rows if r.get("status") != "ok"]
    outputs = {}
    columns = [c for c in OUTPUT_COLUMNS if any(c in r for r in ok)]
    for c in columns:
        d = describe([r.get(c) for r in ok])
        if d is not None:
            outputs[c] = d
    dofs = sorted({int(r["nees_dof"]) for r in ok if r.get("nees_dof") not in (None,) and math.isfinite(r["nees_dof"])})
    dof = dofs[0] if len(dofs) == 1 else None
    nees = nees_band([r.get("nees_mean") for r in ok], dof)
    if len(dofs) > 1:
        nees = {"available": False, "reason": f"runs report different nees_dof {dofs}"}
    walls = _finite([r.get("wall_s") for r in ok])
    return {
        **meta,
        "runs": len(rows),
        "succeeded": len(ok),
        "failed": len(failed),
        "failures": [{"run": r["run"], "seed": r.get("seed"), "error": r.get("error")} for r in sorted(failed, key=lambda r: r["run"])],
        "outputs": outputs,
        "impact_ellipse": _ellipse_of(ok),
        "nees_consistency": nees,
        "wall_s_per_run_mean": (sum(walls) / len(walls)) if walls else None,
    }


# ---------------------------------------------------------------------------- plots
def _figure(nrows: int = 1, ncols: int = 1, size=(7.0, 5.0)):
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt.subplots(nrows, ncols, figsize=size, squeeze=False)


def _save(fig, path: Path) -> None:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    tmp = path.with_name(path.stem + ".part.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


def plot_impacts(rows: list[dict[str, Any]], ellipse: dict[str, Any] | None, path: Path) -> None:
    """Impact points (east on x, north on y, metres from the pad) with the 95 % ellipse."""
    import numpy as np

    fig, axes = _figure(size=(6.5, 6.0))
    ax = axes[0][0]
    ok = [r for r in rows if r.get("status") == "ok"]
    landed = [r for r in ok if r.get("impact_n_m") is not None]
    if landed:
        n, e, what = [r["impact_n_m"] for r in landed], [r["impact_e_m"] for r in landed], "impact"
    else:
        pts = [r for r in ok if r.get("end_n_m") is not None]
        n, e, what = [r["end_n_m"] for r in pts], [r["end_e_m"] for r in pts], "end of simulation (not landed)"
    ax.scatter(e, n, s=14, color="tab:blue", alpha=0.8, label=f"{what} ({len(n)} runs)")
    ax.plot([0], [0], marker="^", color="k", linestyle="none", label="launch pad")
    if ellipse is not None:
        m = np.asarray(ellipse["mean_ne_m"])
        vecs = np.asarray(ellipse["eigenvectors_ne"])
        vals = np.asarray(ellipse["eigenvalues_m2"])
        t = np.linspace(0.0, 2 * np.pi, 200)
        circle = np.stack([np.cos(t), np.sin(t)])
        pts = m[:, None] + vecs @ (np.sqrt(ellipse["chi2_quantile"] * vals)[:, None] * circle)
        ax.plot(pts[1], pts[0], color="tab:red",
                label=f"{100 * ellipse['probability']:.0f} % ellipse: {ellipse['semi_major_m']:.0f} x {ellipse['semi_minor_m']:.0f} m")
        ax.plot([m[1]], [m[0]], marker="+", color="tab:red", markersize=12, linestyle="none", label="mean impact")
    ax.set_xlabel("east of pad (m)")
    ax.set_ylabel("north of pad (m)")
    ax.set_title("Impact dispersion" if landed else "End-point dispersion (no run landed)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    _save(fig, path)


def plot_apogee(rows: list[dict[str, Any]], path: Path) -> None:
    """Histogram of apogee altitude above the pad."""
    import numpy as np

    fig, axes = _figure(size=(7.0, 4.5))
    ax = axes[0][0]
    x = _finite([r.get("apogee_m") for r in rows if r.get("status") == "ok"])
    if x:
        ax.hist(x, bins=max(5, min(40, int(math.sqrt(len(x))) * 2)), color="tab:blue", alpha=0.8)
        for q, style in zip(np.percentile(x, [5, 50, 95]), (":", "-", ":")):
            ax.axvline(q, color="k", linestyle=style, linewidth=1)
    ax.set_xlabel("apogee above pad (m)  [lines: p5, p50, p95]")
    ax.set_ylabel("runs")
    ax.set_title(f"Apogee ({len(x)} runs)")
    ax.grid(True, alpha=0.3)
    _save(fig, path)


def plot_errors(rows: list[dict[str, Any]], nees: dict[str, Any], path: Path) -> None:
    """Distributions of the navigation-error figures over runs, and the NEES with its band."""
    fig, axes = _figure(2, 3, size=(12.0, 7.0))
    panels = [
        ("position_rms_m", "3D position RMS error (m)"),
        ("position_max_m", "3D position max error (m)"),
        ("velocity_rms_mps", "velocity RMS error (m/s)"),
        ("tilt_rms_deg", "tilt RMS error (deg)"),
        ("heading_rms_deg", "heading RMS error (deg)"),
        ("nees_mean", "mean NEES per run"),
    ]
    ok = [r for r in rows if r.get("status") == "ok"]
    for ax, (col, label) in zip([a for row in axes for a in row], panels):
        x = _finite([r.get(col) for r in ok])
        if x:
            ax.hist(x, bins=max(5, min(30, int(math.sqrt(len(x))) * 2)), color="tab:green", alpha=0.8)
        else:
            ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes)
        if col == "nees_mean" and nees.get("available"):
            lo, hi = nees["band"]
            ax.axvspan(lo, hi, color="tab:orange", alpha=0.25, label=f"95 % band of the mean (dof {nees['dof']})")
            ax.axvline(nees["mean_nees"], color="k", label=f"mean {nees['mean_nees']:.2f}")
            ax.legend(fontsize=7)
        ax.set_xlabel(label)
        ax.set_ylabel("runs")
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"Navigation errors over {len(ok)} runs")
    _save(fig, path)
