"""The mission leader's message (agents/leader.py ReportedLeader): the reported state as the
followers' virtual leader, and the acceleration estimated from the velocity's difference."""
from __future__ import annotations

import pytest

from agents.leader import ReportedLeader
from agents.messages import A_SLICE, P_EST_SLICE, P_SLICE, V_EST_RATE_SLICE, V_EST_SLICE, V_SLICE

DT_S = 0.004  # one outer step at 250 Hz


def test_the_message_is_the_reported_state_with_the_velocity_difference_as_acceleration():
    leader = ReportedLeader()
    first = leader.message(-1, 0.0, (1.0, 2.0, 3.0), (0.5, 0.0, -0.25))
    assert first.label == 0 and first.step == -1
    assert first.flat[A_SLICE] == (0.0, 0.0, 0.0)  # no earlier velocity: no estimate yet
    again = leader.message(0, 0.0, (1.0, 2.0, 3.0), (0.5, 0.0, -0.25))  # step 0 at the same t: kept
    assert again.flat[A_SLICE] == (0.0, 0.0, 0.0)
    msg = leader.message(1, DT_S, (1.002, 2.0, 2.999), (0.6, -0.1, -0.25))
    a = ((0.6 - 0.5) / DT_S, (-0.1 - 0.0) / DT_S, 0.0)
    assert msg.flat[A_SLICE] == pytest.approx(a, rel=1e-12)
    # In the shape of an estimate: p_est = p, v_est = v, v_est_rate = a (agents/messages.py)
    assert msg.flat[P_SLICE] == msg.flat[P_EST_SLICE] == (1.002, 2.0, 2.999)
    assert msg.flat[V_SLICE] == msg.flat[V_EST_SLICE] == (0.6, -0.1, -0.25)
    assert msg.flat[V_EST_RATE_SLICE] == msg.flat[A_SLICE]


def test_a_gap_between_messages_divides_by_the_time_between_them():
    leader = ReportedLeader()
    leader.message(0, 1.0, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0))
    msg = leader.message(2, 1.0 + 2 * DT_S, (0.0, 0.0, 0.0), (1.0, 0.0, 0.02))  # a step missed (real time)
    assert msg.flat[A_SLICE] == pytest.approx((0.0, 0.0, 0.02 / (2 * DT_S)))
    stale = leader.message(3, 1.0 + DT_S, (0.0, 0.0, 0.0), (9.0, 9.0, 9.0))  # not later than the last: kept
    assert stale.flat[A_SLICE] == msg.flat[A_SLICE]
