"""SET_ATTITUDE_TARGET's type mask: which of a setpoint's fields count (MAVLink's
ATTITUDE_TARGET_TYPEMASK), as the agent sets it and the autopilot reads it."""
from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

IGNORE_ROLL_RATE = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
IGNORE_PITCH_RATE = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
IGNORE_YAW_RATE = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
IGNORE_BODY_RATES = IGNORE_ROLL_RATE | IGNORE_PITCH_RATE | IGNORE_YAW_RATE
IGNORE_THRUST = mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
IGNORE_ATTITUDE = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE


def setpoint_fields(m) -> tuple:
    """(q, thrust, body rates) of a SET_ATTITUDE_TARGET, each None where the mask ignores it;
    with any body rate given, the ignored ones are 0."""
    mask = int(m.type_mask)
    q = None if mask & IGNORE_ATTITUDE else tuple(m.q)
    thrust = None if mask & IGNORE_THRUST else float(m.thrust)
    rates = None
    if (mask & IGNORE_BODY_RATES) != IGNORE_BODY_RATES:
        rates = tuple(0.0 if mask & bit else float(w) for bit, w in
                      ((IGNORE_ROLL_RATE, m.body_roll_rate), (IGNORE_PITCH_RATE, m.body_pitch_rate),
                       (IGNORE_YAW_RATE, m.body_yaw_rate)))
    return q, thrust, rates
