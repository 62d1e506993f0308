"""The parts of bridge/scenario/: the catalogue, the checked table, the vehicle tables, the
overrides' text forms, and the reader's defaults taken from the dataclasses."""
from __future__ import annotations

import math
import tomllib

import pytest

from agents.attitude import AttitudeGains
from agents.differentiator import DifferentiatorParams
from agents.observer import ObserverExchange, ObserverGains
from agents.position import PositionGains
from agents.thrust_attitude import REALISTIC
from bridge.scenario import catalogue
from bridge.scenario.overrides import OPTION_KEYS, parse_channel_spec, parse_partition
from bridge.scenario.reader import DEGREE_CAP, parse_scenario
from bridge.scenario.table import Table
from bridge.scenario.vehicles import PLANT_DEFAULTS, plant_truth, plant_values
from bridge.scenario.writer import scenario_toml
from sim.scenario import Disturbance, GeodeticOrigin, Scenario, ScenarioError
from sim.vehicle import PlantSpec, VehicleParams

MINIMAL = """
name = "minimal"
duration_s = 3.0
[time]
[leader.trajectory]
radius_m = 5.0
rate_radps = 0.2
[[followers]]
label = 1
position_m = [1.0, 2.0, 3.0]
offset_m = [1.0, 0.0, 0.0]
[graph]
edges = [[0, 1]]
"""


def test_the_catalogue_lists_and_reads_the_builtin_files():
    names = catalogue.builtin_names()
    assert "paper" in names and names == sorted(names)
    assert 'name = "paper"' in catalogue.builtin_text("paper")
    assert catalogue.builtin_text("no-such-scenario") is None


def test_a_table_names_the_field_at_fault_and_the_keys_nobody_read():
    t = Table({"a": 1.0, "b": "x", "c": 2}, "root")
    assert t.number("a", positive=True) == 1.0
    with pytest.raises(ScenarioError, match=r"root\.b must be a number"):
        t.number("b")
    with pytest.raises(ScenarioError, match=r"unknown key\(s\) root\.c"):
        t.done()
    with pytest.raises(ScenarioError, match=r"root\.d is missing"):
        Table({}, "root").raw("d")


def test_a_plant_is_its_model_unless_a_ratio_or_a_value_says_otherwise():
    model = VehicleParams()
    truth, plant = plant_truth(model, {}, {}, "plant")
    assert truth == model and plant == PlantSpec()
    shared = plant_values(Table({"mass_ratio": 1.5, "thrust_lag_ms": 20.0}, "plant"))
    truth, plant = plant_truth(model, {"mass_kg": 2.0}, shared, "followers[0].plant")
    assert truth.mass_kg == 2.0 and plant.thrust_lag_s == pytest.approx(0.02)  # the vehicle's own value first
    truth, _ = plant_truth(model, {}, shared, "plant")
    assert truth.mass_kg == model.mass_kg * 1.5
    with pytest.raises(ScenarioError, match="both set"):
        plant_values(Table({"mass_ratio": 1.5, "mass_kg": 2.0}, "plant"))
    assert PLANT_DEFAULTS == {"thrust_constant_ratio": 1.0, "thrust_lag_ms": 0.0, "drag_quadratic_kgpm": 0.0}


def test_the_overrides_text_forms():
    assert parse_channel_spec("loss=0.3,burst=5,seed=1") == {"loss": 0.3, "burst": 5.0, "seed": 1}
    with pytest.raises(ScenarioError, match="--link-net"):
        parse_channel_spec("nonsense=1", "--link-net")
    p = parse_partition("6:8:2,3")
    assert (p.t_start_s, p.t_end_s, p.labels) == (6.0, 8.0, frozenset({2, 3}))
    with pytest.raises(ScenarioError, match="--partition"):
        parse_partition("6:8")
    assert {"net", "partition", "fault", "controller"} <= set(OPTION_KEYS)


def test_a_key_left_out_takes_its_dataclass_default():
    s = parse_scenario(tomllib.loads(MINIMAL))
    assert s.observer == ObserverGains()
    assert (s.exchange.kind, s.exchange.steps) == (ObserverExchange().kind, ObserverExchange().steps)
    d = PositionGains()
    assert (s.position.k1, s.position.k2, s.position.alpha1, s.position.degree_cap) == (d.k1, d.k2, d.alpha1,
                                                                                        DEGREE_CAP)
    assert s.attitude == AttitudeGains() and s.differentiator == DifferentiatorParams()
    assert s.origin == GeodeticOrigin() and s.disturbance == Disturbance()
    assert s.profiles["realistic"] == REALISTIC
    defaults = Scenario.__dataclass_fields__
    for name in ("neighbour_timeout_s", "reengage_offboard", "readmit_margin_m"):
        assert getattr(s, name) == defaults[name].default


def test_the_writer_round_trips_the_minimal_scenario():
    s = parse_scenario(tomllib.loads(MINIMAL))
    again = parse_scenario(tomllib.loads(scenario_toml(s)))
    assert scenario_toml(again) == scenario_toml(s)
    assert math.isfinite(again.position.degree_cap)
