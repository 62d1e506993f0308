"""The spread options of `formation montecarlo` (--spread-position-m, --spread-velocity-mps,
--spread-observer-m; the table: bridge/runs/montecarlo.py SPREAD_OPTIONS), which `formation
simulate` takes too, to replay one run of a study: with ``--seed`` set to the run's seed, the
same spreads perturb the initial states with that run's draw (sim/perturbation.py)."""
from __future__ import annotations

import argparse

from bridge.runs.montecarlo import SPREAD_OPTIONS
from sim.perturbation import Spread


def add_spread_arguments(p: argparse.ArgumentParser, *, replay: bool = False) -> None:
    title = ("replay of one `formation montecarlo` run (with --seed set to its seed)" if replay
             else "perturbed initial states (Gaussian, per axis; each run its own draw)")
    g = p.add_argument_group(title)
    for flag, name, metavar, text in SPREAD_OPTIONS:
        g.add_argument(flag, dest=f"spread_{name}", type=float, default=0.0, metavar=metavar, help=text)


def spread_of(args: argparse.Namespace) -> Spread:
    """The spread given (ScenarioError for a negative or non-finite one, naming it)."""
    return Spread(**{name: getattr(args, f"spread_{name}", 0.0) for _, name, _, _ in SPREAD_OPTIONS})
