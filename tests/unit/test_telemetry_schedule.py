"""The telemetry schedule (bridge/mavlink/telemetry.py): which streams are due when."""
from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink

from bridge.mavlink.telemetry import OFFBOARD_RATES_HZ, TelemetrySchedule

M = mavlink


@pytest.mark.parametrize("commanded", [False, True])
def test_the_lockstep_offboard_link_streams_only_what_was_asked_for(commanded):
    sched = TelemetrySchedule(OFFBOARD_RATES_HZ)
    if commanded:
        assert sched.set_interval(M.MAVLINK_MSG_ID_ATTITUDE, 10000)
    due, nxt = sched.take_due(100.0, commanded_only=True)
    assert due == ([M.MAVLINK_MSG_ID_ATTITUDE] if commanded else [])
    assert (nxt == pytest.approx(100.01)) if commanded else nxt == float("inf")
    assert sched.set_interval(M.MAVLINK_MSG_ID_ATTITUDE, -1)  # stopped again
    assert sched.take_due(101.0, commanded_only=True)[0] == []
    assert len(sched.take_due(102.0)[0]) == len(OFFBOARD_RATES_HZ) - 1  # the default streams (real time)
