"""`rockethil report DIR`: thesis-style PNG figures of one run's output folder.

The figures follow the thesis's Figures 3.1-3.8 (Demir 2021, sec. 3.5):

======================  ===========================================================================
file                    content
======================  ===========================================================================
fig3_1_ned_position     truth position north, east, down (m) in the launch-point NED frame
fig3_2_body_velocity    truth velocity in body axes u, v, w (m/s): v_body = R(q)^T v_ned
fig3_3_body_accel       truth specific force in body axes (m/s^2, what an ideal accelerometer reads)
fig3_4_euler_angles     truth roll, pitch, yaw (deg, 3-2-1 from local NED)
fig3_5_altitude         altitude above the pad: truth against the estimate
fig3_6_north            north displacement: truth against the estimate
fig3_7_east             east displacement: truth against the estimate
fig3_8_ned_errors       estimate minus truth, north / east / down, with the filter's +-3 sigma bounds
======================  ===========================================================================

Inputs, looked up in DIR (first found wins):
- truth: ``truth.csv`` (the `rockethil simulate` CSV columns), else the SIM_STATE stream of
  ``flight.tlog`` (each SIM_STATE takes the time of the id-0 HIL_SENSOR before it, see
  docs/ARCHITECTURE.md "Wire conventions");
- estimates (Figures 3.5-3.8): ``estimates.csv`` written by the estimator (`rockethil estimate
  --estimates`): the estimated position in the launch frame, its error against the truth the
  estimator received and the filter's 3-sigma, one row per truth sample.

A missing input is a one-line error naming the file (exit code 2).
"""

from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path

from rockethil.errors import UserError

TRUTH_CSV = "truth.csv"
TLOG = "flight.tlog"
ESTIMATES_CSV = "estimates.csv"

#: figure file stem -> (thesis figure, title)
FIGURES = {
    "fig3_1_ned_position": ("3.1", "NED position"),
    "fig3_2_body_velocity": ("3.2", "Body velocity"),
    "fig3_3_body_accel": ("3.3", "Body-axes acceleration (specific force)"),
    "fig3_4_euler_angles": ("3.4", "Roll, pitch and yaw angles"),
    "fig3_5_altitude": ("3.5", "Altitude: simulation and sensor fusion"),
    "fig3_6_north": ("3.6", "North: simulation and sensor fusion"),
    "fig3_7_east": ("3.7", "East: simulation and sensor fusion"),
    "fig3_8_ned_errors": ("3.8", "Estimation errors in NED with ±3σ bounds"),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", metavar="DIR", help="a run's output folder (from rockethil run)")
    parser.add_argument("--out", metavar="DIR", default=None, help="where to write the PNGs (default: DIR/figures)")


# ---------------------------------------------------------------------------- reading
def _read_csv_columns(path: Path) -> dict[str, "object"]:
    """A numeric CSV as {column: float ndarray}; text cells become NaN."""
    import numpy as np

    try:
        with open(path, newline="") as fh:
            reader = csv.reader(line for line in fh if not line.startswith("#"))
            header = next(reader, None)
            if not header:
                raise UserError(f"{path}: empty file, expected a CSV with a header line")
            header = [h.strip() for h in header]
            rows = list(reader)
    except OSError as exc:
        raise UserError(f"{path}: cannot read ({exc.strerror})") from None
    data = np.full((len(rows), len(header)), np.nan)
    for i, row in enumerate(rows):
        for j, cell in enumerate(row[: len(header)]):
            try:
                data[i, j] = float(cell)
            except ValueError:
                pass
    return {name: data[:, j] for j, name in enumerate(header)}


def _need(cols: dict, names: tuple[str, ...], path: Path) -> None:
    missing = [n for n in names if n not in cols]
    if missing:
        raise UserError(f"{path}: missing column(s) {', '.join(missing)}")


def _quat_to_dcm(q):
    """(N, 4) [w, x, y, z] body-to-NED -> (N, 3, 3) R with v_ned = R v_body."""
    import numpy as np

    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=-2,
    )


def _euler_321_deg(q):
    """(N, 4) body-to-NED quaternion -> roll, pitch, yaw in degrees (3-2-1)."""
    import numpy as np

    R = _quat_to_dcm(q)
    roll = np.degrees(np.arctan2(R[:, 2, 1], R[:, 2, 2]))
    pitch = np.degrees(-np.arcsin(np.clip(R[:, 2, 0], -1.0, 1.0)))
    yaw = np.degrees(np.arctan2(R[:, 1, 0], R[:, 0, 0]))
    return roll, pitch, yaw


def read_truth_csv(path: Path) -> dict:
    """Truth from a `rockethil simulate` CSV: t_s, ned (N,3), v_ned (N,3), q (N,4), f_body (N,3), euler (deg)."""
    import numpy as np

    c = _read_csv_columns(path)
    _need(c, ("t_s", "n_m", "e_m", "d_m", "vn_mps", "ve_mps", "vd_mps", "qw", "qx", "qy", "qz",
              "ax_mps2", "ay_mps2", "az_mps2"), path)
    q = np.stack([c["qw"], c["qx"], c["qy"], c["qz"]], axis=1)
    if all(k in c for k in ("roll_deg", "pitch_deg", "yaw_deg")):
        euler = (c["roll_deg"], c["pitch_deg"], c["yaw_deg"])
    else:
        euler = _euler_321_deg(q)
    return {
        "source": str(path),
        "t_s": c["t_s"],
        "ned_m": np.stack([c["n_m"], c["e_m"], c["d_m"]], axis=1),
        "v_ned_mps": np.stack([c["vn_mps"], c["ve_mps"], c["vd_mps"]], axis=1),
        "q": q,
        "f_body_mps2": np.stack([c["ax_mps2"], c["ay_mps2"], c["az_mps2"]], axis=1),
        "euler_deg": np.stack(euler, axis=1),
        "phase": c.get("phase"),
    }


def read_truth_tlog(path: Path, pad: tuple[float, float, float] | None = None) -> dict:
    """Truth from the SIM_STATE stream of a `.tlog` (positions relative to `pad`, else the first sample).

    SIM_STATE has no time field: it takes the `time_usec` of the id-0 HIL_SENSOR recorded before it.
    """
    import os

    os.environ.setdefault("MAVLINK20", "1")
    import numpy as np
    import pymap3d
    from pymavlink import mavutil

    try:
        mlog = mavutil.mavlink_connection(str(path), dialect="common", robust_parsing=True)
    except OSError as exc:
        raise UserError(f"{path}: cannot read ({exc.strerror})") from None
    t_us = None
    rows = []
    while True:
        msg = mlog.recv_match(type=["HIL_SENSOR", "SIM_STATE"])
        if msg is None:
            break
        if msg.get_type() == "HIL_SENSOR":
            if getattr(msg, "id", 0) == 0:
                t_us = msg.time_usec
            continue
        if t_us is None:
            continue
        lat = msg.lat_int * 1e-7 if getattr(msg, "lat_int", 0) else msg.lat
        lon = msg.lon_int * 1e-7 if getattr(msg, "lon_int", 0) else msg.lon
        rows.append((t_us * 1e-6, lat, lon, msg.alt, msg.vn, msg.ve, msg.vd, msg.q1, msg.q2, msg.q3, msg.q4,
                     msg.xacc, msg.yacc, msg.zacc, msg.roll, msg.pitch, msg.yaw))
    mlog.close()
    if not rows:
        raise UserError(f"{path}: no SIM_STATE truth messages in the log")
    a = np.asarray(rows, dtype=float)
    # one truth sample per time stamp (SIM_STATE runs at the truth rate; keep the last of duplicates)
    _, keep = np.unique(a[::-1, 0], return_index=True)
    a = a[::-1][keep]
    lat0, lon0, alt0 = pad if pad is not None else (a[0, 1], a[0, 2], a[0, 3])
    n, e, d = pymap3d.geodetic2ned(a[:, 1], a[:, 2], a[:, 3], lat0, lon0, alt0)
    return {
        "source": str(path),
        "t_s": a[:, 0],
        "ned_m": np.stack([n, e, d], axis=1),
        "v_ned_mps": a[:, 4:7],
        "q": a[:, 7:11],
        "f_body_mps2": a[:, 11:14],
        "euler_deg": np.degrees(a[:, 14:17]),
        "phase": None,
    }


#: estimate columns (the estimator's `estimates.csv`, see estimator.outputs.CSV_COLUMNS)
EST_POS = ("est_pos_n_m", "est_pos_e_m", "est_pos_d_m")  # launch-frame (n0) north, east, down
TRUE_POS = ("true_pos_n_m", "true_pos_e_m", "true_pos_d_m")  # truth in the same frame
ERR_POS = ("err_pos_n_m", "err_pos_e_m", "err_pos_d_m")  # truth - estimate, local NED at the vehicle
SIG3_POS = ("sig3_pos_n_m", "sig3_pos_e_m", "sig3_pos_d_m")  # the filter's 3-sigma, same axes


def read_estimates_csv(path: Path) -> dict:
    """Estimates: t_s; ned_m (N,3) estimated position in the launch frame; err_ned_m (N,3)
    estimate minus truth and sig3_ned_m (N,3) the filter's 3-sigma (NaN where absent)."""
    import numpy as np

    c = _read_csv_columns(path)
    _need(c, ("t_s",) + EST_POS, path)
    t = c["t_s"]
    est = np.stack([c[k] for k in EST_POS], axis=1)
    out = {"source": str(path), "t_s": t, "ned_m": est}
    if all(k in c for k in ERR_POS):
        out["err_ned_m"] = -np.stack([c[k] for k in ERR_POS], axis=1)
    elif all(k in c for k in TRUE_POS):
        out["err_ned_m"] = est - np.stack([c[k] for k in TRUE_POS], axis=1)
    nan = np.full((len(t), 3), np.nan)
    out["sig3_ned_m"] = np.stack([c[k] for k in SIG3_POS], axis=1) if all(k in c for k in SIG3_POS) else nan
    out["flying"] = c.get("flying")
    return out


def load_run(folder: Path) -> tuple[dict, dict]:
    """(truth, estimates) of a run folder; a missing file is a one-line `UserError` naming it."""
    if not folder.is_dir():
        raise UserError(f"{folder}: no such run folder")
    truth_csv, tlog, est = folder / TRUTH_CSV, folder / TLOG, folder / ESTIMATES_CSV
    if truth_csv.is_file() and (truth_csv.stat().st_size > 0 or not tlog.is_file()):
        truth = read_truth_csv(truth_csv)
    elif tlog.is_file():  # (an empty truth.csv: the run was interrupted before the emulator wrote it)
        truth = read_truth_tlog(tlog)
    else:
        raise UserError(f"{truth_csv}: no such file (nor {tlog.name}): the run folder has no truth trajectory")
    if not est.is_file():
        raise UserError(f"{est}: no such file: the run folder has no estimates (run with the estimator's CSV output)")
    estimates = read_estimates_csv(est)
    if len(truth["t_s"]) < 2:
        raise UserError(f"{truth['source']}: fewer than 2 truth samples")
    if len(estimates["t_s"]) < 2:
        raise UserError(f"{est}: fewer than 2 estimate rows")
    return truth, estimates


# ---------------------------------------------------------------------------- figures
def _axes(n: int, title: str, fig_no: str):
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(n, 1, figsize=(8.0, 2.4 * n + 0.8), sharex=True, squeeze=False)
    fig.suptitle(f"Figure {fig_no}  {title}")
    return fig, [a[0] for a in axes]


_PHASES = ("rail wait", "rail", "powered", "coast", "descent", "landed")


def _phase_marks(fig, truth: dict) -> None:
    """Dotted vertical lines where the flight phase changes (truth CSV `phase` column), labelled on top."""
    import numpy as np

    phase = truth.get("phase")
    if phase is None or not np.isfinite(phase).any():
        return
    t = truth["t_s"]
    change = np.flatnonzero(np.diff(phase) != 0) + 1
    for k, ax in enumerate(fig.axes):
        for j, i in enumerate(change):
            ax.axvline(t[i], color="0.5", linestyle=":", linewidth=0.8)
            if k == 0 and 0 <= int(phase[i]) < len(_PHASES):  # labels staggered: phases can be close
                ax.text(t[i], 1.0 + 0.07 * (j % 2), " " + _PHASES[int(phase[i])], transform=ax.get_xaxis_transform(),
                        fontsize=7, color="0.35", va="bottom", ha="left", rotation=0)


def _save(fig, path: Path) -> None:
    import matplotlib.pyplot as plt

    for ax in fig.axes:
        ax.grid(True, alpha=0.3)
    fig.axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".part.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    tmp.replace(path)


def make_figures(truth: dict, est: dict, out: Path, px4: dict | None = None) -> list[Path]:
    """Write the eight figures into `out`; returns their paths. With `px4` (`rockethil.px4run.px4_track`
    of a run with PX4 in the loop), figures 3.5-3.8 show PX4's EKF2 beside our estimate."""
    import numpy as np

    out.mkdir(parents=True, exist_ok=True)
    t = truth["t_s"]
    written = []

    def done(fig, stem):
        _phase_marks(fig, truth)
        p = out / f"{stem}.png"
        _save(fig, p)
        written.append(p)

    # 3.1 NED position
    fig, ax = _axes(3, FIGURES["fig3_1_ned_position"][1], "3.1")
    for i, lab in enumerate(("north (m)", "east (m)", "down (m)")):
        ax[i].plot(t, truth["ned_m"][:, i], color="tab:blue")
        ax[i].set_ylabel(lab)
    done(fig, "fig3_1_ned_position")

    # 3.2 body velocity: v_body = R^T v_ned
    R = _quat_to_dcm(truth["q"])
    v_body = np.einsum("nji,nj->ni", R, truth["v_ned_mps"])
    fig, ax = _axes(3, FIGURES["fig3_2_body_velocity"][1], "3.2")
    for i, lab in enumerate(("u, body x (m/s)", "v, body y (m/s)", "w, body z (m/s)")):
        ax[i].plot(t, v_body[:, i], color="tab:blue")
        ax[i].set_ylabel(lab)
    done(fig, "fig3_2_body_velocity")

    # 3.3 body acceleration
    fig, ax = _axes(3, FIGURES["fig3_3_body_accel"][1], "3.3")
    for i, lab in enumerate(("body x (m/s²)", "body y (m/s²)", "body z (m/s²)")):
        ax[i].plot(t, truth["f_body_mps2"][:, i], color="tab:blue")
        ax[i].set_ylabel(lab)
    done(fig, "fig3_3_body_accel")

    # 3.4 Euler angles
    fig, ax = _axes(3, FIGURES["fig3_4_euler_angles"][1], "3.4")
    for i, lab in enumerate(("roll (deg)", "pitch (deg)", "yaw (deg)")):
        ax[i].plot(t, truth["euler_deg"][:, i], color="tab:blue")
        ax[i].set_ylabel(lab)
    done(fig, "fig3_4_euler_angles")

    te = est["t_s"]
    p_est = est["ned_m"]
    for stem, fig_no, i, label, sign in (
        ("fig3_5_altitude", "3.5", 2, "altitude above pad (m)", -1.0),
        ("fig3_6_north", "3.6", 0, "north (m)", 1.0),
        ("fig3_7_east", "3.7", 1, "east (m)", 1.0),
    ):
        fig, ax = _axes(1, FIGURES[stem][1], fig_no)
        ax[0].plot(t, sign * truth["ned_m"][:, i], color="tab:blue", label="simulation (truth)")
        ax[0].plot(te, sign * p_est[:, i], color="tab:orange", linestyle="--", label="sensor fusion (EKF)")
        if px4 is not None:
            ax[0].plot(px4["t_s"], sign * px4["ned_m"][:, i], color="tab:green", linestyle=":", label="PX4 EKF2")
        ax[0].set_ylabel(label)
        ax[0].legend(loc="best")
        done(fig, stem)

    # 3.8 errors with +-3 sigma: the estimator's own comparison when it has one, else against the truth file
    if "err_ned_m" in est:
        err = est["err_ned_m"]
    else:
        p_true = np.stack([np.interp(te, t, truth["ned_m"][:, i]) for i in range(3)], axis=1)
        err = p_est - p_true
    sig3 = est["sig3_ned_m"]
    fig, ax = _axes(3, FIGURES["fig3_8_ned_errors"][1], "3.8")
    for i, lab in enumerate(("north error (m)", "east error (m)", "down error (m)")):
        e = err[:, i]
        ok = np.isfinite(e)
        ax[i].plot(te, e, color="tab:red", linewidth=1, label="estimate - truth")
        if np.any(np.isfinite(sig3[:, i])):
            ax[i].fill_between(te, -sig3[:, i], sig3[:, i], color="tab:gray", alpha=0.3, label="±3σ (filter)")
        rms = float(np.sqrt(np.mean(e[ok] ** 2))) if ok.any() else math.nan
        emax = float(np.max(np.abs(e[ok]))) if ok.any() else math.nan
        inside = float(np.mean(np.abs(e[ok]) <= sig3[ok, i])) if ok.any() and np.isfinite(sig3[ok, i]).all() else math.nan
        title = f"RMS {rms:.2f} m, max |e| {emax:.2f} m, inside ±3σ {100 * inside:.1f} %"
        if px4 is not None:
            ep = px4["err_ned_m"][:, i]
            ax[i].plot(px4["t_s"], ep, color="tab:green", linewidth=1, label="PX4 EKF2 - truth")
            title += f"; PX4 EKF2: RMS {float(np.sqrt(np.mean(ep ** 2))):.2f} m, max |e| {float(np.max(np.abs(ep))):.2f} m"
        ax[i].set_ylabel(lab)
        ax[i].set_title(title, fontsize=9)
        ax[i].legend(loc="upper right", fontsize=8)
    done(fig, "fig3_8_ned_errors")
    return written


def main(args) -> int:
    folder = Path(args.dir)
    out = Path(args.out) if args.out else folder / "figures"
    if not folder.is_dir():
        raise UserError(f"{folder}: no such run folder")
    from rockethil.run import writable_dir

    writable_dir(out)  # created now, before any figure is drawn
    truth, est = load_run(folder)
    px4 = None
    if (folder / "px4.ulg").is_file() and (folder / TRUTH_CSV).is_file():  # a `rockethil run --px4` folder
        from rockethil.px4run import px4_track

        px4 = px4_track(folder / "px4.ulg", folder / TRUTH_CSV)
    try:
        paths = make_figures(truth, est, out, px4)
    except OSError as exc:  # a full disk while drawing
        why = "no space left on the device" if exc.errno == 28 else (exc.strerror or str(exc))
        raise UserError(f"--out {out}: cannot write the figures ({why})") from None
    print(f"truth: {truth['source']}  estimates: {est['source']}" + (f"  PX4: {px4['source']}" if px4 else ""))
    for p in paths:
        print(f"  {p}")
    return 0
