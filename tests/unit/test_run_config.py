"""The typed configurations (bridge/swarm/config.py RunConfig, bridge/nodes/config.py): built from
the command line or the Python API's keywords alike, checked once, errors naming the field."""
from __future__ import annotations

import argparse
import json

import pytest

from bridge.api import run_config
from bridge.cli import autopilot as autopilot_cli
from bridge.cli import run as run_cli
from bridge.nodes.config import AgentNodeConfig, AutopilotNodeConfig, ConfigError, from_document, to_document
from bridge.swarm.config import RunConfig


def _parsed(argv: list[str]) -> RunConfig:
    parser = argparse.ArgumentParser()
    run_cli.add_arguments(parser)
    return run_cli.run_config(parser.parse_args(argv))


def test_the_command_line_and_the_python_api_make_the_same_configuration():
    cli = _parsed(["paper", "--lockstep", "--duration", "2", "--outer-rate", "100", "--leader", "vehicle",
                   "--fault", "t=1 kill agent 2", "--fault", "t=2 restart agent 2", "--net", "loss=0.1",
                   "--wind", "3", "--seed", "7", "--no-gcs", "--port-base", "0", "--link-timeout", "5"])
    api = run_config("paper", True, {"duration_s": 2, "outer_rate": 100, "leader": "vehicle", "no_gcs": True,
                                     "faults": ["t=1 kill agent 2", "t=2 restart agent 2"], "net": "loss=0.1",
                                     "wind_mps": 3, "seed": 7, "port_base": 0, "link_timeout_s": 5})
    assert cli == api
    assert cli.overrides() == {"profile": "realistic", "duration_s": 2.0, "leader_kind": "vehicle",
                               "outer_rate_hz": 100.0, "net": "loss=0.1",
                               "fault": ["t=1 kill agent 2", "t=2 restart agent 2"], "wind_mps": 3.0, "seed": 7}
    assert json.loads(json.dumps(cli.overrides())) == cli.overrides()  # what run.json records


def test_a_bare_command_line_gives_the_defaults():
    cfg = _parsed(["paper"])
    assert cfg == RunConfig("paper")
    assert cfg.overrides() == {"profile": "realistic"}
    assert (cfg.lockstep, cfg.gcs_destination, cfg.spawn, cfg.link_timeout_s) == (False, "default", "fork", 10.0)


@pytest.mark.parametrize("options, says", [
    ({"spawn": "thread"}, "spawn: must be one of fork, exec"),
    ({"exchange": "gossip"}, "exchange: must be one of jacobi, pipelined"),
    ({"max_clock_skew_s": -1.0}, "max_clock_skew_s: must be >= 0"),
    ({"key_dir": "/k"}, "key_dir: goes with signing"),
    ({"zenoh_auth": "/x"}, "zenoh_tls_ca, zenoh_auth: they are settings of the zenoh_router"),
    ({"zenoh_router": "tcp/1.2.3.4:7447", "zenoh_tls_ca": "/no/such/ca.pem"}, "zenoh_tls_ca: no such file"),
    ({"vehicles": "0,1"}, "vehicles: runs part of the swarm here"),
    ({"controller": "justaname"}, "controller: controller 'justaname': want MODULE:CLASS"),
])
def test_a_bad_run_configuration_names_its_field(options, says):
    with pytest.raises(ConfigError, match=says):
        RunConfig("paper", **options)


def test_the_python_apis_keywords_are_typed_as_the_command_line_types_them():
    assert run_config("paper", False, {"duration": "6"}).duration_s == 6.0
    assert run_config("paper", False, {"fault": "t=1 kill agent 2"}).fault == ("t=1 kill agent 2",)
    assert run_config("paper", False, {"thrust_lag": 20}).disturbances == {"thrust_lag_ms": 20.0}
    assert run_config("paper", False, {"duration_s": None}).duration_s is None
    with pytest.raises(ValueError, match="no_gcs: a flag: give True or False"):
        run_config("paper", False, {"no_gcs": "yes"})
    with pytest.raises(ValueError, match="port_base: invalid literal"):
        run_config("paper", False, {"port_base": "lots"})
    with pytest.raises(ValueError, match="control_stdin: unknown option"):
        run_config("paper", False, {"control_stdin": True})  # the API's own business, not an option


def test_a_controller_file_is_named_by_its_absolute_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert RunConfig("paper", controller="mine.py:Mine").controller == f"{tmp_path / 'mine.py'}:Mine"
    assert RunConfig("paper", controller="pkg.mod:Cls").controller == "pkg.mod:Cls"


@pytest.mark.parametrize("cls, fields, says", [
    (AgentNodeConfig, {"join_step": -1}, "join_step: must be a step >= 0 or never"),
    (AgentNodeConfig, {"autopilot": "nowhere"}, "autopilot: must be HOST:PORT"),
    (AgentNodeConfig, {"link_timeout_s": -2.0}, "link_timeout_s: must be >= 0"),
    (AgentNodeConfig, {"vehicle": -1}, "vehicle: must be a label >= 0"),
    (AutopilotNodeConfig, {"gcs": "somewhere"}, "gcs: must be HOST:PORT or off"),
    (AutopilotNodeConfig, {"port_base": 60000}, "port_base: must be in 0..50000"),
    (AutopilotNodeConfig, {"rates": ("ATTITUDE=fast",)}, "bad --rate 'ATTITUDE=fast'"),
])
def test_a_bad_node_configuration_names_its_field(cls, fields, says):
    with pytest.raises(ValueError, match=says):
        cls(**{"scenario": "paper", "vehicle": 1, **fields})


def test_a_node_document_round_trips_and_refuses_what_it_does_not_know():
    cfg = AgentNodeConfig("paper", 2, lockstep=True, overrides={"profile": "realistic"},
                          zenoh_listen=("tcp/127.0.0.1:7001",), join_step=None)
    doc = json.loads(json.dumps(to_document(cfg)))
    assert from_document(AgentNodeConfig, doc) == cfg
    with pytest.raises(ConfigError, match="speed: not a field of AgentNodeConfig"):
        from_document(AgentNodeConfig, {**doc, "speed": 3})
    with pytest.raises(ConfigError, match="AgentNodeConfig"):
        from_document(AgentNodeConfig, {"scenario": "paper"})


def test_the_autopilot_commands_flags_make_its_configuration():
    parser = argparse.ArgumentParser()
    autopilot_cli.add_arguments(parser)
    args = parser.parse_args(["--scenario", "paper", "--vehicle", "3", "--lockstep", "--port-base", "0",
                              "--gcs", "off", "--rate", "gcs:ATTITUDE=5", "--outer-rate", "100", "--wind", "2",
                              "--duration", "4"])
    assert autopilot_cli.node_config(args) == AutopilotNodeConfig(
        "paper", 3, lockstep=True, overrides={"wind_mps": 2.0, "outer_rate_hz": 100.0}, port_base=0, gcs="off",
        rates=("gcs:ATTITUDE=5",), stop_after_wall_s=4.0)


def test_a_runs_overrides_given_back_as_flags_make_the_same_run():
    """bridge/scenario/flags.py override_flags: what a campaign hands `formation run`."""
    from bridge.scenario.flags import override_flags

    cfg = run_config("paper", True, {"duration_s": 2.5, "leader": "vehicle", "exchange": "pipelined",
                                     "net": "loss=0.2,burst=5", "link_net": "loss=0.1", "partition": ["6:8:3"],
                                     "fault": ["t=1 kill agent 2"], "turbulence": "light", "wind_mps": 0.1,
                                     "seed": 3, "controller": "pkg.mod:Cls", "controller_param": ["kp=2"]})
    assert _parsed(["paper", "--lockstep", *override_flags(cfg.overrides())]) == cfg
    with pytest.raises(ValueError, match="'inner_rate_hz' has no command-line flag"):
        override_flags({"inner_rate_hz": 1000.0})
