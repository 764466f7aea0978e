"""A synthetic flight and its MAVLink stream, generated independently of the estimator and of `sim`.

Truth is integrated in ECEF (RK4, 2 sub-steps per IMU sample) on a rotating WGS-84 Earth with J2
gravitation; the IMU readings are the *inputs* of that integration (specific force and angular rate
relative to inertial space), so they are exact up to the chosen noise. Geodetic conversions use pymap3d.

Flight: `rail_s` at rest on a rail (pitch `rail_pitch_deg`, heading `azimuth_deg`), then a boost with
constant thrust acceleration along body x, then a drag-free coast, with a constant roll rate and a slow
pitch-over. Sensors: IMU (white noise + constant biases), mag (constant NED field + bias + noise),
baro (US 1976 pressure of the height, + offset + noise), GPS with latency and a Gauss-Markov position
error, truth as SIM_STATE at `truth_hz`. Temperature: the IMU's sensor temperature T = `imu_temp_degc` +
`imu_temp_rate_k_per_s` t (quantized to `imu_temp_res_degc`), which moves the gyro bias by
`gyro_temp_coeff` (T - 25 degC), sent in HIL_SENSOR.temperature on ticks without a barometer sample (as the
emulator's encoder does; 0.0 there when `imu_temp_reported` is False); the barometer's `baro_temp_degc` on
ticks with one.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np
import pymap3d

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

A = 6378137.0
GM = 3.986004418e14
J2 = 1.082629821313e-3
OM = 7.292115e-5
OMV = np.array([0.0, 0.0, OM])


def cross(a, b):
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def grav_ecef(r):
    x, y, z = r
    r2 = x * x + y * y + z * z
    rn = math.sqrt(r2)
    k = 1.5 * J2 * A * A / r2
    zz = 5 * z * z / r2
    m = -GM / (r2 * rn)
    return np.array([m * x * (1 + k * (1 - zz)), m * y * (1 + k * (1 - zz)), m * z * (1 + k * (3 - zz))])


def qmul(a, b):
    return np.array([
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ])


def qdcm(q):
    w, x, y, z = q
    return np.array([
        [w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z],
    ])


def dcm_quat(c):
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(c).as_quat()
    q = np.array([w, x, y, z])
    return q if w >= 0 else -q


def c_ecef_ned(lat, lon):
    """v_ned = C v_ecef (radians)."""
    sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
    return np.array([[-sl * co, -sl * so, cl], [-so, co, 0.0], [-cl * co, -cl * so, -sl]])


def euler_quat(roll, pitch, yaw):
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


def us1976_pressure(h_m):
    r0 = 6356766.0
    hg = r0 * h_m / (r0 + h_m)
    R, g0 = 8.31432 / 0.0289644, 9.80665
    layers = [(0.0, 288.15, -0.0065, 101325.0), (11000.0, 216.65, 0.0, 22632.06), (20000.0, 216.65, 0.001, 5474.889),
              (32000.0, 228.65, 0.0028, 868.0187)]
    h0, t0, L, p0 = [l for l in layers if hg >= l[0]][-1]
    if L == 0:
        return p0 * math.exp(-g0 * (hg - h0) / (R * t0))
    return p0 * (1 + L * (hg - h0) / t0) ** (-g0 / (R * L))


@dataclass
class SynthConfig:
    lat_deg: float = 39.0
    lon_deg: float = -104.0
    alt_m: float = 1500.0
    azimuth_deg: float = 30.0
    rail_pitch_deg: float = 80.0
    rail_s: float = 10.0
    boost_s: float = 4.0
    thrust_mps2: float = 40.0
    ramp_s: float = 0.25
    coast_s: float = 16.0
    roll_rate_radps: float = 1.0
    pitch_rate_radps: float = -0.03
    imu_hz: float = 500.0
    gyro_sigma_radps: float = 2e-3  # per sample
    accel_sigma_mps2: float = 2e-2
    gyro_bias_radps: tuple = (2e-3, -1e-3, 1.5e-3)
    gyro_temp_coeff: tuple = (0.0, 0.0, 0.0)  # (rad/s)/K, per axis
    imu_temp_degc: float = 15.0
    imu_temp_rate_k_per_s: float = 0.0
    imu_temp_res_degc: float = 0.0
    imu_temp_reported: bool = True
    baro_temp_degc: float = 15.0
    accel_bias_mps2: tuple = (0.05, -0.04, 0.03)
    accel_misalign: tuple = (0.0,) * 6  # cross-axis terms [xy, xz, yx, yz, zx, zy] of a = (I + M) f + b
    mag_ned_uT: tuple = (20.0, 3.0, 45.0)
    mag_bias_uT: tuple = (1.0, -0.5, 0.8)
    mag_sigma_uT: float = 0.3
    mag_hz: float = 50.0
    baro_hz: float = 50.0
    baro_sigma_pa: float = 5.0
    baro_offset_m: float = 12.0
    gps_hz: float = 10.0
    gps_latency_s: float = 0.1
    gps_gm_sigma: tuple = (1.2, 1.2, 2.0)
    gps_gm_tau_s: float = 1000.0
    gps_white_m: float = 0.1
    gps_vel_sigma_mps: float = 0.05
    gps_outage: tuple | None = None  # (start, end) seconds of flight time after lift-off
    gps_jump: tuple | None = None  # (flight time s, offset north m): one outlier fix
    truth_hz: float = 50.0
    seed: int = 1
    gps_input: bool = True
    hil_gps: bool = True


@dataclass
class Synth:
    cfg: SynthConfig
    datagrams: list = field(default_factory=list)
    truth_t_s: list = field(default_factory=list)
    truth_lla: list = field(default_factory=list)
    t_liftoff_s: float = 0.0


def generate(cfg: SynthConfig) -> Synth:
    """Generate the flight; returns Synth with one datagram per IMU tick (HIL_SENSOR [+SIM_STATE] [+GPS])."""
    rng = np.random.Generator(np.random.PCG64(cfg.seed))
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=51)
    lat0, lon0 = math.radians(cfg.lat_deg), math.radians(cfg.lon_deg)
    r = np.array(pymap3d.geodetic2ecef(cfg.lat_deg, cfg.lon_deg, cfg.alt_m))
    v = np.zeros(3)
    q_nb = euler_quat(0.0, math.radians(cfg.rail_pitch_deg), math.radians(cfg.azimuth_deg))
    q_en = dcm_quat(c_ecef_ned(lat0, lon0).T)  # ned -> ecef
    q = qmul(q_en, q_nb)  # body -> ecef
    dt = 1.0 / cfg.imu_hz
    n = int(round((cfg.rail_s + cfg.boost_s + cfg.coast_s) * cfg.imu_hz))
    bg, ba, bm = np.array(cfg.gyro_bias_radps), np.array(cfg.accel_bias_mps2), np.array(cfg.mag_bias_uT)
    ma = np.eye(3)
    for k, (i, j) in enumerate(((0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1))):
        ma[i, j] = cfg.accel_misalign[k]
    gm = rng.normal(0, 1, 3) * np.array(cfg.gps_gm_sigma)
    kgm = math.exp(-1.0 / cfg.gps_hz / cfg.gps_gm_tau_s)
    out = Synth(cfg)
    out.t_liftoff_s = cfg.rail_s
    gps_queue: list = []
    geo_rail = None
    t0_us = 1_000_000
    step_us = int(round(1e6 / cfg.imu_hz))

    def f_body(t, r, q):
        if t < cfg.rail_s:
            return qdcm(q).T @ (-(grav_ecef(r) + cross(OMV, cross(OMV, r)) * -1.0))
        if t < cfg.rail_s + cfg.boost_s:  # thrust ramps up and down over `ramp_s` (a smooth motor)
            ramp = min(1.0, (t - cfg.rail_s) / cfg.ramp_s, (cfg.rail_s + cfg.boost_s - t) / cfg.ramp_s)
            return np.array([cfg.thrust_mps2 * max(ramp, 0.0), 0.0, 0.0])
        return np.zeros(3)

    def w_eb(t):
        if t < cfg.rail_s:
            return np.zeros(3)
        return np.array([cfg.roll_rate_radps, cfg.pitch_rate_radps, 0.0])

    def deriv(t, r, v, q, fb):
        c = qdcm(q)
        a = c @ fb + grav_ecef(r) - 2 * cross(OMV, v) - cross(OMV, cross(OMV, r))
        w = w_eb(t)
        qd = 0.5 * qmul(q, np.array([0.0, *w]))
        return v, a, qd

    for k in range(n + 1):
        t = k * dt
        t_us = t0_us + k * step_us
        c = qdcm(q)
        fb = f_body(t, r, q)
        if t < cfg.rail_s:
            v = np.zeros(3)
        gyro_true = w_eb(t) + c.T @ OMV
        temp = cfg.imu_temp_degc + cfg.imu_temp_rate_k_per_s * t
        if cfg.imu_temp_res_degc > 0:
            temp = math.floor(temp / cfg.imu_temp_res_degc + 0.5) * cfg.imu_temp_res_degc
        gyro = gyro_true + bg + np.array(cfg.gyro_temp_coeff) * (temp - 25.0) + rng.normal(0, cfg.gyro_sigma_radps, 3)
        accel = ma @ fb + ba + rng.normal(0, cfg.accel_sigma_mps2, 3)
        fu = 0x3F
        mag = np.zeros(3)
        pres = 0.0
        is_mag = k % int(round(cfg.imu_hz / cfg.mag_hz)) == 0
        is_baro = k % int(round(cfg.imu_hz / cfg.baro_hz)) == 0
        is_truth = k % int(round(cfg.imu_hz / cfg.truth_hz)) == 0
        is_gps = k % int(round(cfg.imu_hz / cfg.gps_hz)) == 0
        if is_mag or is_baro or is_truth or is_gps:
            if t <= cfg.rail_s and geo_rail is not None:
                lat, lon, h, cne = geo_rail
            else:
                lat, lon, h = pymap3d.ecef2geodetic(*r, deg=False)
                cne = c_ecef_ned(lat, lon)
                if t <= cfg.rail_s:
                    geo_rail = (lat, lon, h, cne)
        if is_mag:
            mag = (cne @ c).T @ np.array(cfg.mag_ned_uT) + bm + rng.normal(0, cfg.mag_sigma_uT, 3)
            fu |= 0x1C0
        if is_baro:
            pres = us1976_pressure(h - cfg.baro_offset_m) + rng.normal(0, cfg.baro_sigma_pa)
            fu |= 0x1A00
        if k == 0:
            fu |= 1 << 31
        temp_field = cfg.baro_temp_degc if is_baro else (temp if cfg.imu_temp_reported else 0.0)
        msgs = [mavlink.MAVLink_hil_sensor_message(
            t_us, *accel, *gyro, *(mag * 0.01), pres * 0.01, 0.0, 0.0, temp_field, fu, 0)]
        if is_truth:
            q_nb_true = dcm_quat(cne @ c)
            vn = cne @ v
            msgs.append(mavlink.MAVLink_sim_state_message(
                *q_nb_true, 0, 0, 0, *fb, *gyro_true, float(math.degrees(lat)), float(math.degrees(lon)), float(h),
                0, 0, *vn, int(round(math.degrees(lat) * 1e7)), int(round(math.degrees(lon) * 1e7))))
            out.truth_t_s.append(t_us * 1e-6)
            out.truth_lla.append((math.degrees(lat), math.degrees(lon), h, *vn))
        if is_gps:
            gm = kgm * gm + np.array(cfg.gps_gm_sigma) * math.sqrt(1 - kgm**2) * rng.normal(0, 1, 3)
            e = gm + rng.normal(0, cfg.gps_white_m, 3)
            tf = t - cfg.rail_s
            if cfg.gps_jump is not None and abs(tf - cfg.gps_jump[0]) < 0.5 / cfg.gps_hz:
                e = e + np.array([cfg.gps_jump[1], 0.0, 0.0])
            vn = cne @ v + rng.normal(0, cfg.gps_vel_sigma_mps, 3)
            pl = pymap3d.ned2geodetic(e[0], e[1], e[2], math.degrees(lat), math.degrees(lon), h)
            skip = cfg.gps_outage is not None and cfg.gps_outage[0] <= tf < cfg.gps_outage[1]
            if not skip:
                gps_queue.append((t_us + int(cfg.gps_latency_s * 1e6), t_us, pl, vn))
        while gps_queue and gps_queue[0][0] <= t_us:
            _, tv, pl, vn = gps_queue.pop(0)
            cvn = [int(max(-32767, min(32767, round(x * 100)))) for x in vn]
            if cfg.hil_gps:
                msgs.append(mavlink.MAVLink_hil_gps_message(
                    tv, 3, int(round(pl[0] * 1e7)), int(round(pl[1] * 1e7)), int(round(pl[2] * 1000)),
                    int(cfg.gps_gm_sigma[0] * 100), int(cfg.gps_gm_sigma[2] * 100),
                    int(min(65534, round(math.hypot(vn[0], vn[1]) * 100))), *cvn, 65535, 12, 0, 0))
            if cfg.gps_input:
                msgs.append(mavlink.MAVLink_gps_input_message(
                    tv, 0, 0, 0, 0, 3, int(round(pl[0] * 1e7)), int(round(pl[1] * 1e7)), float(pl[2]), 1.0, 1.0,
                    *[float(x) for x in vn], cfg.gps_vel_sigma_mps, cfg.gps_gm_sigma[0], cfg.gps_gm_sigma[2], 12, 0))
        out.datagrams.append(b"".join(m.pack(mav) for m in msgs))
        # integrate to the next sample (RK4, 2 sub-steps); the rail holds the vehicle still
        if t + dt <= cfg.rail_s:
            continue
        h_sub = dt / 2
        for j in range(2):
            ts = t + j * h_sub
            fb = f_body(ts + h_sub / 2, r, q)  # the midpoint value over the sub-step
            k1 = deriv(ts, r, v, q, fb)
            k2 = deriv(ts + h_sub / 2, r + h_sub / 2 * k1[0], v + h_sub / 2 * k1[1], q + h_sub / 2 * k1[2], fb)
            k3 = deriv(ts + h_sub / 2, r + h_sub / 2 * k2[0], v + h_sub / 2 * k2[1], q + h_sub / 2 * k2[2], fb)
            k4 = deriv(ts + h_sub, r + h_sub * k3[0], v + h_sub * k3[1], q + h_sub * k3[2], fb)
            r = r + h_sub / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            v = v + h_sub / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
            q = q + h_sub / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
            q = q / np.linalg.norm(q)
    return out
