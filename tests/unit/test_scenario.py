"""Scenario loading and validation (bridge/scenario/reader.py) against Section IV of the paper."""
from __future__ import annotations

import copy
import json
import math
import tomllib
from importlib import resources

import numpy as np
import pytest

from bridge.scenario.reader import load_scenario
from sim.scenario import ScenarioError

PAPER_TEXT = resources.files("bridge.scenario").joinpath("builtin", "paper.toml").read_text()


# --- a tiny TOML emitter, enough for the scenario schema ------------------------------------

def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string
    if isinstance(v, list):
        return "[" + ", ".join(_value(c) for c in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_value(c)}" for k, c in v.items()) + " }"
    raise TypeError(type(v))


def _is_table_array(v) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(c, dict) for c in v)


def dumps(doc: dict) -> str:
    lines = [f"{k} = {_value(v)}" for k, v in doc.items() if not isinstance(v, dict) and not _is_table_array(v)]
    for k, v in doc.items():
        if isinstance(v, dict):
            lines.append(f"\n[{k}]")
            lines += [f"{kk} = {_value(vv)}" for kk, vv in v.items()]
    for k, v in doc.items():
        if _is_table_array(v):
            for item in v:
                lines.append(f"\n[[{k}]]")
                lines += [f"{kk} = {_value(vv)}" for kk, vv in item.items()]
    return "\n".join(lines) + "\n"


def paper_doc() -> dict:
    return copy.deepcopy(tomllib.loads(PAPER_TEXT))


def write(tmp_path, doc: dict, name="variant.toml"):
    path = tmp_path / name
    path.write_text(dumps(doc))
    return path


@pytest.fixture(scope="module")
def paper():
    return load_scenario("paper")


# --- the paper scenario -----------------------------------------------------------------------

def test_emitter_round_trips_the_paper_file(tmp_path, paper):
    doc = paper_doc()
    assert tomllib.loads(dumps(doc)) == doc
    again = load_scenario(write(tmp_path, doc))
    assert again.graph == paper.graph
    for a, b in zip(again.followers, paper.followers):
        np.testing.assert_array_equal(a.initial.as_array(), b.initial.as_array())
        np.testing.assert_array_equal(a.offset_m, b.offset_m)


def test_paper_scenario_has_table1_vehicle_parameters(paper):
    for label in paper.labels:
        p = paper.vehicle(label).params
        assert p.mass_kg == 1.0
        assert p.gravity_mps2 == 9.8
        assert p.inertia_theta_kgm2 == p.inertia_phi_kgm2 == 1.466e-2
        assert p.inertia_psi_kgm2 == 2.848e-2
        assert p.drag_x_kgps == p.drag_y_kgps == 6.579e-2
        assert p.drag_z_kgps == 0.054
        assert p.damping_theta_kgmps == p.damping_phi_kgmps == 0.01
        assert p.damping_psi_kgm2ps == 0.02
        assert p.arm_theta_m == p.arm_phi_m == 0.025


def test_paper_scenario_has_tables2_and_3_initial_states(paper):
    table2 = {1: ([0.8, 0, -5], [0, 0.1, 0]), 2: ([0, 0.8, 5], [0, 0.5, 0]), 3: ([-0.5, 0.8, 0], [0, 0.8, 0])}
    table3 = {1: [0, math.pi / 6, 0], 2: [0, 5 * math.pi / 6, 0], 3: [0, -math.pi / 6, 0]}  # (theta, psi, phi)
    assert [f.label for f in paper.followers] == [1, 2, 3]
    for f in paper.followers:
        np.testing.assert_allclose(f.initial.p_enu_m, table2[f.label][0], rtol=0, atol=1e-15)
        np.testing.assert_allclose(f.initial.v_enu_mps, table2[f.label][1], rtol=0, atol=1e-15)
        np.testing.assert_allclose(f.initial.att_rad, table3[f.label], rtol=0, atol=1e-15)
        np.testing.assert_array_equal(f.initial.att_rate_radps, 0.0)


def test_paper_scenario_has_table4_observer_states_follower1_on_leader(paper):
    p0 = np.array([5 * math.sin(0.0), 5 * math.cos(0.0), 0.0])  # x_0(0), y_0(0), z_0(0)
    v0 = np.array([5 * 0.2 * math.cos(0.0), -5 * 0.2 * math.sin(0.0), 1.0])
    f1, f2, f3 = paper.followers
    np.testing.assert_allclose(f1.observer_p0_m, p0, atol=1e-15)
    np.testing.assert_allclose(f1.observer_v0_mps, v0, atol=1e-15)
    np.testing.assert_allclose(f2.observer_p0_m, [0.15, -0.21, -0.18], atol=1e-15)
    np.testing.assert_allclose(f3.observer_p0_m, [0.10, 0.20, -0.13], atol=1e-15)
    np.testing.assert_allclose(paper.leader.initial.p_enu_m, p0, atol=1e-15)
    np.testing.assert_allclose(paper.leader.initial.v_enu_mps, v0, atol=1e-15)


def test_paper_scenario_has_section4_offsets(paper):
    d = {1: [0.0, 0.0, 10.0],
         2: [10 * math.cos(7 * math.pi / 6), 0.0, 10 * math.sin(7 * math.pi / 6)],
         3: [10 * math.cos(-math.pi / 6), 0.0, 10 * math.sin(-math.pi / 6)]}
    for f in paper.followers:
        np.testing.assert_allclose(f.offset_m, d[f.label], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(paper.offsets()[0], 0.0)


@pytest.mark.parametrize("t", [0.0, 1.3, 7.5, 20.0])
def test_paper_leader_trajectory_is_section4_helix(paper, t):
    p, v, a = paper.trajectory.state(t)
    np.testing.assert_allclose(p, [5 * math.sin(0.2 * t), 5 * math.cos(0.2 * t), t], rtol=0, atol=1e-12)
    np.testing.assert_allclose(v, [math.cos(0.2 * t), -math.sin(0.2 * t), 1.0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(a, [-0.2 * math.sin(0.2 * t), -0.2 * math.cos(0.2 * t), 0.0], rtol=0, atol=1e-12)


def test_paper_scenario_has_section4_gains_graph_and_duration(paper):
    assert paper.duration_s == 20.0
    assert paper.observer.eta == (10.0, 10.0, 10.0)
    assert paper.observer.alpha == (0.7, 0.7, 0.7)
    assert (paper.position.k1, paper.position.k2, paper.position.alpha1) == (10.0, 10.0, 0.7)
    assert paper.position.alpha2 == pytest.approx(2 * 0.7 / 1.7, rel=1e-15)
    assert (paper.attitude.k3, paper.attitude.k4, paper.attitude.alpha3) == (10.0, 10.0, 0.7)
    assert paper.attitude.alpha4 == pytest.approx(2 * 0.7 / 1.7, rel=1e-15)
    assert paper.yaw_d_rad == 0.0
    # the topology of docs/design/departures.md item 3
    assert set(paper.graph.edges) == {(0, 1), (1, 2), (2, 1), (1, 3), (3, 1), (2, 3), (3, 2)}
    # The paper gives no rates; the inner loop must still be a whole multiple of the outer one.
    assert paper.inner_steps_per_outer * paper.outer_rate_hz == pytest.approx(paper.inner_rate_hz, rel=1e-12)


# --- broken scenarios are refused, naming the field -------------------------------------------

def _refused(tmp_path, doc) -> str:
    with pytest.raises(ScenarioError) as info:
        load_scenario(write(tmp_path, doc))
    return str(info.value)


def _mutate(path_fn):
    doc = paper_doc()
    path_fn(doc)
    return doc


@pytest.mark.parametrize("mutation,field", [
    (lambda d: d["vehicle"].__setitem__("bogus_kg", 1.0), "vehicle.bogus_kg"),
    (lambda d: d.__setitem__("colour", "red"), "colour"),
    (lambda d: d["followers"][1].__setitem__("colour", "red"), "followers[1].colour"),
    (lambda d: d["observer"].__setitem__("gain", 3.0), "observer.gain"),
    (lambda d: d["actuators"]["realistic"].__setitem__("tilt_deg", 30.0), "actuators.realistic.tilt_deg"),
], ids=["vehicle", "root", "follower", "observer", "nested"])
def test_unknown_key_is_refused_with_its_path(tmp_path, mutation, field):
    msg = _refused(tmp_path, _mutate(mutation))
    assert field in msg
    assert "unknown" in msg


@pytest.mark.parametrize("key,value", [("position_m", [1.0, 2.0]), ("velocity_mps", [0.0, 0.0, 0.0, 1.0]),
                                        ("offset_m", [0.0]), ("attitude_rad", "level")])
def test_wrong_vector_length_is_refused_with_its_path(tmp_path, key, value):
    msg = _refused(tmp_path, _mutate(lambda d: d["followers"][0].__setitem__(key, value)))
    assert f"followers[0].{key}" in msg


def test_wrong_vector_length_on_a_later_follower_names_that_follower(tmp_path):
    msg = _refused(tmp_path, _mutate(lambda d: d["followers"][2].__setitem__("position_m", [1.0, 2.0])))
    assert "followers[2].position_m" in msg


def test_negative_mass_is_refused_with_its_path(tmp_path):
    msg = _refused(tmp_path, _mutate(lambda d: d["vehicle"].__setitem__("mass_kg", -1.0)))
    assert "vehicle.mass_kg" in msg


def test_negative_mass_on_one_follower_is_refused_with_its_path(tmp_path):
    msg = _refused(tmp_path, _mutate(lambda d: d["followers"][1].__setitem__("vehicle", {"mass_kg": -2.0})))
    assert "followers[1].vehicle.mass_kg" in msg


def test_zero_mass_is_refused_with_its_path(tmp_path):
    """A non-positive mass is refused like a negative one, with the same field path."""
    msg = _refused(tmp_path, _mutate(lambda d: d["vehicle"].__setitem__("mass_kg", 0.0)))
    assert "vehicle.mass_kg" in msg


def test_unknown_profile_is_refused_with_its_path(tmp_path):
    msg = _refused(tmp_path, _mutate(lambda d: d["actuators"].__setitem__("profile", "turbo")))
    assert "actuators.profile" in msg
    assert "turbo" in msg


def test_edge_into_the_leader_is_refused_naming_graph_and_edge(tmp_path):
    msg = _refused(tmp_path, _mutate(lambda d: d["graph"]["edges"].append([2, 0])))
    assert "graph.edges" in msg
    assert "(2, 0)" in msg


def test_non_mutual_follower_link_is_refused_naming_the_edge(tmp_path):
    msg = _refused(tmp_path, _mutate(lambda d: d["graph"]["edges"].remove([3, 2])))
    assert "graph.edges" in msg
    assert "(2, 3)" in msg


@pytest.mark.parametrize("table,key", [("position_control", "k1"), ("attitude_control", "k4"),
                                        ("attitude_control", "alpha3"), ("metrics", "tolerance_m"),
                                        ("differentiator", "bandwidth_radps")])
def test_non_numeric_gain_is_refused_with_its_path(tmp_path, table, key):
    msg = _refused(tmp_path, _mutate(lambda d: d[table].__setitem__(key, "ten")))
    assert f"{table}.{key}" in msg


def test_boolean_gain_is_not_taken_for_a_number(tmp_path):
    msg = _refused(tmp_path, _mutate(lambda d: d["position_control"].__setitem__("k2", True)))
    assert "position_control.k2" in msg


def test_out_of_range_gain_is_refused_naming_the_table(tmp_path):
    msg = _refused(tmp_path, _mutate(lambda d: d["position_control"].__setitem__("alpha1", 1.5)))
    assert "position_control" in msg and "alpha1" in msg


def test_missing_required_field_is_refused_with_its_path(tmp_path):
    msg = _refused(tmp_path, _mutate(lambda d: d["followers"][1].pop("offset_m")))
    assert "followers[1].offset_m" in msg and "missing" in msg


def test_missing_file_is_refused_naming_it(tmp_path):
    path = tmp_path / "nowhere.toml"
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert str(path) in str(info.value)


def test_unknown_builtin_name_is_refused_listing_the_builtins():
    with pytest.raises(ScenarioError) as info:
        load_scenario("no_such_scenario")
    assert "no_such_scenario" in str(info.value) and "paper" in str(info.value)


def test_invalid_toml_is_refused_naming_the_file(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text(PAPER_TEXT.replace("k1 = 10.0", "k1 = = 10.0"))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert str(path) in str(info.value)
    assert "TOML" in str(info.value)


def test_scenario_error_names_the_file_it_came_from(tmp_path):
    path = write(tmp_path, _mutate(lambda d: d["vehicle"].__setitem__("mass_kg", -1.0)), "named.toml")
    with pytest.raises(ScenarioError, match="named.toml"):
        load_scenario(path)


def test_unknown_observer_exchange_is_refused_with_its_path(tmp_path):
    msg = _refused(tmp_path, _mutate(lambda d: d["observer"].__setitem__("exchange", "gossip")))
    assert "observer.exchange" in msg and "gossip" in msg


@pytest.mark.parametrize("steps", [2.5, 0, -3, 1000])
def test_bad_pipeline_steps_are_refused_with_their_path(tmp_path, steps):
    msg = _refused(tmp_path, _mutate(lambda d: d["observer"].update(exchange="pipelined", pipeline_steps=steps)))
    assert "pipeline_steps" in msg


def test_the_pipelined_exchange_takes_the_graphs_jacobi_radius(tmp_path):
    from bridge.scenario.reader import load_scenario
    path = write(tmp_path, _mutate(lambda d: d["observer"].update(exchange="pipelined", pipeline_steps=6)))
    s = load_scenario(path)
    assert (s.exchange.kind, s.exchange.steps) == ("pipelined", 6)
    # D^-1 A of 0 -> 1, 1 <-> 2, 1 <-> 3, 2 <-> 3: eigenvector (a, b, b) gives 3 l^2 - 1.5 l - 1 = 0
    assert s.exchange.jacobi_radius == pytest.approx((1.5 + math.sqrt(2.25 + 12.0)) / 6.0, rel=1e-12)
    assert load_scenario("paper").exchange.kind == "jacobi"  # the default
