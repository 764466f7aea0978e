"""Compile (or load from numba's cache) every kernel of the live path before the estimator listens.

The filter's kernels are numba-compiled with ``cache=True``. The first run after an install compiles
them, which takes about a minute; a live estimator that did this when its first samples arrived fell
behind a real-time stream by that minute, and the socket's buffer (a few seconds of a 1 kHz stream)
overflowed: the start of the flight was lost. `warm_up` runs a short synthetic flight through a
throw-away `Estimator` first, so every kernel the stream will need is ready before the socket is bound.

The flight is a rocket at rest on its rail (at the surveyed pad and launcher attitude of the options, if
they give them) long enough for a static alignment, then a powered climb: HIL_SENSOR at 1 kHz with the
magnetometer and barometer, HIL_GPS and GPS_INPUT at 10 Hz, SIM_STATE at 50 Hz, one datagram per tick as
the emulator sends them, encoded with pymavlink. It only has to reach the same code; its numbers are plausible, not a simulation (the
estimator never imports `sim`). With a warm cache the whole warm-up takes a fraction of a second.
"""

from __future__ import annotations

import math
import os

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

#: launch site of the synthetic flight (deg, deg, m) when the options survey none
SITE = (40.0, 30.0, 100.0)
#: s at rest before the climb, and the static alignment's averaging time in the throw-away estimator (a
#: real run's `EstimatorOptions.align_s` is 2 s; the code is the same, and a shorter flight encodes faster)
REST_S = 0.5
ALIGN_S = 0.3
#: s of climb, and its acceleration along body x (m/s^2): past lift-off and a few GNSS fixes in flight
CLIMB_S = 0.6
CLIMB_ACCEL_MPS2 = 40.0
G_MPS2 = 9.80665
#: Earth field at the site, NED, gauss (about the WMM's at 40 N 30 E)
MAG_NED_GAUSS = (0.26, 0.02, 0.38)
#: attitude on the rail when the options survey no launcher: vertical (elevation, azimuth, roll deg)
VERTICAL = (90.0, 0.0, 0.0)
_ALL_BITS = 0x1FFF  # accel, gyro, mag, baro and temperature groups present


def datagrams(site=SITE, launcher_deg=VERTICAL, rest_s: float = REST_S, climb_s: float = CLIMB_S) -> list[bytes]:
    """The synthetic flight from `site` (lat deg, lon deg, alt m) on a rail at `launcher_deg` (elevation,
    azimuth, roll deg) as MAVLink 2 datagrams, one per 1 kHz tick: at rest, then a straight climb along
    the rail with the specific force, positions and velocities that go with it."""
    import numpy as np
    import pymap3d

    from estimator.align import euler_to_quat
    from estimator.ekf import qdcm

    mav = mavlink.MAVLink(None, 1, 200)
    lat0, lon0, alt0 = site
    el, az, roll = (math.radians(a) for a in launcher_deg)
    q_arr = euler_to_quat(roll, el, az)  # as `Estimator` reads `launcher_deg`
    c_bn = qdcm(q_arr)
    q = tuple(q_arr.tolist())
    u = tuple(c_bn[:, 0].tolist())  # body x, NED
    f_rest = tuple((c_bn.T @ np.array([0.0, 0.0, -G_MPS2])).tolist())
    mag_body = tuple((c_bn.T @ np.array(MAG_NED_GAUSS)).tolist())
    a = CLIMB_ACCEL_MPS2
    out = []
    n_rest = int(round(rest_s * 1000))
    for k in range(n_rest + int(round(climb_s * 1000))):
        t_us = (k + 1) * 1000
        tc = max(0.0, (k - n_rest) * 1e-3)  # climb time
        s, v = 0.5 * a * tc * tc, a * tc  # along the rail
        alt = alt0 - s * u[2]
        vn, ve, vd = v * u[0], v * u[1], v * u[2]
        f = (f_rest[0] + (a if k >= n_rest else 0.0), f_rest[1], f_rest[2])
        p_hpa = 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588
        packets = [mavlink.MAVLink_hil_sensor_message(
            t_us, *f, 0.0, 0.0, 0.0, *mag_body, p_hpa, 0.0, alt, 15.0,
            _ALL_BITS | (0x80000000 if k == 0 else 0), 0).pack(mav)]
        if k % 20 == 0:
            lat, lon, alt = pymap3d.ned2geodetic(s * u[0], s * u[1], s * u[2], lat0, lon0, alt0)
            lat_e7, lon_e7 = int(round(lat * 1e7)), int(round(lon * 1e7))
            packets.append(mavlink.MAVLink_sim_state_message(
                *q, roll, el, az, *f, 0.0, 0.0, 0.0, lat, lon, alt, 0.0, 0.0, vn, ve, vd, lat_e7, lon_e7).pack(mav))
        if k % 100 == 0:
            cms = [int(round(c * 100)) for c in (math.hypot(vn, ve), vn, ve, vd)]
            packets.append(mavlink.MAVLink_hil_gps_message(
                t_us, 3, lat_e7, lon_e7, int(round(alt * 1e3)), 150, 250, *cms, 0, 12, 0, 0).pack(mav))
            packets.append(mavlink.MAVLink_gps_input_message(
                t_us, 0, 0, 0, 0, 3, lat_e7, lon_e7, alt, 0.8, 1.2, vn, ve, vd, 0.1, 1.5, 2.5, 12).pack(mav))
        out.append(b"".join(packets))
    return out


def warm_up(options) -> dict:
    """Feed the synthetic flight to a throw-away estimator with `options` (unsigned, without a GPS outage)
    and no sinks; return its summary (the tests read it to check that the flight reached the filter's
    in-flight code)."""
    from dataclasses import replace

    from estimator.pipeline import Estimator

    est = Estimator(replace(options, signing_key=None, gps_outage=None, align_s=ALIGN_S), [])
    for d in datagrams(options.pad or SITE, options.launcher_deg or VERTICAL):
        est.feed(d)
    return est.finish()
