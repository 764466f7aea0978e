"""Shared helpers for the link tests: hand-made samples and a pymavlink decoder (MAVLink 2)."""

from __future__ import annotations

import os
import socket

import numpy as np

os.environ["MAVLINK20"] = "1"

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from emulator.sensors.samples import BaroSample, GpsSample, ImuSample, MagSample  # noqa: E402


def imu(t_us=4000, instance=0, accel=(0.1, -0.2, -9.81), gyro=(0.01, 0.02, -0.03), temp=25.0):
    return ImuSample(t_us, instance, np.array(accel, float), np.array(gyro, float), temp, False, False)


def mag(t_us=4000, field_T=(2.0e-5, -1.0e-6, 4.5e-5)):
    return MagSample(t_us, 0, np.array(field_T, float), False)


def baro(t_us=4000, p=95000.0, valid=True):
    return BaroSample(t_us, 0, p, 21.5, valid)


def gps(t_us=100_000, v=(10.0, -5.0, -2.0), fix=3, lat=39.1234567, lon=-8.7654321, alt=123.456):
    return GpsSample(t_us, t_us + 120_000, 0, fix, lat, lon, alt, np.array(v, float), 1.5, 3.25, 0.1, 12)


def decoder(sysid=255, compid=190):
    m = mavlink.MAVLink(None, sysid, compid)
    m.robust_parsing = True
    return m


def decode_all(data: bytes):
    m = decoder()
    return [x for x in (m.parse_buffer(data) or []) if x.get_type() != "BAD_DATA"]


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port
