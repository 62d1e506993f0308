"""The agent's reading of telemetry (bridge/mavlink/offboard_telemetry.py) and the setpoint
type mask (bridge/mavlink/attitude_target.py), on message objects: no sockets."""
from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from bridge.mavlink.attitude_target import (IGNORE_ATTITUDE, IGNORE_BODY_RATES, IGNORE_PITCH_RATE, IGNORE_THRUST,
                                            setpoint_fields)
from bridge.mavlink.offboard_telemetry import POSITIONS_KEPT, PositionsByStamp, telemetry_of, telemetry_problem


def pos(t_ms, x=1.0, y=2.0, z=-3.0, v=(0.1, 0.2, -0.3)):
    return mavlink.MAVLink_local_position_ned_message(t_ms, x, y, z, *v)


def att(t_ms, q=(1.0, 0.0, 0.0, 0.0)):
    return mavlink.MAVLink_attitude_quaternion_message(t_ms, *q, 0.0, 0.0, 0.0, [0.0] * 4)


def test_telemetry_is_in_the_paper_frames():
    tel = telemetry_of(pos(40), att(40))
    assert tel.time_boot_ms == 40
    assert tel.p_enu_m == (2.0, 1.0, 3.0) and tel.v_enu_mps == pytest.approx((0.2, 0.1, 0.3))
    assert tel.att_rad == pytest.approx((0.0, math.pi / 2, 0.0))  # NED yaw 0 = paper psi pi/2


@pytest.mark.parametrize("p, a, why", [
    (pos(0, x=math.nan), att(0), "non-finite telemetry"),
    (pos(0, z=2e7), att(0), "position out of range"),
    (pos(0, v=(0.0, 2e4, 0.0)), att(0), "velocity out of range"),
    (pos(0), att(0, (0.0, 0.0, 0.0, 0.0)), "zero quaternion"),
    (pos(0), att(0, (0.9, 0.0, 0.0, 0.0)), "non-unit quaternion"),
    (pos(0), att(0, (0.995, 0.0, 0.0, 0.0)), None),
])
def test_telemetry_problem(p, a, why):
    assert telemetry_problem(p, a) == why


def test_positions_pair_by_stamp_exactly_or_with_the_latest():
    exact, loose = PositionsByStamp(True), PositionsByStamp(False)
    assert exact.for_stamp(0) is None and loose.for_stamp(0) is None
    for k in range(POSITIONS_KEPT + 1):
        exact.add(pos(k))
        loose.add(pos(k))
    assert exact.for_stamp(3).time_boot_ms == 3 and exact.for_stamp(99) is None
    assert exact.for_stamp(0) is None  # the oldest was dropped
    assert loose.for_stamp(99) is loose.latest and loose.latest.time_boot_ms == POSITIONS_KEPT


def setpoint(mask):
    return mavlink.MAVLink_set_attitude_target_message(0, 1, 1, mask, [1.0, 0.0, 0.0, 0.0], 0.1, 0.2, 0.3, 0.5)


def test_type_mask_selects_the_fields():
    assert setpoint_fields(setpoint(IGNORE_BODY_RATES)) == ((1.0, 0.0, 0.0, 0.0), 0.5, None)
    q, thrust, rates = setpoint_fields(setpoint(IGNORE_ATTITUDE | IGNORE_THRUST | IGNORE_PITCH_RATE))
    assert q is None and thrust is None and rates == pytest.approx((0.1, 0.0, 0.3))
