"""A scenario's [mission] (bridge/scenario/mission_table.py, plan_file.py): the items read into
sim/mission.py's ENU items, a QGroundControl .plan converted through the scenario's origin,
every error naming its field, the model written back, and a virtual leader refused."""
from __future__ import annotations

import copy
import json
import math
import tomllib

import pytest

from agents.frames import geodetic_from_enu
from bridge.scenario.reader import load_scenario, parse_scenario
from bridge.scenario.overrides import apply_overrides
from bridge.scenario.writer import scenario_toml
from sim.mission import (DO_CHANGE_SPEED, NAV_LAND, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_TAKEOFF, NAV_WAYPOINT)
from sim.scenario import ScenarioError

START = [1.0, 2.0, 0.5]  # the leader's start (ENU, m)
ITEMS = [{"command": "takeoff", "z_m": 3.0},
         {"command": "waypoint", "position_m": [10.0, 0.0, 5.0], "hold_s": 1.0, "acceptance_radius_m": 0.5,
          "yaw_deg": 90.0},
         {"command": "loiter_time", "position_m": [10.0, 4.0, 5.0], "time_s": 2.0},
         {"command": "change_speed", "speed_mps": 3.0},
         {"command": "land", "position_m": [0.0, 4.0], "autocontinue": False},
         {"command": "return"}]


@pytest.fixture(scope="module")
def doc() -> dict:
    d = tomllib.loads(scenario_toml(load_scenario("paper")))
    d["leader"] = {"kind": "vehicle", "position_m": START}
    d["mission"] = {"items": ITEMS}
    return d


def parse(doc, base_dir=None):
    return parse_scenario(copy.deepcopy(doc), base_dir)


def with_items(doc, *items):
    d = copy.deepcopy(doc)
    d["mission"] = {"items": list(items)}
    return d


def test_the_items_become_enu_mission_items(doc):
    s = parse(doc)
    assert [i.command for i in s.mission] == [NAV_TAKEOFF, NAV_WAYPOINT, NAV_LOITER_TIME, DO_CHANGE_SPEED, NAV_LAND,
                                              NAV_RETURN_TO_LAUNCH]
    takeoff, wp, loiter, speed, land, _ = s.mission
    assert math.isnan(takeoff.p_enu_m[0]) and takeoff.p_enu_m[2] == 3.0
    assert wp.p_enu_m == (10.0, 0.0, 5.0) and (wp.param1, wp.param2, wp.param3, wp.param4) == (1.0, 0.5, 0.0, 90.0)
    assert loiter.param1 == 2.0 and speed.param2 == 3.0
    assert land.p_enu_m[:2] == (0.0, 4.0) and land.autocontinue is False
    assert math.isnan(s.mission[2].param4)  # no yaw given: keep the heading


def test_the_leader_starts_at_rest_where_told(doc):
    s = parse(doc)
    assert s.leader.initial.p_enu_m.tolist() == START and s.leader.initial.v_enu_mps.tolist() == [0.0, 0.0, 0.0]
    p, v, _ = s.trajectory.state(7.0)  # the trajectory stands at the start
    assert p.tolist() == START and v.tolist() == [0.0, 0.0, 0.0]
    d = copy.deepcopy(doc)
    del d["followers"][0]["observer_position_m"], d["followers"][0]["observer_velocity_mps"]
    f = parse(d).followers[0]  # "leader": its true initial values
    assert f.observer_p0_m.tolist() == START and f.observer_v0_mps.tolist() == [0.0, 0.0, 0.0]


def test_the_model_writes_back_to_the_same_mission(doc):
    s = parse(doc)
    back = parse_scenario(tomllib.loads(scenario_toml(s)))
    assert back.mission == s.mission and back.leader.initial.p_enu_m.tolist() == START
    assert back.trajectory == s.trajectory


@pytest.mark.parametrize("item, words", [
    ({"command": "fly"}, "mission.items[0].command must be one of"),
    ({"command": "waypoint"}, "mission.items[0]: a waypoint needs position_m"),
    ({"command": "waypoint", "position_m": [1, 2]}, "mission.items[0].position_m must be a list of 3"),
    ({"command": "waypoint", "position_m": [1, 2, 3], "z_m": 3}, "position_m or z_m, not both"),
    ({"command": "waypoint", "position_m": [1, 2, 3], "hold_s": -1}, "mission.items[0].hold_s must not be negative"),
    ({"command": "waypoint", "position_m": [1, 2, 3], "time_s": 3}, "unknown key(s) mission.items[0].time_s"),
    ({"command": "loiter_time", "z_m": 3}, "mission.items[0].time_s is missing"),
    ({"command": "change_speed", "speed_mps": 0}, "mission.items[0].speed_mps must be positive, or -1"),
    ({"command": "land", "position_m": [1, 2, 3]}, "mission.items[0].position_m must be a list of 2"),
    ({"command": "return", "autocontinue": 1}, "mission.items[0].autocontinue must be true or false"),
])
def test_a_bad_item_is_refused_naming_its_field(doc, item, words):
    with pytest.raises(ScenarioError) as err:
        parse(with_items(doc, item))
    assert words in str(err.value)


def test_a_mission_needs_items_or_a_plan_and_no_trajectory(doc):
    d = copy.deepcopy(doc)
    d["mission"] = {}
    with pytest.raises(ScenarioError, match="give either items"):
        parse(d)
    d["mission"] = {"items": []}
    with pytest.raises(ScenarioError, match="mission.items must be a non-empty"):
        parse(d)
    d = copy.deepcopy(doc)
    d["leader"]["trajectory"] = {"radius_m": 1.0, "rate_radps": 0.1}
    with pytest.raises(ScenarioError, match="leader.trajectory: a leader with a \\[mission\\]"):
        parse(d)
    d = copy.deepcopy(doc)
    del d["leader"]["position_m"]
    with pytest.raises(ScenarioError, match="leader.position_m is missing"):
        parse(d)


def test_position_m_without_a_mission_is_refused():
    d = tomllib.loads(scenario_toml(load_scenario("paper")))
    d["leader"]["position_m"] = [0, 0, 0]
    with pytest.raises(ScenarioError, match="leader.position_m: only a leader with a \\[mission\\]"):
        parse(d)


def test_a_virtual_leader_with_a_mission_is_refused_clearly(doc):
    d = copy.deepcopy(doc)
    d["leader"]["kind"] = "virtual"
    s = parse(d)  # the file may be flown with --leader vehicle
    with pytest.raises(ScenarioError, match="run with --leader vehicle"):
        apply_overrides(s, {})
    assert apply_overrides(s, {"leader_kind": "vehicle"}).mission == s.mission
    with pytest.raises(ScenarioError, match="--leader vehicle"):
        apply_overrides(parse(doc), {"leader_kind": "virtual"})


# --- QGroundControl .plan ---------------------------------------------------------------------
def plan_item(command, lat=None, lon=None, alt=0.0, frame=3, params=(0.0, 0.0, 0.0, None), auto=True):
    return {"type": "SimpleItem", "command": command, "frame": frame, "autoContinue": auto,
            "params": [*params, lat, lon, alt], "doJumpId": 1, "AltitudeMode": 1}


def plan_doc(items):
    return {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
            "mission": {"version": 2, "items": items, "plannedHomePosition": [47.39, 8.54, 488.0]},
            "geoFence": {"circles": [], "polygons": [], "version": 2}, "rallyPoints": {"points": [], "version": 2}}


def write_plan(tmp_path, items, doc):
    (tmp_path / "leader.plan").write_text(json.dumps(plan_doc(items)))
    d = copy.deepcopy(doc)
    d["mission"] = {"plan": "leader.plan"}
    return d


def test_a_plan_is_converted_through_the_origin(doc, tmp_path):
    o = parse(doc).origin
    lat, lon, _ = geodetic_from_enu((10.0, -6.0, 0.0), o.lat_deg, o.lon_deg, o.alt_m)
    items = [plan_item(NAV_TAKEOFF, lat, lon, 4.0),
             plan_item(NAV_WAYPOINT, lat, lon, 5.0, params=(2.0, 1.0, 0.0, 45.0)),
             plan_item(NAV_WAYPOINT, lat, lon, o.alt_m + 7.0, frame=0),  # AMSL
             plan_item(DO_CHANGE_SPEED, frame=2, params=(0.0, 2.5, -1.0, 0.0)),
             plan_item(NAV_LOITER_TIME, lat, lon, 5.0, params=(3.0, 0.0, 2.0, 0.0)),
             plan_item(NAV_LAND, lat, lon, 0.0), plan_item(NAV_RETURN_TO_LAUNCH, frame=2)]
    s = parse(write_plan(tmp_path, items, doc), tmp_path)
    takeoff, wp, amsl, speed, loiter, land, rtl = s.mission
    assert takeoff.p_enu_m == pytest.approx((10.0, -6.0, START[2] + 4.0), abs=1e-6)  # relative: above the start
    assert wp.p_enu_m == pytest.approx((10.0, -6.0, START[2] + 5.0), abs=1e-6)
    assert (wp.param1, wp.param2, wp.param4) == (2.0, 1.0, 45.0)
    assert amsl.p_enu_m[2] == pytest.approx(7.0)
    assert (speed.param1, speed.param2, speed.param3) == (1.0, 2.5, 0.0)  # ground speed; throttle not flown
    assert (loiter.param1, loiter.param3) == (3.0, 0.0)
    assert math.isnan(land.p_enu_m[2]) and rtl.command == NAV_RETURN_TO_LAUNCH
    back = parse_scenario(tomllib.loads(scenario_toml(s)))  # written back as items
    assert back.mission == s.mission


@pytest.mark.parametrize("items, words", [
    ([{"type": "ComplexItem", "complexItemType": "survey"}], "mission.items[0]: type 'ComplexItem' is not supported"),
    ([plan_item(NAV_WAYPOINT, 47.4, 8.5, 5.0, frame=10)], "mission.items[0].frame 10 is not supported"),
    ([plan_item(NAV_TAKEOFF, 47.4, 8.5, 3.0), plan_item(177, frame=2)],
     "mission.items[1]: unsupported command MAV_CMD 177"),
    ([plan_item(NAV_WAYPOINT, 47.4, None, 5.0)], "latitude and longitude must both be given"),
    ([{**plan_item(NAV_WAYPOINT, 47.4, 8.5), "params": [0, 0, 0]}], "mission.items[0].params must be a list of 7"),
    ([{**plan_item(NAV_WAYPOINT, 47.4, 8.5), "params": [0, 0, "x", 0, 47.4, 8.5, 5]}], "params[2] must be a number"),
    ([plan_item(NAV_WAYPOINT, 47.4, 8.5, 5.0, params=(-1.0, 0.0, 0.0, None))], "hold time"),
    ([], "mission.items must be a non-empty list"),
])
def test_a_bad_plan_is_refused_naming_the_item(doc, tmp_path, items, words):
    with pytest.raises(ScenarioError) as err:
        parse(write_plan(tmp_path, items, doc), tmp_path)
    assert "mission.plan" in str(err.value) and words in str(err.value)


def test_a_plan_that_is_not_one_is_refused(doc, tmp_path):
    d = write_plan(tmp_path, [], doc)
    (tmp_path / "leader.plan").write_text("{not json")
    with pytest.raises(ScenarioError, match="mission.plan: .*is not JSON"):
        parse(d, tmp_path)
    (tmp_path / "leader.plan").write_text(json.dumps({"fileType": "Fence"}))
    with pytest.raises(ScenarioError, match="not a QGroundControl plan"):
        parse(d, tmp_path)
    with pytest.raises(ScenarioError, match="mission.plan: cannot read"):
        parse(d, tmp_path / "elsewhere")
