"""The single import point of pymavlink for the link (MAVLink 2 guaranteed).

pymavlink's `mavutil` chooses the dialect from the environment variable ``MAVLINK20`` at import time
(unset means MAVLink 1 framing). We set it before anything imports `mavutil`, and we use the v2.0
dialect module directly for encoding and decoding, so even a `mavutil` imported earlier with MAVLink 1
cannot change our framing. `require_mavlink2()` checks this at run time.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"  # must precede any `from pymavlink import mavutil`

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

MAVError = mavlink.MAVError
MAVLink = mavlink.MAVLink

# HIL_SENSOR fields_updated bits (common.xml HIL_SENSOR_UPDATED_FLAGS)
ACCEL_BITS = 0x7
GYRO_BITS = 0x38
MAG_BITS = 0x1C0
BARO_BITS = 0x1A00  # abs_pressure 0x200 + pressure_alt 0x800 + temperature 0x1000
TEMPERATURE_BIT = 0x1000
RESET_BIT = 1 << 31

MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_TYPE_ROCKET = 9
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3

MSG_ID = {
    "HEARTBEAT": 0,
    "SYSTEM_TIME": 2,
    "COMMAND_LONG": 76,
    "COMMAND_ACK": 77,
    "HIL_ACTUATOR_CONTROLS": 93,
    "HIL_SENSOR": 107,
    "SIM_STATE": 108,
    "HIL_GPS": 113,
    "HIL_STATE_QUATERNION": 115,
    "GPS_INPUT": 232,
}


def require_mavlink2() -> None:
    """Raise if the dialect in use would frame MAVLink 1 packets."""
    if float(mavlink.WIRE_PROTOCOL_VERSION) != 2.0:
        raise RuntimeError("pymavlink v2.0 dialect expected (MAVLINK20=1)")


def new_mav(system_id: int, component_id: int) -> MAVLink:
    """A MAVLink 2 encoder/decoder object without a file (we handle the bytes ourselves)."""
    require_mavlink2()
    m = MAVLink(None, srcSystem=system_id, srcComponent=component_id)
    m.robust_parsing = True
    return m
