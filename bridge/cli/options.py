"""Command-line options that several `formation` commands share, and how they become the
overrides ``bridge.scenario.overrides.apply_overrides`` applies (the same dict run.json records;
back to flags: bridge/scenario/flags.py)."""
from __future__ import annotations

import argparse



def add_network_arguments(p: argparse.ArgumentParser, *, link: bool = False) -> None:
    """--net and --partition (the emulated network between agents); link: also --link-net."""
    p.add_argument("--net", metavar="SPEC",
                   help="emulate the network on every estimate edge: comma-separated KEY=VALUE of loss (probability), "
                        "burst (mean burst length in steps: with loss, a Gilbert-Elliott channel), delay_ms, jitter_ms, "
                        "dup, reorder, seed")
    p.add_argument("--partition", action="append", default=[], metavar="T1:T2:LABELS",
                   help="from T1 to T2 s of sim time cut every edge between the followers LABELS (comma-separated) "
                        "and the rest of the swarm; repeatable")
    if link:
        p.add_argument("--link-net", metavar="SPEC", help="the same for the agent-autopilot MAVLink links")


def add_fault_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--fault", action="append", default=[], metavar="'t=T VERB TARGET K'",
                   help="a scheduled fault, e.g. 't=6 kill agent 2', 't=6 stop agent 2 for 1.5 s', 't=8 restart agent 2', "
                        "'t=6 kill autopilot 3'; repeatable")


def add_controller_arguments(p: argparse.ArgumentParser) -> None:
    """--controller and --controller-param (agents/controller.py, bridge/scenario/controller_loader.py)."""
    p.add_argument("--controller", metavar="MODULE:CLASS",
                   help="every follower runs this class (the controller interface, agents/controller.py) instead of "
                        "the paper's (or the scenario's [controller]); FILE.py:CLASS loads a file")
    p.add_argument("--controller-param", action="append", default=[], metavar="KEY=VALUE",
                   help="a value of the --controller class's params (a number, true/false or a string); repeatable")


def controller_options(args: argparse.Namespace) -> dict:
    """The overrides of the controller options given; a file's path made absolute (children and
    run.json name the same class from anywhere)."""
    from bridge.scenario.controller_loader import canonical_ref

    out = {}
    if getattr(args, "controller", None):
        out["controller"] = canonical_ref(args.controller)
    if getattr(args, "controller_param", None):
        out["controller_param"] = list(args.controller_param)
    return out


def network_options(args: argparse.Namespace) -> dict:
    """The overrides of the network and fault options that were given."""
    out = {}
    if getattr(args, "net", None):
        out["net"] = args.net
    if getattr(args, "link_net", None):
        out["link_net"] = args.link_net
    if getattr(args, "partition", None):
        out["partition"] = list(args.partition)
    if getattr(args, "fault", None):
        out["fault"] = list(args.fault)
    return out
