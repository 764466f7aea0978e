"""Writing a `Trajectory` as CSV and summarising a flight (the `rockethil simulate` outputs).

`write_trajectory_csv(traj, path)` writes the columns `CSV_COLUMNS`; `format_summary(traj)` gives the
printed summary. Works on any `Trajectory` (one from `Trajectory.from_truths` lacks the `extra`
columns thrust and airspeed, written as nan).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from rockethil.errors import UserError

from sim.truth import Trajectory

#: CSV columns: name -> (unit/meaning). Order is the file's column order.
CSV_COLUMNS = (
    "t_s", "phase", "lat_deg", "lon_deg", "alt_m", "n_m", "e_m", "d_m", "vn_mps", "ve_mps", "vd_mps",
    "qw", "qx", "qy", "qz", "roll_deg", "pitch_deg", "yaw_deg", "p_radps", "q_radps", "r_radps",
    "ax_mps2", "ay_mps2", "az_mps2", "mass_kg", "mach", "alpha_deg", "beta_deg",
    # extras
    "cg_from_nose_m", "qbar_pa", "p_static_pa", "t_static_k", "rho_kgpm3", "thrust_n", "airspeed_mps",
    "fin_roll_rad", "fin_pitch_rad", "fin_yaw_rad",
)


def euler321_deg(q_body_to_ned: np.ndarray) -> np.ndarray:
    """(N, 3) roll, pitch, yaw in degrees (3-2-1 from NED) of (N, 4) body-to-NED quaternions [w, x, y, z]."""
    w, x, y, z = (q_body_to_ned[:, i] for i in range(4))
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1, 1))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.degrees(np.stack([roll, pitch, yaw], axis=1))


def csv_table(traj: Trajectory) -> np.ndarray:
    """(N, len(CSV_COLUMNS)) array of the CSV columns."""
    eul = euler321_deg(traj.q_body_to_ned)
    extra = traj.extra
    n = len(traj)
    thrust = extra.get("thrust_n", np.full(n, np.nan))
    airspeed = extra.get("airspeed_mps", np.full(n, np.nan))
    cols = [
        traj.t_s, traj.phase, np.degrees(traj.lat_rad), np.degrees(traj.lon_rad), traj.alt_m,
        traj.ned_m[:, 0], traj.ned_m[:, 1], traj.ned_m[:, 2],
        traj.v_ned_mps[:, 0], traj.v_ned_mps[:, 1], traj.v_ned_mps[:, 2],
        traj.q_body_to_ned[:, 0], traj.q_body_to_ned[:, 1], traj.q_body_to_ned[:, 2], traj.q_body_to_ned[:, 3],
        eul[:, 0], eul[:, 1], eul[:, 2],
        traj.omega_body_radps[:, 0], traj.omega_body_radps[:, 1], traj.omega_body_radps[:, 2],
        traj.f_body_mps2[:, 0], traj.f_body_mps2[:, 1], traj.f_body_mps2[:, 2],
        traj.mass_kg, traj.mach, np.degrees(traj.alpha_rad), np.degrees(traj.beta_rad),
        traj.cg_from_nose_m, traj.qbar_pa, traj.p_static_pa, traj.t_static_k, traj.rho_kgpm3, thrust, airspeed,
        traj.fin_rad[:, 0], traj.fin_rad[:, 1], traj.fin_rad[:, 2],
    ]
    return np.column_stack([np.asarray(c, dtype=float) for c in cols])


def write_trajectory_csv(traj: Trajectory, path: str | Path) -> None:
    """Write the trajectory as CSV (header row `CSV_COLUMNS`, one row per tick of `traj`), whole or not at
    all: into a temporary file beside it, renamed over `path` when complete (a full disk leaves no
    partial CSV)."""
    import errno
    import os

    path = Path(path)
    table = csv_table(traj)
    fmt = ["%.6f", "%d", "%.10f", "%.10f"] + ["%.9g"] * (table.shape[1] - 4)
    # a device or a pipe (/dev/stdout, /dev/full) is written directly, never renamed over
    special = path.exists() and not path.is_file()
    tmp = path if special else path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            fh.write(",".join(CSV_COLUMNS) + "\n")
            np.savetxt(fh, table, delimiter=",", fmt=fmt)
        if not special:
            os.replace(tmp, path)
    except OSError as exc:
        try:
            if not special:
                tmp.unlink(missing_ok=True)
        except OSError:
            pass
        why = "no space left on the device" if exc.errno == errno.ENOSPC else (exc.strerror or exc)
        raise UserError(f"CSV file {str(path)!r}: cannot write ({why})") from None


write_csv = write_trajectory_csv


def summary(traj: Trajectory) -> dict:
    """Key figures of a flight (SI): rail exit, burnout, apogee, maxima, impact."""
    speed = np.linalg.norm(traj.v_ned_mps, axis=1)
    acc = np.linalg.norm(traj.f_body_mps2, axis=1)
    flying = traj.phase >= 1
    alt0 = traj.meta.get("launch_alt_m", float(traj.alt_m[0]))
    out: dict = {"t_end_s": float(traj.t_s[-1]), "launch_alt_m": alt0}
    for e in traj.events:
        out.setdefault(f"t_{e.name}_s", e.t_s)
    for e in traj.events:
        if e.name == "rail_exit":
            out["rail_exit_speed_mps"] = e.detail.get("speed_mps")
    tb = out.get("t_burnout_s")
    if tb is not None:
        i = int(np.searchsorted(traj.t_s, tb - 1e-9))
        i = min(i, len(traj) - 1)
        out["burnout_alt_m"] = float(traj.alt_m[i])
        out["burnout_speed_mps"] = float(speed[i])
    ia = int(np.argmax(traj.alt_m))
    out["apogee_alt_m"] = float(traj.alt_m[ia])
    out["apogee_agl_m"] = float(traj.alt_m[ia] - alt0)
    out["apogee_time_s"] = out.get("t_apogee_s", float(traj.t_s[ia]))
    out["apogee_ned_m"] = traj.ned_m[ia].tolist()
    sel = flying if flying.any() else np.ones(len(traj), bool)
    iv = int(np.argmax(np.where(sel, speed, -1)))
    out["max_speed_mps"] = float(speed[iv])
    out["max_speed_time_s"] = float(traj.t_s[iv])
    out["max_mach"] = float(traj.mach.max())
    ia2 = int(np.argmax(np.where(sel, acc, -1)))
    out["max_accel_mps2"] = float(acc[ia2])
    out["max_accel_time_s"] = float(traj.t_s[ia2])
    out["max_qbar_pa"] = float(traj.qbar_pa.max())
    out["impact"] = "t_impact_s" in out
    out["final_lat_deg"] = math.degrees(float(traj.lat_rad[-1]))
    out["final_lon_deg"] = math.degrees(float(traj.lon_rad[-1]))
    out["final_ned_m"] = traj.ned_m[-1].tolist()
    return out


def format_summary(traj: Trajectory) -> str:
    """Human-readable summary lines."""
    s = summary(traj)
    m = traj.meta
    lines = [f"rockethil simulate: {m.get('name', '')} ({m.get('source', '')}), earth {m.get('earth_model')}, "
             f"dt {m.get('dt_us')} us, {len(traj)} rows"]
    if "rail_exit_speed_mps" in s:
        lines.append(f"  rail exit      t = {s['t_rail_exit_s']:8.3f} s   speed {s['rail_exit_speed_mps']:.2f} m/s")
    if "t_burnout_s" in s:
        lines.append(f"  burnout        t = {s['t_burnout_s']:8.3f} s   altitude {s['burnout_alt_m']:.1f} m, "
                     f"speed {s['burnout_speed_mps']:.1f} m/s")
    lines.append(f"  apogee         t = {s['apogee_time_s']:8.3f} s   altitude {s['apogee_alt_m']:.1f} m "
                 f"({s['apogee_agl_m']:.1f} m above launch), NED {np.round(s['apogee_ned_m'], 1).tolist()} m")
    lines.append(f"  maximum speed  {s['max_speed_mps']:.1f} m/s at t = {s['max_speed_time_s']:.2f} s, "
                 f"Mach {s['max_mach']:.3f}, acceleration {s['max_accel_mps2']:.2f} m/s^2 "
                 f"({s['max_accel_mps2'] / 9.80665:.2f} g) at t = {s['max_accel_time_s']:.2f} s")
    where = "impact " if s["impact"] else "end    "
    t_end = s.get("t_impact_s", s["t_end_s"])
    lines.append(f"  {where}        t = {t_end:8.3f} s   lat {s['final_lat_deg']:.6f} deg, lon {s['final_lon_deg']:.6f} deg, "
                 f"NED {np.round(s['final_ned_m'], 1).tolist()} m")
    return "\n".join(lines)
