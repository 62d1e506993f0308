"""`formation scenarios`: list the built-in scenarios."""
from __future__ import annotations

import argparse

from bridge.scenario.catalogue import builtin_names
from bridge.scenario.reader import load_scenario


def add_arguments(p: argparse.ArgumentParser) -> None:
    pass


def run(args: argparse.Namespace) -> int:
    for name in builtin_names():
        s = load_scenario(name)
        print(f"{name:12} {len(s.followers)} followers, {s.duration_s:g} s  {s.description}")
    return 0
