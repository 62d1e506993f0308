"""`formation scenario new|show`: write a generated swarm scenario (sim/generator.py) as a
TOML file, or print the graph figures of any scenario.

    formation scenario new --followers N [--shape circle|grid|line|wedge] [--offsets FILE.csv]
        [--topology knn:K|ring|tree|random|complete] [--leader-links L] [--seed S] -o FILE

checks Assumptions 1-2 (agents/graph.py), chooses the observer's exchange for the graph unless
told, and prints the graph's figures: degrees, the Jacobi radius, the one-sweep exchange's loop
radius, the algebraic connectivity, lambda_min(H), and how far the gain rule scales the follower
links. The file's header records the command that makes it again.
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np

from sim.scenario import ScenarioError
from bridge.scenario.reader import load_scenario
from bridge.scenario.writer import scenario_toml
from sim.generator import SHAPES, SwarmRequest, generate, graph_figures


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", required=True)
    new = sub.add_parser("new", help="write a generated swarm scenario", description=__doc__.splitlines()[0])
    new.add_argument("--followers", type=int, metavar="N", help="number of followers (default: the rows of --offsets)")
    new.add_argument("--shape", choices=SHAPES, default="circle", help="formation shape (default circle)")
    new.add_argument("--offsets", metavar="FILE.csv",
                     help="offsets d_i0 instead of a shape: one row x,y,z (m, ENU, from the leader) per follower")
    new.add_argument("--topology", default="knn:2", help="knn:K, ring, tree, random or complete (default knn:2)")
    new.add_argument("--leader-links", type=int, metavar="L", help="followers that hear the leader (default N / 5)")
    new.add_argument("--seed", type=int, default=0, help="seeds the initial states and the random topology (default 0)")
    new.add_argument("--spacing", type=float, default=2.0, metavar="M", help="distance between neighbouring slots (default 2 m)")
    new.add_argument("--start-spread", type=float, default=2.0, metavar="M",
                     help="followers start within this of their slot, per axis (default 2 m)")
    new.add_argument("--exchange", choices=("auto", "jacobi", "pipelined"), default="auto",
                     help="the observer's exchange (default auto: chosen for the graph)")
    new.add_argument("--outer-rate", type=float, metavar="HZ", help="time.outer_rate_hz (default: the base's)")
    new.add_argument("--duration", type=float, metavar="S", help="duration_s (default: the base's)")
    new.add_argument("--name", help="scenario name and swarm id (default from the arguments)")
    new.add_argument("--base", default="paper", help="scenario whose vehicles, leader, gains and rates are used (default paper)")
    new.add_argument("-o", "--output", required=True, metavar="FILE", help="the scenario file to write")
    new.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    show = sub.add_parser("show", help="print the graph figures of a scenario")
    show.add_argument("scenario", help="built-in name or a TOML file")
    show.add_argument("--json", action="store_true", help="print the figures as one JSON object")


def read_offsets_csv(path: str) -> np.ndarray:
    """Rows x,y,z (m); blank lines, '#' comments and a first row that is not numbers (a header)
    are skipped. ScenarioError names the file and line of a bad row."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise ScenarioError(f"cannot read offsets file {path}: {exc.strerror}") from None
    rows = []
    for n, row in enumerate(csv.reader(text.splitlines()), start=1):
        cells = [c.strip() for c in row]
        if not cells or not any(cells) or cells[0].startswith("#"):
            continue
        try:
            values = [float(c) for c in cells]
        except ValueError:
            if not rows and n == 1:
                continue  # a header
            raise ScenarioError(f"{path} line {n}: want three numbers x,y,z, got {','.join(cells)!r}") from None
        if len(values) != 3:
            raise ScenarioError(f"{path} line {n}: want three numbers x,y,z, got {len(values)}")
        rows.append(values)
    if not rows:
        raise ScenarioError(f"{path}: no offsets (want one row x,y,z per follower)")
    return np.array(rows)


def command_line(args: argparse.Namespace, n_followers: int, leader_links: int) -> str:
    """The command that writes the same file again (every choice explicit)."""
    parts = ["formation scenario new", f"--followers {n_followers}"]
    parts.append(f"--offsets {args.offsets}" if args.offsets else f"--shape {args.shape}")
    parts += [f"--topology {args.topology}", f"--leader-links {leader_links}", f"--seed {args.seed}"]
    if not args.offsets and args.spacing != 2.0:
        parts.append(f"--spacing {args.spacing:g}")
    if args.start_spread != 2.0:
        parts.append(f"--start-spread {args.start_spread:g}")
    for flag, value in (("--exchange", None if args.exchange == "auto" else args.exchange),
                        ("--outer-rate", args.outer_rate), ("--duration", args.duration), ("--name", args.name)):
        if value is not None:
            parts.append(f"{flag} {value:g}" if isinstance(value, float) else f"{flag} {value}")
    if args.base != "paper":
        parts.append(f"--base {args.base}")
    return " ".join(parts + [f"-o {args.output}"])


def format_figures(fig: dict, why: str = "") -> str:
    lines = [f"  followers {fig['followers']}, {fig['links']} mutual links, "
             f"{len(fig['leader_hearers'])} hearing the leader ({', '.join(map(str, fig['leader_hearers']))})",
             f"  degrees (the leader's link counted): min {fig['degree_min']}, mean {fig['degree_mean']:.2f}, "
             f"max {fig['degree_max']}",
             f"  Jacobi radius (largest eigenvalue of D^-1 A): {fig['jacobi_radius']:.4f}",
             f"  one-sweep exchange's loop radius near zero: {fig['one_sweep_loop_radius']:.4f}"
             + ("  (>= 1: it would limit-cycle)" if fig["one_sweep_loop_radius"] >= 1 else ""),
             f"  algebraic connectivity (lambda_2 of the followers' Laplacian): {fig['algebraic_connectivity']:.4f}",
             f"  lambda_min(H) (the leader's hold on the slowest mode): {fig['leader_connectivity']:.4f}",
             f"  observer exchange: {fig['exchange']}" + (f" ({why})" if why else "")]
    cap = fig["degree_cap"]
    if fig["gain_scaled_followers"]:
        lines.append(f"  gain rule (degree_cap {cap:g}): {fig['gain_scaled_followers']} follower(s) have their follower "
                     f"links scaled, down to {fig['gain_scale_min']:.3f}; the leader's links keep their gain")
    else:
        lines.append(f"  gain rule (degree_cap {cap:g}): no agent above it, the paper's law unchanged")
    return "\n".join(lines)


def new(args: argparse.Namespace) -> int:
    offsets = read_offsets_csv(args.offsets) if args.offsets else None
    if offsets is None and args.followers is None:
        raise ScenarioError("--followers N is needed (or --offsets FILE.csv)")
    req = SwarmRequest(n_followers=args.followers, shape=args.shape, topology=args.topology,
                       leader_links=args.leader_links, seed=args.seed, offsets_m=offsets, spacing_m=args.spacing,
                       start_spread_m=args.start_spread, exchange=None if args.exchange == "auto" else args.exchange,
                       outer_rate_hz=args.outer_rate, duration_s=args.duration, name=args.name)
    s, why = generate(load_scenario(args.base), req)
    fig = graph_figures(s)
    out = Path(args.output)
    if not out.parent.is_dir():
        raise ScenarioError(f"-o {args.output}: directory {out.parent} does not exist")
    header = (f"Generated by: {command_line(args, len(s.followers), len(fig['leader_hearers']))}\n"
              f"{s.description}.\nAssumptions 1-2 checked. Graph figures:\n{format_figures(fig, why)}")
    try:
        out.write_text(scenario_toml(s, header))
    except OSError as exc:
        raise ScenarioError(f"-o {args.output}: cannot write: {exc.strerror}") from None
    load_scenario(out)  # what was written reads back (and meets Assumptions 1-2 again)
    if args.json:
        print(json.dumps({"file": str(out), "name": s.name, "exchange_reason": why, **fig}, indent=2))
    else:
        print(f"wrote {out}: scenario {s.name}, Assumptions 1-2 met\n{format_figures(fig, why)}")
    return 0


def show(args: argparse.Namespace) -> int:
    s = load_scenario(args.scenario)
    fig = graph_figures(s)
    if args.json:
        print(json.dumps({"name": s.name, **fig}, indent=2))
    else:
        print(f"scenario {s.name}: {s.description}\n{format_figures(fig)}")
    return 0


def run(args: argparse.Namespace) -> int:
    try:
        return new(args) if args.action == "new" else show(args)
    except ScenarioError as exc:
        print(f"formation scenario {args.action}: {exc}", file=sys.stderr)
        return 2
