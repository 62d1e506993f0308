"""`formation autopilot --ground-z M` (bridge/cli/autopilot.py, AutopilotNodeConfig.ground_z_m)."""
from __future__ import annotations

import argparse
import io

import pytest

from bridge.cli import autopilot as autopilot_cli
from bridge.nodes.config import AutopilotNodeConfig


def parse(*argv: str) -> AutopilotNodeConfig:
    parser = argparse.ArgumentParser()
    autopilot_cli.add_arguments(parser)
    return autopilot_cli.node_config(parser.parse_args(["--scenario", "paper", "--vehicle", "1", *argv]))


def test_the_flag_sets_the_ground_and_its_absence_keeps_the_scenarios():
    assert parse("--ground-z", "-5").ground_z_m == -5.0
    assert parse().ground_z_m is None


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), "low", True])
def test_a_ground_that_is_not_a_finite_height_is_refused_naming_the_field(bad):
    with pytest.raises(ValueError, match="ground_z_m: must be a finite height"):
        AutopilotNodeConfig("paper", 1, ground_z_m=bad)


def test_a_ground_above_the_vehicles_start_is_refused_before_any_socket_opens():
    cfg = AutopilotNodeConfig("paper", 1, ground_z_m=0.0, gcs="off", port_base=0)  # vehicle 1 starts at z = -5 m
    with pytest.raises(ValueError, match="--ground-z 0 is above vehicle 1's start"):
        autopilot_cli.serve(cfg, out=io.StringIO())


def test_the_ground_reaches_the_core():
    from bridge.scenario.reader import load_scenario
    import dataclasses

    core = autopilot_cli.build_core(dataclasses.replace(load_scenario("paper"), ground_z_m=-5.0), 1)
    assert core.config.ground_z_enu_m == -5.0 and core.ground.level_z_enu_m(core.mode) == -5.0
