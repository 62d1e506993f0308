"""The real-time pace's count of late outer periods (bridge/nodes/autopilot_realtime.py)."""
from __future__ import annotations

from bridge.nodes.autopilot_realtime import late_periods


def test_a_period_is_late_once_its_batch_ends_more_than_a_period_after_it_is_due():
    # period j is due at (j + 1) periods: on time up to (j + 2) periods, late after
    assert late_periods(0, 1, 2.0 * 0.004, 0.004) == 0
    assert late_periods(0, 1, 2.01 * 0.004, 0.004) == 1
    assert late_periods(3, 8, 9.5 * 0.004, 0.004) == 5  # a stall: the whole backlog is late
    assert late_periods(3, 8, 7.5 * 0.004, 0.004) == 3  # periods 3, 4, 5 (due by 7 periods) late
    assert late_periods(3, 8, 1.0 * 0.004, 0.004) == 0
