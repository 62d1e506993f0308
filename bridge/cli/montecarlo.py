"""`formation montecarlo SCENARIO --runs N`: N runs of the scenario from perturbed initial states
(bridge/runs/montecarlo.py), the distribution of their settling times, the runs that never
settle, the share within bound (15), and the worst run's seed with the `formation simulate`
command that replays it; in --out DIR: runs.csv (one row per run), the histogram and the CDF."""
from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
from pathlib import Path

from agents.controller import ControllerError
from bridge.cli.disturbance_args import add_disturbance_arguments, disturbance_overrides
from bridge.cli.options import add_controller_arguments, add_network_arguments, controller_options, network_options
from bridge.cli.spread_args import add_spread_arguments, spread_of
from bridge.runs.cluster import ClusterError
from bridge.runs.montecarlo import StudySpec, default_jobs, run_study
from bridge.runs.montecarlo_stats import PERCENTILES, study_summary, write_runs_csv
from sim.scenario import ScenarioError

SEED_HELP = ("the study's seed: run i's seed (its perturbation, turbulence, sensor noise and network draws) "
             "is derived from it and i (default 0)")
TABLE_ROWS = (("observer settling, s", "observer_settling_s"), ("formation settling, s", "formation_settling_s"),
              ("final |e|, m", "final_position_error_m"))


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="built-in name (e.g. paper) or a TOML file (readable by every --dask worker)")
    p.add_argument("--runs", type=int, required=True, metavar="N", help="how many runs")
    add_spread_arguments(p)
    p.add_argument("--jobs", type=int, default=None, metavar="J",
                   help="local worker processes (default: the cores); with --dask, the runs go out in 4 x J batches")
    p.add_argument("--dask", metavar="ADDRESS",
                   help="spread the runs over the Dask cluster whose scheduler is at ADDRESS (e.g. tcp://host:8786; "
                        "needs the cluster extra: pip install 'formation-sitl[cluster]')")
    p.add_argument("--duration", type=float, metavar="S", help="simulated seconds of each run (default: the scenario's)")
    p.add_argument("--profile", help="actuator profile: ideal or realistic (default: the scenario's)")
    p.add_argument("--out", metavar="DIR", help="write runs.csv, montecarlo_histogram.png and montecarlo_cdf.png here")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    add_network_arguments(p)
    add_controller_arguments(p)
    add_disturbance_arguments(p, seed_help=SEED_HELP)


def study_spec(args: argparse.Namespace) -> StudySpec:
    """The study the options describe (ValueError / ScenarioError naming a bad one)."""
    options = {**disturbance_overrides(args), **network_options(args), **controller_options(args)}
    seed = options.pop("seed", 0)
    if args.duration is not None:
        options["duration_s"] = args.duration
    if args.profile is not None:
        options["profile"] = args.profile
    frozen = tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in options.items()))
    return StudySpec(args.scenario, args.runs, spread_of(args), seed, frozen)


def _progress_bar(stream):
    def show(done: int, total: int) -> None:
        bar = "#" * (25 * done // total)
        stream.write(f"\r  montecarlo [{bar:<25}] {done}/{total}")
        if done == total:
            stream.write("\n")
        stream.flush()
    return show


def _cell(v) -> str:
    return "  never" if v is None else f"{v:7.3f}" if v >= 1e-3 else f"{v:7.1e}"


def format_table(out: dict) -> str:
    spread = out["spread"]
    lines = [f"montecarlo: {out['scenario']}, {out['runs']} runs, seed {out['seed']}, spread position "
             f"{spread['position_m']:g} m, velocity {spread['velocity_mps']:g} m/s, observer {spread['observer_m']:g} m",
             "", "  " + " " * 22 + "".join(f"{name:>9}" for name, _ in PERCENTILES)]
    for title, key in TABLE_ROWS:
        lines.append(f"  {title:<22}" + "".join(f"  {_cell(out[key][name])}" for name, _ in PERCENTILES))
    frac = out["bound_15_holds_fraction"]
    lines += ["", f"  never settled: {out['never_settled']} of {out['runs']}"
              + (f"; failed: {out['failed']}" if out["failed"] else ""),
              f"  observer within bound (15): {'-' if frac is None else f'{100 * frac:.1f}%'} of the runs"]
    if out["worst_seed"] is not None:
        lines += [f"  worst run: #{out['worst_index']}, seed {out['worst_seed']}; replay:", f"    {out['worst_replay']}"]
    lines.append(f"\n  {out['runs']} runs in {out['wall_s']:.2f} s wall ({out['runs_per_s'] or math.inf:.1f} runs/s, {out['jobs']} "
                 f"jobs, {out['where']}); kernels loaded in {out['compile_s']:.2f} s before the runs")
    if out.get("files"):
        lines.append(f"  {', '.join(out['files'])}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    jobs = default_jobs() if args.jobs is None else args.jobs
    progress = _progress_bar(sys.stderr) if sys.stderr.isatty() and not args.json else None
    try:
        spec = study_spec(args)
        if jobs < 1:
            raise ValueError(f"--jobs must be at least 1, got {jobs}")
        result = run_study(spec, jobs, args.dask, progress)
    except (ScenarioError, ValueError) as exc:
        print(f"formation montecarlo: {exc}", file=sys.stderr)
        return 2
    except ControllerError as exc:
        print(f"formation montecarlo: {exc}", file=sys.stderr)
        return 1
    except ClusterError as exc:
        print(f"formation montecarlo: {exc}", file=sys.stderr)
        return 2
    out = {**study_summary(result.rows), "wall_s": result.wall_s, "scenario": args.scenario, "seed": spec.seed,
           "spread": {"position_m": spec.spread.position_m, "velocity_mps": spec.spread.velocity_mps,
                      "observer_m": spec.spread.observer_m},
           "jobs": result.jobs, "where": result.where, "compile_s": result.compile_s,
           "runs_per_s": spec.runs / result.wall_s if result.wall_s > 0 else None}
    out["worst_replay"] = None if out["worst_index"] is None else shlex.join(spec.replay_argv(out["worst_index"]))
    if args.out:
        from bridge.runs.plots import write_montecarlo_plots

        folder = Path(args.out)
        folder.mkdir(parents=True, exist_ok=True)
        paths = [write_runs_csv(result.rows, folder / "runs.csv"),
                 *write_montecarlo_plots(result.rows, folder, f"{args.scenario}, {spec.runs} runs")]
        out["files"] = [str(p) for p in paths]
    print(json.dumps(out, indent=2) if args.json else format_table(out))
    return 1 if out["failed"] else 0
