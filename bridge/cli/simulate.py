"""`formation simulate SCENARIO`: the in-process reference simulator and the paper's tables.

The run goes through sim/engine.py ``simulate``: the compiled whole-run loop when it covers the
scenario, else the general loop (docs/design/two-loops.md); ``--json`` names it (``engine``) and
gives the kernels' load or compile time (``compile_s``) apart from the run's (``wall_s``). A
first run on a machine compiles the kernels and says so on stderr."""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from agents.controller import ControllerError
from bridge.cli.disturbance_args import add_disturbance_arguments, disturbance_overrides
from bridge.runs.report import format_report, summarize
from bridge.cli.options import add_controller_arguments, add_network_arguments, controller_options, network_options
from bridge.cli.spread_args import add_spread_arguments, spread_of
from sim.scenario import ScenarioError
from bridge.scenario.overrides import apply_overrides
from bridge.scenario.reader import load_scenario
from sim import engine
from sim.perturbation import perturbed


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="built-in name (e.g. paper) or a TOML file")
    p.add_argument("--profile", help="actuator profile: ideal or realistic (default: the scenario's)")
    p.add_argument("--duration", type=float, metavar="S", help="simulated seconds (default: the scenario's)")
    p.add_argument("--leader", choices=("virtual", "vehicle"), help="the leader: the trajectory alone, or flown on a vehicle (a scenario's [mission] is flown by its autopilot: vehicle)")
    p.add_argument("--outer-rate", type=float, metavar="HZ", help="override time.outer_rate_hz")
    p.add_argument("--inner-rate", type=float, metavar="HZ", help="override time.inner_rate_hz")
    p.add_argument("--exchange", choices=("jacobi", "pipelined"),
                   help="override observer.exchange: how followers exchange the observer's rates")
    add_network_arguments(p)
    add_controller_arguments(p)
    p.add_argument("--plot", metavar="DIR", help="write PNGs of Figs. 3-6, thrust and tilt to DIR")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the tables")
    p.add_argument("--no-bounds", action="store_true", help="skip the settling-time bounds")
    add_disturbance_arguments(p)
    add_spread_arguments(p, replay=True)


def simulate(scenario_name: str, profile: str | None = None, duration_s: float | None = None,
             outer_rate_hz: float | None = None, inner_rate_hz: float | None = None, progress=None,
             with_bounds: bool = True, leader_kind: str | None = None, exchange: str | None = None,
             disturbances: dict | None = None, spread=None, **options):
    """Run the reference simulator; returns (record, summary dict). disturbances: keywords of
    ``Scenario.with_overrides`` (wind_mps, turbulence, mass_ratio, thrust_lag_ms, pos_noise_m, seed,
    ...); options: the other options of the command line, as bridge.scenario.overrides.apply_overrides
    takes them (net, partition, controller: MODULE:CLASS, controller_param: ["KEY=VALUE", ...]).
    spread (sim/perturbation.py Spread): the initial states perturbed with the draw of the
    scenario's seed, as run ``--seed`` of `formation montecarlo` is (its replay).
    A controller that fails raises agents.controller.ControllerError."""
    named = dict(profile=profile, duration_s=duration_s, leader_kind=leader_kind, outer_rate_hz=outer_rate_hz,
                 inner_rate_hz=inner_rate_hz, exchange=exchange)
    s = apply_overrides(load_scenario(scenario_name),
                        {k: v for k, v in {**named, **options, **(disturbances or {})}.items() if v is not None})
    if spread is not None:
        s, _ = perturbed(s, spread)
    loop = engine.engine_for(s)
    if not kernels_cached(loop):
        print(f"formation simulate: compiling the kernels of the {loop} loop (once per machine and version of the code; "
              f"a minute or so)", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    engine.load(s)
    compile_s = time.perf_counter() - t0
    wall0 = time.perf_counter()
    record = engine.simulate(s, progress=progress)
    record.wall_s = time.perf_counter() - wall0
    summary = summarize(record, record.wall_s, np.random.default_rng(0), with_bounds=with_bounds)
    summary["engine"] = record.extra["engine"]
    summary["engine_reason"] = record.extra["engine_reason"]
    summary["compile_s"] = compile_s
    return record, summary


def kernels_cached(loop: str) -> bool:
    """Whether numba's on-disk cache holds the kernels this loop runs (else the first call compiles
    them): the index file of each, in its cache directory (agents/jit.py)."""
    for k in engine.kernels_of(loop):
        fn = k.py_func
        stem = f"{fn.__module__.rsplit('.', 1)[-1]}.{fn.__qualname__}-"
        if not any(Path(k.stats.cache_path).glob(stem + "*.nbi")):
            return False
    return True


def _progress_bar(stream):
    state = {"last": -1}

    def show(done: int, total: int) -> None:
        pct = int(100 * done / total)
        if pct != state["last"]:
            state["last"] = pct
            bar = "#" * (pct // 4)
            stream.write(f"\r  simulating [{bar:<25}] {pct:3d}%")
            if done == total:
                stream.write("\n")
            stream.flush()
    return show


def run(args: argparse.Namespace) -> int:
    progress = _progress_bar(sys.stderr) if sys.stderr.isatty() and not args.json else None
    try:
        record, summary = simulate(args.scenario, args.profile, args.duration, args.outer_rate, args.inner_rate,
                                   progress, not args.no_bounds, args.leader, args.exchange,
                                   disturbance_overrides(args), spread_of(args), **network_options(args),
                                   **controller_options(args))
    except ScenarioError as exc:
        print(f"formation simulate: {exc}", file=sys.stderr)
        return 2
    except ControllerError as exc:
        if progress is not None:
            sys.stderr.write("\n")
        print(f"formation simulate: {exc}", file=sys.stderr)
        return 1
    if args.plot:
        from bridge.runs.plots import write_plots
        paths = write_plots(record, args.plot)
        summary["plots"] = [str(p) for p in paths]
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(format_report(summary))
        why = f": {summary['engine_reason']}" if summary["engine_reason"] else ""
        print(f"  engine: the {summary['engine']} loop{why} (kernels loaded in {summary['compile_s']:.2f} s)")
        if args.plot:
            print(f"\n  plots: {', '.join(summary['plots'])}")
    return 0
