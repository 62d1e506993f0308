"""The disturbance options every command takes, on top of the scenario's [plant] and
[disturbance] sections (the table: bridge/scenario/flags.py): parsed here once and turned into
``Scenario.with_overrides`` keywords (a run's configuration holds them: bridge/swarm/config.py
RunConfig.disturbances).
"""
from __future__ import annotations

import argparse

from bridge.scenario.flags import DISTURBANCE_KEYWORDS as KEYWORDS
from bridge.scenario.flags import DISTURBANCE_OPTIONS as OPTIONS
from sim.dryden import TURBULENCE_LEVELS


def add_disturbance_arguments(p: argparse.ArgumentParser, seed_help: str | None = None) -> None:
    """The disturbance options; seed_help: what --seed means to this command, if not the default."""
    g = p.add_argument_group("disturbances (on top of the scenario's [plant] and [disturbance])")
    for flag, key, kind, metavar, text in OPTIONS:
        text = seed_help if flag == "--seed" and seed_help else text
        if flag == "--turbulence":
            g.add_argument(flag, dest=key, choices=TURBULENCE_LEVELS, default=None, help=text)
        else:
            g.add_argument(flag, dest=key, type=kind, metavar=metavar, default=None, help=text)


def disturbance_overrides(args: argparse.Namespace) -> dict:
    """The disturbance options given, as ``Scenario.with_overrides`` keywords."""
    return {key: getattr(args, key) for key in KEYWORDS if getattr(args, key, None) is not None}
