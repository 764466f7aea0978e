"""`rockethil run --px4 PX4_BUILD_DIR`: the flight with real PX4 SITL firmware in the loop.

One command, three programs:

1. a PX4 data directory of our own (`rockethil.px4.make_data_dir`: the build's ``etc/`` plus the rocket
   airframe and ``px4-rc.params``) in a temporary folder, a free PX4 instance number N (its simulator
   port is 4560 + N, its MAVLink system id N + 1);
2. ``rockethil emulate --px4`` (the simulator PX4 connects to, lockstep) on port 4560 + N, recording
   ``flight.tlog`` and ``truth.csv``;
3. PX4 SITL: ``bin/px4 -d DATA/etc -w DATA/rootfs -i N`` with ``PX4_SYS_AUTOSTART`` = the rocket airframe
   and ``PX4_SIM_HOST_ADDR=127.0.0.1``; once its pre-arm checks pass on the pad it is put into Acro mode and
   armed with PX4's own client commands (``bin/px4-commander --instance N mode acro`` / ``arm``), the
   emulator paused (SIGSTOP) meanwhile so PX4's lockstep clock stands still while a command runs;
   armed, its roll/pitch/yaw outputs drive the fins;
4. after the flight PX4 is shut down (``px4-shutdown``), its ULog is copied to ``px4.ulg``, and our
   estimator runs on the recorded stream (``rockethil estimate --replay flight.tlog``: the same summary the
   live estimator gives, without a third process competing with the lockstep for the CPU), writing
   ``flight.rrd``, ``summary.json`` and ``estimates.csv``;
5. ``summary.json`` gets a ``px4`` section computed from the ULog against the truth (`px4_summary`), and
   ``flight.rrd`` PX4's estimate as the recording's "px4" source (`add_px4_to_rerun`).

Pacing as without PX4: real time by default, ``--speed N``, or ``--lockstep`` (= as fast as PX4 and the
emulator go). Ctrl-C stops the emulator, then PX4; the files written so far stay.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from rockethil.errors import UserError

#: how long PX4 may take from start to its first lockstep reply (s)
PX4_START_S = 180.0
#: the emulator's lockstep timeout with PX4 (s): PX4 may pause (logger, parameter saves) on a loaded machine
LOCKSTEP_TIMEOUT_S = 30.0
#: how long a PX4 client command may take (s)
CLIENT_TIMEOUT_S = 20.0
#: after `px4-shutdown`, how long PX4 gets to close its log and exit (s)
PX4_STOP_S = 20.0


# ---------------------------------------------------------------------------- PX4 process
def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _instance_running(i: int) -> bool:
    """A PX4 server holds instance i: it keeps a POSIX record lock (fcntl F_SETLK) on /tmp/px4_lock-i while
    it runs (platforms/posix/src/px4/common/main.cpp, get_server_running); a file left by a PX4 that has
    exited is not locked."""
    import fcntl

    path = Path(f"/tmp/px4_lock-{i}")
    if not path.exists():
        return False
    try:
        with open(path, "a") as fh:
            fcntl.lockf(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            fcntl.lockf(fh, fcntl.LOCK_UN)
    except OSError:
        return True
    return False


def free_instance(first: int = 1, last: int = 60) -> int:
    """A PX4 instance number no PX4 runs as and whose simulator TCP port and MAVLink UDP ports are free."""
    for i in range(first, last + 1):
        if _instance_running(i):
            continue
        if not _port_free(4560 + i):
            continue
        ok = True
        for port in (18570 + i, 14580 + i, 14280 + i, 13030 + i):
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                try:
                    s.bind(("0.0.0.0", port))
                except OSError:
                    ok = False
                    break
        if ok:
            return i
    raise UserError(f"--px4: no free PX4 instance number in {first}..{last} (TCP 4560+N or UDP 18570+N taken)")


class Px4:
    """PX4 SITL from `build` with the data directory `data` (see `rockethil.px4.make_data_dir`)."""

    def __init__(self, build: Path, data: Path, instance: int, log_path: Path, autostart: int):
        self.build = build
        self.data = data
        self.instance = instance
        self.rootfs = data / "rootfs"
        env = dict(os.environ)
        env.update(PX4_SYS_AUTOSTART=str(autostart), PX4_SIM_HOST_ADDR="127.0.0.1",
                   PATH=f"{data / 'etc' / 'init.d-posix'}{os.pathsep}{env.get('PATH', '')}")
        env.pop("PX4_SIM_MODEL", None)
        self.env = env
        self.log = open(log_path, "w", buffering=1)
        self.proc = subprocess.Popen(
            [str(build / "bin" / "px4"), "-d", str(data / "etc"), "-w", str(self.rootfs), "-i", str(instance)],
            cwd=self.rootfs, env=env, stdin=subprocess.DEVNULL, stdout=self.log, stderr=subprocess.STDOUT,
            start_new_session=True,
        )

    def client(self, module: str, *argv: str, timeout: float = CLIENT_TIMEOUT_S) -> tuple[int, str]:
        """Run ``bin/px4-MODULE --instance N ARGV``; (exit status, output)."""
        exe = self.build / "bin" / f"px4-{module}"
        try:
            r = subprocess.run([str(exe), "--instance", str(self.instance), *argv], cwd=self.rootfs, env=self.env,
                               stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            return 124, f"px4-{module} {' '.join(argv)}: no answer within {timeout:g} s"
        return r.returncode, (r.stdout or "") + (r.stderr or "")

    def poll(self) -> int | None:
        return self.proc.poll()

    def armed(self) -> bool:
        """PX4's vehicle_status says ARMED (arming_state 2)."""
        _, text = self.client("listener", "vehicle_status", "-n", "1")
        for line in text.splitlines():
            words = line.split(":")
            if len(words) == 2 and words[0].strip() == "arming_state":
                return words[1].strip() == "2"
        return False

    def cpu_s(self) -> float | None:
        """CPU time PX4 has used so far (user + system, all threads; Linux /proc), None elsewhere."""
        try:
            fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
            return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        except (OSError, ValueError, IndexError):
            return None

    def thread_cpu_s(self) -> dict[str, float]:
        """CPU time (s) per PX4 thread name (its work queues and modules: wq:rate_ctrl, wq:INS0, logger,
        mavlink_if0, ...; threads of one name summed), Linux /proc; {} elsewhere."""
        out: dict[str, float] = {}
        tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
        for task in Path(f"/proc/{self.proc.pid}/task").glob("*"):
            try:
                text = (task / "stat").read_text()
            except OSError:
                continue
            name = text[text.index("(") + 1:text.rindex(")")]
            f = text.rsplit(")", 1)[1].split()
            out[name] = out.get(name, 0.0) + (int(f[11]) + int(f[12])) / tick
        return dict(sorted(out.items(), key=lambda kv: -kv[1]))

    def stop(self, grace_s: float = PX4_STOP_S) -> int:
        """``px4-shutdown`` (PX4 closes its ULog), then SIGTERM, then SIGKILL."""
        if self.proc.poll() is None:
            self.client("shutdown", timeout=5.0)
            for sig in (signal.SIGTERM, signal.SIGKILL):
                try:
                    self.proc.wait(timeout=grace_s)
                    break
                except subprocess.TimeoutExpired:
                    try:
                        os.killpg(self.proc.pid, sig)
                    except ProcessLookupError:
                        pass
                    grace_s = 5.0
        rc = self.proc.wait()
        if not self.log.closed:
            self.log.close()
        for stale in (f"/tmp/px4-sock-{self.instance}", f"/tmp/px4_lock-{self.instance}"):
            if not _instance_running(self.instance):  # what our PX4 left behind
                Path(stale).unlink(missing_ok=True)
        return rc

    def ulog(self) -> Path | None:
        """The newest ULog PX4 wrote in this run."""
        logs = sorted((self.rootfs / "log").rglob("*.ulg"), key=lambda p: p.stat().st_mtime)
        return logs[-1] if logs else None


# ---------------------------------------------------------------------------- arming
class Armer(threading.Thread):
    """Puts PX4 into Acro and arms it on the pad, at `arm_at_s` of simulation time (PX4's clock).

    PX4's clock is the simulation's (lockstep), so the emulator is run in short bursts and paused
    (SIGSTOP; PX4 then waits for the next sensor step and its clock stands still) while PX4 is asked for
    its time and state (``listener vehicle_local_position``). Once the time has come and EKF2 has a
    position, still paused: ``commander mode acro``, ``commander arm -f``, and ``listener vehicle_status``
    to confirm; then the emulator runs on freely.

    Why forced: Acro (like every mode PX4 flies by stick) requires manual control input, and without it
    PX4's mode check clears the arming bits of those modes (src/modules/commander/HealthAndArmingChecks/
    checks/modeCheck.cpp, "No manual control input"); a rocket has no sticks. ``-f`` skips PX4's pre-arm
    checks only; after arming, PX4's failsafes and EKF2 run as usual (the ULog shows the mode stays Acro)."""

    #: how long the emulator runs between two looks at PX4 before the arming (wall s)
    BURST_S = 0.03

    def __init__(self, px4: Px4, emulator_pid_fn, arm_at_s: float):
        super().__init__(daemon=True)
        self.px4 = px4
        self.emulator_pid = emulator_pid_fn
        self.arm_at_s = arm_at_s
        self.armed = False
        self.forced = True
        self.attempts = 0
        self.armed_at_s: float | None = None
        self.px4_time_s: float | None = None
        self.last_output = ""
        self.stop_event = threading.Event()

    def _pause(self, pid: int, sig: int) -> bool:
        try:
            os.kill(pid, sig)
            return True
        except ProcessLookupError:
            return False

    def _look(self) -> tuple[float | None, bool]:
        """(PX4's time s, EKF2 has a horizontal and vertical position) from vehicle_local_position."""
        _, text = self.px4.client("listener", "vehicle_local_position", "-n", "1")
        fields = {}
        for line in text.splitlines():
            key, sep, val = line.partition(":")
            if sep:
                fields[key.strip()] = val.strip().split(" ")[0]
        try:
            t = int(fields["timestamp"]) * 1e-6
        except (KeyError, ValueError):
            return None, False
        ready = all(fields.get(k) == "True" for k in ("xy_valid", "z_valid", "v_xy_valid", "v_z_valid"))
        return t, ready

    def run(self) -> None:
        while not self.stop_event.is_set():
            if self.px4.poll() is not None:
                return
            pid = self.emulator_pid()
            if pid is None:
                if self.stop_event.wait(0.05):
                    return
                continue
            if not self._pause(pid, signal.SIGSTOP):
                return
            try:
                t, ready = self._look()
                if t is not None:
                    self.px4_time_s = t
                if t is not None and t >= self.arm_at_s and ready:
                    self.attempts += 1
                    self.px4.client("commander", "mode", "acro")
                    _, out = self.px4.client("commander", "arm", "-f")
                    self.last_output = out.strip()
                    if self.px4.armed():
                        self.armed = True
                        self.armed_at_s = t
                        return
            finally:
                self._pause(pid, signal.SIGCONT)
            if self.stop_event.wait(self.BURST_S):
                return


def arm_time_s(config_path) -> float:
    """When to arm (simulation s): half-way through the wait on the rail, at most 5 s after the start
    (EKF2 aligns its tilt in about 1.5 s and its heading and GNSS position by about 3 s here)."""
    from rockethil.config import load_config
    from sim.config import load_sim_config

    try:
        wait_s = float(load_sim_config(load_config(config_path)).launch.wait_s)
    except (AttributeError, TypeError, ValueError):
        wait_s = 10.0
    return max(0.5, min(5.0, 0.5 * wait_s))


# ---------------------------------------------------------------------------- ULog -> summary
def _topic(ulog, name: str, multi_id: int = 0):
    for d in ulog.data_list:
        if d.name == name and d.multi_id == multi_id:
            return d.data
    return None


def _quat_err_deg(q_est: np.ndarray, q_true: np.ndarray) -> np.ndarray:
    """Angle (deg) of the rotation between two body-to-NED quaternions [w x y z], row by row."""
    dot = np.abs(np.sum(q_est * q_true, axis=1)) / (np.linalg.norm(q_est, axis=1) * np.linalg.norm(q_true, axis=1))
    return np.degrees(2.0 * np.arccos(np.clip(dot, -1.0, 1.0)))


def _interp(t_src: np.ndarray, y: np.ndarray, t: np.ndarray) -> np.ndarray:
    if y.ndim == 1:
        return np.interp(t, t_src, y)
    return np.stack([np.interp(t, t_src, y[:, k]) for k in range(y.shape[1])], axis=1)


def read_px4_estimate(ulg_path) -> dict:
    """PX4's EKF2 output from a ULog, on PX4's clock (lockstep: the simulation time of the HIL_SENSOR
    steps), in SI: t_s, lat/lon (deg), alt (m), NED velocity, body-to-NED quaternion; plus vehicle
    status, land detector, actuator outputs and EKF2 flags as they change."""
    from pyulog import ULog

    ulog = ULog(str(ulg_path))
    out: dict = {"path": str(ulg_path)}
    gp = _topic(ulog, "vehicle_global_position")
    if gp is not None:
        out["gpos"] = {"t_s": gp["timestamp"] * 1e-6, "lat_deg": gp["lat"], "lon_deg": gp["lon"],
                       "alt_m": gp["alt"].astype(float)}
    lp = _topic(ulog, "vehicle_local_position")
    if lp is not None:
        out["lpos"] = {"t_s": lp["timestamp"] * 1e-6,
                       "v_ned_mps": np.stack([lp["vx"], lp["vy"], lp["vz"]], axis=1).astype(float),
                       "ned_m": np.stack([lp["x"], lp["y"], lp["z"]], axis=1).astype(float)}
    att = _topic(ulog, "vehicle_attitude")
    if att is not None:
        out["att"] = {"t_s": att["timestamp"] * 1e-6,
                      "q": np.stack([att[f"q[{k}]"] for k in range(4)], axis=1).astype(float)}
    vs = _topic(ulog, "vehicle_status")
    if vs is not None:
        out["status"] = {"t_s": vs["timestamp"] * 1e-6, "arming_state": vs["arming_state"], "nav_state": vs["nav_state"]}
    ld = _topic(ulog, "vehicle_land_detected")
    if ld is not None:
        out["land"] = {"t_s": ld["timestamp"] * 1e-6, "landed": ld["landed"]}
    sv = _topic(ulog, "actuator_servos")  # control allocation's servo commands, -1..1 (outputs 1-3 = controls[0..2])
    if sv is not None:
        out["outputs"] = {"t_s": sv["timestamp"] * 1e-6,
                          "u": np.stack([sv[f"control[{k}]"] for k in range(3)], axis=1).astype(float)}
    ef = _topic(ulog, "estimator_status_flags")
    if ef is not None:
        fs = {k: ef[k] for k in ef if k.startswith("fs_")}
        out["flags"] = {"t_s": ef["timestamp"] * 1e-6, "fs": fs,
                        "cs_gps": ef.get("cs_gps"), "cs_inertial_dead_reckoning": ef.get("cs_inertial_dead_reckoning")}
    es = _topic(ulog, "estimator_status")
    if es is not None:
        out["est_status"] = {"t_s": es["timestamp"] * 1e-6, "filter_fault_flags": es["filter_fault_flags"],
                             "gps_check_fail_flags": es["gps_check_fail_flags"]}
    out["messages"] = [(m.timestamp * 1e-6, m.log_level_str(), m.message) for m in ulog.logged_messages]
    out["params"] = dict(ulog.initial_parameters)
    return out


def _truth_geodetic(truth_csv) -> dict:
    from rockethil.report import _read_csv_columns

    c = _read_csv_columns(Path(truth_csv))
    return {k: np.asarray(c[k], dtype=float) for k in
            ("t_s", "lat_deg", "lon_deg", "alt_m", "vn_mps", "ve_mps", "vd_mps", "qw", "qx", "qy", "qz",
             "fin_roll_rad", "fin_pitch_rad", "fin_yaw_rad", "phase") if k in c}


def _events(truth: dict) -> tuple[float | None, float | None]:
    """(lift-off, apogee) times from the truth: first motion off the pad, highest altitude."""
    t, alt = truth["t_s"], truth["alt_m"]
    v = np.sqrt(truth["vn_mps"] ** 2 + truth["ve_mps"] ** 2 + truth["vd_mps"] ** 2)
    moving = np.nonzero(v > 0.1)[0]
    t_lift = float(t[moving[0]]) if moving.size else None
    t_apo = float(t[int(np.argmax(alt))]) if alt.size else None
    return t_lift, t_apo


def px4_summary(ulg_path, truth_csv, servo_max_deg: float = 25.0) -> dict:
    """The ``px4`` section of summary.json: PX4's EKF2 against the truth (altitude, horizontal, 3-D
    position, velocity, attitude; max and RMS from lift-off to apogee and over the whole flight), the
    arming, mode and in-air history, the fin commands PX4 output (normalised -1..1 and in deg through
    the [servo] scale), and EKF2's fault flags after lift-off."""
    import pymap3d

    px = read_px4_estimate(ulg_path)
    tr = _truth_geodetic(truth_csv)
    t_lift, t_apo = _events(tr)
    out: dict = {"ulog": Path(ulg_path).name, "liftoff_s": t_lift, "apogee_s": t_apo}

    st = px.get("status")
    if st is not None:
        armed = st["arming_state"] == 2
        out["armed"] = bool(armed.any())
        out["armed_at_s"] = float(st["t_s"][np.argmax(armed)]) if armed.any() else None
        out["armed_at_liftoff"] = bool(t_lift is not None and armed[st["t_s"] <= t_lift].any()
                                       and armed[np.searchsorted(st["t_s"], t_lift, side="right") - 1])
        out["nav_states"] = sorted({int(x) for x in st["nav_state"][armed]}) if armed.any() else []
    ld = px.get("land")
    if ld is not None:
        air = ~ld["landed"].astype(bool)
        out["in_air"] = bool(air.any())
        out["in_air_at_s"] = float(ld["t_s"][np.argmax(air)]) if air.any() else None
    ao = px.get("outputs")
    if ao is not None and t_lift is not None:
        sel = ao["t_s"] >= t_lift
        if st is not None:  # only what PX4 sent armed (disarmed, the simulator flies its fin schedule)
            k = np.clip(np.searchsorted(st["t_s"], ao["t_s"], side="right") - 1, 0, None)
            sel &= st["arming_state"][k] == 2
        u = ao["u"][sel]
        u = u[np.all(np.isfinite(u), axis=1)] if u.size else u
        if u.size:
            out["fins"] = {
                "outputs": "controls[0..2] = roll, pitch, yaw",
                "max_abs_normalised": [float(x) for x in np.max(np.abs(u), axis=0)],
                "rms_normalised": [float(x) for x in np.sqrt(np.mean(u ** 2, axis=0))],
                "max_abs_deg": [float(x) for x in servo_max_deg * np.minimum(np.max(np.abs(u), axis=0), 1.0)],
                "saturated_share": [float(x) for x in np.mean(np.abs(u) >= 0.999, axis=0)],
                "within_limits": bool(np.all(np.abs(u) <= 1.0 + 1e-6)),
            }
    if "fin_roll_rad" in tr and t_lift is not None:
        sel = tr["t_s"] >= t_lift
        fins = np.stack([tr["fin_roll_rad"], tr["fin_pitch_rad"], tr["fin_yaw_rad"]], axis=1)[sel]
        out.setdefault("fins", {})["applied_max_abs_deg"] = [float(x) for x in np.degrees(np.max(np.abs(fins), axis=0))]

    gp, lp, att = px.get("gpos"), px.get("lpos"), px.get("att")
    if gp is not None and t_lift is not None:
        lat0, lon0, h0 = tr["lat_deg"][0], tr["lon_deg"][0], tr["alt_m"][0]
        t = gp["t_s"]
        keep = (t >= tr["t_s"][0]) & (t <= tr["t_s"][-1])
        t = t[keep]
        n_e, e_e, d_e = pymap3d.geodetic2ned(gp["lat_deg"][keep], gp["lon_deg"][keep], gp["alt_m"][keep], lat0, lon0, h0)
        n_t, e_t, d_t = pymap3d.geodetic2ned(_interp(tr["t_s"], tr["lat_deg"], t), _interp(tr["t_s"], tr["lon_deg"], t),
                                             _interp(tr["t_s"], tr["alt_m"], t), lat0, lon0, h0)
        err_alt = (-np.asarray(d_e)) - (-np.asarray(d_t))
        err_h = np.hypot(np.asarray(n_e) - n_t, np.asarray(e_e) - e_t)
        err_3d = np.sqrt(err_h ** 2 + err_alt ** 2)
        windows = {"liftoff_to_apogee": (t_lift, t_apo if t_apo is not None else t[-1]), "flight": (t_lift, t[-1])}
        for key, (a, b) in windows.items():
            m = (t >= a) & (t <= b)
            if not m.any():
                continue
            sec = {
                "altitude_max_m": float(np.max(np.abs(err_alt[m]))),
                "altitude_rms_m": float(np.sqrt(np.mean(err_alt[m] ** 2))),
                "horizontal_max_m": float(np.max(err_h[m])),
                "horizontal_rms_m": float(np.sqrt(np.mean(err_h[m] ** 2))),
                "position_max_m": float(np.max(err_3d[m])),
                "position_rms_m": float(np.sqrt(np.mean(err_3d[m] ** 2))),
            }
            if lp is not None:
                tl = lp["t_s"]
                ml = (tl >= a) & (tl <= b)
                v_t = np.stack([_interp(tr["t_s"], tr[k], tl[ml]) for k in ("vn_mps", "ve_mps", "vd_mps")], axis=1)
                ev = np.linalg.norm(lp["v_ned_mps"][ml] - v_t, axis=1)
                if ev.size:
                    sec["velocity_max_mps"] = float(np.max(ev))
                    sec["velocity_rms_mps"] = float(np.sqrt(np.mean(ev ** 2)))
            if att is not None and "qw" in tr:
                ta = att["t_s"]
                ma = (ta >= a) & (ta <= b)
                q_t = np.stack([_interp(tr["t_s"], tr[k], ta[ma]) for k in ("qw", "qx", "qy", "qz")], axis=1)
                ea = _quat_err_deg(att["q"][ma], q_t)
                if ea.size:
                    sec["attitude_max_deg"] = float(np.max(ea))
                    sec["attitude_rms_deg"] = float(np.sqrt(np.mean(ea ** 2)))
            out[key] = sec
        # the per-sample series the report draws
        out["_series"] = {"t_s": t, "err_alt_m": err_alt, "err_h_m": err_h}

    fl = px.get("flags")
    if fl is not None and t_lift is not None:
        sel = fl["t_s"] >= t_lift
        raised = {k: float(fl["t_s"][sel][np.argmax(v[sel] != 0)]) for k, v in fl["fs"].items()
                  if sel.any() and np.any(v[sel] != 0)}
        out["ekf2_fault_flags_after_liftoff"] = raised  # flag name -> first time raised (s)
        if fl.get("cs_gps") is not None and sel.any():
            out["gnss_fused_share_after_liftoff"] = float(np.mean(fl["cs_gps"][sel] != 0))
    es = px.get("est_status")
    if es is not None and t_lift is not None:
        sel = es["t_s"] >= t_lift
        if sel.any():
            out["filter_fault_flags_after_liftoff"] = int(np.bitwise_or.reduce(es["filter_fault_flags"][sel].astype(np.int64)))
            out["gps_check_fail_flags_after_liftoff"] = int(np.bitwise_or.reduce(es["gps_check_fail_flags"][sel].astype(np.int64)))
    a = out.get("liftoff_to_apogee", {})
    out["acceptance"] = {
        "altitude_within_10m": a.get("altitude_max_m", np.inf) <= 10.0,
        "horizontal_within_10m": a.get("horizontal_max_m", np.inf) <= 10.0,
        "no_ekf2_fault_after_liftoff": not out.get("ekf2_fault_flags_after_liftoff") and not out.get("filter_fault_flags_after_liftoff"),
        "armed_at_liftoff": bool(out.get("armed_at_liftoff")),
        "fins_within_limits": bool(out.get("fins", {}).get("within_limits", False)),
    }
    out["acceptance"] = {k: bool(v) for k, v in out["acceptance"].items()}
    return out


def public(summary: dict) -> dict:
    """`px4_summary` without its per-sample series (what goes into summary.json)."""
    return {k: v for k, v in summary.items() if not k.startswith("_")}


# ---------------------------------------------------------------------------- the job
def build_emulate_argv(args, out: Path, port: int, sysid: int, emu_opts: set[str]) -> list[str]:
    """argv of ``rockethil emulate --px4`` for this run."""
    from rockethil.run import flight_args

    emu = [sys.executable, "-m", "rockethil.cli", "emulate", "--px4", "--px4-port", str(port),
           "--tlog", str(out / "flight.tlog")]
    if "--peer" in emu_opts:
        # our estimator replays flight.tlog after the flight: it needs the truth (SIM_STATE), GPS_INPUT and
        # HIL_GPS on the simulation timeline, which the px4 profile leaves out (PX4 ignores them)
        emu += ["--peer", "rockethil"]
    if "--command-sysid" in emu_opts:
        emu += ["--command-sysid", str(sysid)]  # PX4 instance N speaks as MAVLink system N + 1
    if "--lockstep-timeout" in emu_opts:
        emu += ["--lockstep-timeout", repr(LOCKSTEP_TIMEOUT_S)]
    if "--connect-timeout" in emu_opts:
        emu += ["--connect-timeout", repr(PX4_START_S)]
    emu += flight_args(args, emu_opts)  # under --lockstep PX4 paces the flight
    if "--truth-csv" in emu_opts:
        emu += ["--truth-csv", str(out / "truth.csv")]
    if "--summary-json" in emu_opts:
        emu += ["--summary-json", str(out / "emulate.json")]
    return emu


def build_estimate_argv(args, out: Path, est_opts: set[str], site) -> list[str]:
    """argv of ``rockethil estimate --replay flight.tlog`` (our estimator on the stream PX4 flew), given the
    surveyed site (`rockethil.survey.Surveyed`) as `rockethil run` gives it."""
    from rockethil.run import site_args, spec_args

    est = [sys.executable, "-m", "rockethil.cli", "estimate", "--replay", str(out / "flight.tlog"),
           "--rrd", str(out / "flight.rrd"), "--summary", str(out / "summary.json")]
    if "--estimates" in est_opts:
        est += ["--estimates", str(out / "estimates.csv")]
    est += site_args(site.pad, site.launcher, est_opts, pad_sigma=site.pad_sigma_ned_m,
                     launcher_sigma=site.launcher_sigma_deg)
    return est + spec_args(args, est_opts)


def _servo_max_deg(config_path) -> float:
    from emulator.link.config import load_link_config
    from rockethil.config import load_config

    import math

    return math.degrees(load_link_config(load_config(config_path)).servo.max_deflection_rad)


def main(args) -> int:
    """`rockethil run --px4 BUILD_DIR` (the options of `rockethil run`, which has checked the common ones)."""
    from rockethil import px4 as setup
    from rockethil.run import (
        EMULATE_MODULE, ESTIMATE_MODULE, Child, Progress, _fmt_summary, _site_of, cli_default, cli_options,
        default_out_dir, prepare_out_dir,
    )

    build = setup.check_build(args.px4)  # (the options common with `rockethil run` are checked there)
    extra = dict(setup.parse_param(x) for x in (getattr(args, "px4_param", None) or []))
    seed = args.seed if args.seed is not None else int(cli_default(EMULATE_MODULE, "seed") or 0)
    site = _site_of(args.config, seed)  # the survey error is drawn from the run's (the sensors') seed
    emu_opts = cli_options(EMULATE_MODULE)
    est_opts = cli_options(ESTIMATE_MODULE)
    try:
        import pyulog  # noqa: F401
    except ImportError:
        raise UserError("--px4: the Python package pyulog is missing (pip install pyulog)") from None

    out = Path(args.out) if args.out else default_out_dir()
    prepare_out_dir(out, getattr(args, "force", False))
    instance = free_instance()
    port = 4560 + instance
    work = Path(tempfile.mkdtemp(prefix=f"rockethil-px4-{instance}-"))
    data = setup.make_data_dir(build, work / "px4", extra)
    emu_argv = build_emulate_argv(args, out, port, instance + 1, emu_opts)
    (out / "commands.txt").write_text(" ".join(emu_argv) + "\n" + f"{build / 'bin' / 'px4'} -d {data / 'etc'} -w "
                                      f"{data / 'rootfs'} -i {instance}  (PX4_SYS_AUTOSTART={setup.AUTOSTART})\n")

    progress = Progress(enabled=not args.quiet)
    interrupted: list[int] = []

    def on_signal(signum, _frame):
        interrupted.append(signum)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    emulator = px4 = armer = None
    emu_rc = px4_rc = px4_cpu_s = None
    px4_threads: dict[str, float] = {}
    t0 = time.monotonic()
    try:
        pace = "lockstep, as fast as possible" if args.lockstep else f"speed x{args.speed:g}" if args.speed else "real time"
        print(f"rockethil run: output {out}/  (PX4 SITL {build}, instance {instance}, TCP 127.0.0.1:{port}, {pace})",
              file=sys.stderr)
        emulator = Child("emulate", emu_argv, out / "emulate.log", progress.feed)
        px4 = Px4(build, data, instance, out / "px4.log", setup.AUTOSTART)
        armer = Armer(px4, lambda: emulator.proc.pid if emulator.poll() is None else None, arm_time_s(args.config))
        armer.start()
        while not interrupted:
            if emulator.poll() is not None:
                break
            if px4.poll() is not None:
                print(f"rockethil run: PX4 exited (status {px4.poll()}) during the flight", file=sys.stderr)
                break
            time.sleep(0.05)
            progress.draw()
        armer.stop_event.set()
        armer.join(timeout=3 * CLIENT_TIMEOUT_S)  # an attempt under way resumes the emulator when it ends
        if emulator.poll() is None:
            try:
                os.kill(emulator.proc.pid, signal.SIGCONT)  # never leave it paused
            except ProcessLookupError:
                pass
        if interrupted:
            progress.end()
            print(f"rockethil run: {signal.Signals(interrupted[0]).name}: stopping the emulator and PX4", file=sys.stderr)
        emu_rc = emulator.stop(signal.SIGINT) if emulator.poll() is None else emulator.proc.wait()
        emulator.close()
        px4_cpu_s = px4.cpu_s()  # the flight's (PX4 idles once the sensor steps stop)
        px4_threads = px4.thread_cpu_s()
        px4_rc = px4.stop()
        progress.end()
    finally:
        if emulator is not None and emulator.poll() is None:
            emulator.stop(signal.SIGTERM, grace_s=3.0)
        if px4 is not None and px4.poll() is None:
            px4.stop(grace_s=3.0)
        for s, h in old.items():
            signal.signal(s, h)
    flight_wall_s = time.monotonic() - t0

    ulg = px4.ulog() if px4 is not None else None
    if ulg is not None:
        shutil.copy2(ulg, out / "px4.ulg")
    shutil.rmtree(work, ignore_errors=True)

    # our estimator on the recorded stream
    est_rc = None
    if (out / "flight.tlog").is_file() and not interrupted:
        est = Child("estimate", build_estimate_argv(args, out, est_opts, site), out / "estimate.log",
                    lambda name, line: None)
        est_rc = est.proc.wait()
        est.close()
        if est_rc != 0:
            print(f"rockethil run: estimator failed (exit status {est_rc}); last lines of {out / 'estimate.log'}:",
                  file=sys.stderr)
            for line in list(est.tail)[-8:]:
                print(f"  | {line}", file=sys.stderr)

    summary: dict = {}
    if (out / "summary.json").is_file():
        try:
            summary = json.loads((out / "summary.json").read_text())
        except (OSError, ValueError):
            summary = {}
    px4_sec: dict | None = None
    if (out / "px4.ulg").is_file() and (out / "truth.csv").is_file():
        px4_sec = public(px4_summary(out / "px4.ulg", out / "truth.csv", _servo_max_deg(args.config)))
        px4_sec.update(params_given=extra, instance=instance, build=str(build), autostart=setup.AUTOSTART,
                       arm={"commanded_at_s": armer.armed_at_s if armer else None,
                            "attempts": armer.attempts if armer else 0, "forced": bool(armer and armer.forced),
                            "px4_output": armer.last_output if armer else ""},
                       wall_time_s=flight_wall_s)
        emu_sum = {}
        try:
            emu_sum = json.loads((out / "emulate.json").read_text())
        except (OSError, ValueError):
            pass
        if emu_sum:
            px4_sec["lockstep"] = {"sim_time_s": emu_sum.get("sim_time_s"), "wall_time_s": emu_sum.get("wall_time_s"),
                                   "real_time_factor": (emu_sum["sim_time_s"] / emu_sum["wall_time_s"])
                                   if emu_sum.get("wall_time_s") else None,
                                   "emulator_cpu_s": emu_sum.get("cpu_time_s"),
                                   "px4_cpu_s": px4_cpu_s,
                                   "px4_thread_cpu_s": {k: round(v, 2) for k, v in list(px4_threads.items())[:12]},
                                   "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
                                   "replies": (emu_sum.get("lockstep") or {}).get("replies"),
                                   "commands": emu_sum.get("commands")}
        summary["px4"] = px4_sec
        (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float))
        if (out / "flight.rrd").is_file():
            try:
                add_px4_to_rerun(out / "flight.rrd", out / "px4.ulg", out / "truth.csv")
            except (OSError, IndexError, subprocess.SubprocessError) as exc:
                print(f"rockethil run: PX4's estimate not added to flight.rrd ({exc})", file=sys.stderr)

    files = [p for p in ("px4.ulg", "flight.rrd", "flight.tlog", "summary.json", "estimates.csv", "truth.csv", "px4.log")
             if (out / p).exists()]
    print(f"output: {out}/  ({', '.join(files) or 'no files'})")
    if summary:
        print("summary (our estimator):")
        print(_fmt_summary(summary))
    if px4_sec:
        print(format_px4(px4_sec))
    if interrupted:
        return 128 + interrupted[0]
    emu_ok = emu_rc == 0
    if not emu_ok:
        print(f"rockethil run: emulator failed (exit status {emu_rc}); see {out / 'emulate.log'}", file=sys.stderr)
    return 0 if (emu_ok and est_rc == 0 and px4_sec is not None) else 1


def format_px4(s: dict) -> str:
    lines = ["PX4 (EKF2 against truth):"]
    lines.append(f"  armed {s.get('armed')} (at {s.get('armed_at_s')} s, forced {s.get('arm', {}).get('forced')}), "
                 f"in air from {s.get('in_air_at_s')} s, lift-off {s.get('liftoff_s')} s, apogee {s.get('apogee_s')} s")
    for key in ("liftoff_to_apogee", "flight"):
        w = s.get(key)
        if w:
            lines.append(f"  {key.replace('_', ' ')}: altitude max {w['altitude_max_m']:.1f} m, horizontal max "
                         f"{w['horizontal_max_m']:.1f} m, velocity max {w.get('velocity_max_mps', float('nan')):.2f} m/s, "
                         f"attitude max {w.get('attitude_max_deg', float('nan')):.2f} deg")
    f = s.get("fins")
    if f and "max_abs_deg" in f:
        lines.append(f"  fins (roll, pitch, yaw) max {', '.join(f'{x:.1f}' for x in f['max_abs_deg'])} deg commanded")
    lines.append(f"  EKF2 fault flags after lift-off: {s.get('ekf2_fault_flags_after_liftoff') or 'none'}")
    ls = s.get("lockstep") or {}
    if ls.get("real_time_factor"):
        lines.append(f"  lockstep: {ls['sim_time_s']:.1f} s of flight in {ls['wall_time_s']:.1f} s "
                     f"({ls['real_time_factor']:.1f}x real time); CPU: emulator {ls.get('emulator_cpu_s') or 0:.1f} s, "
                     f"PX4 {ls.get('px4_cpu_s') or 0:.1f} s (start-up included)")
    return "\n".join(lines)


def px4_track(ulg_path, truth_csv) -> dict:
    """PX4's EKF2 position in the truth's launch frame, for the report's figures: t_s, ned_m (N,3) and
    err_ned_m (N,3) = PX4 minus truth (each geodetic point taken to the pad's NED frame, the error added
    to the truth's own NED track so that both curves share the frame of `truth.csv`)."""
    import pymap3d

    from rockethil.report import read_truth_csv

    px = read_px4_estimate(ulg_path)
    tr = _truth_geodetic(truth_csv)
    tn = read_truth_csv(Path(truth_csv))
    gp = px.get("gpos")
    if gp is None:
        raise UserError(f"{ulg_path}: no vehicle_global_position in this ULog")
    t = gp["t_s"]
    keep = (t >= tr["t_s"][0]) & (t <= tr["t_s"][-1])
    t = t[keep]
    lat0, lon0, h0 = tr["lat_deg"][0], tr["lon_deg"][0], tr["alt_m"][0]
    e = np.stack(pymap3d.geodetic2ned(gp["lat_deg"][keep], gp["lon_deg"][keep], gp["alt_m"][keep], lat0, lon0, h0), axis=1)
    r = np.stack(pymap3d.geodetic2ned(_interp(tr["t_s"], tr["lat_deg"], t), _interp(tr["t_s"], tr["lon_deg"], t),
                                      _interp(tr["t_s"], tr["alt_m"], t), lat0, lon0, h0), axis=1)
    err = e - r
    ned_true = _interp(tn["t_s"], tn["ned_m"], t)
    return {"source": str(ulg_path), "t_s": t, "ned_m": ned_true + err, "err_ned_m": err}


# ---------------------------------------------------------------------------- Rerun
def add_px4_to_rerun(rrd_path, ulg_path, truth_csv) -> list[str]:
    """Add PX4's EKF2 estimate to the run's Rerun recording as the source "px4" of its layout
    (`estimator.rerun_log.append_source`: the recording's own ids, merged into the file, so the views named
    for PX4 show it beside the truth and our estimate): position in the launch frame, NED velocity,
    attitude, the position error (truth minus PX4, the recording's sign) and the 3-D path. Returns the
    entity paths written."""
    from estimator.rerun_log import PX4, append_source, error_path, path3d, state_path

    track = px4_track(ulg_path, truth_csv)
    px = read_px4_estimate(ulg_path)
    t_s = track["t_s"]
    if len(t_s) == 0:
        raise UserError(f"{ulg_path}: no PX4 position during the flight")
    cols = {"p_n0_m": track["ned_m"], "err_pos_ned_m": -track["err_ned_m"]}
    written = [state_path("position", PX4), error_path("position", PX4), path3d(PX4)]
    lp, att = px.get("lpos"), px.get("att")
    if lp is not None and len(lp["t_s"]):
        cols["v_ned_mps"] = _interp(lp["t_s"], lp["v_ned_mps"], t_s)
        written.append(state_path("velocity", PX4))
    if att is not None and len(att["t_s"]):  # the attitude sample nearest each position time
        k = np.clip(np.searchsorted(att["t_s"], t_s), 0, len(att["t_s"]) - 1)
        cols["q_body_to_ned"] = att["q"][k]
        written.append(state_path("attitude", PX4))
    append_source(rrd_path, PX4, np.round(t_s * 1e6).astype(np.int64), **cols)
    return written
