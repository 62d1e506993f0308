"""The `formation` command: one entry, one subcommand per module.

Each subcommand module has ``add_arguments(parser)`` and ``run(args) -> int``; the
work itself is a plain function a test can call directly. Only the module of the subcommand
that runs is imported (an autopilot process never loads Zenoh, the launcher or matplotlib);
``formation --help`` lists them all without importing any.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys
import time

# subcommand -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("bridge.cli.simulate", "run a scenario in the in-process reference simulator"),
    "scenarios": ("bridge.cli.scenarios", "list the built-in scenarios"),
    "scenario": ("bridge.cli.scenario", "write a generated swarm scenario (new), or print a scenario's graph figures (show)"),
    "run": ("bridge.cli.run", "bring up the whole swarm as processes (autopilots, agents, Zenoh) and report"),
    "report": ("bridge.cli.report", "render a run directory again"),
    "agent": ("bridge.cli.agent", "one agent process: observer and position law of one vehicle"),
    "autopilot": ("bridge.cli.autopilot", "run one simulated PX4-like vehicle of a scenario (MAVLink over UDP)"),
    "router": ("bridge.cli.router", "the swarm's Zenoh router (TLS, user/password, access control from a scenario)"),
    "certs": ("bridge.cli.certs", "make a throw-away CA and per-host TLS certificates for the router"),
    "campaign": ("bridge.cli.campaign", "run a scenario under a matrix of faults, network conditions or disturbances"),
    "montecarlo": ("bridge.cli.montecarlo", "many runs of a scenario from perturbed initial states: the settling times' distribution"),
}


def build_parser(command: str | None = None) -> tuple[argparse.ArgumentParser, dict]:
    """The parser, with the arguments of ``command`` (None: of every subcommand), and the
    modules it imported, by subcommand."""
    parser = argparse.ArgumentParser(prog="formation", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    modules = {}
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if command is None or name == command:
            modules[name] = importlib.import_module(module_name)
            modules[name].add_arguments(p)
    return parser, modules


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    parser, modules = build_parser(command if command in SUBCOMMANDS else None)
    args = parser.parse_args(argv)
    profile_dir = os.environ.get("FORMATION_PROFILE_DIR")
    if profile_dir:  # a developer's aid: each process writes <dir>/<command>-<pid>.prof (cProfile)
        import cProfile
        profiler = cProfile.Profile(time.thread_time)  # CPU of the main thread, not wall time
        profiler.enable()
    try:
        return int(modules[args.command].run(args) or 0)
    except BrokenPipeError:  # `formation ... | head`
        return 0
    finally:
        if profile_dir:
            profiler.disable()
            os.makedirs(profile_dir, exist_ok=True)
            profiler.dump_stats(os.path.join(profile_dir, f"{args.command}-{os.getpid()}.prof"))


if __name__ == "__main__":
    sys.exit(main())
