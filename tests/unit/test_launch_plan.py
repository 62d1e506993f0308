"""The launch plan (bridge/swarm/plan.py): what each child process of a run is given, planned
from the run's configuration without starting anything."""
from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from bridge.nodes.config import (AgentNodeConfig, AutopilotNodeConfig, from_document, read_document, to_document,
                                 write_document)
from bridge.scenario.overrides import apply_overrides
from bridge.scenario.reader import load_scenario
from bridge.swarm.config import RunConfig
from bridge.swarm.plan import (ChildSpec, gcs_argument, host_labels, plan_agents, plan_autopilots, run_meta,
                               vehicle_labels)

OUT = Path("/runs/r")


@pytest.fixture(scope="module")
def paper():
    return load_scenario("paper")


def _config(**more) -> RunConfig:
    return RunConfig("paper", lockstep=True, duration_s=2.0, net="loss=0.1,seed=1", fault=("t=1 kill agent 2",),
                     disturbances={"wind_mps": 3.0}, port_base=0, no_gcs=True, **more)


def test_the_virtual_leader_has_an_agent_and_no_autopilot(paper):
    labels = host_labels(paper, None)
    assert labels == [0, 1, 2, 3]
    assert vehicle_labels(paper, labels) == [1, 2, 3]
    flown = apply_overrides(paper, {"leader_kind": "vehicle"})
    assert vehicle_labels(flown, labels) == [0, 1, 2, 3]
    assert host_labels(paper, [3, 1]) == [1, 3]


def test_each_autopilot_gets_the_network_faults_and_disturbances_but_not_the_agents_options():
    cfg = _config(outer_rate_hz=100.0)
    specs = plan_autopilots(cfg, [1, 2, 3], out_dir=OUT, gcs="off", signing_keys={2: "/k/vehicle2.key"},
                            offboard_ports={1: 20001, 2: 20002, 3: 20003})
    assert [s.name for s in specs] == ["autopilot1", "autopilot2", "autopilot3"]
    two = specs[1].config
    assert isinstance(two, AutopilotNodeConfig)
    assert (two.vehicle, two.lockstep, two.port_base, two.gcs, two.log_dir, two.offboard_port, two.signing_key) == \
        (2, True, 0, "off", str(OUT), 20002, "/k/vehicle2.key")
    assert two.overrides == {"outer_rate_hz": 100.0, "net": "loss=0.1,seed=1", "fault": ["t=1 kill agent 2"],
                             "wind_mps": 3.0}
    assert specs[0].config.signing_key is None


def test_each_agent_is_told_its_autopilots_ports_and_its_place_in_the_peer_mesh(paper):
    cfg = _config(clock_offset_s=0.5)
    specs = plan_agents(cfg, paper, [0, 1, 2, 3], out_dir=OUT, signing_keys={},
                        autopilot_ports={1: (20001, 30001), 2: (20002, 30002), 3: (20003, 30003)},
                        mesh_ports=[7001, 7002, 7003, 7004])
    by_label = {s.label: s.config for s in specs}
    one = by_label[1]
    assert isinstance(one, AgentNodeConfig)
    assert (one.mavlink_port, one.autopilot, one.go_stdin, one.out_dir, one.clock_offset_s) == \
        (20001, "127.0.0.1:30001", True, str(OUT), 0.5)
    assert one.zenoh_listen == ("tcp/127.0.0.1:7002",)
    assert set(one.zenoh_connect) == {"tcp/127.0.0.1:7001", "tcp/127.0.0.1:7003", "tcp/127.0.0.1:7004"}
    assert one.overrides == cfg.overrides()  # the agent applies every option, as run.json records them
    assert by_label[0].mavlink_port is None and by_label[0].autopilot is None  # the virtual leader flies nothing
    assert not one.control_stdin and one.until_step is None
    assert one.max_clock_skew_s == AgentNodeConfig("paper", 1).max_clock_skew_s  # the agents' default when unset


def test_a_router_replaces_the_mesh_and_the_python_api_holds_lockstep_agents_before_step_0(paper):
    cfg = _config(zenoh_router="tcp/10.0.0.1:7447", control_stdin=True, max_clock_skew_s=0.0)
    specs = plan_agents(cfg, paper, [2, 3], out_dir=OUT, signing_keys={3: "/k/3"}, autopilot_ports={},
                        mesh_ports=None)
    for s in specs:
        assert (s.config.zenoh_router, s.config.zenoh_listen, s.config.zenoh_connect) == ("tcp/10.0.0.1:7447", (), ())
        assert (s.config.control_stdin, s.config.until_step, s.config.max_clock_skew_s) == (True, 0, 0.0)
    assert [s.config.signing_key for s in specs] == [None, "/k/3"]
    realtime = plan_agents(RunConfig("paper", control_stdin=True), paper, [1], out_dir=OUT, signing_keys={},
                           autopilot_ports={}, mesh_ports=[7001])
    assert (realtime[0].config.control_stdin, realtime[0].config.until_step) == (True, None)


def test_a_childs_command_line_is_short_and_names_its_document(paper, tmp_path):
    spec = plan_agents(_config(), paper, [0, 1, 2, 3], out_dir=OUT, signing_keys={}, autopilot_ports={},
                       mesh_ports=[1, 2, 3, 4])[2]
    path = write_document(spec.config, tmp_path / "agent2.config.json")
    argv = spec.argv(path)
    assert argv == ["agent", "--scenario", "paper", "--vehicle", "2", "--config", str(path)]
    assert read_document(AgentNodeConfig, path) == spec.config
    from bridge.cli import agent  # the command reads the same configuration back
    parser = argparse.ArgumentParser()
    agent.add_arguments(parser)
    assert agent.node_config(parser.parse_args(argv[1:])) == spec.config


def test_a_replacement_differs_only_in_its_join_step(paper):
    spec = plan_agents(_config(), paper, [2], out_dir=OUT, signing_keys={}, autopilot_ports={}, mesh_ports=[5])[0]
    later = spec.joining_at(1500)
    never = spec.joining_at(None)
    assert (later.name, later.config.join_step, never.config.join_step) == ("agent2", 1500, None)
    assert to_document(later.config) == {**to_document(spec.config), "join_step": 1500}
    assert from_document(AgentNodeConfig, to_document(never.config)) == never.config


def test_the_ground_station_argument_and_the_first_run_json(paper):
    assert gcs_argument(RunConfig("paper"), 14550) == "127.0.0.1:14550"
    assert gcs_argument(RunConfig("paper", gcs="10.0.0.2:14550"), 14550) == "10.0.0.2:14550"
    assert gcs_argument(RunConfig("paper", no_gcs=True), 14550) == "off"
    s = apply_overrides(paper, {"fault": ["t=1 kill agent 2"]})
    meta = run_meta(_config(), s, [0, 1, 2, 3], "off", [2, 1], 123.0)
    assert meta == {"scenario": "paper", "overrides": _config().overrides(), "mode": "lockstep", "labels": [0, 1, 2, 3],
                    "gcs": "off", "started_unix_s": 123.0, "swarm_labels": [0, 1, 2, 3], "signing": [1, 2],
                    "faults": ["t=1 kill agent 2"]}


def test_a_scenario_file_is_named_by_its_absolute_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "mine.toml").write_text("")
    spec = plan_autopilots(RunConfig("mine.toml"), [1], out_dir=OUT, gcs="off", signing_keys={}, offboard_ports={})[0]
    assert spec.config.scenario == str(tmp_path / "mine.toml")
    assert isinstance(spec, ChildSpec)
    assert spec.argv(Path("x"))[:3] == ["autopilot", "--scenario", str(tmp_path / "mine.toml")]


def test_the_launcher_keeps_what_a_childs_lines_say(paper):
    """bridge/swarm/children.py handle_line reads the words of bridge/nodes/protocol.py."""
    from bridge.nodes.protocol import FAILED_CONTROLLER, go_line, ready_fields, until_line
    from bridge.swarm.children import Child, handle_line

    spec = plan_agents(_config(), paper, [1], out_dir=OUT, signing_keys={}, autopilot_ports={}, mesh_ports=[5])[0]
    child = Child("agent1", None, OUT / "agent1.stderr", spec)
    assert (child.role, child.is_agent) == ("agent1", True)
    for line in ("PROGRESS 10 500", "PAUSED 250", 'STATE {"step": 249}', "ENGAGED"):
        handle_line(child, line)
    assert (child.last_progress, child.paused_at, child.state, child.done) == ((10, 500), 250, {"step": 249}, False)
    assert child.state_event.is_set()
    handle_line(child, FAILED_CONTROLLER)
    assert child.controller_failed and not child.done
    handle_line(child, "DONE")
    assert child.done
    assert go_line(1.5e9 + 0.25) == "GO 1500000000.25"
    assert (until_line(250), until_line(None)) == ("UNTIL 250", "UNTIL end")
    assert ready_fields("READY sysid=2 offboard_port=14541 gcs_port=off") == \
        {"sysid": "2", "offboard_port": "14541", "gcs_port": "off"}
