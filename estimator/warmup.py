"""Compile (or load from numba's cache) every kernel of the live path before the estimator listens.

The filter's kernels are numba-compiled with ``cache=True``. The first run after an install compiles
them, which takes about a minute; a live estimator that did this when its first samples arrived fell
behind a real-time stream by that minute, and the socket's buffer (a few seconds of a 1 kHz stream)
overflowed: the start of the flight was lost. `warm_up` runs a short synthetic flight through a
throw-away `Estimator` first, so every kernel the stream will need is ready before the socket is bound.

The flight is a vertical rocket at rest on the pad (long enough for the static alignment), then a few
seconds of powered climb: HIL_SENSOR at 1 kHz with the magnetometer and barometer, HIL_GPS and
GPS_INPUT at 10 Hz, SIM_STATE at 50 Hz, one datagram per tick as the emulator sends them, encoded with
pymavlink. It only has to reach the same code; its numbers are plausible, not a simulation (the
estimator never imports `sim`). With a warm cache the whole warm-up takes a fraction of a second.
"""

from __future__ import annotations

import math
import os

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

#: launch site of the synthetic flight (deg, deg, m)
SITE = (40.0, 30.0, 100.0)
#: s at rest before the climb (the static alignment needs `EstimatorOptions.align_s`, 2 s by default)
REST_S = 2.3
#: s of climb, and its acceleration (m/s^2): past lift-off and a few GNSS fixes in flight
CLIMB_S = 1.0
CLIMB_ACCEL_MPS2 = 40.0
G_MPS2 = 9.80665
#: Earth field at the site, NED, gauss (about the WMM's at 40 N 30 E)
MAG_NED_GAUSS = (0.26, 0.02, 0.38)
#: body x up (pitch +90 deg), body-to-NED quaternion (w, x, y, z)
Q_UP = (math.sqrt(0.5), 0.0, math.sqrt(0.5), 0.0)
_ALL_BITS = 0x1FFF  # accel, gyro, mag, baro and temperature groups present


def datagrams(rest_s: float = REST_S, climb_s: float = CLIMB_S) -> list[bytes]:
    """The synthetic flight as MAVLink 2 datagrams, one per 1 kHz tick."""
    mav = mavlink.MAVLink(None, 1, 200)
    lat0, lon0, alt0 = SITE
    # body x up, y east, z south (pitch +90 deg about y): NED (n, e, d) -> body (-d, e, n)
    mn, me, md = MAG_NED_GAUSS
    mag_body = (-md, me, mn)
    out = []
    n_rest = int(round(rest_s * 1000))
    n = n_rest + int(round(climb_s * 1000))
    for k in range(n):
        t_us = (k + 1) * 1000
        tc = max(0.0, (k - n_rest) * 1e-3)  # climb time
        h = 0.5 * CLIMB_ACCEL_MPS2 * tc * tc
        vu = CLIMB_ACCEL_MPS2 * tc
        f_x = G_MPS2 + (CLIMB_ACCEL_MPS2 if k >= n_rest else 0.0)
        p_hpa = 1013.25 * (1.0 - 2.25577e-5 * (alt0 + h)) ** 5.25588
        sensor = mavlink.MAVLink_hil_sensor_message(
            t_us, f_x, 0.0, 0.0, 0.0, 0.0, 0.0, *mag_body, p_hpa, 0.0, alt0 + h, 15.0,
            _ALL_BITS | (0x80000000 if k == 0 else 0), 0)
        packets = [sensor.pack(mav)]
        if k % 20 == 0:
            packets.append(mavlink.MAVLink_sim_state_message(
                *Q_UP, 0.0, math.pi / 2, 0.0, f_x, 0.0, 0.0, 0.0, 0.0, 0.0, lat0, lon0, alt0 + h, 0.0, 0.0,
                0.0, 0.0, -vu, int(round(lat0 * 1e7)), int(round(lon0 * 1e7))).pack(mav))
        if k % 100 == 0:
            lat_e7, lon_e7, alt_mm = int(round(lat0 * 1e7)), int(round(lon0 * 1e7)), int(round((alt0 + h) * 1e3))
            vd_cms = int(round(-vu * 100))
            packets.append(mavlink.MAVLink_hil_gps_message(
                t_us, 3, lat_e7, lon_e7, alt_mm, 150, 250, 0, 0, 0, vd_cms, 0, 12, 0, 0).pack(mav))
            packets.append(mavlink.MAVLink_gps_input_message(
                t_us, 0, 0, 0, 0, 3, lat_e7, lon_e7, alt0 + h, 0.8, 1.2, 0.0, 0.0, -vu, 0.1, 1.5, 2.5, 12).pack(mav))
        out.append(b"".join(packets))
    return out


def warm_up(options) -> dict:
    """Feed the synthetic flight to a throw-away estimator with `options` (unsigned, without a GPS outage)
    and no sinks; return its summary (the tests read it to check that the flight reached the filter's
    in-flight code)."""
    from dataclasses import replace

    from estimator.pipeline import Estimator

    est = Estimator(replace(options, signing_key=None, gps_outage=None), [])
    for d in datagrams():
        est.feed(d)
    return est.finish()
