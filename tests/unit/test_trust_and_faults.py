"""Neighbour trust (agents/trust.py), the fault schedule (sim/faults.py) and their scenario keys."""
from __future__ import annotations

import numpy as np
import pytest

from agents.leader import leader_message
from agents.messages import EstimateMessage
from agents.trust import NeighbourTrust, formation_error_m
from bridge.scenario.overrides import apply_overrides
from bridge.scenario.reader import load_scenario, parse_scenario
from sim.scenario import ScenarioError
from sim.faults import NEVER, Fault, FaultError, absent_steps

OFFSETS = {0: np.zeros(3), 1: np.array([1.0, 0.0, 0.0]), 2: np.array([0.0, 2.0, 0.0])}


def msg(label, t, error_m=0.0):
    """A follower's message whose formation error (22) is error_m along x."""
    p = np.array([5.0, 0.0, 0.0])
    p_est = p - OFFSETS[label] + np.array([error_m, 0.0, 0.0])
    z = np.zeros(3)
    return EstimateMessage(label, int(round(t / 0.01)), t, p_est, z, z, z, p, z, z)


def test_a_stale_or_gone_neighbour_is_dropped_and_taken_back_once_fresh_and_in_formation():
    trust = NeighbourTrust([0, 2], 0.1, OFFSETS, readmit_margin_m=0.2)
    lead = leader_message(0, 0.0, np.zeros(3), np.zeros(3), np.zeros(3))
    assert set(trust.inbox(0.0, {0: lead, 2: msg(2, 0.0, 3.0)})) == {0, 2}  # first admission: unconditional
    assert set(trust.inbox(0.15, {0: lead, 2: msg(2, 0.0)})) == set()  # both stale
    assert [(c.neighbour, c.trusted) for c in trust.changes] == [(0, False), (2, False)]
    # back: the leader at once, neighbour 2 only once it is near its slot
    assert set(trust.inbox(0.2, {0: leader_message(20, 0.2, np.zeros(3), np.zeros(3), np.zeros(3)),
                                 2: msg(2, 0.2, 3.0)}, own_error_m=0.01)) == {0}
    assert set(trust.inbox(0.3, {2: msg(2, 0.3, 0.15)}, own_error_m=0.01)) == {2}
    assert set(trust.inbox(0.31, {2: msg(2, 0.3)}, gone={2})) == set()
    assert trust.change_count == 6 and "token" in trust.changes[-1].reason


def test_formation_error_is_22():
    assert formation_error_m(msg(1, 0.0, 0.25), OFFSETS[1], 0.0) == pytest.approx(0.25)


@pytest.mark.parametrize("text, fault", [
    ("t=6 kill agent 2", Fault(6.0, "kill", "agent", 2)),
    ("t=6 kill autopilot 3", Fault(6.0, "kill", "autopilot", 3)),
    ("t=6 stop agent 2 for 1.5 s", Fault(6.0, "stop", "agent", 2, 1.5)),
    ("t=6 stop 1.5 agent 2", Fault(6.0, "stop", "agent", 2, 1.5)),
    ("t=8 restart agent 2", Fault(8.0, "restart", "agent", 2)),
])
def test_faults_parse(text, fault):
    assert Fault.parse(text) == fault and Fault.parse(str(fault)) == fault


@pytest.mark.parametrize("text, words", [
    ("t=6 explode agent 2", "bad fault"), ("t=6 stop agent 2", "duration"), ("t=6 kill agent 2 for 1 s", "only"),
    ("t=8 restart autopilot 2", "not supported"), ("kill agent 2", "bad fault"),
])
def test_bad_faults_are_refused(text, words):
    with pytest.raises(FaultError, match=words):
        Fault.parse(text)


def test_absent_steps_of_the_schedule():
    fs = [Fault.parse("t=6 kill agent 2"), Fault.parse("t=8 restart agent 2"), Fault.parse("t=10 stop agent 2 for 1 s"),
          Fault.parse("t=12 kill agent 2")]
    assert absent_steps(fs, 2, 0.004) == [(1500, 2000), (2500, 2750), (3000, NEVER)]
    assert absent_steps(fs, 1, 0.004) == []


def test_a_replacement_is_heard_from_far_enough_back_that_its_join_is_deterministic():
    """The n-th kill starts process n + 1; its readers' buses hold the step the replacement's
    fresh inbox first takes in until that process is up (a delayed network reaches further back)."""
    from bridge.nodes.agent_schedule import rejoin_holds
    from sim.faults import rejoins
    from sim.network import NetworkModel, rejoin_steps

    fs = [Fault.parse(t) for t in ("t=6 kill agent 2", "t=8 restart agent 2", "t=9 kill agent 2", "t=10 restart agent 2")]
    assert rejoins(fs, 2, 0.004) == [(2000, 2), (2500, 3)]
    assert rejoins(fs, 1, 0.004) == []
    assert rejoin_steps(NetworkModel(), 2, [1, 3], 0.004, 2000) == (1997, 1996)  # max lag 1: a one-step exchange
    s = apply_overrides(load_scenario("paper"), {"fault": [str(f) for f in fs], "net": "delay_ms=8"})
    assert rejoin_steps(s.network, 2, [1, 3], 0.004, 2000) == (1995, 1994)  # 8 ms = 2 more steps in flight
    heard_by_2 = s.graph.neighbours(2)  # whose messages agent 2 takes in
    for label in s.labels:
        holds = rejoin_holds(s, label)
        assert holds == ([(1994, 2, 2), (2494, 2, 3)] if label in heard_by_2 else []), label


@pytest.mark.parametrize("faults, words", [
    (["t=8 restart agent 2"], "without an earlier kill"), (["t=6 kill agent 9"], "no vehicle 9"),
    (["t=6 kill autopilot 0"], "no autopilot"), (["t=6 kill agent 2", "t=7 stop agent 2 for 1 s"], "was killed"),
])
def test_a_schedule_that_does_not_fit_the_scenario_is_refused(faults, words):
    with pytest.raises(ScenarioError, match=words):
        apply_overrides(load_scenario("paper"), {"fault": faults})


def _paper_data():
    import tomllib
    from importlib import resources
    return tomllib.loads(resources.files("bridge.scenario").joinpath("builtin", "paper.toml").read_text())


def test_the_scenario_carries_network_agent_and_fault_sections():
    data = _paper_data()
    data["network"] = {"loss": 0.1, "seed": 3, "edges": [{"from": 1, "to": 2, "loss": 0.5}],
                       "partitions": [{"t_start_s": 6.0, "t_end_s": 8.0, "labels": [3]}]}
    data["link_network"] = {"loss": 0.05}
    data["agent"] = {"neighbour_timeout_s": 0.2, "reengage_offboard": False, "readmit_margin_m": 0.5}
    data["faults"] = [{"t_s": 6.0, "verb": "stop", "target": "agent", "label": 2, "for_s": 1.5}]
    s = parse_scenario(data)
    assert s.network.default.loss == 0.1 and s.network.spec(1, 2).loss == 0.5 and s.network.spec(1, 2).seed == 3
    assert s.network.partitions[0].labels == {3} and s.link_network.loss == 0.05
    assert (s.neighbour_timeout_s, s.reengage_offboard, s.readmit_margin_m) == (0.2, False, 0.5)
    assert s.faults == (Fault(6.0, "stop", "agent", 2, 1.5),)


@pytest.mark.parametrize("patch, words", [
    ({"network": {"loss": 2.0}}, "network"), ({"network": {"edges": [{"from": 1, "to": 9}]}}, "network.edges[0].to"),
    ({"network": {"lost": 0.1}}, "unknown key"), ({"agent": {"neighbour_timeout_s": 0.001}}, "two outer steps"),
    ({"faults": [{"t_s": 1.0, "verb": "kill", "target": "agent"}]}, "faults[0].label"),
    ({"network": {"partitions": [{"t_start_s": 2.0, "t_end_s": 1.0, "labels": [1]}]}}, "partitions[0]"),
])
def test_bad_network_and_fault_sections_name_the_field(patch, words):
    data = _paper_data()
    data.update(patch)
    with pytest.raises(ScenarioError, match=words.replace("[", r"\[").replace("]", r"\]")):
        parse_scenario(data)


def test_command_line_network_options_apply_to_every_edge():
    s = apply_overrides(load_scenario("paper"), {"net": "loss=0.3,burst=4,seed=2", "partition": ["6:8:3"],
                                                 "link_net": "loss=0.1"})
    assert s.network.spec(1, 2).loss == 0.3 and s.network.default.burst == 4.0
    assert s.network.partitions[0].t_start_s == 6.0 and s.link_network.loss == 0.1
    with pytest.raises(ScenarioError, match="--net"):
        apply_overrides(load_scenario("paper"), {"net": "los=0.3"})
    with pytest.raises(ScenarioError, match="--partition"):
        apply_overrides(load_scenario("paper"), {"partition": ["6:8"]})
