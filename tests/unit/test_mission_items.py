"""The mission item model (sim/mission.py): what the core can fly, and the refusals by reason."""
import math

import pytest

from sim.mission import (DO_CHANGE_SPEED, NAV_LAND, NAV_RETURN_TO_LAUNCH, NAV_WAYPOINT, MissionItem,
                         mission_refusal)


def test_a_plain_waypoint_is_flyable():
    assert MissionItem(NAV_WAYPOINT, (1.0, 2.0, 3.0)).refusal() is None


def test_positionless_commands_ignore_their_position():
    assert MissionItem(NAV_RETURN_TO_LAUNCH).refusal() is None
    assert MissionItem(DO_CHANGE_SPEED, param1=1.0, param2=2.0).refusal() is None


def test_land_may_keep_the_current_position():
    assert MissionItem(NAV_LAND, (math.nan, math.nan, math.nan)).refusal() is None


@pytest.mark.parametrize("item, words", [
    (MissionItem(31337, (0.0, 0.0, 1.0)), "unsupported command"),
    (MissionItem(NAV_WAYPOINT, (math.nan, 0.0, 1.0)), "x and y"),
    (MissionItem(NAV_WAYPOINT, (0.0, 0.0, math.nan)), "altitude"),
    (MissionItem(NAV_WAYPOINT, (math.inf, 0.0, 1.0)), "not finite"),
    (MissionItem(NAV_WAYPOINT, (0.0, 0.0, 1.0), param1=math.nan), "param1"),
    (MissionItem(NAV_WAYPOINT, (0.0, 0.0, 1.0), param2=-1.0), "acceptance radius"),
])
def test_refusals_name_the_reason(item, words):
    assert words in item.refusal()


def test_mission_refusal_names_the_item():
    items = [MissionItem(NAV_WAYPOINT, (0.0, 0.0, 1.0)), MissionItem(NAV_WAYPOINT, (0.0, 0.0, math.nan))]
    assert mission_refusal(items).startswith("item 1: NAV_WAYPOINT")
    assert mission_refusal(items[:1]) is None
